"""TCP links: ``tcpin`` (server, several clients at once) and ``tcp`` (client that reconnects
with exponential backoff).

Both are byte streams (``datagram = False``): the parser above keeps one state per
connection, and a new connection starts a new stream id so no half frame of an old connection
is glued to a new one. Output is queued per connection without blocking; a client that stops
reading and lets its queue grow past ``tcp_max_queue_bytes`` is disconnected (a ground station
that cannot keep up must not stall the alignment loop).
"""

from __future__ import annotations

import errno
import itertools
import selectors
import socket
import time

from .link import Backoff, Endpoint, Link, resolve, setting, tune_socket

RECV_CHUNK = 65536
MAX_QUEUE_DEFAULT = 1 << 20
_ids = itertools.count(1)


class _Conn:
    __slots__ = ("sock", "sid", "out", "peer")

    def __init__(self, sock, peer):
        self.sock = sock
        self.sid = next(_ids)
        self.out = bytearray()
        self.peer = peer


class _TcpBase(Link):
    datagram = False

    def __init__(self, endpoint: Endpoint, settings=None):
        super().__init__(endpoint, settings)
        self.sel = selectors.DefaultSelector()
        self.max_queue = int(setting(settings, "tcp_max_queue_bytes", MAX_QUEUE_DEFAULT))
        self.rcvbuf = int(setting(settings, "rcvbuf_bytes", 4 << 20))
        self.conns: dict = {}  # fileno -> _Conn
        self.counters.update({"connects": 0, "disconnects": 0, "slow_client_drops": 0})

    def fileno(self) -> int:
        return self.sel.fileno()

    def _add_conn(self, sock, peer):
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # small frames, low latency
        tune_socket(sock, self.rcvbuf, 1 << 20)
        c = _Conn(sock, peer)
        self.conns[sock.fileno()] = c
        self.sel.register(sock, selectors.EVENT_READ, c)
        self.counters["connects"] += 1
        return c

    def _drop(self, c: _Conn, reason="disconnects"):
        try:
            self.sel.unregister(c.sock)
        except (KeyError, ValueError):
            pass
        self.conns.pop(c.sock.fileno(), None)
        try:
            c.sock.close()
        except OSError:
            pass
        self.counters[reason] += 1
        if reason != "disconnects":
            self.counters["disconnects"] += 1
        self._closed_streams.append(c.sid)

    def _want_write(self, c: _Conn, on: bool):
        ev = selectors.EVENT_READ | (selectors.EVENT_WRITE if on else 0)
        try:
            self.sel.modify(c.sock, ev, c)
        except (KeyError, ValueError):
            pass

    def _flush_conn(self, c: _Conn) -> bool:
        """Hand queued bytes to the kernel; False if the connection died."""
        while c.out:
            try:
                n = c.sock.send(c.out)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._drop(c)
                return False
            self.counters["bytes_out"] += n
            del c.out[:n]
        self._want_write(c, bool(c.out))
        return True

    def _read_conn(self, c: _Conn, out: list):
        while True:
            try:
                data = c.sock.recv(RECV_CHUNK)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._drop(c)
                return
            if not data:
                self._drop(c)
                return
            self.counters["chunks_in"] += 1
            self.counters["bytes_in"] += len(data)
            out.append((c.sid, data))
            if len(data) < RECV_CHUNK:
                return

    def _events(self, out: list) -> None:
        """Serve what the selector says is ready; non-connection keys go to :meth:`_other`."""
        for key, ev in self.sel.select(0):
            c = key.data
            if not isinstance(c, _Conn):
                self._other(c)
                continue
            if ev & selectors.EVENT_WRITE and not self._flush_conn(c):
                continue
            if ev & selectors.EVENT_READ and c.sock.fileno() in self.conns:
                self._read_conn(c, out)

    def _other(self, tag) -> None:
        pass

    def recv(self) -> list:
        out = []
        self._events(out)
        return out

    def _queue(self, c: _Conn, data: bytes):
        if len(c.out) + len(data) > self.max_queue:
            self._drop(c, "slow_client_drops")
            self.counters["tx_dropped"] += 1
            return
        c.out += data
        self.counters["sends"] += 1
        self._flush_conn(c)

    def send(self, data: bytes) -> None:
        conns = [c for c in self.conns.values() if isinstance(c, _Conn)]
        if not conns:
            self.counters["tx_dropped"] += 1
        for c in conns:
            self._queue(c, data)

    def pending_out(self) -> int:
        return sum(len(c.out) for c in self.conns.values())

    def flush(self, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while self.pending_out():
            left = end - time.monotonic()
            if left <= 0:
                return False
            for key, ev in self.sel.select(min(left, 0.05)):
                c = key.data
                if isinstance(c, _Conn) and ev & selectors.EVENT_WRITE:
                    self._flush_conn(c)
        return True

    def connected(self) -> bool:
        return bool(self.conns)

    def status(self) -> dict:
        return {**super().status(), "clients": [f"{c.peer[0]}:{c.peer[1]}" for c in self.conns.values()]}

    def close(self) -> None:
        for c in list(self.conns.values()):
            self._drop(c)
        self.sel.close()


class TcpServerLink(_TcpBase):
    """Listen on HOST:PORT; up to ``tcp_max_clients`` clients, each its own stream."""

    def __init__(self, endpoint: Endpoint, settings=None):
        super().__init__(endpoint, settings)
        fam, addr = resolve(endpoint.host, endpoint.port, socket.SOCK_STREAM)
        self.listener = socket.socket(fam, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind(addr)
        self.listener.listen(16)
        self.listener.setblocking(False)
        host, port = self.listener.getsockname()[:2]
        self.endpoint = Endpoint("tcpin", host=host, port=port, spec=endpoint.spec)
        self.sel.register(self.listener, selectors.EVENT_READ, None)
        self.max_clients = int(setting(settings, "tcp_max_clients", 8))
        self.counters.update({"clients_rejected": 0})

    def _accept(self):
        while True:
            try:
                sock, peer = self.listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            if len(self.conns) >= self.max_clients:
                self.counters["clients_rejected"] += 1
                sock.close()
                continue
            self._add_conn(sock, peer)

    def _other(self, tag) -> None:
        self._accept()  # the listening socket

    def close(self) -> None:
        super().close()
        self.listener.close()


class TcpClientLink(_TcpBase):
    """Connect to HOST:PORT; when the connection fails or drops, retry with backoff
    (``tcp_reconnect_min_s`` doubling up to ``tcp_reconnect_max_s``)."""

    def __init__(self, endpoint: Endpoint, settings=None):
        super().__init__(endpoint, settings)
        self.backoff = Backoff(setting(settings, "tcp_reconnect_min_s", 0.5), setting(settings, "tcp_reconnect_max_s", 10.0))
        self._pending = None  # socket of a connect in progress
        self._next_try = 0.0
        self.counters.update({"connect_attempts": 0, "connect_failures": 0})
        self.service(time.monotonic())

    def service(self, now: float) -> None:
        if self.conns or self._pending is not None or now < self._next_try:
            return
        self.counters["connect_attempts"] += 1
        try:
            fam, addr = resolve(self.endpoint.host, self.endpoint.port, socket.SOCK_STREAM)
            s = socket.socket(fam, socket.SOCK_STREAM)
            s.setblocking(False)
            err = s.connect_ex(addr)
        except OSError:
            self._failed(now)
            return
        if err not in (0, errno.EINPROGRESS, errno.EAGAIN, errno.EWOULDBLOCK):
            s.close()
            self._failed(now)
            return
        self._pending = s
        self.sel.register(s, selectors.EVENT_WRITE, "connecting")

    def _failed(self, now):
        self.counters["connect_failures"] += 1
        self._next_try = now + self.backoff.next()

    def _finish_connect(self):
        s, self._pending = self._pending, None
        self.sel.unregister(s)
        err = s.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
        if err:
            s.close()
            self._failed(time.monotonic())
            return
        self.backoff.reset()
        self._add_conn(s, s.getpeername())

    def _other(self, tag) -> None:
        self._finish_connect()  # the connect in progress

    def recv(self) -> list:
        out = []
        self._events(out)
        if not self.conns and self._pending is None and self._next_try < time.monotonic():
            self._next_try = time.monotonic() + self.backoff.next()
        return out

    def close(self) -> None:
        if self._pending is not None:
            self._pending.close()
        super().close()
