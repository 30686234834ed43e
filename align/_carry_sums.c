/* The carry's per-sample loops (align/aligner.py _clean_rows, align/strapdown.py
 * RotationSince.extend) in C: an output period's 20-40 rows, checked and summed without a
 * Python step or a Python float per value; and its per-output products (carry.carry).
 *
 * coning_sums: the running sums of RotationSince, the trapezoid and the second-order coning term
 * of strapdown.epoch_increments for a partial epoch,
 *
 *     alpha_j = (w_j + w_{j-1}) / 2 * (t_j - t_{j-1})
 *     coning += theta x alpha_j;  theta += alpha_j          (Bortz, 2nd order)
 *
 * the same operations in the same order as the Python it replaced, in IEEE double with no fused
 * multiply-add (setup.py builds this file with -ffp-contract=off), so the results are the same
 * to the bit.
 *
 * rows_clean: every step of the times positive and within max_gap (the newest kept stamp
 * before the first row), every rate within +-max_rate; a NaN anywhere fails the comparisons,
 * an infinite rate the full-scale test.
 *
 * Both take any buffer of float64: t of shape (n,), gyro of shape (n, 3), strided (numpy views
 * of a decoder's (n, 7) block included).
 *
 * carry_dcm: the attitude of carry.carry (the edge's quaternion turned by the gyros' rotation
 * less the drift, C_i^n(t), and the 3 x 3 products of eq. (1)), with the formulas of
 * rotations.quat_from_rotvec_floats, hamilton, quat_to_dcm_rows, mat3_mul_rows and
 * earth.c_i_e_rows written out in their order: the same bits as those functions composed.
 *
 * No I/O, no state: numbers in, numbers out. */

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

typedef struct {
    Py_buffer t, g;
    Py_ssize_t n, ts, gs0, gs1;
} Rows;

static void rows_release(Rows *r) {
    if (r->t.obj) PyBuffer_Release(&r->t);
    if (r->g.obj) PyBuffer_Release(&r->g);
}

static int is_f8(const Py_buffer *v) {
    return v->itemsize == 8 && v->format && (strcmp(v->format, "d") == 0 || strcmp(v->format, "<d") == 0 ||
                                             strcmp(v->format, "=d") == 0 || strcmp(v->format, "@d") == 0);
}

/* t (n,) and gyro (n, 3) of float64; 0 on success, -1 with an exception set. */
static int rows_get(PyObject *t, PyObject *g, Rows *r) {
    memset(r, 0, sizeof(*r));
    if (PyObject_GetBuffer(t, &r->t, PyBUF_STRIDES | PyBUF_FORMAT) < 0) return -1;
    if (PyObject_GetBuffer(g, &r->g, PyBUF_STRIDES | PyBUF_FORMAT) < 0) {
        rows_release(r);
        return -1;
    }
    if (!is_f8(&r->t) || !is_f8(&r->g) || r->t.ndim != 1 || r->g.ndim != 2 || r->g.shape[1] != 3 ||
        r->g.shape[0] != r->t.shape[0]) {
        rows_release(r);
        PyErr_SetString(PyExc_ValueError, "needs float64 t of shape (n,) and gyro of shape (n, 3)");
        return -1;
    }
    r->n = r->t.shape[0];
    r->ts = r->t.strides[0];
    r->gs0 = r->g.strides[0];
    r->gs1 = r->g.strides[1];
    return 0;
}

#define T(r, j) (*(const double *)((const char *)(r).t.buf + (j) * (r).ts))
#define G(r, j, k) (*(const double *)((const char *)(r).g.buf + (j) * (r).gs0 + (k) * (r).gs1))

PyDoc_STRVAR(coning_sums_doc,
"coning_sums(t, gyro, tp, px, py, pz, thx, thy, thz, cx, cy, cz) -> 10 floats\n\n"
"RotationSince's sums carried over the rows: from the last node (time tp [s], rate p [rad/s]),\n"
"the angle theta and the coning sum c [rad]; returns (tp, px, py, pz, thx, thy, thz, cx, cy, cz)\n"
"at the last row.");

