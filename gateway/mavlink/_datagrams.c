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
 */
#define _GNU_SOURCE /* recvmmsg */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <arpa/inet.h>
#include <errno.h>
#include <netinet/in.h>
#include <string.h>
#include <math.h>
#include <sys/socket.h>
#include <time.h>

#define MAX_DATAGRAM 65535

static PyObject *address(const struct sockaddr_storage *a, socklen_t len)
{
    char host[INET6_ADDRSTRLEN];
    if (a->ss_family == AF_INET && len >= (socklen_t)sizeof(struct sockaddr_in)) {
        const struct sockaddr_in *s = (const struct sockaddr_in *)a;
        if (!inet_ntop(AF_INET, &s->sin_addr, host, sizeof host))
            return PyErr_SetFromErrno(PyExc_OSError);
        return Py_BuildValue("(si)", host, (int)ntohs(s->sin_port));
    }
    if (a->ss_family == AF_INET6 && len >= (socklen_t)sizeof(struct sockaddr_in6)) {
        const struct sockaddr_in6 *s = (const struct sockaddr_in6 *)a;
        if (!inet_ntop(AF_INET6, &s->sin6_addr, host, sizeof host))
            return PyErr_SetFromErrno(PyExc_OSError);
        return Py_BuildValue("(siII)", host, (int)ntohs(s->sin6_port), (unsigned)ntohl(s->sin6_flowinfo),
                             (unsigned)s->sin6_scope_id);
    }
    PyErr_SetString(PyExc_ValueError, "recv_all: an address family other than AF_INET/AF_INET6");
    return NULL;
}

PyDoc_STRVAR(recv_all_doc,
"recv_all(fd, max_datagrams) -> (datagrams, nbytes, refused, error_errno, full, arrival_s)\n\n"
"Up to max_datagrams datagrams from the non-blocking socket fd: a list of (address, bytes).\n"
"refused: ICMP port-unreachable reports met on the way (ECONNREFUSED; skipped, as\n"
"socket.recvfrom raises them one by one); error_errno: the errno that ended the read when it was\n"
"not 'nothing more waiting' (0 otherwise); full: max_datagrams tries were made, errors included\n"
"(more may wait); arrival_s: the kernel's receive time of the newest datagram on the\n"
"time.monotonic() clock, where the socket has SO_TIMESTAMPNS set (NaN otherwise, or with no\n"
"datagram).");

/* The kernel stamps on CLOCK_REALTIME: moved to CLOCK_MONOTONIC by the two clocks' difference
 * now (a step of the wall clock between the datagram's arrival and this read shifts that one
 * stamp; a later read is right again). */
static double monotonic_of_realtime(const struct timespec *stamp)
{
    struct timespec rt, mono;
    if (clock_gettime(CLOCK_REALTIME, &rt) != 0 || clock_gettime(CLOCK_MONOTONIC, &mono) != 0)
        return NAN;
    double age = (double)(rt.tv_sec - stamp->tv_sec) + 1e-9 * (double)(rt.tv_nsec - stamp->tv_nsec);
    return (double)mono.tv_sec + 1e-9 * (double)mono.tv_nsec - age;
}

static int stamp_of(struct msghdr *m, struct timespec *out)
{
    if (m->msg_flags & MSG_CTRUNC)
        return 0;
    for (struct cmsghdr *c = CMSG_FIRSTHDR(m); c; c = CMSG_NXTHDR(m, c)) {
        if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SCM_TIMESTAMPNS
                && c->cmsg_len >= CMSG_LEN(sizeof(struct timespec))) {
            memcpy(out, CMSG_DATA(c), sizeof *out);
            return 1;
        }
    }
    return 0;
}

/* Datagrams per recvmmsg call: a 20 ms poll of a 1-2 kHz IMU holds 20-40. One system call per
 * batch instead of one per datagram (and none to learn that nothing more waits when the batch
 * comes back short): 20 HIGHRES_IMU datagrams 31-33 -> 21.5 us measured here, hot. */
#define BATCH 32

