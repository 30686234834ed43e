/* The HIGHRES_IMU fast path in C: plain frames checked and decoded into rows of samples.
 *
 * At kHz rates the Python per-frame work (header checks, CRC call, lock and sequence checks,
 * the copy into the block, then the conversion of the rows into arrays) costs more than the
 * rest of the gateway's input path; this module does the same work per frame in C. The rules
 * are those of the Python code it replaces, written once here:
 *
 *   a plain frame is MAVLink 2 (0xFD), no incompatibility flags (so unsigned), message id
 *   HIGHRES_IMU, a payload no longer than the message's, wholly inside the bytes, with the
 *   right CRC (X.25 / MCRF4XX over the frame after the magic byte, then the CRC extra);
 *   everything else is left to the general parser (codec.FrameDecoder), which counts it.
 *
 * Accepted frames of the locked IMU (system, component, HIGHRES_IMU ``id``) become rows:
 * sensor time [s] and the six raw FRD values as doubles. A frame of any other IMU goes to the
 * ``on_ident(sys, comp, id)`` callback (Python: lock on, setting ``lock``, or count it foreign,
 * report it), which returns True when that IMU is now the locked one. ``take`` turns the rows into the core's
 * columns (t, gyro RFU, accel RFU; frames.FRD_TO_RFU_INDEX/SIGN, given at construction) and
 * counts non-finite values per sensor.
 *
 * No state of the general parser lives here. One method reads a socket: recv_scan, the read
 * of a UDP IMU port (_recv_batch.h's loop, as _datagrams.recv_all) with scan_datagrams' rule
 * applied to each datagram as it is read, so the IMU's own datagrams never become Python
 * objects; the first datagram that is not one, and all after it, go to Python in order.
 *
 * frame_v2 frames our own outgoing payloads (codec.Payload: the attitude at 50 Hz) with the
 * same CRC: the header, the cut of trailing zeros and the checksum in one call.
 */
#define _GNU_SOURCE /* recvmmsg */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "_recv_batch.h"

#define MAGIC_V2 0xFD
#define HEADER_LEN_V2 10
#define CRC_LEN 2
#define FIELDS_GYRO_ACCEL 0x3F
#define ROW_DOUBLES 7 /* t, acc xyz, gyro xyz (FRD, as on the wire) */

typedef struct {
    PyObject_HEAD
    double *rows;
    Py_ssize_t n, cap;
    long long total_rows;
    int lock_sys, lock_comp, lock_id; /* -1: no IMU locked */
    int last_seq;                     /* -1: none yet */
    int require_fields;
    int msg_id, max_len;
    unsigned char crc_extra;
    int idx[3];
    double sign[3];
    long long samples, incomplete, seq_lost, seq_reordered, seq_repeats, gyro_nonfinite, accel_nonfinite;
    PyObject *on_ident;
} Rows;

static uint16_t crc_x25(const unsigned char *p, Py_ssize_t n, uint16_t crc)
{
    for (Py_ssize_t i = 0; i < n; i++) {
        uint8_t tmp = p[i] ^ (uint8_t)(crc & 0xFF);
        tmp ^= (uint8_t)(tmp << 4);
        crc = (uint16_t)((crc >> 8) ^ ((uint16_t)tmp << 8) ^ ((uint16_t)tmp << 3) ^ (tmp >> 4));
    }
    return crc;
}

/* Length of the plain HIGHRES_IMU frame at p[0:n], or 0 if there is none there. */
static Py_ssize_t plain_frame(const Rows *self, const unsigned char *p, Py_ssize_t n)
{
    if (n <= HEADER_LEN_V2 + CRC_LEN)
        return 0;
    if (p[0] != MAGIC_V2 || p[2] || p[7] != (self->msg_id & 0xFF) || p[8] != ((self->msg_id >> 8) & 0xFF)
        || p[9] != ((self->msg_id >> 16) & 0xFF))
        return 0;
    Py_ssize_t length = p[1];
    Py_ssize_t end = HEADER_LEN_V2 + length + CRC_LEN;
    if (length > self->max_len || end > n)
        return 0;
    uint16_t crc = crc_x25(p + 1, end - 3, 0xFFFF);
    crc = crc_x25(&self->crc_extra, 1, crc);
    if (crc != (uint16_t)(p[end - 2] | (p[end - 1] << 8)))
        return 0;
    return end;
}

