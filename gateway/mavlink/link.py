"""MAVLink links: one small byte-transport interface, backends chosen by the endpoint's scheme.

Endpoints are written the way pymavlink and MAVProxy users already write them::

    udpin:HOST:PORT      listen for datagrams; reply to the peers heard from
                         (udpin::PORT binds the configured bind_host, 127.0.0.1 by default)
    udpout:HOST:PORT     send datagrams to HOST:PORT (and receive its replies)
    tcpin:HOST:PORT      TCP server, several clients at once
    tcp:HOST:PORT        TCP client, reconnecting with exponential backoff
    serial:DEVICE:BAUD   serial device (also DEVICE,BAUD and a bare /dev/... path)

Links only move bytes: they never block, never raise on what peers do, and count everything
(``status()``). Framing, signing and decoding happen above them (``mavlink_codec``). A link
with several sockets (a TCP server, a reconnecting client) exposes one pollable descriptor (an
epoll instance) so that a single selector loop can serve any number of links.

A new transport is a new module with a :class:`Link` subclass plus one line in
:data:`LINK_SCHEMES`.
"""

from __future__ import annotations

import importlib
import random
import select
import socket
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Optional

from ..imu_source import Closing

#: endpoint scheme -> "module:Class" (imported on use)
LINK_SCHEMES = {
    "udpin": "rocketalign.gateway.mavlink.udp:UdpInLink",
    "udp": "rocketalign.gateway.mavlink.udp:UdpInLink",  # mavutil's spelling of udpin
    "udpout": "rocketalign.gateway.mavlink.udp:UdpOutLink",
    "tcpin": "rocketalign.gateway.mavlink.tcp:TcpServerLink",
    "tcp": "rocketalign.gateway.mavlink.tcp:TcpClientLink",
    "serial": "rocketalign.gateway.mavlink.serial:SerialLink",
}
DEFAULT_BAUD = 115200


@dataclass(frozen=True)
class Endpoint:
    scheme: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0
    spec: str = ""

    def __str__(self):
        if self.scheme == "serial":
            return f"serial:{self.device}:{self.baud}"
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.scheme}:{host}:{self.port}"


def parse_endpoint(spec: str) -> Endpoint:
    """Parse an endpoint string; ``ValueError`` with the accepted forms if it is not one."""
    text = str(spec).strip()
    forms = "udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT, tcp:HOST:PORT, serial:DEVICE:BAUD or /dev/...[,BAUD]"
    if text.startswith("/dev/") or text.lower().startswith("serial:"):
        rest = text[7:] if text.lower().startswith("serial:") else text
        dev, baud = rest, DEFAULT_BAUD
        for sep in (",", ":"):
            if sep in rest:
                dev, b = rest.rsplit(sep, 1)
                try:
                    baud = int(b)
                except ValueError:
                    raise ValueError(f"bad baud rate in {spec!r}; expected {forms}") from None
                break
        if not dev or baud <= 0:
            raise ValueError(f"bad serial endpoint {spec!r}; expected {forms}")
        return Endpoint("serial", device=dev, baud=baud, spec=text)
    scheme, sep, rest = text.partition(":")
    scheme = scheme.lower()
    if not sep or scheme not in LINK_SCHEMES:
        raise ValueError(f"unknown MAVLink endpoint {spec!r}; expected {forms}")
    if scheme == "udp":
        scheme = "udpin"
    if rest.startswith("["):  # [IPv6]:PORT
        host, _, port = rest[1:].partition("]:")
    else:
        host, _, port = rest.rpartition(":")
    try:
        port_n = int(port)
    except ValueError:
        raise ValueError(f"bad port in {spec!r}; expected {forms}") from None
    if not 0 <= port_n <= 65535 or (not host and scheme in ("udpout", "tcp")):
        raise ValueError(f"bad host or port in {spec!r}; expected {forms}")
    if port_n == 0 and scheme in ("udpout", "tcp"):
        raise ValueError(f"{spec!r}: an outgoing link needs a port")
    return Endpoint(scheme, host=host, port=port_n, spec=text)


