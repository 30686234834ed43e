/* frames.py's single attitude in C: MAVLink's attitude of the vehicle (FRD relative to NED)
 * and its body rates, from the internal C_b^n (IMU RFU -> ENU), the mounting C_imu^veh and
 * the newest gyro sample: what every attitude output (50 Hz) needs, in one call.
 *
 *     C_veh^n   = C_imu^n M^T                      (M = C_imu^veh, the mounting)
 *     C_frd^ned = P C_veh^n P^T                    (P: swap x and y, negate z)
 *     q         = Shepperd's method on C_frd^ned, w >= 0, normalised (rotations.dcm_to_quat)
 *     roll = atan2(c21, c22), pitch = -asin(c20 clipped to [-1, 1]), yaw = atan2(c10, c00)
 *     rates     = P M w_imu                        (FRD body rates of the vehicle)
 *
 * P is given as its nonzero entries (frames.FRD_TO_RFU_INDEX and _SIGN), so this file does not
 * restate the frame convention. The operations are those of the plain-float Python this
 * replaced (frames.mavlink_attitude, rotations.quat_from_dcm_rows, the telemetry's rates), in
 * the same order, in IEEE double with no fused multiply-add (setup.py builds this file with
 * -ffp-contract=off) and libm's atan2/asin/sqrt, which Python's math module calls: the same
 * bits. No I/O, no state. */

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

static int is_f8(const Py_buffer *v) {
    return v->itemsize == 8 && v->format && (strcmp(v->format, "d") == 0 || strcmp(v->format, "<d") == 0 ||
                                             strcmp(v->format, "=d") == 0 || strcmp(v->format, "@d") == 0);
}

/* a float64 (3, 3) buffer (any strides) into out[3][3]; 0, or -1 with an exception set */
static int get_mat3(PyObject *o, double out[3][3], const char *name) {
    Py_buffer b;
    if (PyObject_GetBuffer(o, &b, PyBUF_STRIDES | PyBUF_FORMAT) < 0) return -1;
    if (!is_f8(&b) || b.ndim != 2 || b.shape[0] != 3 || b.shape[1] != 3) {
        PyBuffer_Release(&b);
        PyErr_Format(PyExc_ValueError, "%s must be a float64 array of shape (3, 3)", name);
        return -1;
    }
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            out[i][j] = *(const double *)((const char *)b.buf + i * b.strides[0] + j * b.strides[1]);
    PyBuffer_Release(&b);
    return 0;
}

/* rotations.quat_from_dcm_rows: the largest of (trace, c00, c11, c22) picks the formula (the
 * first on ties, as Python's max), then normalised with w >= 0 */
static void quat_from_dcm(const double c[3][3], double q[4]) {
    double tr = c[0][0] + c[1][1] + c[2][2];
    double cand[4] = {tr, c[0][0], c[1][1], c[2][2]};
    int k = 0;
    for (int i = 1; i < 4; i++)
        if (cand[i] > cand[k]) k = i;
    double x, s, q0, q1, q2, q3;
    if (k == 0) {
        x = 1.0 + tr;
    } else if (k == 1) {
        x = 1.0 + c[0][0] - c[1][1] - c[2][2];
    } else if (k == 2) {
        x = 1.0 + c[1][1] - c[0][0] - c[2][2];
    } else {
        x = 1.0 + c[2][2] - c[0][0] - c[1][1];
    }
    if (1e-300 > x) x = 1e-300; /* max(x, 1e-300): a NaN stays NaN */
    s = sqrt(x) * 2;
    if (k == 0) {
        q0 = 0.25 * s; q1 = (c[2][1] - c[1][2]) / s; q2 = (c[0][2] - c[2][0]) / s; q3 = (c[1][0] - c[0][1]) / s;
    } else if (k == 1) {
        q0 = (c[2][1] - c[1][2]) / s; q1 = 0.25 * s; q2 = (c[0][1] + c[1][0]) / s; q3 = (c[0][2] + c[2][0]) / s;
    } else if (k == 2) {
        q0 = (c[0][2] - c[2][0]) / s; q1 = (c[0][1] + c[1][0]) / s; q2 = 0.25 * s; q3 = (c[1][2] + c[2][1]) / s;
    } else {
        q0 = (c[1][0] - c[0][1]) / s; q1 = (c[0][2] + c[2][0]) / s; q2 = (c[1][2] + c[2][1]) / s; q3 = 0.25 * s;
    }
    double n = sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3);
    double sign = q0 < 0.0 ? -1.0 : 1.0;
    q[0] = sign * q0 / n;
    q[1] = sign * q1 / n;
    q[2] = sign * q2 / n;
    q[3] = sign * q3 / n;
}

