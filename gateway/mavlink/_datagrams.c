/* Every datagram waiting on a non-blocking UDP socket, in one call.
 *
 * What ``socket.recvfrom`` does per datagram, in a loop, without the interpreter per datagram
 * (and with one recvmmsg system call per batch of datagrams):
 * at kHz rates the Python loop around the system call cost as much as the call (6.5 us per
 * datagram against ~3 measured cold). The address of each datagram is given as Python's socket
 * module gives it (AF_INET: (host, port); AF_INET6: (host, port, flowinfo, scope_id)), and the
 * same tuple object is handed out again while the sender stays the same: a stream's datagrams
 * then share one key.
 *
 * Where the socket has SO_TIMESTAMPNS set, the kernel's receive time of the newest datagram is
 * returned too, on CLOCK_MONOTONIC (Python's time.monotonic): when the newest sample arrived,
 * not when we read it, so the gateway can time its next read to the arrival of a sample.
 *
 * The reading loop is _recv_batch.h's, shared with the IMU's fused read and decode
 * (_highres_imu.c, recv_scan).
 */
#define _GNU_SOURCE /* recvmmsg */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include "_recv_batch.h"

PyDoc_STRVAR(recv_all_doc,
"recv_all(fd, max_datagrams) -> (datagrams, nbytes, refused, error_errno, full, arrival_s)\n\n"
"Up to max_datagrams datagrams from the non-blocking socket fd: a list of (address, bytes).\n"
"refused: ICMP port-unreachable reports met on the way (ECONNREFUSED; skipped, as\n"
"socket.recvfrom raises them one by one); error_errno: the errno that ended the read when it was\n"
"not 'nothing more waiting' (0 otherwise); full: max_datagrams tries were made, errors included\n"
"(more may wait); arrival_s: the kernel's receive time of the newest datagram on the\n"
"time.monotonic() clock, where the socket has SO_TIMESTAMPNS set (NaN otherwise, or with no\n"
"datagram).");

static int append_datagram(void *out, PyObject *addr, const char *p, Py_ssize_t n)
{
    PyObject *data = PyBytes_FromStringAndSize(p, n);
    PyObject *item = data ? PyTuple_Pack(2, addr, data) : NULL;
    Py_XDECREF(data);
    if (!item || PyList_Append((PyObject *)out, item) < 0) {
        Py_XDECREF(item);
        return -1;
    }
    Py_DECREF(item);
    return 0;
}

static PyObject *recv_all(PyObject *mod, PyObject *args)
{
    int fd;
    Py_ssize_t max_n;
    if (!PyArg_ParseTuple(args, "in", &fd, &max_n))
        return NULL;
    PyObject *out = PyList_New(0);
    if (!out)
        return NULL;
    rb_result res;
    if (rb_read_all(fd, max_n, append_datagram, out, &res) < 0) {
        Py_DECREF(out);
        return NULL;
    }
    return Py_BuildValue("(NnniOd)", out, res.nbytes, res.refused, res.error, res.tries >= max_n ? Py_True : Py_False,
                         res.arrival);
}

static PyMethodDef module_methods[] = {
    {"recv_all", recv_all, METH_VARARGS, recv_all_doc},
    {NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_datagrams", "Every datagram waiting on a UDP socket, in one call.", -1, module_methods,
};

PyMODINIT_FUNC PyInit__datagrams(void) { return PyModule_Create(&module); }