class Link(Closing, ABC):
    """A byte transport to one or more MAVLink peers."""

    #: True when every chunk from :meth:`recv` is one whole datagram (frames never span chunks)
    datagram = False
    #: datagram links only: at most this many datagrams decoded per :meth:`recv` (None: no
    #: limit); the excess is dropped unread and counted (``over_budget_dropped``)
    recv_budget = None
    #: the kernel's receive time (time.monotonic() clock) of the newest chunk of the last
    #: :meth:`recv` that returned any, on links that :meth:`stamp_arrivals`; None otherwise
    last_arrival: Optional[float] = None

    def __init__(self, endpoint: Endpoint, settings=None):
        self.endpoint = endpoint
        self.settings = settings
        self.counters = {
            "bytes_in": 0, "bytes_out": 0, "chunks_in": 0, "sends": 0,
            "send_errors": 0, "tx_dropped": 0,
        }
        self._closed_streams: list = []
        self._link_events: list = []  # Event (source_event): what happened to the link itself

    @property
    def spec(self) -> str:
        return self.endpoint.spec or str(self.endpoint)

    @property
    def address(self) -> str:
        """The endpoint actually in use (a port 0 in the spec is replaced by the bound port)."""
        return str(self.endpoint)

    @abstractmethod
    def fileno(self) -> int:
        """A descriptor that becomes readable when :meth:`recv` has something to do."""

    @abstractmethod
    def recv(self) -> list:
        """``[(stream_id, bytes), ...]`` available now; never blocks. Bytes of different streams
        (peers, clients, connections) must not be mixed by the parser above."""

    @abstractmethod
    def send(self, data: bytes) -> None:
        """Send to every connected peer; never blocks (drops and counts what cannot go)."""

    def recv_imu(self, rows, sid, counters: dict, tap) -> tuple:
        """:meth:`recv`, with the datagrams of the IMU's stream ``sid`` that each are exactly one
        plain HIGHRES_IMU frame decoded into ``rows`` (a ``_highres_imu.HighresImuRows``) on the
        way, from the start of the read up to the first that is not one: ``(rest, taken)``,
        the chunks from that one on and the number taken (``scan_datagrams``' rule, counted in
        ``counters``, each frame to ``tap``). Links that can do it in the read override this
        (UDP); here nothing is taken."""
        return self.recv(), 0

    def stamp_arrivals(self) -> bool:
        """Ask the kernel for each chunk's receive time (:attr:`last_arrival`); True if this
        transport gives it (UDP: SO_TIMESTAMPNS). Stream transports do not: a read there
        says when we read, not when the bytes came."""
        return False

    def admit(self, stream_id) -> None:
        """The stream sent a frame the link's policy accepts. Links that learn their peers
        (udpin) add it to the peers they send to; the others ignore it."""

    def service(self, now: float) -> None:
        """Periodic housekeeping (reconnects); called by the owner at least every 0.1 s."""

    def wait(self, timeout_s: float) -> None:
        """Block until the link has something for :meth:`recv` (or ``timeout_s`` passed)."""
        if timeout_s > 0:
            try:
                select.select([self.fileno()], [], [], timeout_s)
            except (OSError, ValueError):
                pass

    def pending_out(self) -> int:
        """Bytes accepted by :meth:`send` but not yet handed to the kernel."""
        return 0

    def flush(self, timeout_s: float) -> bool:
        """Wait until queued output has been handed to the kernel (for senders that want
        back-pressure, like the simulated IMU at full speed). True if nothing is left."""
        return True

    def connected(self) -> bool:
        """True if :meth:`send` would reach at least one peer."""
        return True

    def drain_events(self) -> list:
        """Events (:func:`~..imu_source.source_event`) of what happened to the link (a device
        lost, back) since the last call, for the owner to report."""
        out, self._link_events = self._link_events, []
        return out

    def drain_closed(self) -> list:
        """Stream ids that ended since the last call (their parser state can be dropped)."""
        out, self._closed_streams = self._closed_streams, []
        return out

    def status(self) -> dict:
        return {"endpoint": self.address, **self.counters}

    def __repr__(self):
        return f"<{type(self).__name__} {self.address}>"


class Backoff:
    """Exponential backoff with jitter for reconnect attempts."""

    def __init__(self, min_s: float = 0.5, max_s: float = 10.0, rng: Optional[random.Random] = None):
        self.min_s, self.max_s = float(min_s), float(max_s)
        self.delay = self.min_s
        self._rng = rng or random.Random()

    def next(self) -> float:
        d = self.delay * (0.8 + 0.4 * self._rng.random())
        self.delay = min(self.delay * 2.0, self.max_s)
        return d

    def reset(self) -> None:
        self.delay = self.min_s


def setting(settings, name, default):
    return getattr(settings, name, default) if settings is not None else default


def tune_socket(sock: socket.socket, rcvbuf: int, sndbuf: int = 0) -> int:
    """Enlarge the kernel buffers (kHz streams burst); returns the receive buffer obtained."""
    for opt, force, size in ((socket.SO_RCVBUF, getattr(socket, "SO_RCVBUFFORCE", None), rcvbuf),
                             (socket.SO_SNDBUF, getattr(socket, "SO_SNDBUFFORCE", None), sndbuf)):
        if size <= 0:
            continue
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, size)
        except OSError:
            pass
        # Linux reports twice the size asked for; below what we asked means the sysctl cap hit
        if force is not None and sock.getsockopt(socket.SOL_SOCKET, opt) < size:
            try:
                sock.setsockopt(socket.SOL_SOCKET, force, size)  # needs CAP_NET_ADMIN; best effort
            except OSError:
                pass
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def resolve(host: str, port: int, type_=socket.SOCK_DGRAM):
    """(family, sockaddr) of HOST:PORT, IPv4 preferred."""
    infos = socket.getaddrinfo(host, port, 0, type_)
    infos.sort(key=lambda i: i[0] != socket.AF_INET)
    fam, _, _, _, addr = infos[0]
    return fam, addr


def link_class(scheme: str):
    target = LINK_SCHEMES[scheme]
    mod, cls = target.split(":")
    return getattr(importlib.import_module(mod), cls)


def open_link(spec, settings=None) -> Link:
    """Open the link an endpoint string names. ``settings``: a GatewaySettings (or None)."""
    ep = spec if isinstance(spec, Endpoint) else parse_endpoint(spec)
    if ep.scheme in ("udpin", "tcpin") and not ep.host:
        # servers written without a host (udpin::14550) bind the configured host, loopback by default
        ep = Endpoint(ep.scheme, host=setting(settings, "bind_host", "127.0.0.1"), port=ep.port, spec=ep.spec)
    try:
        return link_class(ep.scheme)(ep, settings)
    except OSError as e:  # "Address already in use" must say which endpoint
        raise OSError(e.errno, f"{ep.spec or ep}: {e.strerror or e}") from None
