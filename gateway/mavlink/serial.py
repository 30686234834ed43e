"""Serial link (``serial:/dev/ttyUSB0:921600``, ``/dev/ttyUSB0,921600``): a raw tty at a baud rate.

Opened with the standard library's termios (no pyserial needed): raw mode, 8N1, no flow control,
non-blocking. A device that disappears (a USB adapter unplugged, the far end of a pty closed)
is closed and re-opened with backoff; each opening is a new stream for the parser above.
"""

from __future__ import annotations

import errno
import itertools
import os
import selectors
import termios
import time

from ..imu_source import source_event
from .link import Backoff, Endpoint, Link, setting

_ids = itertools.count(1)
MAX_QUEUE_DEFAULT = 1 << 20


def baud_constant(baud: int) -> int:
    name = f"B{int(baud)}"
    if not hasattr(termios, name):
        rates = sorted(int(n[1:]) for n in dir(termios) if n[:1] == "B" and n[1:].isdigit())
        raise ValueError(f"unsupported baud rate {baud}; this system knows {rates}")
    return getattr(termios, name)


def make_raw(fd: int, baud: int) -> None:
    """cfmakeraw + 8N1 + baud, no modem control or flow control."""
    speed = baud_constant(baud)
    iflag, oflag, cflag, lflag, ispeed, ospeed, cc = termios.tcgetattr(fd)
    iflag &= ~(termios.IGNBRK | termios.BRKINT | termios.PARMRK | termios.ISTRIP | termios.INLCR
               | termios.IGNCR | termios.ICRNL | termios.IXON | termios.IXOFF | termios.IXANY)
    oflag &= ~termios.OPOST
    lflag &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
    cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB | getattr(termios, "CRTSCTS", 0))
    cflag |= termios.CS8 | termios.CREAD | termios.CLOCAL
    cc[termios.VMIN] = 0
    cc[termios.VTIME] = 0
    termios.tcsetattr(fd, termios.TCSANOW, [iflag, oflag, cflag, lflag, speed, speed, cc])


class SerialLink(Link):
    datagram = False

    def __init__(self, endpoint: Endpoint, settings=None):
        super().__init__(endpoint, settings)
        baud_constant(endpoint.baud)  # a bad baud rate is a configuration error: say so now
        self.backoff = Backoff(setting(settings, "tcp_reconnect_min_s", 0.5), setting(settings, "tcp_reconnect_max_s", 10.0))
        self.max_queue = int(setting(settings, "tcp_max_queue_bytes", MAX_QUEUE_DEFAULT))
        self.fd = -1
        self.sid = 0
        self.out = bytearray()
        self._next_try = 0.0
        # an epoll instance gives the owner one descriptor that stays valid across re-openings
        self.sel = selectors.DefaultSelector()
        self.counters.update({"opens": 0, "open_failures": 0, "device_lost": 0})
        self._lost_at = None  # monotonic time the device went away (None: it is open)
        self._open(first=True)

    def _open(self, first=False):
        try:
            fd = os.open(self.endpoint.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError:
            if first:
                raise
            self.counters["open_failures"] += 1
            self._next_try = time.monotonic() + self.backoff.next()
            return
        try:
            make_raw(fd, self.endpoint.baud)
        except termios.error:
            pass  # not a tty (a FIFO, a file for testing): bytes still flow
        self.fd = fd
        self.sel.register(fd, selectors.EVENT_READ)
        self.sid = next(_ids)
        self.counters["opens"] += 1
        self.backoff.reset()
        if self._lost_at is not None:
            back = f"{self.address}: device back after {time.monotonic() - self._lost_at:.1f} s"
            self._link_events.append(source_event("recovered", back))
            self._lost_at = None

    def _lost(self, why: str = "end of file"):
        self._link_events.append(source_event("fault", f"{self.address}: device lost ({why}); reopening"))
        self._lost_at = time.monotonic()
        self.sel.unregister(self.fd)
        os.close(self.fd)
        self.fd = -1
        self.out.clear()
        self.counters["device_lost"] += 1
        self._closed_streams.append(self.sid)
        self._next_try = time.monotonic() + self.backoff.next()

    def fileno(self) -> int:
        return self.sel.fileno()

    def service(self, now: float) -> None:
        if self.fd < 0 and now >= self._next_try:
            self._open()

    def recv(self) -> list:
        if self.fd < 0:
            return []
        out = []
        ready = bool(self.sel.select(0))
        while ready:
            try:
                data = os.read(self.fd, 65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:
                if e.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                    break
                self._lost(e.strerror or str(e))  # EIO: the device went away
                break
            if not data:
                if not out:
                    self._lost()  # readable but end of file: the far end hung up
                break
            self.counters["chunks_in"] += 1
            self.counters["bytes_in"] += len(data)
            out.append((self.sid, data))
        if self.out:
            self._flush_once()
        return out

    def _flush_once(self):
        try:
            n = os.write(self.fd, self.out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as e:
            self._lost(e.strerror or str(e))
            return
        self.counters["bytes_out"] += n
        del self.out[:n]

    def send(self, data: bytes) -> None:
        if self.fd < 0:
            self.counters["tx_dropped"] += 1
            return
        if len(self.out) + len(data) > self.max_queue:
            self.counters["tx_dropped"] += 1  # the line is slower than what we send: drop whole frames
            return
        self.out += data
        self.counters["sends"] += 1
        self._flush_once()

    def pending_out(self) -> int:
        return len(self.out)

    def flush(self, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while self.out and self.fd >= 0 and time.monotonic() < end:
            self._flush_once()
            if self.out:
                time.sleep(0.001)
        return not self.out

    def connected(self) -> bool:
        return self.fd >= 0

    def close(self) -> None:
        if self.fd >= 0:
            self.sel.unregister(self.fd)
            os.close(self.fd)
            self.fd = -1
        self.sel.close()
