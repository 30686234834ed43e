"""UDP links: ``udpin`` (server: learns its peers from what they send) and ``udpout`` (client).

Each datagram is a chunk of its own (``datagram = True``): a frame cut off at the end of one
datagram is never glued to the start of the next. Receive buffers are enlarged (kHz IMU
streams arrive in bursts when the gateway is descheduled) and sends never block: a datagram
the kernel cannot take is dropped and counted. Datagrams the kernel dropped on the way in
(the receive buffer full: the gateway fell behind) are counted too, from the socket's own drop
counter (``/proc/net/udp``, read once a second by :meth:`_UdpLink.service`): a HIGHRES_IMU
sequence gap says a sample was lost, this says it was lost here, not on the network.
"""

from __future__ import annotations

import collections
import os
import socket
import sys
from typing import Optional

from ..imu_source import SO_TIMESTAMPNS, kernel_drops_event
from ._datagrams import recv_all
from .link import Endpoint, Link, resolve, setting, tune_socket

MAX_DATAGRAMS_PER_RECV = 4096  # one recv() takes what a 20 ms poll of a flooded IMU port holds, bounded
DRAIN_MAX = 4096  # datagrams beyond a link's budget dropped unread per recv() (at most)
RCVBUF_DEFAULT = 4 << 20
KERNEL_DROPS_EVERY_S = 1.0


def udp_drops(port: Optional[int] = None, inode: Optional[int] = None) -> Optional[int]:
    """Datagrams the kernel dropped (receive buffer full) on the UDP sockets bound to ``port``,
    or on the one socket with ``inode``, summed: the ``drops`` column of /proc/net/udp and
    udp6. None where there is no such table (not Linux) or no such socket."""
    total, found = 0, False
    for path in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            with open(path) as f:
                next(f, None)  # the header
                for line in f:
                    p = line.split()
                    if len(p) < 13:
                        continue
                    if (inode is not None and p[9] == str(inode)) or (
                            port is not None and int(p[1].rsplit(":", 1)[1], 16) == port):
                        total += int(p[12])
                        found = True
        except (OSError, ValueError):
            continue
    return total if found else None


def udp_socket_drops(sock: socket.socket) -> Optional[int]:
    """:func:`udp_drops` of one of our sockets (found by its inode)."""
    try:
        return udp_drops(inode=os.fstat(sock.fileno()).st_ino)
    except (OSError, ValueError):
        return None


