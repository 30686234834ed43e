"""The one small interface every wire implements, in the manner of python-can's BusABC.

* An :class:`ImuSource` yields IMU batches (SI units, body x right / y forward / z up) from a
  transport: MAVLink HIGHRES_IMU, CAN frames, a log file. It checks what arrives, counts what it
  rejects, and never raises on bad input.
* A :class:`SolutionSink` takes alignment solutions and events (to ground stations, files).

Backends are chosen by the scheme of an endpoint string (``udpin:127.0.0.1:14560``,
``can:socketcan:vcan0``...). A new transport is a new module plus one line in
:data:`SOURCE_SCHEMES`; nothing else changes.
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod
from typing import Iterable, Optional

from ..align.aligner import Event, ImuBatch, Solution

__all__ = ["Closing", "ImuSource", "SolutionSink", "ImuBatch", "Solution", "Event", "SOURCE_SCHEMES", "open_source"]


class Closing:
    """``with`` support for anything with a ``close()`` (sources, sinks, links)."""

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class ImuSource(Closing, ABC):
    """A stream of IMU samples from one IMU.

    Optional methods the gateway process uses when a source has them:

    * ``fileno()``: a descriptor to wait on; a source without one is read by a pump thread
      (python-can buses, whose descriptor changes when they are reopened);
    * ``service(now)``: periodic housekeeping (reconnects, heartbeats) at the loop's pace;
    * ``drain_events()``: ``(severity, text)`` pairs since the last call, for STATUSTEXT;
    * ``attach(...)``: hand the source the gateway's links (a MAVLink IMU may share them).
    """

    #: endpoint string this source was opened with
    spec: str = ""

    @abstractmethod
    def read(self, timeout_s: float) -> list:
        """Batches that arrived within ``timeout_s`` (``[]`` on timeout). Never raises on bad
        input: malformed data is counted in :meth:`counters`."""

    @abstractmethod
    def counters(self) -> dict:
        """Cumulative counts of what was received, accepted and rejected (by reason)."""

    def healthy(self) -> bool:
        """True while data keeps arriving."""
        return True


class SolutionSink(Closing, ABC):
    """Something that takes solutions: a ground-station link, a log, a JSON file."""

    @abstractmethod
    def send(self, solution: Solution, events: Iterable[Event] = ()) -> None:
        ...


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