PyDoc_STRVAR(mavlink_attitude_rates_doc,
"mavlink_attitude_rates(c_b_n, mounting, gyro, index, sign) -> 10 floats\n\n"
"(qw, qx, qy, qz, roll, pitch, yaw, p, q, r): the vehicle's attitude FRD/NED [rad] and body\n"
"rates FRD [rad/s] from C_b^n (float64 (3, 3), IMU RFU -> ENU), the mounting C_imu^veh\n"
"(float64 (3, 3)) and the gyro sample (3 floats, RFU, rad/s; None: rates 0). index, sign: the\n"
"RFU/FRD swap P as the column index and the sign of each row's nonzero entry (3 each).");

static PyObject *mavlink_attitude_rates(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "mavlink_attitude_rates takes 5 arguments");
        return NULL;
    }
    double c[3][3], m[3][3], g[3] = {0.0, 0.0, 0.0}, sg[3];
    long ix[3];
    if (get_mat3(args[0], c, "c_b_n") < 0 || get_mat3(args[1], m, "mounting") < 0) return NULL;
    int have_gyro = args[2] != Py_None;
    PyObject *seqs[3] = {have_gyro ? args[2] : NULL, args[3], args[4]};
    for (int a = 0; a < 3; a++) {
        if (!seqs[a]) continue;
        PyObject *f = PySequence_Fast(seqs[a], "gyro, index and sign must be sequences of 3");
        if (!f) return NULL;
        if (PySequence_Fast_GET_SIZE(f) != 3) {
            Py_DECREF(f);
            PyErr_SetString(PyExc_ValueError, "gyro, index and sign must have 3 entries");
            return NULL;
        }
        for (int k = 0; k < 3; k++) {
            PyObject *it = PySequence_Fast_GET_ITEM(f, k);
            if (a == 1) {
                ix[k] = PyLong_AsLong(it);
                if (ix[k] == -1 && PyErr_Occurred()) { Py_DECREF(f); return NULL; }
                if (ix[k] < 0 || ix[k] > 2) {
                    Py_DECREF(f);
                    PyErr_SetString(PyExc_ValueError, "index entries must be 0, 1 or 2");
                    return NULL;
                }
            } else {
                double v = PyFloat_AsDouble(it);
                if (v == -1.0 && PyErr_Occurred()) { Py_DECREF(f); return NULL; }
                if (a == 0) g[k] = v; else sg[k] = v;
            }
        }
        Py_DECREF(f);
    }
    /* C_veh^n = C M^T, entry (i, j) = row i of C . row j of M */
    double v[3][3], cf[3][3], q[4];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            v[i][j] = c[i][0] * m[j][0] + c[i][1] * m[j][1] + c[i][2] * m[j][2];
    /* P C_veh^n P^T: entry (i, j) = s_i s_j v[idx_i][idx_j] */
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            cf[i][j] = sg[i] * sg[j] * v[ix[i]][ix[j]];
    quat_from_dcm(cf, q);
    double x = cf[2][0] > -1.0 ? cf[2][0] : -1.0; /* min(1, max(-1, c20)), a NaN clipped to -1 as there */
    x = x < 1.0 ? x : 1.0;
    double roll = atan2(cf[2][1], cf[2][2]), pitch = -asin(x), yaw = atan2(cf[1][0], cf[0][0]);
    /* rates: M w, then P */
    double w[3], r[3];
    for (int i = 0; i < 3; i++) w[i] = m[i][0] * g[0] + m[i][1] * g[1] + m[i][2] * g[2];
    for (int i = 0; i < 3; i++) r[i] = have_gyro ? sg[i] * w[ix[i]] : 0.0; /* (exactly +0: no sample, no rate) */
    return Py_BuildValue("(dddddddddd)", q[0], q[1], q[2], q[3], roll, pitch, yaw, r[0], r[1], r[2]);
}

static PyMethodDef methods[] = {
    {"mavlink_attitude_rates", (PyCFunction)(void (*)(void))mavlink_attitude_rates, METH_FASTCALL,
     mavlink_attitude_rates_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_frames",
                                    "frames.py's single attitude in C (see the file's comment).", -1, methods};

PyMODINIT_FUNC PyInit__frames(void) { return PyModule_Create(&module); }
