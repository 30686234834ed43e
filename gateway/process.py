"""The gateway process: IMU sources -> Aligner -> ground stations, in one selector loop.

* Any number of IMU sources, opened with :func:`rocketalign.gateway.base.open_source` (so the
  CAN source plugs in through its ``can:`` scheme). A source with a ``fileno()`` joins the
  selector; one without is read by a small pump thread that hands batches over a queue.
* Samples are pushed into the Aligner as soon as a read returns (one batch per read, not per
  message). ATTITUDE_QUATERNION/ATTITUDE are due at their rate and go out right after the next
  sample arrives (at most half a period late), from ``aligner.solution(latest=True)``, which is
  computed at most once per loop pass - so the attitude a ground station gets is carried to the
  newest sample and its age is the processing time, not the output period.
* Other messages go out on their own timers (SET_MESSAGE_INTERVAL changes them at run time).

The rule for a source that vanishes and returns (documented in the README):

* no sample from the active source for ``imu_timeout_s``: the IMU is *lost*: STATUSTEXT
  (CRITICAL), HEARTBEAT system status CRITICAL, SYS_STATUS gyro/accel/AHRS unhealthy, and no
  ATTITUDE* is sent (an attitude that is not being propagated is not valid);
* with more than one ``--imu`` the next source that delivers becomes active. With
  ``imu_failover = "restart"`` (default) the alignment restarts, since another source may be
  another IMU; with ``"seamless"`` (all sources are paths to the same IMU, same clock) its
  recent samples continue the stream and the core bridges the switch like any short gap;
* when samples return, STATUSTEXT (NOTICE) says after how long; the core then applies its own
  gap rule: a gap up to ``max_gap_s`` is bridged, a longer one restarts the alignment (the
  rotation during the gap is unknown), also after alignment.
"""

from __future__ import annotations

import collections
import copy
import json
import math
import os
import queue
import selectors
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from ..align.aligner import Aligner
from . import dialect
from .base import open_source
from .mavlink_codec import LinkPolicy, Packer, StreamDecoders, new_counters
from .mavlink_link import open_link
from .tlog import TlogWriter
from .vehicle import Vehicle

SERVICE_S = 0.05
PUSH_MAX_SAMPLES = 256
PUSH_MAX_AGE_S = 0.02
PREPUSH_S = 0.003
INPUT_POLL_S = 0.01
SEVERITY = {"EMERGENCY": 0, "ALERT": 1, "CRITICAL": 2, "ERROR": 3, "WARNING": 4, "NOTICE": 5, "INFO": 6, "DEBUG": 7}
EVENT_SEVERITY = {"phase": "INFO", "restart": "WARNING", "fault": "WARNING", "info": "INFO"}
MAX_DATAGRAM = 1400
RECENT_S = 2.0


@dataclass
class Stream:
    msg_id: int
    name: str
    rate_attr: str  # GatewaySettings attribute with the default rate
    sync: bool = False  # sent right after the next sample once due
    override: object = "default"  # SET_MESSAGE_INTERVAL: None (off) or an interval [s]
    next_due: float = 0.0
    interval: Optional[float] = None  # in force now (None: off)


@dataclass
class SourceState:
    spec: str
    last: Optional[float] = None  # monotonic time of the last batch
    samples: int = 0
    window: int = 0
    rate_hz: float = 0.0
    lost: bool = False
    recent: collections.deque = field(default_factory=collections.deque)  # (mono, batch) while standby

    def age_s(self, now: float) -> float:
        return math.inf if self.last is None else now - self.last


@dataclass
class GcsLink:
    spec: str
    link: object
    policy: LinkPolicy
    counters: dict = field(default_factory=new_counters)
    rejected: dict = field(default_factory=dict)
    streams: Optional[StreamDecoders] = None
    reported_rejected: int = 0


class _SourcePump(threading.Thread):
    """Reads a source that offers no descriptor and hands its batches to the loop."""

    def __init__(self, idx, source, q, wake_fd):
        super().__init__(daemon=True, name=f"imu-source-{idx}")
        self.idx, self.source, self.q, self.wake_fd = idx, source, q, wake_fd
        self.stop = threading.Event()
        self.errors = 0

    def run(self):
        while not self.stop.is_set():
            try:
                batches = self.source.read(0.05)
            except Exception:  # a source must not raise on input; if it does, count and go on
                self.errors += 1
                time.sleep(0.05)
                continue
            if batches:
                self.q.put((self.idx, batches))
                try:
                    os.write(self.wake_fd, b"x")
                except OSError:
                    pass


