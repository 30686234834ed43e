"""The one small interface of an IMU input, in the manner of python-can's BusABC.

An :class:`ImuSource` yields IMU batches (SI units, body x right / y forward / z up) from a
live transport: MAVLink HIGHRES_IMU or CAN frames. It checks what arrives, counts what it
rejects, and never raises on bad input. (Logs are read offline by :mod:`.logs`; the output
side is the MAVLink vehicle, :mod:`.mavlink.vehicle`.)

Backends are chosen by the scheme of an endpoint string (``udpin:127.0.0.1:14560``,
``can:socketcan:vcan0``...). A new transport is a new module plus one line in
:data:`SOURCE_SCHEMES`; nothing else changes.
"""

from __future__ import annotations

import importlib
import math
import socket
from abc import ABC, abstractmethod
from typing import Optional

from ..align.imu_batch import ImuBatch
from ..align.solution import Event

__all__ = ["Closing", "ImuSource", "ImuBatch", "Event", "EVENT_SEVERITY", "source_event", "kernel_drops_event",
           "SO_TIMESTAMPNS", "COUNTER_NAMES", "SOURCE_SCHEMES", "open_source"]

#: the socket option for the kernel's receive stamp of each datagram or frame (Linux's value;
#: Python's socket module does not name it): the UDP links' and the SocketCAN reader's
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)

#: STATUSTEXT severity of each kind of Event, the core's and the sources' alike
EVENT_SEVERITY = {"phase": "INFO", "info": "INFO", "recovered": "NOTICE", "restart": "WARNING", "fault": "WARNING"}


def source_event(kind: str, message: str) -> Event:
    """An Event of a source or decoder: what happened, not when in sensor time (NaN)."""
    if kind not in EVENT_SEVERITY:
        raise ValueError(f"unknown event kind {kind!r}")
    return Event(math.nan, kind, message)


def kernel_drops_event(where: str, new: int, total: int, unit: str, rcvbuf_bytes: int) -> Event:
    """The fault event of input the kernel dropped for us (a UDP link's datagrams, a CAN
    socket's frames): the gateway fell behind and its receive buffer was full."""
    return source_event("fault", f"{where}: the kernel dropped {new} {unit}(s), {total} in all: the gateway fell "
                                 f"behind and the receive buffer ({rcvbuf_bytes} B) was full")


class Closing:
    """``with`` support for anything with a ``close()`` (sources, sinks, links)."""

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


#: the input counters every source keeps under these names, whatever its transport, so that
#: the gateway adds them up across sources (SYS_STATUS, ROCKETALIGN_INPUT_STATUS, its reports);
#: a source that cannot see one of them (a CAN bus has no MAVLink 1) reports 0
COUNTER_NAMES = ("crc_errors", "truncated", "bad_bytes", "unknown_ids", "mavlink1", "signing_rejected",
                 "incomplete", "foreign_imu")


class ImuSource(Closing, ABC):
    """A stream of IMU samples from one IMU. ``read`` and ``counters`` are what a backend must
    write; the other methods have defaults that do nothing, and a backend overrides the ones it
    needs (as python-can's BusABC does)."""

    #: endpoint string this source was opened with
    spec: str = ""
    #: when the newest sample of the last :meth:`poll` that brought samples arrived (the
    #: kernel's receive time, time.monotonic() clock), for a transport that stamps arrivals
    #: (UDP); None for the others. The gateway times its reads by it (loop._next_poll).
    sample_arrival_mono: Optional[float] = None

    @abstractmethod
    def read(self, timeout_s: float) -> list:
        """Batches that arrived within ``timeout_s`` (``[]`` on timeout). Never raises on bad
        input: malformed data is counted in :meth:`counters`."""

    @abstractmethod
    def counters(self) -> dict:
        """Cumulative counts of what was received, accepted and rejected (by reason), the
        :data:`COUNTER_NAMES` among them."""

    def input_counters(self) -> dict:
        """The :data:`COUNTER_NAMES` of :meth:`counters`, 0 for those this transport lacks."""
        c = self.counters()
        return {k: c.get(k, 0) for k in COUNTER_NAMES}

    def poll(self) -> int:
        """Read what has arrived into the source's own buffer without handing it out, and
        return how many samples that buffer holds now; :meth:`read` hands them out. Lets a
        loop that wakes per datagram learn that a sample came without building a batch per
        datagram. -1 (the default): this source does not buffer; use :meth:`read`."""
        return -1

    def take_polled(self) -> list:
        """The samples :meth:`poll` buffered, as batches, without reading the transport again
        (the default reads it: a source that does not buffer has nothing else to give)."""
        return self.read(0.0)

    def fileno(self) -> int:
        """A descriptor to wait on, or -1: a source without one is read by a pump thread
        (python-can buses, whose descriptor changes when they are reopened)."""
        return -1

    def service(self, now: float) -> None:
        """Periodic housekeeping (reconnects, heartbeats) at the loop's pace."""

    def drain_events(self) -> list:
        """The :class:`Event` (:func:`source_event`) since the last call, for STATUSTEXT."""
        return []

    def attach(self, packer=None, signing=None, tap_in=None, tap_out=None, heartbeat=None) -> None:
        """The gateway's packer, signing and tlog taps (a MAVLink IMU link may share them), and
        ``heartbeat()``: the vehicle's HEARTBEAT message now (a MAVLink IMU link sends it)."""

    def healthy(self) -> bool:
        """True while data keeps arriving."""
        return True


#: endpoint scheme -> "module:Class" of the ImuSource that serves it (imported on use)
SOURCE_SCHEMES = {
    "udpin": "rocketalign.gateway.mavlink.source:MavlinkImuSource",
    "udpout": "rocketalign.gateway.mavlink.source:MavlinkImuSource",
    "tcpin": "rocketalign.gateway.mavlink.source:MavlinkImuSource",
    "tcp": "rocketalign.gateway.mavlink.source:MavlinkImuSource",
    "serial": "rocketalign.gateway.mavlink.source:MavlinkImuSource",
    "can": "rocketalign.gateway.can.source:CanImuSource",
}


def source_class(spec: str):
    scheme = spec.split(":", 1)[0].lower()
    if spec.startswith("/dev/"):
        scheme = "serial"
    try:
        target = SOURCE_SCHEMES[scheme]
    except KeyError:
        raise ValueError(f"unknown IMU endpoint {spec!r}; schemes: {sorted(SOURCE_SCHEMES)}") from None
    mod, cls = target.split(":")
    return getattr(importlib.import_module(mod), cls)


def open_source(spec: str, settings: Optional[object] = None) -> ImuSource:
    """Open the IMU source an endpoint string names."""
    return source_class(spec)(spec, settings)