class _UdpLink(Link):
    datagram = True

    def __init__(self, endpoint: Endpoint, settings=None):
        super().__init__(endpoint, settings)
        fam, self._addr = resolve(endpoint.host, endpoint.port, socket.SOCK_DGRAM)
        self.sock = socket.socket(fam, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.rcvbuf = tune_socket(self.sock, int(setting(settings, "rcvbuf_bytes", RCVBUF_DEFAULT)),
                                  int(setting(settings, "sndbuf_bytes", 1 << 20)))
        self.counters.update({"refused": 0, "over_budget_dropped": 0, "kernel_dropped": 0})
        self._drops_at = 0.0
        #: datagrams the next recv() may return; the rest waiting then is dropped unread (a flood
        #: costs a recv_into each, not a decode). None: MAX_DATAGRAMS_PER_RECV, nothing dropped
        self.recv_budget = None
        self._scratch = bytearray(65536)

    def fileno(self) -> int:
        return self.sock.fileno()

    def _sendto(self, data, addr) -> None:
        try:
            if addr is None:
                self.sock.send(data)
            else:
                self.sock.sendto(data, addr)
            self.counters["sends"] += 1
            self.counters["bytes_out"] += len(data)
        except BlockingIOError:
            self.counters["tx_dropped"] += 1
        except ConnectionRefusedError:
            # ICMP port unreachable from an earlier datagram: nobody listens there (yet)
            self.counters["refused"] += 1
        except OSError:
            self.counters["send_errors"] += 1

    def stamp_arrivals(self) -> bool:
        if not sys.platform.startswith("linux"):
            return False
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        except OSError:
            return False
        return True

    def _budget(self) -> int:
        return MAX_DATAGRAMS_PER_RECV if self.recv_budget is None else self.recv_budget

    def _recv_all(self):
        out, nbytes, refused, error, full, arrival = recv_all(self.sock.fileno(), self._budget())
        self._count_read(len(out), nbytes, refused, error, full, arrival)
        return out

    def recv_imu(self, rows, sid, counters: dict, tap) -> tuple:
        """The read and the IMU's plain frames decoded in one C call (``rows.recv_scan``): its
        datagrams never become Python objects (at 2 kHz, 40 a period)."""
        rest, nbytes, refused, error, full, arrival, taken = rows.recv_scan(self.sock.fileno(), self._budget(), sid,
                                                                            counters, tap)
        self._count_read(len(rest) + taken, nbytes, refused, error, full, arrival)
        return rest, taken

    def _count_read(self, n: int, nbytes: int, refused: int, error: int, full: bool, arrival: float) -> None:
        c = self.counters
        if refused:
            c["refused"] += refused
        if error:
            c["send_errors"] += 1
        elif full and self.recv_budget is not None:
            self._drop_waiting()
        if n:  # (counted once per read, not per datagram)
            c["chunks_in"] += n
            c["bytes_in"] += nbytes
            self.last_arrival = arrival if arrival == arrival else None  # (NaN: not stamped)

    def _drop_waiting(self) -> None:
        recv_into, scratch = self.sock.recv_into, self._scratch
        n = 0
        for _ in range(DRAIN_MAX):
            try:
                recv_into(scratch)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue
            n += 1
        self.counters["over_budget_dropped"] += n

    def service(self, now: float) -> None:
        if now >= self._drops_at:
            self._drops_at = now + KERNEL_DROPS_EVERY_S
            self.check_kernel_drops()

    def check_kernel_drops(self) -> int:
        """Count (and say) the datagrams the kernel dropped since the last look (service: once a second)."""
        total = udp_socket_drops(self.sock)
        if total is None:
            return 0
        new = total - self.counters["kernel_dropped"]
        if new > 0:
            self.counters["kernel_dropped"] = total
            self._link_events.append(kernel_drops_event(self.address, new, total, "datagram", self.rcvbuf))
        return max(new, 0)

    def status(self) -> dict:
        return {**super().status(), "rcvbuf_bytes": self.rcvbuf}

    def close(self) -> None:
        self.sock.close()


class UdpInLink(_UdpLink):
    """Bind HOST:PORT; send to the peers that sent a valid frame (the ``udp_max_peers`` heard
    from most recently).

    A peer is admitted by :meth:`admit`, which the decoder above calls for an address once a
    datagram from it held a frame the link's policy accepts (with signing required: a good
    signature). Junk, bad CRCs, unsigned or wrongly signed frames never take a slot, so they can
    neither push a ground station out nor make the gateway send telemetry to their senders
    (which could be anyone's address: UDP source addresses are not checked by anybody). When the
    table is full the peer whose last valid frame is the oldest is dropped."""

    def __init__(self, endpoint: Endpoint, settings=None):
        super().__init__(endpoint, settings)
        self.sock.bind(self._addr)
        host, port = self.sock.getsockname()[:2]
        self.endpoint = Endpoint("udpin", host=host, port=port, spec=endpoint.spec)
        self.max_peers = int(setting(settings, "udp_max_peers", 8))
        self.peers: collections.OrderedDict = collections.OrderedDict()  # oldest valid frame first
        self.counters.update({"peers_seen": 0, "peers_evicted": 0})

    @property
    def address(self) -> str:
        return str(self.endpoint)

    def recv(self) -> list:
        return self._recv_all()

    def admit(self, addr) -> None:
        if addr in self.peers:
            self.peers.move_to_end(addr)
            return
        self.peers[addr] = True
        self.counters["peers_seen"] += 1
        while len(self.peers) > self.max_peers:
            old, _ = self.peers.popitem(last=False)
            self.counters["peers_evicted"] += 1
            self._closed_streams.append(old)

    def send(self, data: bytes) -> None:
        for addr in self.peers:
            self._sendto(data, addr)

    def connected(self) -> bool:
        return bool(self.peers)

    def status(self) -> dict:
        return {**super().status(), "peers": [f"{a[0]}:{a[1]}" for a in self.peers]}


class UdpOutLink(_UdpLink):
    """Send to HOST:PORT. The socket is connected, so the kernel delivers only that peer's replies."""

    def __init__(self, endpoint: Endpoint, settings=None):
        super().__init__(endpoint, settings)
        self.sock.connect(self._addr)

    def recv(self) -> list:
        return self._recv_all()

    def send(self, data: bytes) -> None:
        self._sendto(data, None)