class Gateway:
    def __init__(self, config, imu_specs=None, gcs_specs=None, config_path=None, tlog_path=None,
                 signing=None, log=None):
        self.config = copy.deepcopy(config)  # what runs now
        self.pending = copy.deepcopy(config)  # what the parameters say (persisted)
        self.config_path = Path(config_path) if config_path else None
        self.settings = self.config.gateway
        self.params_pending = False
        self.signing = signing
        self._log = log
        self.start_ns = time.monotonic_ns()
        self.stop_requested = False
        self.ml = dialect.load()
        s = self.settings
        self.packer = Packer(s.system_id, s.component_id, signing)
        self.tlog = TlogWriter(tlog_path) if tlog_path else None
        tap = self.tlog.write if self.tlog else None
        self.aligner = Aligner(self.config.align)
        self.mounting = tuple(self.config.gateway.mounting_deg)
        self.last_gyro = None
        self.last_pushed_t = -math.inf
        self.ever_had_samples = False
        self._sol = None
        self._restarting = False
        self._catchup = False  # after a seamless failover: skip what the old source already gave
        self.core_errors = 0
        # samples wait here until an output needs them (or PUSH_MAX_AGE_S): one push per output
        # instead of one per datagram keeps the per-call cost of the core off the kHz path
        self._pending: list = []
        self._pending_n = 0
        self._pending_since = 0.0
        # two views of the descriptors: everything (while an attitude output waits for its sample),
        # and everything but the IMU sources (in between, when they are read every INPUT_POLL_S)
        self.sel = selectors.DefaultSelector()
        self.sel_quiet = selectors.DefaultSelector()
        self._fd_sources: list = []
        self._next_input_poll = 0.0
        self.sources, self.source_states, self._pumps = [], [], []
        self._queue: queue.Queue = queue.Queue()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        for sel in (self.sel, self.sel_quiet):
            sel.register(self._wake_r, selectors.EVENT_READ, ("pump", -1))
        for i, spec in enumerate(imu_specs if imu_specs is not None else s.imu):
            src = open_source(spec, self.config)
            if hasattr(src, "attach"):
                src.attach(self.packer, signing, tap, tap)
            self.sources.append(src)
            self.source_states.append(SourceState(spec))
            fd = getattr(src, "fileno", None)
            fd = fd() if callable(fd) else -1
            if isinstance(fd, int) and fd >= 0:
                self.sel.register(fd, selectors.EVENT_READ, ("src", i))
                self._fd_sources.append(i)
            else:
                pump = _SourcePump(i, src, self._queue, self._wake_w)
                self._pumps.append(pump)
        if not self.sources:
            raise ValueError("the gateway needs at least one IMU source (--imu)")
        self.active = 0
        self.gcs = []
        for i, spec in enumerate(gcs_specs if gcs_specs is not None else s.gcs):
            link = open_link(spec, s)
            pol = LinkPolicy(signing, s.policy_for(spec, imu=False), s.accept_mavlink1)
            g = GcsLink(spec, link, pol)
            g.streams = StreamDecoders(g.counters, pol, tap, g.rejected)
            self.gcs.append(g)
            for sel in (self.sel, self.sel_quiet):
                sel.register(link.fileno(), selectors.EVENT_READ, ("gcs", i))
        self._tap = tap
        self.vehicle = Vehicle(self)
        ml = self.ml
        self.streams = {st.msg_id: st for st in (
            Stream(ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, "ATTITUDE_QUATERNION", "attitude_hz", sync=True),
            Stream(ml.MAVLINK_MSG_ID_ATTITUDE, "ATTITUDE", "attitude_hz", sync=True),
            Stream(ml.MAVLINK_MSG_ID_HEARTBEAT, "HEARTBEAT", "heartbeat_hz"),
            Stream(ml.MAVLINK_MSG_ID_SYS_STATUS, "SYS_STATUS", "status_hz"),
            Stream(ml.MAVLINK_MSG_ID_ROCKETALIGN_DRIFT_ESTIMATE, dialect.DRIFT_ESTIMATE, "drift_hz"),
            Stream(ml.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, "NAMED_VALUE_FLOAT", "drift_hz"),
            Stream(ml.MAVLINK_MSG_ID_DEBUG_VECT, "DEBUG_VECT", "drift_hz"),
            Stream(ml.MAVLINK_MSG_ID_ROCKETALIGN_ALIGN_STATUS, dialect.ALIGN_STATUS, "status_hz"),
            Stream(ml.MAVLINK_MSG_ID_ROCKETALIGN_INPUT_STATUS, dialect.INPUT_STATUS, "status_hz"),
        )}
        self._update_intervals()
        self._reported_decode: dict = {}
        self._next_service = 0.0
        self._next_rate = time.monotonic() + 1.0
        for p in self._pumps:
            p.start()

    # ------------------------------------------------------------------ logging and reports
    def log(self, text: str) -> None:
        if self._log is not None:
            self._log(text)

    def report(self, severity: str, text: str, limit: bool = True) -> None:
        """STATUSTEXT to every ground station (repeats of a fault kind rate-limited) + log."""
        for sev, t in self.vehicle.texts.add(SEVERITY[severity], text, time.monotonic(), limit):
            self._send_text(sev, t)

    def _send_text(self, sev: int, text: str) -> None:
        name = next(k for k, v in SEVERITY.items() if v == sev)
        self.log(f"[{name}] {text}")
        self.broadcast(self.vehicle.statustexts(sev, text))

    # ------------------------------------------------------------------ output
    def broadcast(self, msgs) -> None:
        if not msgs:
            return
        bufs = [self.packer.pack(m) for m in msgs]
        if self._tap is not None:
            for b in bufs:
                self._tap(b)
        # several frames per datagram, but never more than fits an Ethernet MTU
        out, size = [], 0
        for b in bufs:
            if size and size + len(b) > MAX_DATAGRAM:
                self._send_all(b"".join(out))
                out, size = [], 0
            out.append(b)
            size += len(b)
        if out:
            self._send_all(b"".join(out))

    def _send_all(self, data: bytes) -> None:
        for g in self.gcs:
            g.link.send(data)

    def solution(self):
        self.flush_input()
        if self._sol is None:
            self._sol = self.aligner.solution(latest=True)
        return self._sol

    def interval_s(self, msg_id: int) -> Optional[float]:
        """Current interval of a stream [s], None if off."""
        return self.streams[msg_id].interval

    def _update_intervals(self) -> None:
        for st in self.streams.values():
            if st.override != "default":
                st.interval = st.override
            else:
                hz = float(getattr(self.settings, st.rate_attr))
                st.interval = None if hz <= 0 else 1.0 / hz

    def set_interval(self, msg_id: int, interval: Optional[float]) -> None:
        """SET_MESSAGE_INTERVAL: None = off, 0.0 = back to the configured rate."""
        st = self.streams[msg_id]
        st.override = "default" if interval == 0.0 else interval
        st.next_due = time.monotonic()
        self._update_intervals()

    def rates_changed(self) -> None:
        self._update_intervals()
        now = time.monotonic()
        for st in self.streams.values():
            st.next_due = min(st.next_due, now)

    def attitude_valid(self, sol) -> bool:
        return sol is not None and sol.valid and self.input_fresh()

    def build_stream(self, msg_id: int) -> list:
        v, ml = self.vehicle, self.ml
        if msg_id == ml.MAVLINK_MSG_ID_HEARTBEAT:
            return [v.heartbeat()]
        if msg_id == ml.MAVLINK_MSG_ID_ROCKETALIGN_INPUT_STATUS:
            return v.input_status()
        sol = self.solution()
        if msg_id == ml.MAVLINK_MSG_ID_SYS_STATUS:
            return [v.sys_status(sol)]
        if msg_id == ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            return [v.attitude_quaternion(sol)] if self.attitude_valid(sol) else []
        if msg_id == ml.MAVLINK_MSG_ID_ATTITUDE:
            return [v.attitude(sol)] if self.attitude_valid(sol) else []
        if msg_id == ml.MAVLINK_MSG_ID_ROCKETALIGN_DRIFT_ESTIMATE:
            return [v.drift_estimate(sol)]
        if msg_id == ml.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
            return v.named_values(sol)
        if msg_id == ml.MAVLINK_MSG_ID_DEBUG_VECT:
            return v.debug_vects(sol)
        if msg_id == ml.MAVLINK_MSG_ID_ROCKETALIGN_ALIGN_STATUS:
            return [v.align_status(sol)]
        return []

    def _emit_due(self, now: float, fresh_sample: bool) -> None:
        out = []
        for st in self.streams.values():  # (attitude streams first: they go out at once, alone)
            iv = st.interval
            if iv is None or now < st.next_due:
                continue
            if st.sync and not fresh_sample and now < st.next_due + min(0.5 * iv, 0.02):
                continue  # wait for the next sample (at most half a period) so the attitude is fresh
            msgs = self.build_stream(st.msg_id)
            if st.sync:
                self.broadcast(msgs)
            else:
                out.extend(msgs)
            st.next_due += iv
            if st.next_due <= now:
                st.next_due = now + iv
        self.broadcast(out)

    def _listen_at(self) -> float:
        t = math.inf
        for st in self.streams.values():
            if st.sync and st.interval is not None:
                t = min(t, st.next_due - PREPUSH_S)
        return t

    def _attitude_soon(self, now: float) -> bool:
        """An attitude output falls due within PREPUSH_S: push what is pending now, so that only
        the sample that triggers it is left for the latency-critical path."""
        for st in self.streams.values():
            if st.sync and st.interval is not None and st.next_due - now < PREPUSH_S:
                return True
        return False

    def _timeout(self, now: float) -> float:
        t = self._next_service
        if self._pending:
            t = min(t, self._pending_since + PUSH_MAX_AGE_S)
        for st in self.streams.values():
            iv = st.interval
            if iv is not None:
                t = min(t, st.next_due + (min(0.5 * iv, 0.02) if st.sync else 0.0))
        return min(max(t - now, 0.0), SERVICE_S)

    # ------------------------------------------------------------------ input
    def _handle_core_events(self) -> None:
        restarted = False
        for ev in self.aligner.drain_events():
            if ev.kind == "phase" and self.tlog is not None:
                self.tlog.sync()  # the log up to a phase change survives a power cut
            text = f"align phase: {ev.message.split()[-1]}" if ev.kind == "phase" else ev.message
            self.report(EVENT_SEVERITY.get(ev.kind, "INFO"), text, limit=ev.kind in ("fault", "info"))
            restarted |= ev.kind == "restart"
        if restarted and self.params_pending and not self._restarting:
            self.restart_alignment("changed parameters applied to the new alignment")

    def restart_alignment(self, reason: str) -> None:
        """A new alignment with the pending parameters (ALN_*, FIR_*, KF_*, MNT_*)."""
        self.flush_input()  # what arrived before the restart belongs to the old alignment
        self._restarting = True
        try:
            self.config.align = copy.deepcopy(self.pending.align)
            self.config.gateway.mounting_deg = tuple(self.pending.gateway.mounting_deg)
            self.mounting = tuple(self.config.gateway.mounting_deg)
            self.params_pending = False
            self.aligner.restart(reason, config=self.config.align)
            self._sol = None
            self._handle_core_events()
        finally:
            self._restarting = False

    def _on_batches(self, i: int, batches) -> bool:
        now = time.monotonic()
        st = self.source_states[i]
        n = sum(len(b) for b in batches)
        if st.lost:
            st.lost = False
            self.report("NOTICE", f"IMU {i} back after {now - st.last:.1f} s", limit=False)
        st.last = now
        st.samples += n
        st.window += n
        if i != self.active:
            st.recent.extend((now, b) for b in batches)
            while st.recent and now - st.recent[0][0] > RECENT_S:
                st.recent.popleft()
            return False
        self._feed_active(batches)
        return True

    def _feed_active(self, batches) -> None:
        for b in batches:
            if self._catchup:
                keep = b.t > self.last_pushed_t
                if not keep.any():
                    continue
                self._catchup = False
                b = type(b)(b.t[keep], b.gyro[keep], b.accel[keep])
            if not len(b):
                continue
            if not self._pending:
                self._pending_since = time.monotonic()
            self._pending.append(b)
            self._pending_n += len(b)
            g = b.gyro[-1]
            if np.isfinite(g).all():
                self.last_gyro = g
            if math.isfinite(b.t[-1]):
                self.last_pushed_t = float(b.t[-1])  # follows the source's clock, also across a clock reset
        self.ever_had_samples = True
        self._sol = None
        if self._pending_n >= PUSH_MAX_SAMPLES:
            self.flush_input()

    def flush_input(self) -> None:
        """Push the samples received so far into the aligner (before any output uses it)."""
        if not self._pending:
            return
        batches, self._pending, self._pending_n = self._pending, [], 0
        b = batches[0] if len(batches) == 1 else type(batches[0])(
            np.concatenate([x.t for x in batches]), np.concatenate([x.gyro for x in batches]),
            np.concatenate([x.accel for x in batches]))
        try:
            self.aligner.push(b)
            self.aligner.flush()  # do the core's work now, off the latency-critical path
        except Exception as e:  # never expected; if the core fails, start clean rather than stop
            self.core_errors += 1
            self.report("ERROR", f"internal error in the alignment: {type(e).__name__}: {e}", limit=False)
            self.restart_alignment("internal error")
        self._sol = None
        self._handle_core_events()

    def _source_events(self, i: int, src) -> None:
        drain = getattr(src, "drain_events", None)
        if drain is not None:
            for sev, text in drain():
                self.report(sev, f"IMU {i}: {text}", limit=False)

    def _read_source(self, i: int) -> bool:
        src = self.sources[i]
        batches = src.read(0.0)
        self._source_events(i, src)
        return self._on_batches(i, batches) if batches else False

    def _drain_pump(self) -> bool:
        try:
            os.read(self._wake_r, 65536)
        except OSError:
            pass
        got = False
        while True:
            try:
                i, batches = self._queue.get_nowait()
            except queue.Empty:
                return got
            got |= self._on_batches(i, batches)

    def _read_gcs(self, i: int) -> None:
        g = self.gcs[i]
        self._handle_gcs(g.streams.read(g.link))
        n = g.counters["signing_rejected"] + g.counters["mavlink1"] + g.counters["unknown_ids"]
        if n > g.reported_rejected:
            kinds = ", ".join(f"{k} {v}" for k, v in sorted(g.rejected.items()))
            self.report("WARNING", f"GCS link {i}: {n} frames rejected ({kinds})")
            g.reported_rejected = n

    def ingest_gcs(self, i: int, sid, data: bytes, datagram: bool) -> None:
        """Decode bytes of one stream of ground-station link ``i`` and act on the messages."""
        self._handle_gcs(self.gcs[i].streams.feed(sid, data, datagram))

    def _handle_gcs(self, msgs) -> None:
        for m in msgs:
            try:
                self.vehicle.handle(m)
            except Exception as e:  # a bug of ours must not stop the alignment: count, say, go on
                self.vehicle.counters["handler_errors"] += 1
                self.report("ERROR", f"internal error on {m.get_type()}: {type(e).__name__}: {e}")

    # ------------------------------------------------------------------ state for the vehicle
    def input_fresh(self) -> bool:
        return self.source_states[self.active].age_s(time.monotonic()) <= self.settings.imu_timeout_s

    def active_source_counters(self) -> dict:
        return self.sources[self.active].counters()

    def input_totals(self) -> dict:
        t = {"link_errors": 0, "decode_errors": 0, "signing_rejected": 0, "foreign_imu": 0}
        for src in self.sources:
            c = src.counters()
            dec = c.get("crc_errors", 0) + c.get("truncated", 0)
            t["decode_errors"] += dec
            t["link_errors"] += dec + c.get("unknown_ids", 0) + c.get("mavlink1", 0) + c.get("signing_rejected", 0)
            t["signing_rejected"] += c.get("signing_rejected", 0)
            t["foreign_imu"] += c.get("foreign_imu", 0)
        for g in self.gcs:
            t["signing_rejected"] += g.counters["signing_rejected"]
        return t

    # ------------------------------------------------------------------ housekeeping
    def _service(self, now: float) -> None:
        self._next_service = now + SERVICE_S
        for i, src in enumerate(self.sources):
            svc = getattr(src, "service", None)
            if svc is not None and not any(p.idx == i for p in self._pumps):
                svc(now)
        for i, g in enumerate(self.gcs):
            g.link.service(now)
            for sev, text in g.link.drain_events():  # a serial device lost or back
                self.report(sev, f"GCS link {i}: {text}", limit=False)
        st = self.source_states[self.active]
        if st.last is not None and not st.lost and st.age_s(now) > self.settings.imu_timeout_s:
            st.lost = True
            self._sol = None
            self.report("CRITICAL", f"IMU {self.active} lost: no samples for {st.age_s(now):.1f} s", limit=False)
        for j, other in enumerate(self.source_states):  # standby sources going quiet
            if j != self.active and other.last is not None and not other.lost and other.age_s(now) > self.settings.imu_timeout_s:
                other.lost = True
        if st.lost:
            self._failover(now)
        if now >= self._next_rate:
            dt = now - (self._next_rate - 1.0)
            for s in self.source_states:
                s.rate_hz, s.window = s.window / dt, 0
            self._next_rate = now + 1.0
            self._report_decode_errors()
        for sev, text in self.vehicle.texts.flush(now):
            self._send_text(sev, text)
        if self.tlog is not None:
            self.tlog.service(now)
        if self.signing is not None:
            self.signing.save()

    def _failover(self, now: float) -> None:
        for k in range(1, len(self.sources)):
            j = (self.active + k) % len(self.sources)
            st = self.source_states[j]
            if st.age_s(now) <= self.settings.imu_timeout_s:
                self.flush_input()
                old, self.active = self.active, j
                self.report("WARNING", f"IMU {old} silent: IMU {j} ({st.spec}) now active", limit=False)
                if self.settings.imu_failover == "seamless":
                    # the same IMU over another path: continue where the old source stopped
                    self._catchup = True
                    self._feed_active([b for _, b in st.recent])
                else:
                    self.restart_alignment(f"IMU source switched from {old} to {j}")
                st.recent.clear()
                self._sol = None
                return

    def _report_decode_errors(self) -> None:
        keys = ("crc_errors", "truncated", "bad_bytes", "unknown_ids", "mavlink1", "signing_rejected",
                "incomplete", "foreign_imu")
        for i, src in enumerate(self.sources):
            c = src.counters()
            prev = self._reported_decode.get(i, {})
            d = {k: c.get(k, 0) - prev.get(k, 0) for k in keys}
            self._reported_decode[i] = {k: c.get(k, 0) for k in keys}
            parts = [f"{v} {k.replace('_', ' ')}" for k, v in d.items() if v > 0 and k != "foreign_imu"]
            if parts:
                self.report("WARNING", f"IMU {i} input: " + ", ".join(parts))

    # ------------------------------------------------------------------ the loop
    def step(self, timeout_s: Optional[float] = None) -> None:
        """One pass of the loop: wait (at most ``timeout_s``, default: until the next deadline),
        read, push, send what is due.

        IMU sources are not read per datagram: between attitude outputs they are read every
        INPUT_POLL_S (all datagrams waiting in the kernel at once); from PREPUSH_S before an
        attitude output is due the loop wakes on every datagram, so the output goes out right
        after the sample that triggers it, carried to that sample."""
        now = time.monotonic()
        listen = self._attitude_soon(now)
        t = self._timeout(now) if timeout_s is None else timeout_s
        if not listen:  # wake for the next input poll, or when it is time to listen
            t = min(t, max(self._next_input_poll - now, 0.0), max(self._listen_at() - now, 0.0))
        fresh = False
        for key, _ in (self.sel if listen else self.sel_quiet).select(t):
            kind, i = key.data
            if kind == "src":
                fresh |= self._read_source(i)
            elif kind == "gcs":
                self._read_gcs(i)
            else:
                fresh |= self._drain_pump()
        now = time.monotonic()
        if not listen and now >= self._next_input_poll:
            self._next_input_poll = now + INPUT_POLL_S
            for i in self._fd_sources:
                fresh |= self._read_source(i)
        self._emit_due(now, fresh)
        if self._pending and (now - self._pending_since >= PUSH_MAX_AGE_S or self._attitude_soon(now)):
            self.flush_input()
        if now >= self._next_service:
            self._service(now)

    def run(self, duration_s: Optional[float] = None) -> None:
        end = None if duration_s is None else time.monotonic() + duration_s
        while not self.stop_requested:
            now = time.monotonic()
            if end is not None and now >= end:
                break
            self.step()

    def addresses(self) -> dict:
        return {"imu": [getattr(s, "address", s.spec) for s in self.sources], "gcs": [g.link.address for g in self.gcs]}

    def summary(self) -> dict:
        self.flush_input()
        sol = self.aligner.solution()
        return _plain({
            "solution": sol.to_dict(),
            "sources": [{"spec": s.spec, **s.counters()} for s in self.sources],
            "gcs": [{"spec": g.spec, **g.counters, "rejected": dict(g.rejected), "link": g.link.status()} for g in self.gcs],
            "vehicle": dict(self.vehicle.counters),
            "statustext": {"sent": self.vehicle.texts.sent, "suppressed": self.vehicle.texts.suppressed},
            "signing": None if self.signing is None else self.signing.status(),
            "tlog": None if self.tlog is None else self.tlog.status(),
            "frames_out": self.packer.packed,
            "core_errors": self.core_errors,
        })

    def write_ready(self, path) -> None:
        """The endpoints actually bound (port 0 resolved), for scripts and tests."""
        p = Path(path)
        tmp = p.with_suffix(p.suffix + ".tmp")
        tmp.write_text(json.dumps({"pid": os.getpid(), **self.addresses()}))
        os.replace(tmp, p)

    def close(self) -> None:
        for p in self._pumps:
            p.stop.set()
        for p in self._pumps:
            p.join(timeout=1.0)
        for s in self.sources:
            s.close()
        for g in self.gcs:
            g.link.close()
        if self.tlog is not None:
            self.tlog.close()
        if self.signing is not None:
            self.signing.save(force=True)
        self.sel.close()
        self.sel_quiet.close()
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass


