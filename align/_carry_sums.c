/* The carry's per-sample loops (align/aligner.py _clean_rows, align/strapdown.py
 * RotationSince.extend) in C: an output period's 20-40 rows, checked and summed without a
 * Python step or a Python float per value.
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
 * of a decoder's (n, 7) block included). No I/O, no state: numbers in, numbers out. */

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

static PyMethodDef methods[] = {
    {"coning_sums", (PyCFunction)(void (*)(void))coning_sums, METH_FASTCALL, coning_sums_doc},
    {"rows_clean", (PyCFunction)(void (*)(void))rows_clean, METH_FASTCALL, rows_clean_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_carry_sums",
                                    "The carry's per-sample loops in C (see the file's comment).", -1, methods};

PyMODINIT_FUNC PyInit__carry_sums(void) { return PyModule_Create(&module); }
