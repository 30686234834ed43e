"""Reading a SocketCAN raw socket directly: frames the kernel dropped are counted, and a waiting
frame costs one system call.

python-can's ``SocketcanBus.recv`` runs ``select`` before every ``recvmsg`` (two system calls per
frame) and cannot tell that the kernel dropped frames because the receive buffer was full: those
frames simply never arrive. A reader that falls behind a kHz IMU - a busy flight computer, a
guest whose CPU the host took away - then sees a stream with holes and no reason for them.

:class:`SocketcanReader` reads the socket that python-can opened, configured and filtered:

* ``SO_RXQ_OVFL`` on: every frame queued after a drop carries the socket's running drop count
  (``sk_drops``) as ancillary data, so :attr:`kernel_dropped` is exact, not guessed from gaps;
* ``recvmsg(MSG_DONTWAIT)`` until the queue is empty, and ``select`` only when it is, so a
  backlog costs one system call per frame instead of two (on User-Mode Linux every system call
  goes through the host's ptrace, and this halves the reader's cost);
* the frames come back as :class:`CanFrame`, with the attributes of a python-can ``Message``
  that the decoders and the source read, so every decoder takes them unchanged.

A frame's ``timestamp`` is the kernel's receive stamp, except for the first frames after the
machine's first stamping socket opens: Linux switches stamping on by deferred work, and until
then stamps a frame when it is read. The decoders use the stamp only as the time origin of a
sensor that sends none, where a read's delay of a few ms is harmless.

The frame layouts are ``struct can_frame`` (16 bytes) and ``struct canfd_frame`` (72 bytes) of
``linux/can.h``; the flag masking of identifiers is python-can's, so a frame reads the same
whichever path it took.
"""

from __future__ import annotations

import select
import socket
import struct
from typing import List, Optional

from ..imu_source import SO_TIMESTAMPNS
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)
CANFD_MTU = 72
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
_HEAD = struct.Struct("=IB")  # can_id, len (classic: can_dlc)
_TIMESPEC = struct.Struct("@ll")
_U32 = struct.Struct("=I")
ANC_BUFSIZE = socket.CMSG_SPACE(_TIMESPEC.size) + socket.CMSG_SPACE(_U32.size)


class CanFrame:
    """One received frame, with the python-can ``Message`` attributes the decoders use."""

    __slots__ = ("arbitration_id", "data", "dlc", "is_extended_id", "is_remote_frame", "is_error_frame", "is_fd",
                 "timestamp")

    def __init__(self, arbitration_id, data, is_extended_id, is_remote_frame, is_error_frame, is_fd, timestamp):
        self.arbitration_id = arbitration_id
        self.data = data
        self.dlc = len(data)
        self.is_extended_id = is_extended_id
        self.is_remote_frame = is_remote_frame
        self.is_error_frame = is_error_frame
        self.is_fd = is_fd
        self.timestamp = timestamp

    def __repr__(self):
        ident = f"{self.arbitration_id:08X}" if self.is_extended_id else f"{self.arbitration_id:03X}"
        return f"CanFrame({ident}#{bytes(self.data).hex()}{' fd' if self.is_fd else ''})"


def parse_frame(raw: bytes, timestamp: float = 0.0) -> Optional[CanFrame]:
    """A ``can_frame`` / ``canfd_frame`` as read from a raw socket; None if it is neither."""
    if len(raw) < 16:
        return None
    can_id, n = _HEAD.unpack_from(raw)
    is_fd = len(raw) == CANFD_MTU
    if n > (64 if is_fd else 8):
        return None
    ext = bool(can_id & CAN_EFF_FLAG)
    return CanFrame(can_id & (0x1FFFFFFF if ext else 0x7FF), raw[8:8 + n], ext, bool(can_id & CAN_RTR_FLAG),
                    bool(can_id & CAN_ERR_FLAG), is_fd, timestamp)


def parse_ancillary(ancdata) -> tuple:
    """(receive time in s or None, the socket's drop count or None) from recvmsg's ancillary
    data. The drop count comes only with frames queued after the first drop."""
    stamp = drops = None
    for level, kind, data in ancdata:
        if level != socket.SOL_SOCKET:
            continue
        if kind == SO_TIMESTAMPNS and len(data) >= _TIMESPEC.size:
            sec, ns = _TIMESPEC.unpack_from(data)
            stamp = sec + ns * 1e-9
        elif kind == SO_RXQ_OVFL and len(data) >= _U32.size:
            drops = _U32.unpack_from(data)[0]
    return stamp, drops


class SocketcanReader:
    """Frames from a SocketCAN raw socket, with the kernel's drop count (see the module)."""

    def __init__(self, sock: socket.socket):
        self.sock = sock
        self.kernel_dropped = 0  # frames the kernel dropped for this socket (receive buffer full)
        self.bad_frames = 0  # datagrams of neither frame layout (cannot come from a raw CAN socket)
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
            self.counts_drops = True
        except OSError:
            self.counts_drops = False

    def read(self, timeout_s: float, max_frames: int) -> List[CanFrame]:
        """Every frame waiting (up to ``max_frames``); if none is, wait up to ``timeout_s`` for
        one. OSError when the interface fails (gone, down)."""
        out: List[CanFrame] = []
        sock, recv = self.sock, self.sock.recvmsg
        waited = False
        while len(out) < max_frames:
            try:
                raw, anc, _flags, _addr = recv(CANFD_MTU, ANC_BUFSIZE, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                if out or waited or timeout_s <= 0:
                    break
                waited = True
                ready, _, _ = select.select([sock], [], [], timeout_s)
                if not ready:
                    break
                continue
            stamp, drops = parse_ancillary(anc)
            if drops is not None and drops > self.kernel_dropped:
                self.kernel_dropped = drops
            f = parse_frame(raw, stamp or 0.0)
            if f is None:
                self.bad_frames += 1
                continue
            out.append(f)
        return out