static PyObject *coning_sums(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 12) {
        PyErr_SetString(PyExc_TypeError, "coning_sums takes 12 arguments");
        return NULL;
    }
    double s[10];
    for (int k = 0; k < 10; k++) {
        s[k] = PyFloat_AsDouble(args[2 + k]);
        if (s[k] == -1.0 && PyErr_Occurred()) return NULL;
    }
    Rows r;
    if (rows_get(args[0], args[1], &r) < 0) return NULL;
    double tp = s[0], px = s[1], py = s[2], pz = s[3];
    double thx = s[4], thy = s[5], thz = s[6], cx = s[7], cy = s[8], cz = s[9];
    for (Py_ssize_t j = 0; j < r.n; j++) {
        double tt = T(r, j), wx = G(r, j, 0), wy = G(r, j, 1), wz = G(r, j, 2);
        double d = tt - tp;
        double ax = 0.5 * (wx + px) * d, ay = 0.5 * (wy + py) * d, az = 0.5 * (wz + pz) * d;
        double ncx = cx + (thy * az - thz * ay), ncy = cy + (thz * ax - thx * az), ncz = cz + (thx * ay - thy * ax);
        cx = ncx;
        cy = ncy;
        cz = ncz;
        thx = thx + ax;
        thy = thy + ay;
        thz = thz + az;
        tp = tt;
        px = wx;
        py = wy;
        pz = wz;
    }
    rows_release(&r);
    return Py_BuildValue("(dddddddddd)", tp, px, py, pz, thx, thy, thz, cx, cy, cz);
}

PyDoc_STRVAR(rows_clean_doc,
"rows_clean(t, gyro, last, max_gap_s, max_rate_rad_s) -> bool\n\n"
"Every step of the times (``last``, the newest kept stamp, before the first row) positive and\n"
"within max_gap_s, every rate within +-max_rate_rad_s (a NaN or inf fails).");

static PyObject *rows_clean(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "rows_clean takes 5 arguments");
        return NULL;
    }
    double last = PyFloat_AsDouble(args[2]), gap = PyFloat_AsDouble(args[3]), rate = PyFloat_AsDouble(args[4]);
    if (PyErr_Occurred()) return NULL;
    Rows r;
    if (rows_get(args[0], args[1], &r) < 0) return NULL;
    int ok = 1;
    double prev = last;
    for (Py_ssize_t j = 0; j < r.n && ok; j++) {
        double tt = T(r, j), step = tt - prev;
        if (!(0.0 < step && step <= gap)) ok = 0;
        for (int k = 0; k < 3 && ok; k++) {
            double w = G(r, j, k);
            if (!(isfinite(w) && w <= rate && w >= -rate)) ok = 0;  /* (NaN fails every comparison) */
        }
        prev = tt;
    }
    rows_release(&r);
    return PyBool_FromLong(ok);
}

/* n floats of a sequence into out; 0, or -1 with an exception set */
static int get_floats(PyObject *o, int n, double *out, const char *name) {
    PyObject *f = PySequence_Fast(o, name);
    if (!f) return -1;
    if (PySequence_Fast_GET_SIZE(f) != n) {
        Py_DECREF(f);
        PyErr_Format(PyExc_ValueError, "%s must have %d entries", name, n);
        return -1;
    }
    for (int k = 0; k < n; k++) {
        out[k] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(f, k));
        if (out[k] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(f);
            return -1;
        }
    }
    Py_DECREF(f);
    return 0;
}

/* three rows of three floats (the carry's _EdgeFloats) into m */
static int get_rows(PyObject *o, double m[3][3], const char *name) {
    PyObject *f = PySequence_Fast(o, name);
    if (!f) return -1;
    if (PySequence_Fast_GET_SIZE(f) != 3) {
        Py_DECREF(f);
        PyErr_Format(PyExc_ValueError, "%s must have 3 rows", name);
        return -1;
    }
    for (int i = 0; i < 3; i++)
        if (get_floats(PySequence_Fast_GET_ITEM(f, i), 3, m[i], name) < 0) {
            Py_DECREF(f);
            return -1;
        }
    Py_DECREF(f);
    return 0;
}

/* rotations.mat3_mul_rows: each entry a0 b0 + a1 b1 + a2 b2, left to right */
static void mat3_mul(const double a[3][3], const double b[3][3], double out[3][3]) {
    double r[3][3];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) r[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
    memcpy(out, r, sizeof(r));
}

static PyObject *rows_value(const double m[3][3]) {
    return Py_BuildValue("((ddd)(ddd)(ddd))", m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0],
                         m[2][1], m[2][2]);
}

PyDoc_STRVAR(carry_dcm_doc,
"carry_dcm(q, drift, dtheta, dt_s, t_rel_s, c_e_n, c_ib0_i, left, c_ib0_fit, omega_ie) -> (c, ib0)\n\n"
"carry.carry's attitude products (see carry.py): the edge's C_b^ib0 quaternion q (4 floats)\n"
"turned on by the rotation dtheta (3 floats [rad], less drift (3 floats [rad/s]) times dt_s;\n"
"None for either: no turn, and none when dt_s is 0), C_i^n = C_e^n C_i^e(t_rel_s) with the\n"
"earth rate omega_ie [rad/s], then c = left (C_i^n C_ib0^i) C_b^ib0 and, when the fit's\n"
"c_ib0_fit is given, ib0 = (C_i^n c_ib0_fit) C_b^ib0 (else None). Matrices are rows of floats.");

