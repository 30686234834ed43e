"""The gateway's loop: IMU sources (:mod:`.inputs`) -> Aligner -> ground stations (the
:class:`~.mavlink.vehicle.Vehicle`, on the schedule of :mod:`.streams`), in one selector loop.

Samples wait in the input buffer until an output needs them (one push into the core per
output, not per datagram); an attitude goes out right after the sample that follows its due
time, carried to that sample, so its age is the processing time, not the output period. The
rule for a source that vanishes and returns (lost IMU, failover, the core's gap rule): README,
"MAVLink gateway".
"""

from __future__ import annotations

import collections
import copy
import json
import math
import os
import select
import selectors
import time
from pathlib import Path
from typing import Optional

from ..align.aligner import Aligner
from ..durable import json_safe
from .imu_source import EVENT_SEVERITY
from .inputs import Inputs
from .logs.tlog import TlogWriter
from .mavlink import dialect
from .ground_stations import GroundStations
from .mavlink.codec import Packer
from .mavlink.vehicle import InputView, Vehicle, VehicleState
from .streams import OutputSchedule

SERVICE_S = 0.05
# housekeeping rides along with the next wake-up (the loop wakes at least every INPUT_POLL_S)
# up to this late rather than waking on its own: a wake-up costs ~0.1 ms of CPU here
SERVICE_RIDE_S = 0.02
PUSH_MAX_AGE_S = 0.02
INPUT_POLL_S = 0.02  # between listen windows; with the attitude at >= 50 Hz the windows do all the reading
EDGE_POLL_MARGIN_S = 0.002  # an epoch edge's sample is read this long after it is due (transport jitter)
# With arrival stamps (UDP) the listen window for an attitude output opens this long before
# its sample (the first at or after its due time) is expected, not PREPUSH_S before the due
# time: the sample then mostly arrives while the period's backlog is read, and the output goes
# in the same wake-up (one a period, not two: ~10 % of the loop's CPU at 1 kHz here), at the
# price of the backlog's read and push in its latency (+0.2-0.3 ms at 1 kHz)
ARRIVAL_LEAD_S = 0.00005
# ... only while that backlog is at most this many samples (~3-7 µs each, cold, here): at 50 Hz
# up to a 1.25 kHz IMU. At 2 kHz it put 0.3-0.7 ms more in the output's latency end to end
# (p50 up to 1.2 ms, over 1 ms): there the listen window, whose extra wake-up is warm, is kept.
# A rule on the gateway's own measured latency instead (one wake-up while the median of each 50
# outputs read so stayed within a budget, else the listen window for 30 s) was built and measured
# on 2026-12-25 and not kept: with a budget of 0.7 or 0.85 ms a single slow window at 1 kHz held
# one wake-up off for a whole 30 s run (CPU 39-44 -> 48-55 us per message), and at 2 kHz it gained
# nothing (README, the Speed table)
ARRIVAL_BACKLOG_MAX_SAMPLES = 25
# ... and from a sensor clock at most this old (a source silent longer: listen windows again)
ARRIVAL_CLOCK_MAX_AGE_S = 0.5
LATENCY_KEPT = 500  # attitude latencies kept for the summary (10 s at 50 Hz)
# a block of epoch edges' work, as the output schedule keeps clear of it (at 1 kHz, cold: one
# edge 1.4-1.7 ms, five 2.1-2.5 ms measured)
EDGE_WORK_S = 0.003
# the aligner's inbox bound: a block of edges (GatewaySettings.alignment_update_s, at most 1 s)
# waits there whole up to 8 kHz; beyond, the core processes what it holds sooner
CORE_INBOX_SAMPLES = 8192
PHASE_SHIFT_MIN_S = 10.0  # the attitude's phase moves off the edges at most this often
# samples the core holds (a block of edges not complete) are processed once the active IMU has
# been quiet this long: a source that stops leaves no reached edge unprocessed
CORE_IDLE_FLUSH_S = 0.1
SEVERITY = {"EMERGENCY": 0, "ALERT": 1, "CRITICAL": 2, "ERROR": 3, "WARNING": 4, "NOTICE": 5, "INFO": 6, "DEBUG": 7}
MAX_DATAGRAM = 1400
class Gateway:
    """IMU sources (:class:`~.inputs.Inputs`) -> Aligner -> ground stations, in one selector
    loop. The Gateway wires and schedules; the :class:`~.mavlink.vehicle.Vehicle` speaks
    MAVLink from a read-only :class:`~.mavlink.vehicle.VehicleState` and says what it wants
    done in its outbox."""

    def __init__(self, config, imu_specs=None, gcs_specs=None, config_path=None, tlog_path=None,
                 signing=None, log=None):
        self.config = copy.deepcopy(config)  # what runs now
        self.pending = copy.deepcopy(config)  # what the parameters say (persisted)
        self.config_path = Path(config_path) if config_path else None
        self.settings = self.config.gateway
        self.params_pending = False
        self.param_counters = {"param_saves": 0, "param_save_errors": 0}
        self.signing = signing
        self._log = log
        self.start_ns = time.monotonic_ns()
        self.stop_requested = False
        self.ml = dialect.load()
        s = self.settings
        self.packer = Packer(s.system_id, s.component_id, signing)
        self.tlog = TlogWriter(tlog_path) if tlog_path else None
        tap = self.tlog.write if self.tlog else None
        self.aligner = Aligner(self.config.align, inbox_samples=CORE_INBOX_SAMPLES)
        self.mounting = tuple(self.config.gateway.mounting_deg)
        self._sol = None
        self._restarting = False
        self.core_errors = 0
        self.vehicle = Vehicle(self.packer.mav, s)
        # two views of the descriptors: everything (while an attitude output waits for its sample),
        # and everything but the IMU sources (in between, when they are read every INPUT_POLL_S)
        self.sel = selectors.DefaultSelector()
        self.sel_quiet = selectors.DefaultSelector()
        self._next_input_poll = 0.0
        # (newest sample's sensor time, its arrival on our clock, whether that is the kernel's
        # receive stamp rather than the time we read it)
        self._sensor_clock = None
        self._read_plan: Optional[tuple] = None  # (the attitude's due time, when its listen window opens)
        # the gateway's own attitude latency [s]: the newest sample's kernel arrival to the
        # attitude's send, per output that carried a sample read in its own wake-up (UDP only)
        self.attitude_latency_s: collections.deque = collections.deque(maxlen=LATENCY_KEPT)
        self.attitude_latency_planned = 0  # of them, read with one wake-up (_attitude_read_at)
        self.phase_shifts = 0  # attitude phase moved off the epoch edges (_next_poll)
        self._last_shift = -math.inf
        self._core_waiting = 0  # samples pushed into the aligner but not processed yet
        hb = lambda: self.vehicle.stream(self.ml.MAVLINK_MSG_ID_HEARTBEAT, self.vehicle_state())[0]  # noqa: E731
        self.inputs = Inputs(imu_specs if imu_specs is not None else s.imu, self.config, (self.packer, signing, tap, tap, hb),
                             self.sel, (self.sel, self.sel_quiet), self.report, lambda: self.settings.imu_timeout_s)
        self.gcs = GroundStations(gcs_specs if gcs_specs is not None else s.gcs, s, signing, tap,
                                  (self.sel, self.sel_quiet), self.report)
        self._tap = tap
        self.schedule = OutputSchedule(self.ml, self.settings)
        self._next_service = 0.0
        self.inputs.start()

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
        self.gcs.send_all(data)

    def solution(self):
        """The solution carried to the newest sample, for an output now: the samples waiting are
        pushed but not processed (Aligner.solution_now, from the last processed edge, with up to
        a block of edges waiting), so no epoch work (filters, phase changes and their
        recomputes) holds the output up; it runs right after the output.

        A solution in hand is current: every arrival of the active source's samples drops it
        (:meth:`_fed`), so with one in hand there is nothing to push (the vehicle's view and
        each of its messages ask again: one push per output, not three)."""
        if self._sol is None:
            self._push_input()
            self._sol = self.aligner.solution_now(edges_behind=self._edges_per_update())
        return self._sol

    def _core_due(self) -> bool:
        """The core's work is due: a block of epoch edges (:meth:`_edges_per_update`) waits
        among the samples pushed, or the core has events to say (phase changes, faults: at once)."""
        al = self.aligner
        return bool(self._core_waiting and al.edge_waiting(self._edges_per_update())) or al.events_waiting

    def _edges_per_update(self) -> int:
        """Epoch edges processed together (GatewaySettings.alignment_update_s; at least 1).
        One at a time in the warm-up: the first attitude, levelled, goes out at the first edge,
        and the levelling's tilt, unlike the fit's estimates, moves at every edge."""
        al = self.aligner
        if al.phase_processed in ("waiting", "warmup"):
            return 1
        return max(1, round(self.settings.alignment_update_s / al.dt_epoch))

    def _inputs_view(self) -> list:
        now = time.monotonic()
        return [InputView(src.counters(), src.input_counters(), st.age_s(now), st.rate_hz, st.samples)
                for src, st in zip(self.inputs.sources, self.inputs.states)]

    def vehicle_state(self) -> VehicleState:
        """What the vehicle may read now (see VehicleState)."""
        inp = self.inputs
        sol = self.solution()  # (phase and counters from it: reading the aligner's would process)
        return VehicleState(
            phase=sol.phase, core=sol.counters, ever_had_samples=inp.ever_had_samples,
            input_fresh=inp.fresh(), params_pending=self.params_pending, signing=self.signing is not None,
            settings=self.settings, params=self.pending, mounting=self.mounting,
            site=(self.config.align.lat_deg, self.config.align.lon_deg, self.config.align.height_m), last_gyro=inp.last_gyro,
            active=inp.active, intervals=self.schedule.intervals, start_ns=self.start_ns, solution=self.solution,
            inputs=self._inputs_view, input_totals=inp.totals, active_counters=inp.active_counters)

    def _emit_due(self, now: float, fresh_sample: bool) -> None:
        plan = self._read_plan  # (the plan this read was made to: due() leads to the next)
        due = self.schedule.due(now, fresh_sample)
        if not due:
            return
        # the attitudes in one datagram at once, the streams riding along with them
        # (streams.RIDE_ALONG_MAX_S) in the next: never one send per stream. The attitudes go
        # before the others are built (the status and drift messages of a second: 0.2-0.7 ms
        # measured at 1 kHz, which would otherwise add to that attitude's latency), and from
        # the few fields they need: most outputs are attitudes alone, and then no VehicleState
        sync = [st.msg_id for st in due if st.sync]
        if sync:
            inp = self.inputs
            att = self.vehicle.attitudes(sync, self.solution(), inp.fresh(), self.mounting, inp.last_gyro)
            self.broadcast(att)
            if att and fresh_sample:
                arrival = inp.states[inp.active].arrival
                if arrival is not None:
                    self._note_latency(time.monotonic() - arrival,
                                       plan is not None and plan[0] == self.schedule.served_attitude_due)
        if len(sync) < len(due):  # other streams due too (building their view is ~10 µs cold here)
            state = self.vehicle_state()
            self.broadcast([m for st in due if not st.sync for m in self.vehicle.stream(st.msg_id, state)])

    def _note_latency(self, latency_s: float, planned: bool) -> None:
        """An attitude went out ``latency_s`` after its newest sample arrived; ``planned``: its
        read was timed to the sample's arrival (one wake-up per output)."""
        self.attitude_latency_s.append(latency_s)
        self.attitude_latency_planned += planned

    def _timeout(self, now: float) -> float:
        t = min(self._next_service + SERVICE_RIDE_S, self.schedule.next_deadline())
        if self.inputs.waiting:
            t = min(t, self.inputs.pending_since + PUSH_MAX_AGE_S)
        return min(max(t - now, 0.0), SERVICE_S)

    # ------------------------------------------------------------------ what the vehicle asks for
    def _run_outbox(self) -> None:
        while self.vehicle.outbox:  # (an action can give the vehicle more to say: a parameter's answer)
            for action, *args in self.vehicle.take_outbox():
                if action == "send":
                    self.broadcast(args[0])
                elif action == "report":
                    self.report(*args)
                elif action == "log":
                    self.log(args[0])
                elif action == "restart":
                    self.restart_alignment(args[0])
                elif action == "interval":
                    self.schedule.set_interval(args[0], args[1], time.monotonic())
                elif action == "params":
                    self._apply_params(*args)
                else:
                    raise ValueError(f"unknown vehicle action {action!r}")

    def _apply_params(self, cfg, p, changed: bool) -> None:
        """Save a parameter write, then apply it; if the save fails the value in force stays
        (and is the answer). A signed write's signing timestamp is on disk already: the
        verifier saves before it delivers a command."""
        error = self._persist(cfg, p)
        if error:
            self.vehicle.param_not_saved(p, self.pending, error)
            return
        self.pending = cfg
        if p.immediate:
            setattr(self.config.gateway, p.field, getattr(cfg.gateway, p.field))
            self.schedule.rates_changed(time.monotonic())
        elif changed:
            self.params_pending = True
        self.vehicle.param_saved(p, cfg, changed)

    def _persist(self, cfg, p) -> str:
        """Write the parameter's own key (only it: a one-run command-line option or a default
        never goes into the user's file) into the config file; what went wrong, or ""."""
        if self.config_path is None:
            return ""
        try:
            cfg.save(self.config_path, keys=[(p.section, p.field)])
        except OSError as e:
            self.param_counters["param_save_errors"] += 1
            return f"{self.config_path} not saved: {e.strerror or e}"
        self.param_counters["param_saves"] += 1
        return ""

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

    def _fed(self, fresh: bool) -> bool:
        """After input: samples of the active source arrived -> the solution is out of date."""
        if fresh:
            self._sol = None
            if self.inputs.full():
                self._push_input()  # (the core's inbox holds them until their edges are due)
        return fresh

    def _push_input(self) -> None:
        """Hand the samples received so far to the aligner (not processed yet)."""
        b = self.inputs.take()
        if b is None:
            return
        inp = self.inputs
        if math.isfinite(inp.last_pushed_t):  # (the sensor clock against ours, for _next_poll)
            st = inp.states[inp.active]
            self._sensor_clock = ((inp.last_pushed_t, st.arrival, True) if st.arrival is not None
                                  else (inp.last_pushed_t, st.last, False))
        self._sol = None
        try:
            self.aligner.push(b)
            self._core_waiting += len(b)
        except Exception as e:
            self._core_failed(e)

    def flush_input(self) -> None:
        """Push the samples received so far into the aligner and do the core's work for them."""
        self._push_input()
        if self._core_waiting:
            self._core_waiting = 0
            try:
                self.aligner.flush()
            except Exception as e:
                self._core_failed(e)
            self._sol = None
        self._handle_core_events()

    def _core_failed(self, e: Exception) -> None:
        # never expected; if the core fails, start clean rather than stop
        self.core_errors += 1
        self.report("ERROR", f"internal error in the alignment: {type(e).__name__}: {e}", limit=False)
        self.restart_alignment("internal error")

    def _read_gcs(self, i: int) -> None:
        self._handle_gcs(self.gcs.read(i))

    def ingest_gcs(self, i: int, sid, data: bytes, datagram: bool) -> None:
        """Decode bytes of one stream of ground-station link ``i`` and act on the messages."""
        self._handle_gcs(self.gcs.links[i].streams.feed(sid, data, datagram))

    def _handle_gcs(self, msgs) -> None:
        for m in msgs:
            try:
                try:
                    self.vehicle.handle(m, self.vehicle_state())
                finally:
                    self._run_outbox()
            except Exception as e:  # a bug of ours must not stop the alignment: count, say, go on
                self.vehicle.counters["handler_errors"] += 1
                self.report("ERROR", f"internal error on {m.get_type()}: {type(e).__name__}: {e}")

    # ------------------------------------------------------------------ housekeeping
    def _service(self, now: float) -> None:
        self._next_service = now + SERVICE_S
        inp = self.inputs
        inp.service(now)
        self.gcs.service(now)
        if inp.check_lost(now):
            self._sol = None
        j = inp.failover_candidate(now)
        if j is not None:
            self.flush_input()
            seamless = self.settings.imu_failover == "seamless"
            old = inp.active
            self.report("WARNING", f"IMU {old} silent: IMU {j} ({inp.states[j].spec}) now active", limit=False)
            inp.switch_to(j, seamless)
            if seamless:
                self._fed(True)  # the same IMU over another path: continue where the old source stopped
            else:
                self.restart_alignment(f"IMU source switched from {old} to {j}")
            self._sol = None
        inp.update_rates(now)
        if self._core_waiting and inp.states[inp.active].age_s(now) >= CORE_IDLE_FLUSH_S:
            self.flush_input()
        for sev, text in self.vehicle.texts.flush(now):
            self._send_text(sev, text)
        if self.tlog is not None:
            self.tlog.service(now)
        if self.signing is not None:
            self.signing.save()

    # ------------------------------------------------------------------ the loop
    def step(self, timeout_s: Optional[float] = None) -> None:
        """One pass of the loop: wait (at most ``timeout_s``, default: until the next deadline),
        read, push, send what is due.

        IMU sources are not read per datagram: between attitude outputs they are read at the
        times of :meth:`_next_poll` (all datagrams waiting in the kernel at once); from PREPUSH_S
        before an attitude output is due (where the transport stamps arrivals: from
        ARRIVAL_LEAD_S before its sample is expected, :meth:`_attitude_read_at`) the loop wakes
        on every datagram, so the output goes out right after the sample that triggers it,
        carried to that sample (with stamps: the first sample read that arrived at or after
        the due time)."""
        now = time.monotonic()
        sched, inp = self.schedule, self.inputs
        read_at = self._read_at
        listen = sched.attitude_soon(now) if read_at is None else now >= read_at
        t = self._timeout(now) if timeout_s is None else timeout_s
        if not listen:  # wake for the next input poll, or when it is time to listen
            t = min(t, max(self._next_input_poll - now, 0.0),
                    max((sched.listen_at() if read_at is None else read_at) - now, 0.0))
        fresh = False
        gcs_ready = []
        for key, _ in self._wait(self.sel if listen else self.sel_quiet, t):
            kind, i = key.data
            if kind == "src":
                fresh |= self._fed(inp.read_source(i))
            elif kind == "gcs":
                gcs_ready.append(i)
            else:
                fresh |= self._fed(inp.drain_pump())
        for i in gcs_ready:  # the IMU first: a ground station's traffic never delays a sample
            self._read_gcs(i)
        now = time.monotonic()
        polled = not listen and now >= self._next_input_poll
        if polled:
            for i in inp.fd_sources:
                fresh |= self._fed(inp.read_source(i))
        if fresh and read_at is not None:  # (a backlog read before the sample: not the output's)
            arrival, due = inp.states[inp.active].arrival, sched.attitude_due()
            fresh = arrival is None or due is None or arrival >= due
        self._emit_due(now, fresh)
        if listen or polled:  # (after the output: the next poll is before the next window)
            self._next_input_poll = self._next_poll(now)
        # Samples go into the core at each input poll (before the listen window, and when the
        # sample of a block's last epoch edge is due: _next_poll), with each output, and at
        # PUSH_MAX_AGE_S at the latest. The core's own work (the input checks as one block, the
        # edges' filters and phase changes) runs only when a block of edges (one in the warm-up,
        # else GatewaySettings.alignment_update_s of them) waits among them, and then at once:
        # between outputs, so an output finds the block done, and in between an output is a
        # carry (align/carry.py) from the last processed edge (Aligner.solution_now with
        # edges_behind: more waiting, which a late poll can leave, are processed for it).
        if inp.waiting and (polled or now - inp.pending_since >= PUSH_MAX_AGE_S):
            self._push_input()
        al = self.aligner
        if self._core_due():
            self.flush_input()
        if polled and self._core_waiting:
            try:  # the carry's row checks and rotation over the backlog now, off the next output's latency
                al.peek()
            except Exception as e:
                self._core_failed(e)
        if now >= self._next_service:
            self._service(now)

    @staticmethod
    def _wait(sel, timeout_s: Optional[float]) -> list:
        """``sel.select(timeout_s)`` to the microsecond: epoll's timeout is in whole milliseconds,
        rounded up, so a listen window would have to open a millisecond early (more wake-ups,
        ~45 µs of CPU each here); select() on the few descriptors waits the exact time."""
        if timeout_s is None or timeout_s <= 0.0:
            return sel.select(timeout_s)
        fds = sel.get_map()
        try:  # one system call (under User-Mode Linux each is a ptrace round trip)
            ready, _, _ = select.select(list(fds), [], [], timeout_s)
        except (ValueError, OSError):  # (a descriptor beyond select's range: epoll's own wait)
            return sel.select(timeout_s)
        return [(fds[fd], selectors.EVENT_READ) for fd in ready]

    def _next_poll(self, now: float) -> float:
        """When the IMU sockets are read next outside the listen windows: when the next window
        opens (the period's backlog is read and pushed in the wake-up that opens it: one wake-up,
        not a read of its own before it, which measured ~15 % of the loop's CPU at 1 kHz; the
        window then holds what arrives in it), and when the sample of the next epoch edge will
        have arrived (the sensor clock as it ran at the last push), so the edge's work is done
        between outputs; INPUT_POLL_S after now at the latest."""
        nxt = now + INPUT_POLL_S
        sched = self.schedule
        al, k = self.aligner, self._edges_per_update()
        edge_t = al.next_edge_time(k)  # (the edge that completes the next block of k)
        if edge_t is not None and self._sensor_clock is not None:
            sensor_t, mono_t, _ = self._sensor_clock
            edge_poll = mono_t + (edge_t - sensor_t) + EDGE_POLL_MARGIN_S
            # an edge whose work would fall on an attitude output (its sample due in the listen
            # window) moves the attitude's phase by half a period: the edges (10 Hz) and the
            # outputs (a whole multiple of it) then keep apart, and no output waits for an edge's
            # work. Judged on an edge still to come, at most every PHASE_SHIFT_MIN_S (a sensor
            # clock that drifts against ours brings them together again only slowly)
            due = sched.attitude_due()
            if (due is not None and edge_poll > now and now - self._last_shift >= PHASE_SHIFT_MIN_S
                    and sched.listen_at() - EDGE_WORK_S <= edge_poll <= due + EDGE_WORK_S
                    and sched.shift_attitude_phase(k * al.dt_epoch, now)):
                self.phase_shifts += 1
                self._last_shift = now
            if edge_poll > now:  # (a sample already due is read by the rules below: never a busy wait)
                nxt = min(nxt, edge_poll)
        read_at = self._attitude_read_at(now)
        listen_at = sched.listen_at() if read_at is None else read_at
        if listen_at > now:
            nxt = min(nxt, listen_at)
        return nxt

    @property
    def _read_at(self) -> Optional[float]:
        """When the next attitude's listen window opens, as last planned (None: PREPUSH_S
        before its due time)."""
        plan = self._read_plan
        return None if plan is None else plan[1]

    def _attitude_read_at(self, now: float) -> Optional[float]:
        """When the listen window for the next attitude output opens: ARRIVAL_LEAD_S before
        the first sample at or after its due time is expected, on the sensor clock as the
        kernel's receive stamp of the newest sample pushed gives it (the sample interval: the
        source's measured rate); planned once per output. The backlog is then read as that
        sample arrives, and the output goes in the same wake-up. None (the window at PREPUSH_S
        before the due time) without stamps, a rate, or a clock from the last
        ARRIVAL_CLOCK_MAX_AGE_S, and for a backlog over ARRIVAL_BACKLOG_MAX_SAMPLES."""
        due = self.schedule.attitude_due()
        plan = self._read_plan
        if plan is not None and plan[0] == due:
            return plan[1]
        self._read_plan = None
        clock = self._sensor_clock
        if clock is None or not clock[2] or due is None:
            return None
        _, mono_t, _ = clock
        rate = self.inputs.states[self.inputs.active].rate_hz
        if not rate > 0.0 or not now - mono_t <= ARRIVAL_CLOCK_MAX_AGE_S:
            return None
        dt = 1.0 / rate
        n = max(math.ceil((due - mono_t) / dt - 1e-6), 0)  # (samples after the newest pushed one)
        if n > ARRIVAL_BACKLOG_MAX_SAMPLES:
            return None
        read_at = max(mono_t + n * dt - ARRIVAL_LEAD_S, now)
        self._read_plan = (due, read_at)
        return read_at

    def run(self, duration_s: Optional[float] = None) -> None:
        end = None if duration_s is None else time.monotonic() + duration_s
        while not self.stop_requested:
            now = time.monotonic()
            if end is not None and now >= end:
                break
            self.step()

    def addresses(self) -> dict:
        return {"imu": [getattr(s, "address", s.spec) for s in self.inputs.sources],
                "gcs": self.gcs.addresses()}

    def summary(self) -> dict:
        self.flush_input()
        sol = self.aligner.solution()
        return json_safe({
            "solution": sol.to_dict(),
            "sources": [{"spec": s.spec, **s.counters(), "read_errors": st.read_errors}
                        for s, st in zip(self.inputs.sources, self.inputs.states)],
            "gcs": self.gcs.summary(),
            "vehicle": {**self.vehicle.counters, **self.param_counters},
            "statustext": {"sent": self.vehicle.texts.sent, "suppressed": self.vehicle.texts.suppressed},
            "signing": None if self.signing is None else self.signing.status(),
            "tlog": None if self.tlog is None else self.tlog.status(),
            "frames_out": self.packer.packed,
            "core_errors": self.core_errors,
            "attitude_phase_shifts": self.phase_shifts,
            "attitude_latency": self.latency_summary(),
        })

    def latency_summary(self) -> dict:
        """The gateway's own attitude latency over the last LATENCY_KEPT outputs that carried a
        stamped sample (the newest sample's kernel arrival to the attitude's send; none without
        arrival stamps: TCP, serial, CAN), and how many outputs in all were read with one
        wake-up (the arrival plan, :meth:`_attitude_read_at`)."""
        lat = sorted(self.attitude_latency_s)
        q = (lambda f: 1e3 * lat[min(int(f * len(lat)), len(lat) - 1)]) if lat else (lambda f: None)  # noqa: E731
        return {"outputs": len(lat), "p50_ms": q(0.5), "p99_ms": q(0.99), "max_ms": q(1.0),
                "one_wake_outputs": self.attitude_latency_planned}

    def write_ready(self, path) -> None:
        """The endpoints actually bound (port 0 resolved), for scripts and tests."""
        p = Path(path)
        tmp = p.with_suffix(p.suffix + ".tmp")
        tmp.write_text(json.dumps({"pid": os.getpid(), **self.addresses()}))
        os.replace(tmp, p)

    def close(self) -> None:
        self.inputs.close()
        self.gcs.close()
        if self.tlog is not None:
            self.tlog.close()
        if self.signing is not None:
            self.signing.save(force=True)
        self.sel.close()
        self.sel_quiet.close()