/* The datagram p[0:n] is exactly one plain HIGHRES_IMU frame, nothing before or behind it. */
static int one_plain_frame(const Rows *self, const unsigned char *p, Py_ssize_t n)
{
    return n > HEADER_LEN_V2 + CRC_LEN && n == HEADER_LEN_V2 + CRC_LEN + p[1] && plain_frame(self, p, n) == n;
}

static void note_seq(Rows *self, int seq)
{
    if (self->last_seq < 0) {
        self->last_seq = seq;
        return;
    }
    int d = (seq - self->last_seq - 1) & 0xFF;
    if (d == 0) {
        self->last_seq = seq;
    } else if (d == 0xFF) {
        self->seq_repeats++;
    } else if (d >= 128) { /* behind the newest: it came late (its slot was counted lost) */
        self->seq_reordered++;
        if (self->seq_lost)
            self->seq_lost--;
    } else {
        self->seq_lost += d;
        self->last_seq = seq;
    }
}

static int grow(Rows *self)
{
    Py_ssize_t cap = self->cap ? 2 * self->cap : 1024;
    double *r = PyMem_Realloc(self->rows, (size_t)cap * ROW_DOUBLES * sizeof(double));
    if (!r) {
        PyErr_NoMemory();
        return -1;
    }
    self->rows = r;
    self->cap = cap;
    return 0;
}

/* A sample of the locked IMU: its sequence number noted, kept unless its fields_updated does not
 * flag all gyro and accelerometer axes. -1 on memory error. */
static int add_row(Rows *self, int seq, unsigned fields, double t, const double v[6])
{
    note_seq(self, seq);
    if (self->require_fields && (fields & FIELDS_GYRO_ACCEL) != FIELDS_GYRO_ACCEL) {
        self->incomplete++;
        return 0;
    }
    if (self->n >= self->cap && grow(self) < 0)
        return -1;
    double *r = self->rows + self->n * ROW_DOUBLES;
    r[0] = t;
    memcpy(r + 1, v, 6 * sizeof(double));
    self->n++;
    self->total_rows++;
    return 0;
}