static PyObject *carry_dcm(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 10) {
        PyErr_SetString(PyExc_TypeError, "carry_dcm takes 10 arguments");
        return NULL;
    }
    double q[4], drift[3], dth[3], cen[3][3], cib0[3][3], left[3][3], fit[3][3];
    int have_drift = args[1] != Py_None, have_dth = args[2] != Py_None;
    int have_left = args[7] != Py_None, have_fit = args[8] != Py_None;
    double dt = PyFloat_AsDouble(args[3]), t_rel = PyFloat_AsDouble(args[4]), omega = PyFloat_AsDouble(args[9]);
    if (PyErr_Occurred()) return NULL;
    if (get_floats(args[0], 4, q, "q") < 0 || (have_drift && get_floats(args[1], 3, drift, "drift") < 0) ||
        (have_dth && get_floats(args[2], 3, dth, "dtheta") < 0) || get_rows(args[5], cen, "c_e_n") < 0 ||
        get_rows(args[6], cib0, "c_ib0_i") < 0 || (have_left && get_rows(args[7], left, "left") < 0) ||
        (have_fit && get_rows(args[8], fit, "c_ib0_fit") < 0))
        return NULL;
    if (dt != 0.0 && have_dth) {
        double dx = dth[0], dy = dth[1], dz = dth[2];
        if (have_drift) {
            dx = dx - drift[0] * dt;
            dy = dy - drift[1] * dt;
            dz = dz - drift[2] * dt;
        }
        /* rotations.quat_from_rotvec_floats: the series below 1e-6 rad */
        double a2 = dx * dx + dy * dy + dz * dz, w, k;
        if (a2 < 1e-12) {
            w = 1.0 - a2 / 8.0;
            k = 0.5 - a2 / 48.0;
        } else {
            double a = sqrt(a2);
            w = cos(0.5 * a);
            k = sin(0.5 * a) / a;
        }
        double rw = w, rx = dx * k, ry = dy * k, rz = dz * k;
        /* rotations.hamilton(q, r) */
        double pw = q[0], px = q[1], py = q[2], pz = q[3];
        q[0] = pw * rw - px * rx - py * ry - pz * rz;
        q[1] = pw * rx + px * rw + py * rz - pz * ry;
        q[2] = pw * ry - px * rz + py * rw + pz * rx;
        q[3] = pw * rz + px * ry - py * rx + pz * rw;
    }
    /* earth.c_i_e_rows(t_rel), then C_i^n = C_e^n C_i^e */
    double ang = omega * t_rel, ca = cos(ang), sa = sin(ang);
    double cie[3][3] = {{ca, sa, 0.0}, {-sa, ca, 0.0}, {0.0, 0.0, 1.0}}, cin[3][3];
    mat3_mul(cen, cie, cin);
    /* rotations.quat_to_dcm_rows */
    double w = q[0], x = q[1], y = q[2], z = q[3];
    double cb[3][3] = {
        {w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)},
        {2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)},
        {2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z},
    };
    double c[3][3], ib0[3][3];
    mat3_mul(cin, cib0, c);
    mat3_mul(c, cb, c);
    if (have_left) mat3_mul(left, c, c);
    PyObject *c_rows = rows_value(c), *ib0_rows;
    if (!c_rows) return NULL;
    if (have_fit) {
        mat3_mul(cin, fit, ib0);
        mat3_mul(ib0, cb, ib0);
        ib0_rows = rows_value(ib0);
        if (!ib0_rows) {
            Py_DECREF(c_rows);
            return NULL;
        }
    } else {
        ib0_rows = Py_NewRef(Py_None);
    }
    PyObject *out = PyTuple_Pack(2, c_rows, ib0_rows);
    Py_DECREF(c_rows);
    Py_DECREF(ib0_rows);
    return out;
}

static PyMethodDef methods[] = {
    {"carry_dcm", (PyCFunction)(void (*)(void))carry_dcm, METH_FASTCALL, carry_dcm_doc},
    {"coning_sums", (PyCFunction)(void (*)(void))coning_sums, METH_FASTCALL, coning_sums_doc},
    {"rows_clean", (PyCFunction)(void (*)(void))rows_clean, METH_FASTCALL, rows_clean_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_carry_sums",
                                    "The carry's per-sample loops in C (see the file's comment).", -1, methods};

PyMODINIT_FUNC PyInit__carry_sums(void) { return PyModule_Create(&module); }