static PyObject *recv_all(PyObject *mod, PyObject *args)
{
    int fd;
    Py_ssize_t max_n;
    if (!PyArg_ParseTuple(args, "in", &fd, &max_n))
        return NULL;
    PyObject *out = PyList_New(0);
    if (!out)
        return NULL;
    /* non-blocking and short: the GIL stays held, so the buffers are never shared */
    static char bufs[BATCH][MAX_DATAGRAM + 1];
    static struct sockaddr_storage addrs[BATCH];
    static union { struct cmsghdr align; char buf[CMSG_SPACE(sizeof(struct timespec)) + 64]; } ctl[BATCH];
    struct timespec newest;
    int stamped = 0;
    struct mmsghdr h[BATCH];
    struct iovec iov[BATCH];
    struct sockaddr_storage last_a;
    socklen_t last_len = 0;
    PyObject *last_addr = NULL;
    Py_ssize_t nbytes = 0, refused = 0, tries = 0;
    int error = 0;
    /* (every datagram and every error counts against max_datagrams, as each recvfrom of a
     * Python loop would: an endless run of errors cannot hold the loop here) */
    while (tries < max_n) {
        int want = max_n - tries < BATCH ? (int)(max_n - tries) : BATCH;
        for (int i = 0; i < want; i++) {
            iov[i].iov_base = bufs[i];
            iov[i].iov_len = sizeof bufs[i];
            memset(&h[i].msg_hdr, 0, sizeof h[i].msg_hdr);
            h[i].msg_hdr.msg_iov = &iov[i];
            h[i].msg_hdr.msg_iovlen = 1;
            h[i].msg_hdr.msg_name = &addrs[i];
            h[i].msg_hdr.msg_namelen = sizeof addrs[i];
            h[i].msg_hdr.msg_control = ctl[i].buf;
            h[i].msg_hdr.msg_controllen = sizeof ctl[i].buf;
        }
        int r = recvmmsg(fd, h, (unsigned)want, MSG_DONTWAIT, NULL);
        if (r < 0) {
            if (errno == ECONNREFUSED) {
                refused++;
                tries++;
                continue;
            }
            if (errno == EINTR) { /* (as socket.recvfrom: retried unless a signal handler raised) */
                if (PyErr_CheckSignals() < 0)
                    goto fail;
                tries++;
                continue;
            }
            if (errno != EAGAIN && errno != EWOULDBLOCK)
                error = errno;
            break;
        }
        for (int i = 0; i < r; i++) {
            const struct sockaddr_storage *a = &addrs[i];
            socklen_t alen = h[i].msg_hdr.msg_namelen;
            PyObject *addr;
            if (last_addr && alen == last_len && memcmp(a, &last_a, alen) == 0) {
                addr = last_addr;
                Py_INCREF(addr);
            } else {
                addr = address(a, alen);
                if (!addr)
                    goto fail;
                Py_XDECREF(last_addr);
                last_addr = addr;
                Py_INCREF(last_addr);
                memcpy(&last_a, a, alen);
                last_len = alen;
            }
            PyObject *data = PyBytes_FromStringAndSize(bufs[i], (Py_ssize_t)h[i].msg_len);
            PyObject *item = data ? PyTuple_Pack(2, addr, data) : NULL;
            Py_DECREF(addr);
            Py_XDECREF(data);
            if (!item || PyList_Append(out, item) < 0) {
                Py_XDECREF(item);
                goto fail;
            }
            Py_DECREF(item);
            nbytes += h[i].msg_len;
        }
        if (r > 0)
            stamped = stamp_of(&h[r - 1].msg_hdr, &newest);
        tries += r;
        /* a short batch: nothing more was waiting (or an error came after the datagrams, which
         * the kernel keeps for the next read: the socket stays readable, so the next wake-up
         * meets it) */
        if (r < want)
            break;
    }
    Py_XDECREF(last_addr);
    double arrival = stamped ? monotonic_of_realtime(&newest) : NAN;
    return Py_BuildValue("(NnniOd)", out, nbytes, refused, error, tries >= max_n ? Py_True : Py_False, arrival);
fail:
    Py_XDECREF(last_addr);
    Py_DECREF(out);
    return NULL;
}

static PyMethodDef module_methods[] = {
    {"recv_all", recv_all, METH_VARARGS, recv_all_doc},
    {NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_datagrams", "Every datagram waiting on a UDP socket, in one call.", -1, module_methods,
};

PyMODINIT_FUNC PyInit__datagrams(void) { return PyModule_Create(&module); }