def _plain(d):
    """JSON-safe copy: NaN/inf become None (a summary must always be writable)."""
    if isinstance(d, dict):
        return {str(k): _plain(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [_plain(v) for v in d]
    if isinstance(d, float) and not math.isfinite(d):
        return None
    if isinstance(d, np.generic):
        return _plain(d.item())
    return d


def stop_process(proc, timeout_s: float = 10.0) -> Optional[int]:
    """End a child process we started: SIGTERM, then SIGKILL if it does not go."""
    import subprocess

    if proc is not None and proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return None if proc is None else proc.returncode


class GatewayProcess:
    """``rocketalign gateway`` as a child process (for the demo, benchmarks and tests).

    ``with GatewayProcess(["--imu", "udpin:127.0.0.1:0", "--gcs", ...]) as gw:`` starts it,
    waits until its links are bound (``gw.ready``: the endpoints actually in use, port 0
    resolved) and stops it (SIGTERM, then SIGKILL) at the end; ``gw.summary()`` is what it
    wrote with ``--json`` when it stopped.
    """

    def __init__(self, args, workdir=None, timeout_s: float = 30.0, output=None):
        import subprocess
        import sys
        import tempfile

        self._tmp = None
        if workdir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="rocketalign-gw-")
            workdir = self._tmp.name
        self.workdir = Path(workdir)
        self.ready_path = self.workdir / f"ready-{id(self)}.json"
        self.summary_path = self.workdir / f"summary-{id(self)}.json"
        cmd = [sys.executable, "-m", "rocketalign", "gateway", *map(str, args),
               "--ready-file", str(self.ready_path), "--json", str(self.summary_path)]
        self.output = output if output is not None else subprocess.DEVNULL
        self.proc = subprocess.Popen(cmd, stdout=self.output, stderr=subprocess.PIPE)
        end = time.monotonic() + timeout_s
        while not self.ready_path.exists():
            if self.proc.poll() is not None or time.monotonic() > end:
                err = self.proc.stderr.read().decode(errors="replace")[-3000:] if self.proc.poll() is not None else ""
                self.stop()
                raise RuntimeError(f"gateway did not start ({' '.join(cmd)}): {err}")
            time.sleep(0.02)
        self.ready = json.loads(self.ready_path.read_text())

    @property
    def pid(self) -> int:
        return self.proc.pid

    def port(self, kind: str = "imu", index: int = 0) -> int:
        return int(self.ready[kind][index].rsplit(":", 1)[1])

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> Optional[int]:
        return stop_process(self.proc, timeout_s)

    def summary(self) -> dict:
        return json.loads(self.summary_path.read_text()) if self.summary_path.exists() else {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
        if self._tmp is not None:
            self._tmp.cleanup()