static float le_f32(const unsigned char *p)
{
    uint32_t u = (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
    float f;
    memcpy(&f, &u, 4);
    return f;
}

/* The checked frame f (payload of `length` bytes; MAVLink 2 cut its trailing zero bytes) into a
 * row, or to on_ident when it is not the locked IMU's. -1 on error (exception set). */
static int add_frame(Rows *self, const unsigned char *f, Py_ssize_t length)
{
    unsigned char pl[64];
    memset(pl, 0, sizeof pl);
    memcpy(pl, f + HEADER_LEN_V2, (size_t)length);
    int sys = f[5], comp = f[6], inst = pl[62];
    if (sys != self->lock_sys || comp != self->lock_comp || inst != self->lock_id) {
        if (!self->on_ident || self->on_ident == Py_None)
            return 0;
        PyObject *r = PyObject_CallFunction(self->on_ident, "iii", sys, comp, inst);
        if (!r)
            return -1;
        int now_locked = PyObject_IsTrue(r);
        Py_DECREF(r);
        if (now_locked < 0)
            return -1;
        /* (on_ident sets the lock when it locks on: one writer; a frame is added only if it now
         * is the locked IMU's) */
        if (!now_locked || sys != self->lock_sys || comp != self->lock_comp || inst != self->lock_id)
            return 0;
    }
    uint64_t tu = 0;
    for (int i = 7; i >= 0; i--)
        tu = (tu << 8) | pl[i];
    double v[6];
    for (int i = 0; i < 6; i++)
        v[i] = (double)le_f32(pl + 8 + 4 * i);
    return add_row(self, f[4], (unsigned)pl[60] | ((unsigned)pl[61] << 8), (double)tu * 1e-6, v);
}

static int call_tap(PyObject *tap, PyObject *whole, const unsigned char *p, Py_ssize_t n, Py_ssize_t full)
{
    if (tap == Py_None)
        return 0;
    PyObject *frame;
    if (whole && n == full && PyBytes_CheckExact(whole)) {
        frame = whole;
        Py_INCREF(frame);
    } else {
        frame = PyBytes_FromStringAndSize((const char *)p, n);
        if (!frame)
            return -1;
    }
    PyObject *r = PyObject_CallOneArg(tap, frame);
    Py_DECREF(frame);
    if (!r)
        return -1;
    Py_DECREF(r);
    return 0;
}

static int count_frames(PyObject *counters, Py_ssize_t k)
{
    static const char *names[] = {"frames", "accepted"};
    if (!k || counters == Py_None)
        return 0;
    if (!PyDict_Check(counters)) {
        PyErr_SetString(PyExc_TypeError, "counters: a dict (or None)");
        return -1;
    }
    for (int i = 0; i < 2; i++) {
        PyObject *old = PyDict_GetItemString(counters, names[i]); /* borrowed */
        long long v = old ? PyLong_AsLongLong(old) : 0;
        if (v == -1 && PyErr_Occurred())
            return -1;
        PyObject *nv = PyLong_FromLongLong(v + k);
        if (!nv || PyDict_SetItemString(counters, names[i], nv) < 0) {
            Py_XDECREF(nv);
            return -1;
        }
        Py_DECREF(nv);
    }
    return 0;
}

/* The frames taken counted, also when a callback raised (as the Python loop counted each frame
 * before its tap): that exception is set aside while counting, then raised. NULL when err or
 * the counting failed, else the end offset / index. */
static PyObject *finish(PyObject *counters, Py_ssize_t k, int err, Py_ssize_t end)
{
    PyObject *et = NULL, *ev = NULL, *tb = NULL;
    if (err)
        PyErr_Fetch(&et, &ev, &tb);
    int bad = count_frames(counters, k) < 0;
    if (err) {
        if (bad) { /* (the counting's own error wins; the callback's is dropped) */
            Py_XDECREF(et);
            Py_XDECREF(ev);
            Py_XDECREF(tb);
        } else {
            PyErr_Restore(et, ev, tb);
        }
        return NULL;
    }
    return bad ? NULL : PyLong_FromSsize_t(end);
}

PyDoc_STRVAR(scan_doc,
"scan(data, offset, counters, tap) -> end\n\n"
"The plain HIGHRES_IMU frames at data[offset:], one after the other, checked and decoded; the\n"
"offset of the first byte that does not start one (the general parser takes it from there).\n"
"Each frame counts in counters['frames'] and ['accepted'] and goes to tap(bytes) unless tap is None.");

static PyObject *Rows_scan(Rows *self, PyObject *args)
{
    Py_buffer buf;
    Py_ssize_t o;
    PyObject *counters, *tap;
    if (!PyArg_ParseTuple(args, "y*nOO", &buf, &o, &counters, &tap))
        return NULL;
    const unsigned char *p = buf.buf;
    Py_ssize_t n = buf.len, k = 0;
    int err = 0;
    if (o < 0)
        o = 0;
    while (o < n) {
        Py_ssize_t len = plain_frame(self, p + o, n - o);
        if (!len)
            break;
        k++;
        if (call_tap(tap, NULL, p + o, len, -1) < 0 || add_frame(self, p + o, p[o + 1]) < 0) {
            err = 1;
            o += len;
            break;
        }
        o += len;
    }
    PyBuffer_Release(&buf);
    return finish(counters, k, err, o);
}

PyDoc_STRVAR(scan_datagrams_doc,
"scan_datagrams(chunks, i, sid, counters, tap) -> end\n\n"
"From chunks[i] (a list of (stream id, bytes)), the consecutive datagrams of stream ``sid`` that\n"
"each are exactly one plain HIGHRES_IMU frame, decoded; the index of the first chunk not taken.");

static PyObject *Rows_scan_datagrams(Rows *self, PyObject *args)
{
    PyObject *chunks, *sid, *counters, *tap;
    Py_ssize_t i;
    if (!PyArg_ParseTuple(args, "O!nOOO", &PyList_Type, &chunks, &i, &sid, &counters, &tap))
        return NULL;
    Py_ssize_t k = 0;
    int err = 0;
    if (i < 0)
        i = 0;
    /* (the list's size is read at every step and the chunk held while the tap and on_ident
     * run: a callback that changed the list cannot make this read freed memory) */
    for (; i < PyList_GET_SIZE(chunks); i++) {
        PyObject *c = PyList_GET_ITEM(chunks, i);
        if (!PyTuple_Check(c) || PyTuple_GET_SIZE(c) != 2)
            break;
        PyObject *s = PyTuple_GET_ITEM(c, 0), *data = PyTuple_GET_ITEM(c, 1);
        if (!PyBytes_Check(data))
            break;
        if (s != sid) {
            int eq = PyObject_RichCompareBool(s, sid, Py_EQ);
            if (eq < 0) {
                err = 1;
                break;
            }
            if (!eq)
                break;
        }
        const unsigned char *p = (const unsigned char *)PyBytes_AS_STRING(data);
        Py_ssize_t size = PyBytes_GET_SIZE(data);
        if (!one_plain_frame(self, p, size))
            break;
        k++;
        Py_INCREF(c);
        int bad = call_tap(tap, data, p, size, size) < 0 || add_frame(self, p, p[1]) < 0;
        Py_DECREF(c);
        if (bad) {
            err = 1;
            i++;
            break;
        }
    }
    return finish(counters, k, err, i);
}

/* recv_scan's handler: the IMU stream's datagrams that each are exactly one plain HIGHRES_IMU
 * frame, decoded, while they come one after the other from the start of the read; from the
 * first other datagram on, every datagram to ``rest`` as (address, bytes), in order (the
 * general path then applies every rule, as it does for scan_datagrams' stop). */
typedef struct {
    Rows *rows;
    PyObject *sid, *tap, *rest;
    PyObject *seen; /* the last address object compared with sid (a reference), and whether it matched */
    int seen_eq, taking;
    Py_ssize_t k;
} ScanCtx;

static int scan_one(void *vctx, PyObject *addr, const char *data, Py_ssize_t size)
{
    ScanCtx *c = vctx;
    if (c->taking) {
        if (addr != c->seen) {
            int eq = addr == c->sid ? 1 : PyObject_RichCompareBool(addr, c->sid, Py_EQ);
            if (eq < 0)
                return -1;
            /* (held: a freed tuple's memory could come back as the next sender's) */
            Py_INCREF(addr);
            Py_XSETREF(c->seen, addr);
            c->seen_eq = eq;
        }
        const unsigned char *p = (const unsigned char *)data;
        if (c->seen_eq && one_plain_frame(c->rows, p, size)) {
            c->k++;
            if (c->tap != Py_None) {
                PyObject *whole = PyBytes_FromStringAndSize(data, size);
                int bad = !whole || call_tap(c->tap, whole, p, size, size) < 0;
                Py_XDECREF(whole);
                if (bad)
                    return -1;
            }
            return add_frame(c->rows, p, p[1]);
        }
        c->taking = 0;
    }
    PyObject *bytes = PyBytes_FromStringAndSize(data, size);
    PyObject *item = bytes ? PyTuple_Pack(2, addr, bytes) : NULL;
    Py_XDECREF(bytes);
    if (!item || PyList_Append(c->rest, item) < 0) {
        Py_XDECREF(item);
        return -1;
    }
    Py_DECREF(item);
    return 0;
}

PyDoc_STRVAR(recv_scan_doc,
"recv_scan(fd, max_datagrams, sid, counters, tap) -> (rest, nbytes, refused, error_errno, full, arrival_s, taken)\n\n"
"_datagrams.recv_all(fd, max_datagrams) and scan_datagrams(chunks, 0, sid, counters, tap) in\n"
"one: the datagrams read from the start that come from ``sid`` and each are exactly one plain\n"
"HIGHRES_IMU frame are decoded as they are read (``taken`` of them, counted in counters'\n"
"'frames' and 'accepted', each to tap(bytes) unless tap is None); ``rest`` holds the first\n"
"datagram that is not one and all after it, as recv_all gives them. nbytes, refused, error_errno,\n"
"full and arrival_s are recv_all's, over all the datagrams read. If a callback (tap, on_ident)\n"
"raises, the frames taken are counted and the datagrams not handled yet are lost.");

static PyObject *Rows_recv_scan(Rows *self, PyObject *args)
{
    int fd;
    Py_ssize_t max_n;
    PyObject *sid, *counters, *tap;
    if (!PyArg_ParseTuple(args, "inOOO", &fd, &max_n, &sid, &counters, &tap))
        return NULL;
    if (counters != Py_None && !PyDict_Check(counters)) {
        PyErr_SetString(PyExc_TypeError, "counters: a dict (or None)");
        return NULL;
    }
    ScanCtx c = {self, sid, tap, PyList_New(0), NULL, 0, 1, 0};
    if (!c.rest)
        return NULL;
    rb_result res;
    int err = rb_read_all(fd, max_n, scan_one, &c, &res) < 0;
    Py_XDECREF(c.seen);
    PyObject *done = finish(counters, c.k, err, 0);
    if (!done) {
        Py_DECREF(c.rest);
        return NULL;
    }
    Py_DECREF(done);
    return Py_BuildValue("(NnniOdn)", c.rest, res.nbytes, res.refused, res.error, res.tries >= max_n ? Py_True : Py_False,
                         res.arrival, c.k);
}

PyDoc_STRVAR(add_doc,
"add(seq, fields_updated, time_usec, xacc, yacc, zacc, xgyro, ygyro, zgyro)\n\n"
"A HIGHRES_IMU of the locked IMU that the general parser decoded (FRD, as on the wire).");

static PyObject *Rows_add(Rows *self, PyObject *args)
{
    int seq;
    unsigned int fields;
    unsigned long long tu;
    double v[6];
    if (!PyArg_ParseTuple(args, "iIKdddddd", &seq, &fields, &tu, v, v + 1, v + 2, v + 3, v + 4, v + 5))
        return NULL;
    /* the same doubles as the fast path's: the values were float32 on the wire */
    if (add_row(self, seq & 0xFF, fields, (double)tu * 1e-6, v) < 0)
        return NULL;
    Py_RETURN_NONE;
}

static PyObject *Rows_note_seq(Rows *self, PyObject *arg)
{
    long seq = PyLong_AsLong(arg);
    if (seq == -1 && PyErr_Occurred())
        return NULL;
    note_seq(self, (int)(seq & 0xFF));
    Py_RETURN_NONE;
}

static int nonfinite3(const double *v)
{
    return !(isfinite(v[0]) && isfinite(v[1]) && isfinite(v[2]));
}

PyDoc_STRVAR(take_doc,
"take(out) -> n\n\n"
"The rows waiting, into ``out`` (a writable C-contiguous float64 buffer of n * 7): per row the\n"
"sensor time [s], gyro xyz then accel xyz in body RFU; the rows are gone from here after it.\n"
"Counts samples and rows with a non-finite gyro / accelerometer value.");

static PyObject *Rows_take(Rows *self, PyObject *arg)
{
    Py_buffer out;
    if (PyObject_GetBuffer(arg, &out, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        return NULL;
    Py_ssize_t n = self->n;
    if (out.itemsize != sizeof(double) || !out.format || strcmp(out.format, "d") != 0
        || out.len < (Py_ssize_t)(n * ROW_DOUBLES * sizeof(double))) {
        PyBuffer_Release(&out);
        PyErr_SetString(PyExc_ValueError, "take needs a float64 buffer of waiting * 7 values");
        return NULL;
    }
    double *o = out.buf;
    const int *ix = self->idx;
    const double *sg = self->sign;
    for (Py_ssize_t k = 0; k < n; k++) {
        const double *r = self->rows + k * ROW_DOUBLES;
        const double *acc = r + 1, *gyro = r + 4;
        double *w = o + k * ROW_DOUBLES;
        w[0] = r[0];
        for (int j = 0; j < 3; j++) {
            w[1 + j] = sg[j] * gyro[ix[j]];
            w[4 + j] = sg[j] * acc[ix[j]];
        }
        self->gyro_nonfinite += nonfinite3(gyro);
        self->accel_nonfinite += nonfinite3(acc);
    }
    self->samples += n;
    self->n = 0;
    PyBuffer_Release(&out);
    return PyLong_FromSsize_t(n);
}

static PyObject *Rows_counters(Rows *self, PyObject *Py_UNUSED(ignored))
{
    return Py_BuildValue("{sLsLsLsLsLsLsL}", "samples", self->samples, "incomplete", self->incomplete,
                         "seq_lost", self->seq_lost, "seq_reordered", self->seq_reordered, "seq_repeats",
                         self->seq_repeats, "gyro_nonfinite", self->gyro_nonfinite, "accel_nonfinite",
                         self->accel_nonfinite);
}

static PyObject *Rows_get_lock(Rows *self, void *closure)
{
    if (self->lock_sys < 0)
        Py_RETURN_NONE;
    return Py_BuildValue("(iii)", self->lock_sys, self->lock_comp, self->lock_id);
}

static int Rows_set_lock(Rows *self, PyObject *v, void *closure)
{
    if (!v || v == Py_None) {
        self->lock_sys = self->lock_comp = self->lock_id = -1;
        return 0;
    }
    int s, c, i;
    if (!PyArg_ParseTuple(v, "iii", &s, &c, &i))
        return -1;
    if (s < 0 || s > 255 || c < 0 || c > 255 || i < 0 || i > 255) {
        PyErr_SetString(PyExc_ValueError, "lock: (system, component, id), each 0..255");
        return -1;
    }
    self->lock_sys = s;
    self->lock_comp = c;
    self->lock_id = i;
    return 0;
}

static PyObject *Rows_get_waiting(Rows *self, void *closure) { return PyLong_FromSsize_t(self->n); }
static PyObject *Rows_get_rows(Rows *self, void *closure) { return PyLong_FromLongLong(self->total_rows); }

static int Rows_init(Rows *self, PyObject *args, PyObject *kw)
{
    static char *kwlist[] = {"msg_id", "max_len", "crc_extra", "frd_to_rfu_index", "frd_to_rfu_sign",
                             "require_fields", "on_ident", NULL};
    int msg_id, max_len, crc_extra, require = 1;
    PyObject *ix, *sg, *on_ident = Py_None;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "iiiOO|pO", kwlist, &msg_id, &max_len, &crc_extra, &ix, &sg,
                                     &require, &on_ident))
        return -1;
    if (max_len < 0 || max_len > 63 || crc_extra < 0 || crc_extra > 255 || msg_id < 0 || msg_id > 0xFFFFFF) {
        PyErr_SetString(PyExc_ValueError, "msg_id, max_len (<= 63: HIGHRES_IMU's layout) or crc_extra out of range");
        return -1;
    }
    PyObject *ixs = PySequence_Fast(ix, "frd_to_rfu_index: 3 ints"), *sgs = PySequence_Fast(sg, "frd_to_rfu_sign: 3 floats");
    if (!ixs || !sgs || PySequence_Fast_GET_SIZE(ixs) != 3 || PySequence_Fast_GET_SIZE(sgs) != 3) {
        Py_XDECREF(ixs);
        Py_XDECREF(sgs);
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "frd_to_rfu_index and _sign: 3 values each");
        return -1;
    }
    for (int j = 0; j < 3; j++) {
        long v = PyLong_AsLong(PySequence_Fast_GET_ITEM(ixs, j));
        double s = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(sgs, j));
        if (PyErr_Occurred() || v < 0 || v > 2) {
            Py_DECREF(ixs);
            Py_DECREF(sgs);
            if (!PyErr_Occurred())
                PyErr_SetString(PyExc_ValueError, "frd_to_rfu_index: 0..2");
            return -1;
        }
        self->idx[j] = (int)v;
        self->sign[j] = s;
    }
    Py_DECREF(ixs);
    Py_DECREF(sgs);
    self->msg_id = msg_id;
    self->max_len = max_len;
    self->crc_extra = (unsigned char)crc_extra;
    self->require_fields = require;
    self->lock_sys = self->lock_comp = self->lock_id = -1;
    self->last_seq = -1;
    self->n = 0;
    self->total_rows = 0;
    self->samples = self->incomplete = self->seq_lost = self->seq_reordered = self->seq_repeats = 0;
    self->gyro_nonfinite = self->accel_nonfinite = 0;
    Py_INCREF(on_ident);
    Py_XSETREF(self->on_ident, on_ident);
    return 0;
}

