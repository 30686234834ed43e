"""The CAN IMU source: frames of an IMU on a python-can bus -> ImuBatch.

``CanImuSource("can:socketcan:vcan0", config)``. The endpoint names the bus the python-can way:

* ``can:INTERFACE:CHANNEL`` - ``can:socketcan:vcan0``, ``can:socketcan:can0``,
  ``can:virtual:bench`` (in-process), ``can:slcan:/dev/ttyACM0@115200``,
  ``can:serial:socket://127.0.0.1:5555`` (python-can's serial bridge over TCP),
  ``can:socketcand:can0?host=127.0.0.1&port=29536``;
* ``can:INTERFACE`` or ``can:`` - the rest from the [can] table, then python-can's own config
  file and environment, exactly as python-can's tools resolve it;
* ``?key=value&...`` adds python-can Bus arguments (``bitrate``, ``fd``, ``host``...) or sets
  ours: ``format`` (dbc, dbc-fd, dronecan), ``node`` (the IMU node id).

Frames are decoded by :mod:`.can_frames` (our DBC frame set) or :mod:`.dronecan_imu`
(DroneCAN RawIMU), which pair them into samples, lock on to one IMU node and count every
irregularity. A bus that fails (interface removed, a send/receive error, bus-off, or - if
configured - a burst of error frames) is reported, closed and reopened with exponential
backoff; samples held at that moment are given up and counted. While the bus is down no samples
arrive: the gateway's input timeout and the core's gap rule decide what happens to the
alignment, exactly as for a MAVLink IMU that goes quiet.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Optional
from urllib.parse import parse_qsl

from ..imu_source import EVENT_SEVERITY, ImuSource, kernel_drops_event, source_event
from .formats import CAN_FORMATS, make_decoder
from .settings import CanSettings, can_settings
from .socketcan_rx import SocketcanReader

log = logging.getLogger("rocketalign.gateway.can")

MAX_FRAMES_PER_READ = 5000
KERNEL_DROPS_SAID_EVERY_S = 1.0
# SocketCAN error frame classes (linux/can/error.h)
CAN_ERR_BUSOFF = 0x40
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CRTL = 0x4
BUS_COUNTERS = ("bus_opens", "bus_open_failures", "bus_down", "bus_off", "bus_restarted", "controller_errors",
                "bus_error_frames", "kernel_dropped_frames")
OUR_KEYS = {"format", "node", "node_id"}


def _value(text: str):
    low = text.lower()
    if low in ("true", "yes", "on"):
        return True
    if low in ("false", "no", "off"):
        return False
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def parse_can_spec(spec: str):
    """``can:INTERFACE:CHANNEL?k=v`` -> (interface or None, channel or None, {k: v})."""
    if not spec.lower().startswith("can"):
        raise ValueError(f"not a CAN endpoint: {spec!r}")
    rest = spec[3:]
    if rest and not rest.startswith(":"):
        raise ValueError(f"CAN endpoint must look like can:INTERFACE:CHANNEL, got {spec!r}")
    rest = rest[1:]
    options = {}
    if "?" in rest:
        rest, query = rest.rsplit("?", 1)
        for k, v in parse_qsl(query, keep_blank_values=True, strict_parsing=False):
            options[k] = _value(v)
    iface, _, channel = rest.partition(":")
    return iface or None, channel or None, options


def bus_arguments(spec: str, settings=None, fd: bool = False):
    """(interface, channel, python-can Bus keyword arguments, our options) for an endpoint."""
    s = can_settings(settings)
    if not spec.lower().startswith("can"):
        spec = "can:" + spec  # "socketcan:vcan0" as the simulator's --can takes it
    iface, channel, options = parse_can_spec(spec)
    ours = {k: options.pop(k) for k in list(options) if k in OUR_KEYS}
    kw = dict(s.bus_options)
    if s.bitrate:
        kw["bitrate"] = s.bitrate
    if fd or s.fd or str(ours.get("format", s.format)).lower() == "dbc-fd":
        kw["fd"] = True
    if s.data_bitrate:
        kw["data_bitrate"] = s.data_bitrate
    kw.update(options)
    if s.config_context:
        kw["config_context"] = s.config_context
    return iface or s.interface or None, channel or s.channel or None, kw, ours


def socketcan_reader(bus) -> Optional[SocketcanReader]:
    """Our direct reader for a python-can SocketCAN bus (see :mod:`.socketcan_rx`), None for
    every other interface, which is read through ``bus.recv``."""
    import socket

    sock = getattr(bus, "socket", None)
    if type(bus).__name__ != "SocketcanBus" or not isinstance(sock, socket.socket):
        return None
    if sock.family != getattr(socket, "AF_CAN", 29):
        return None
    return SocketcanReader(sock)


def open_bus(interface, channel, kwargs):
    """A python-can bus; ValueError for configuration that waiting cannot fix, the interface's
    own error (CanError, OSError) when it is missing or down."""
    import can

    try:
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except (can.CanInterfaceNotImplementedError, ValueError, TypeError, ImportError) as e:
        where = f"{interface or '(python-can config)'}:{channel or '(python-can config)'}"
        raise ValueError(f"cannot open CAN bus {where}: {e}") from None


def set_rcvbuf(bus, nbytes: int) -> int:
    """Raise a SocketCAN bus's receive buffer (SO_RCVBUFFORCE as root, else up to rmem_max);
    the default holds only a few hundred frames. Returns the size in effect (0: not a socket)."""
    import socket

    sock = getattr(bus, "socket", None)
    if sock is None or not nbytes:
        return 0
    for opt in (getattr(socket, "SO_RCVBUFFORCE", 33), socket.SO_RCVBUF):
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, int(nbytes))
            break
        except OSError:
            continue
    try:
        return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    except OSError:
        return 0


class CanImuSource(ImuSource):
    """An IMU on a CAN bus (our DBC frame set, classic or FD, or DroneCAN RawIMU)."""

    def __init__(self, spec: str, settings=None):
        self.spec = spec
        s = can_settings(settings)
        self.interface, self.channel, self._bus_kwargs, over = bus_arguments(spec, s)
        fmt = str(over.get("format", s.format)).lower()
        node = int(over.get("node", over.get("node_id", s.node_id)))
        s = CanSettings(**{**s.__dict__, "format": fmt, "node_id": node})
        s.validate()
        self.settings = s
        self.format = fmt
        interval = 1.0 / s.imu_rate_hz if s.imu_rate_hz > 0 else None
        self.decoder = make_decoder(fmt, node, s.reorder_window_frames, interval)
        self.bus = None
        self.reader: Optional[SocketcanReader] = None
        self._dropped_before = self._unreadable_before = 0  # counted on sockets closed since
        self._drops_said, self._drops_said_at = 0, -math.inf
        self.bus_counters = dict.fromkeys(BUS_COUNTERS, 0)
        self._events: list = []
        self._backoff = s.reopen_initial_s
        self._next_open = 0.0
        self._last_frame = None
        self.last_sample_mono: Optional[float] = None
        self._err_window = (0.0, 0)
        self.last_error = ""
        self.rcvbuf_bytes = 0
        self._open()

    # ------------------------------------------------------------------ bus
    def describe(self) -> str:
        return f"{self.interface or '(python-can config)'}:{self.channel or '(python-can config)'}"

    def _open(self) -> bool:
        try:
            self.bus = open_bus(self.interface, self.channel, self._bus_kwargs)
        except ValueError:
            raise  # configuration that no amount of waiting fixes
        except Exception as e:  # interface missing or down: report, retry with backoff
            self.bus = None
            self.bus_counters["bus_open_failures"] += 1
            self._schedule_reopen(f"cannot open CAN bus {self.describe()}: {e}")
            return False
        self.bus_counters["bus_opens"] += 1
        self._backoff = self.settings.reopen_initial_s
        self.rcvbuf_bytes = set_rcvbuf(self.bus, self.settings.rcvbuf_bytes)
        self.reader = socketcan_reader(self.bus)
        if self.bus_counters["bus_opens"] > 1:
            self._event("recovered", f"CAN bus {self.describe()} reopened")
        return True

    def _schedule_reopen(self, why: str):
        now = time.monotonic()
        self._next_open = now + self._backoff
        self.last_error = why
        self._event("fault", f"{why}; retrying in {self._backoff:.1f} s")
        self._backoff = min(self._backoff * 2.0, self.settings.reopen_max_s)

    def _bus_down(self, why: str):
        self.bus_counters["bus_down"] += 1
        self._note_kernel_drops()
        if self.reader is not None:
            self._dropped_before += self.reader.kernel_dropped
            self._unreadable_before += self.reader.bad_frames
            self.reader = None
        try:
            if self.bus is not None:
                self.bus.shutdown()
        except Exception:
            pass
        self.bus = None
        # samples held for reordering cannot complete across a reopen
        self.decoder.flush()
        self._schedule_reopen(f"CAN bus {self.describe()} down: {why}")

    def _event(self, kind: str, text: str):
        log.log(logging.WARNING if EVENT_SEVERITY[kind] == "WARNING" else logging.INFO, "%s", text)
        self._events.append(source_event(kind, text))
        if len(self._events) > 256:
            del self._events[:128]

    # ------------------------------------------------------------------ input
    def read(self, timeout_s: float = 0.0) -> list:
        now = time.monotonic()
        if self.bus is None:
            if now >= self._next_open:
                self._open()
            if self.bus is None:
                wait = min(max(timeout_s, 0.0), max(self._next_open - now, 0.0))
                if wait > 0:
                    time.sleep(wait)
                return self._take()
        import can

        bus, feed = self.bus, self._frame
        n = 0
        try:
            if self.reader is not None:
                for msg in self.reader.read(max(timeout_s, 0.0), MAX_FRAMES_PER_READ):
                    n += 1
                    if feed(msg):
                        break
                self._note_kernel_drops()
            else:
                msg = bus.recv(timeout=max(timeout_s, 0.0))
                while msg is not None:
                    n += 1
                    if feed(msg):
                        break
                    if n >= MAX_FRAMES_PER_READ:
                        break
                    msg = bus.recv(timeout=0.0)
        except (can.CanError, OSError, ValueError) as e:
            self._bus_down(str(e) or type(e).__name__)
        now = time.monotonic()
        if n:
            self._last_frame = now
        elif self._last_frame is not None and now - self._last_frame >= self.settings.idle_flush_s and self.decoder.holding():
            self.decoder.flush()
        return self._take()

    def _note_kernel_drops(self):
        """Frames the kernel dropped: counted at once, said at most once a second (a gateway
        that stays behind drops on every read)."""
        if self.reader is None:
            return
        total = self._dropped_before + self.reader.kernel_dropped
        if total > self.bus_counters["kernel_dropped_frames"]:
            self.bus_counters["kernel_dropped_frames"] = total
        new = total - self._drops_said
        if new <= 0:  # (the common case, on every read: no clock read)
            return
        now = time.monotonic()
        if now - self._drops_said_at >= KERNEL_DROPS_SAID_EVERY_S:
            self._drops_said, self._drops_said_at = total, now
            ev = kernel_drops_event(f"CAN bus {self.describe()}", new, total, "frame", self.rcvbuf_bytes)
            self._event(ev.kind, ev.message)

    def _frame(self, msg) -> bool:
        """One frame; True if the bus had to be taken down."""
        if not msg.is_error_frame:
            self.decoder.feed_message(msg)
            return False
        c = self.bus_counters
        c["bus_error_frames"] += 1
        self.decoder.counters["error_frames"] += 1
        cls = msg.arbitration_id
        if cls & CAN_ERR_RESTARTED:
            c["bus_restarted"] += 1
            self._event("recovered", f"CAN controller {self.describe()} restarted after bus-off")
        if cls & CAN_ERR_CRTL:
            c["controller_errors"] += 1
        if cls & CAN_ERR_BUSOFF:
            c["bus_off"] += 1
            self._bus_down("bus-off")
            return True
        now = time.monotonic()
        t0, k = self._err_window
        if now - t0 > 1.0:
            if k:
                self._event("fault", f"CAN bus {self.describe()}: {k} error frames in the last second")
            self._err_window = (now, 1)
        else:
            self._err_window = (t0, k + 1)
            lim = self.settings.error_frames_reopen
            if lim and k + 1 >= lim:
                self._err_window = (now, 0)
                self._bus_down(f"{k + 1} error frames within a second")
                return True
        return False

    def _take(self) -> list:
        for ev in self.decoder.drain_events():
            self._event(ev.kind, ev.message)
        b = self.decoder.take()
        if b is None:
            return []
        self.last_sample_mono = time.monotonic()
        return [b]

    # ------------------------------------------------------------------ status
    def drain_events(self) -> list:
        for ev in self.decoder.drain_events():
            self._event(ev.kind, ev.message)
        ev, self._events = self._events, []
        return ev

    def healthy(self) -> bool:
        return (self.bus is not None and self.last_sample_mono is not None
                and time.monotonic() - self.last_sample_mono <= self.settings.stale_s)

    def counters(self) -> dict:
        out = self.decoder.status()
        out.update(self.bus_counters)
        out["bus_open"] = self.bus is not None
        out["rcvbuf_bytes"] = self.rcvbuf_bytes
        # datagrams of neither CAN frame layout from the raw socket (none expected: counted)
        out["unreadable_frames"] = self._unreadable_before + (self.reader.bad_frames if self.reader is not None else 0)
        out["bus"] = self.describe()
        if self.last_error:
            out["last_error"] = self.last_error
        # the decoders count under the shared COUNTER_NAMES; a frame of the wrong length (or a
        # DroneCAN payload that does not unpack) is what "truncated" is on the other transports
        out["truncated"] = out["bad_length"] + out.get("bad_payload", 0)
        # and what SYS_STATUS's drop rate and ROCKETALIGN_INPUT_STATUS read of every source:
        # the IMU's own sample counter says which samples are missing, as MAVLink's sequence
        # numbers do for HIGHRES_IMU
        out["samples"], out["frames"], out["seq_lost"] = out["samples_out"], out["frames_in"], out["samples_missing"]
        return out

    def close(self) -> None:
        self.reader = None
        if self.bus is not None:
            try:
                self.bus.shutdown()
            finally:
                self.bus = None


__all__ = ["CanImuSource", "parse_can_spec", "bus_arguments", "open_bus", "CAN_FORMATS"]
