/* Every datagram waiting on a non-blocking UDP socket, read with recvmmsg in batches: the one
 * reading loop of _datagrams.c (recv_all: each datagram to Python) and _highres_imu.c
 * (recv_scan: the IMU's plain frames decoded as they are read, the rest to Python).
 *
 * Included by each of them (static: each module has its own buffers). The GIL stays held
 * throughout (non-blocking and short), so the static buffers are never shared.
 *
 * Each datagram goes to a handler with its sender's address as Python's socket module gives it
 * (AF_INET: (host, port); AF_INET6: (host, port, flowinfo, scope_id)); the same tuple object is
 * handed out again while the sender stays the same, so a stream's datagrams share one key.
 * Where the socket has SO_TIMESTAMPNS set, the kernel's receive time of the newest datagram is
 * kept too, moved to CLOCK_MONOTONIC (Python's time.monotonic).
 */
#ifndef ROCKETALIGN_RECV_BATCH_H
#define ROCKETALIGN_RECV_BATCH_H

#include <arpa/inet.h>
#include <errno.h>
#include <math.h>
#include <netinet/in.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>

#define RB_MAX_DATAGRAM 65535
/* Datagrams per recvmmsg call: a 20 ms poll of a 1-2 kHz IMU holds 20-40. One system call per
 * batch instead of one per datagram (and none to learn that nothing more waits when the batch
 * comes back short): 20 HIGHRES_IMU datagrams 31-33 -> 21.5 us measured here, hot. */
#define RB_BATCH 32

static PyObject *rb_address_tuple(const struct sockaddr_storage *a, socklen_t len)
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
    PyErr_SetString(PyExc_ValueError, "recv: an address family other than AF_INET/AF_INET6");
    return NULL;
}

/* The kernel stamps on CLOCK_REALTIME: moved to CLOCK_MONOTONIC by the two clocks' difference
 * now (a step of the wall clock between the datagram's arrival and this read shifts that one
 * stamp; a later read is right again). */
static double rb_monotonic_of_realtime(const struct timespec *stamp)
{
    struct timespec rt, mono;
    if (clock_gettime(CLOCK_REALTIME, &rt) != 0 || clock_gettime(CLOCK_MONOTONIC, &mono) != 0)
        return NAN;
    double age = (double)(rt.tv_sec - stamp->tv_sec) + 1e-9 * (double)(rt.tv_nsec - stamp->tv_nsec);
    return (double)mono.tv_sec + 1e-9 * (double)mono.tv_nsec - age;
}

static int rb_stamp_of(struct msghdr *m, struct timespec *out)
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

/* One datagram: ``addr`` borrowed (the sender's tuple), the bytes at p[0:n]. 0, or -1 with a
 * Python exception set (the read stops there). */
typedef int (*rb_handler)(void *ctx, PyObject *addr, const char *p, Py_ssize_t n);

typedef struct {
    Py_ssize_t nbytes, refused, tries;
    int error;      /* the errno that ended the read when it was not 'nothing more waiting' */
    double arrival; /* the newest datagram's receive time on CLOCK_MONOTONIC, or NaN */
} rb_result;

/* Up to max_n datagrams from fd, each to h(ctx, ...). Every datagram and every error counts
 * against max_n, as each recvfrom of a Python loop would: an endless run of errors cannot hold
 * the loop here. ICMP port-unreachable reports (ECONNREFUSED) are counted and skipped, as
 * socket.recvfrom raises them one by one; EINTR is retried unless a signal handler raised.
 * 0, or -1 with a Python exception set. */
static int rb_read_all(int fd, Py_ssize_t max_n, rb_handler h, void *ctx, rb_result *res)
{
    static char bufs[RB_BATCH][RB_MAX_DATAGRAM + 1];
    static struct sockaddr_storage addrs[RB_BATCH];
    static union { struct cmsghdr align; char buf[CMSG_SPACE(sizeof(struct timespec)) + 64]; } ctl[RB_BATCH];
    struct mmsghdr hd[RB_BATCH];
    struct iovec iov[RB_BATCH];
    struct timespec newest;
    int stamped = 0, failed = 0;
    struct sockaddr_storage last_a;
    socklen_t last_len = 0;
    PyObject *last_addr = NULL;
    res->nbytes = res->refused = res->tries = 0;
    res->error = 0;
    res->arrival = NAN;
    while (res->tries < max_n && !failed) {
        int want = max_n - res->tries < RB_BATCH ? (int)(max_n - res->tries) : RB_BATCH;
        for (int i = 0; i < want; i++) {
            iov[i].iov_base = bufs[i];
            iov[i].iov_len = sizeof bufs[i];
            memset(&hd[i].msg_hdr, 0, sizeof hd[i].msg_hdr);
            hd[i].msg_hdr.msg_iov = &iov[i];
            hd[i].msg_hdr.msg_iovlen = 1;
            hd[i].msg_hdr.msg_name = &addrs[i];
            hd[i].msg_hdr.msg_namelen = sizeof addrs[i];
            hd[i].msg_hdr.msg_control = ctl[i].buf;
            hd[i].msg_hdr.msg_controllen = sizeof ctl[i].buf;
        }
        int r = recvmmsg(fd, hd, (unsigned)want, MSG_DONTWAIT, NULL);
        if (r < 0) {
            if (errno == ECONNREFUSED) {
                res->refused++;
                res->tries++;
                continue;
            }
            if (errno == EINTR) {
                if (PyErr_CheckSignals() < 0) {
                    failed = 1;
                    break;
                }
                res->tries++;
                continue;
            }
            if (errno != EAGAIN && errno != EWOULDBLOCK)
                res->error = errno;
            break;
        }
        for (int i = 0; i < r; i++) {
            const struct sockaddr_storage *a = &addrs[i];
            socklen_t alen = hd[i].msg_hdr.msg_namelen;
            if (!(last_addr && alen == last_len && memcmp(a, &last_a, alen) == 0)) {
                PyObject *addr = rb_address_tuple(a, alen);
                if (!addr) {
                    failed = 1;
                    break;
                }
                Py_XDECREF(last_addr);
                last_addr = addr;
                memcpy(&last_a, a, alen);
                last_len = alen;
            }
            if (h(ctx, last_addr, bufs[i], (Py_ssize_t)hd[i].msg_len) < 0) {
                failed = 1;
                break;
            }
            res->nbytes += hd[i].msg_len;
        }
        if (failed)
            break;
        if (r > 0)
            stamped = rb_stamp_of(&hd[r - 1].msg_hdr, &newest);
        res->tries += r;
        /* a short batch: nothing more was waiting (or an error came after the datagrams, which
         * the kernel keeps for the next read: the socket stays readable, so the next wake-up
         * meets it) */
        if (r < want)
            break;
    }
    Py_XDECREF(last_addr);
    if (failed)
        return -1;
    if (stamped)
        res->arrival = rb_monotonic_of_realtime(&newest);
    return 0;
}

#endif