static int Rows_traverse(Rows *self, visitproc visit, void *arg)
{
    Py_VISIT(self->on_ident);
    return 0;
}

static int Rows_clear(Rows *self)
{
    Py_CLEAR(self->on_ident);
    return 0;
}

static void Rows_dealloc(Rows *self)
{
    PyObject_GC_UnTrack(self);
    Rows_clear(self);
    PyMem_Free(self->rows);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static PyMethodDef Rows_methods[] = {
    {"scan", (PyCFunction)Rows_scan, METH_VARARGS, scan_doc},
    {"scan_datagrams", (PyCFunction)Rows_scan_datagrams, METH_VARARGS, scan_datagrams_doc},
    {"recv_scan", (PyCFunction)Rows_recv_scan, METH_VARARGS, recv_scan_doc},
    {"add", (PyCFunction)Rows_add, METH_VARARGS, add_doc},
    {"note_seq", (PyCFunction)Rows_note_seq, METH_O, "note_seq(seq): a frame of the locked IMU (any message)"},
    {"take", (PyCFunction)Rows_take, METH_O, take_doc},
    {"counters", (PyCFunction)Rows_counters, METH_NOARGS, "the counters, as a new dict"},
    {NULL},
};

static PyGetSetDef Rows_getset[] = {
    {"lock", (getter)Rows_get_lock, (setter)Rows_set_lock, "(system, component, id) of the locked IMU, or None", NULL},
    {"waiting", (getter)Rows_get_waiting, NULL, "rows decoded and not taken yet", NULL},
    {"rows", (getter)Rows_get_rows, NULL, "rows decoded so far (all takes)", NULL},
    {NULL},
};

static PyTypeObject RowsType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "rocketalign.gateway.mavlink._highres_imu.HighresImuRows",
    .tp_doc = PyDoc_STR("HIGHRES_IMU frames of one IMU -> rows of samples (see the module's docstring)"),
    .tp_basicsize = sizeof(Rows),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Rows_init,
    .tp_dealloc = (destructor)Rows_dealloc,
    .tp_traverse = (traverseproc)Rows_traverse,
    .tp_clear = (inquiry)Rows_clear,
    .tp_methods = Rows_methods,
    .tp_getset = Rows_getset,
};

static PyObject *crc_x25_py(PyObject *mod, PyObject *args)
{
    Py_buffer b;
    unsigned int crc = 0xFFFF;
    if (!PyArg_ParseTuple(args, "y*|I", &b, &crc))
        return NULL;
    uint16_t r = crc_x25(b.buf, b.len, (uint16_t)crc);
    PyBuffer_Release(&b);
    return PyLong_FromLong(r);
}

PyDoc_STRVAR(frame_v2_doc,
"frame_v2(payload, msg_id, crc_extra, seq, sys_id, comp_id, incompat_flags) -> bytes\n\n"
"One MAVLink 2 frame, as pymavlink's MAVLink_message.pack frames it: the payload's trailing\n"
"zero bytes cut (one byte kept), the 10-byte header, the CRC (X.25 over the frame after the\n"
"magic byte, then crc_extra). With the signed flag in incompat_flags the caller appends the\n"
"signature (codec.Payload.pack): this knows no key.");

static PyObject *frame_v2(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "frame_v2 takes 7 arguments");
        return NULL;
    }
    long v[6];
    static const long top[6] = {0xFFFFFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF};
    for (int k = 0; k < 6; k++) {
        v[k] = PyLong_AsLong(args[1 + k]);
        if (v[k] == -1 && PyErr_Occurred())
            return NULL;
        if (v[k] < 0 || v[k] > top[k]) {
            PyErr_SetString(PyExc_ValueError, "msg_id takes 24 bits; crc_extra, seq, ids and flags 8 each");
            return NULL;
        }
    }
    Py_buffer b;
    if (PyObject_GetBuffer(args[0], &b, PyBUF_SIMPLE) < 0)
        return NULL;
    const unsigned char *pl = b.buf;
    Py_ssize_t n = b.len;
    if (n < 1 || n > 255) {
        PyBuffer_Release(&b);
        PyErr_SetString(PyExc_ValueError, "a MAVLink 2 payload has 1 to 255 bytes");
        return NULL;
    }
    while (n > 1 && pl[n - 1] == 0)
        n--;
    PyObject *out = PyBytes_FromStringAndSize(NULL, HEADER_LEN_V2 + n + CRC_LEN);
    if (!out) {
        PyBuffer_Release(&b);
        return NULL;
    }
    unsigned char *f = (unsigned char *)PyBytes_AS_STRING(out);
    f[0] = MAGIC_V2;
    f[1] = (unsigned char)n;
    f[2] = (unsigned char)v[5];
    f[3] = 0;
    f[4] = (unsigned char)v[2];
    f[5] = (unsigned char)v[3];
    f[6] = (unsigned char)v[4];
    f[7] = (unsigned char)(v[0] & 0xFF);
    f[8] = (unsigned char)((v[0] >> 8) & 0xFF);
    f[9] = (unsigned char)(v[0] >> 16);
    memcpy(f + HEADER_LEN_V2, pl, (size_t)n);
    PyBuffer_Release(&b);
    unsigned char extra = (unsigned char)v[1];
    uint16_t crc = crc_x25(f + 1, HEADER_LEN_V2 - 1 + n, 0xFFFF);
    crc = crc_x25(&extra, 1, crc);
    f[HEADER_LEN_V2 + n] = (unsigned char)(crc & 0xFF);
    f[HEADER_LEN_V2 + n + 1] = (unsigned char)(crc >> 8);
    return out;
}

static PyMethodDef module_methods[] = {
    {"crc_x25", crc_x25_py, METH_VARARGS, "crc_x25(data, crc=0xFFFF): MAVLink's CRC (X.25, MCRF4XX) of data"},
    {"frame_v2", (PyCFunction)(void (*)(void))frame_v2, METH_FASTCALL, frame_v2_doc},
    {NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_highres_imu", "The HIGHRES_IMU fast path (see the C source's header).", -1,
    module_methods,
};

PyMODINIT_FUNC PyInit__highres_imu(void)
{
    if (PyType_Ready(&RowsType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&module);
    if (!m)
        return NULL;
    Py_INCREF(&RowsType);
    if (PyModule_AddObject(m, "HighresImuRows", (PyObject *)&RowsType) < 0) {
        Py_DECREF(&RowsType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
