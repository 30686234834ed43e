"""The gateway's IMU side: the sources, what each one is doing, which one is active, the rule
for a source that goes quiet (lost IMU, failover), and the buffer of samples that waits for
the next push into the core. No MAVLink here and no core: the loop (:mod:`.loop`) decides what
a lost IMU or a switch means for the alignment and the ground stations.
"""

from __future__ import annotations

import collections
import math
import os
import queue
import selectors
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from .imu_source import COUNTER_NAMES, EVENT_SEVERITY, open_source

PUSH_MAX_SAMPLES = 256  # the buffer is pushed into the core at this size at the latest
RECENT_S = 2.0  # a standby source keeps this much of its samples, for a seamless failover


@dataclass
class SourceState:
    spec: str
    last: Optional[float] = None  # monotonic time of the last batch
    # the kernel's receive time of the newest sample read (a transport that stamps arrivals:
    # ImuSource.sample_arrival_mono), None for the others
    arrival: Optional[float] = None
    samples: int = 0
    window: int = 0
    rate_hz: float = 0.0
    lost: bool = False
    read_errors: int = 0  # reads that raised (a bug of ours, never expected): counted, said, survived
    recent: collections.deque = field(default_factory=collections.deque)  # (mono, batch) while standby

    def age_s(self, now: float) -> float:
        return math.inf if self.last is None else now - self.last


class SourcePump(threading.Thread):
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


class Inputs:
    """The IMU sources of one gateway. ``report(severity, text, limit)`` says what happens.

    A source with a descriptor joins ``selector`` (key data ``("src", i)``); one without is read
    by a :class:`SourcePump` thread, whose wake-up pipe joins every selector in ``selectors_all``
    (key data ``("pump", -1)``)."""

    def __init__(self, specs, config, attach_args, selector, selectors_all, report: Callable, timeout_s: Callable):
        self.report = report
        self._timeout_s = timeout_s  # the IMU timeout in force (a parameter may change it)
        self.sources, self.states, self.pumps = [], [], []
        self.fd_sources: list = []
        self._queue: queue.Queue = queue.Queue()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        for sel in selectors_all:
            sel.register(self._wake_r, selectors.EVENT_READ, ("pump", -1))
        for i, spec in enumerate(specs):
            src = open_source(spec, config)
            src.attach(*attach_args)
            self.sources.append(src)
            self.states.append(SourceState(spec))
            fd = src.fileno()
            if isinstance(fd, int) and fd >= 0:
                selector.register(fd, selectors.EVENT_READ, ("src", i))
                self.fd_sources.append(i)
            else:
                self.pumps.append(SourcePump(i, src, self._queue, self._wake_w))
        if not self.sources:
            raise ValueError("the gateway needs at least one IMU source (--imu)")
        self._pumped = {p.idx for p in self.pumps}
        self.active = 0
        self.catchup = False  # after a seamless failover: skip what the old source already gave
        self.last_gyro = None
        self.last_pushed_t = -math.inf
        self.ever_had_samples = False
        # samples wait here until an output needs them (or a maximum age): one push per output
        # instead of one per datagram keeps the per-call cost of the core off the kHz path
        self.pending: list = []
        self.pending_n = 0
        self.pending_since = 0.0  # monotonic time the oldest waiting sample arrived
        self._buffered: dict = {}  # source -> samples it holds for us (ImuSource.poll)
        self._reported_decode: dict = {}
        self._next_rate = time.monotonic() + 1.0

    def start(self) -> None:
        for p in self.pumps:
            p.start()

    # ------------------------------------------------------------------ reading
    def read_source(self, i: int) -> bool:
        """Read source ``i`` now; True when samples of the active source arrived. A source
        that buffers (:meth:`ImuSource.poll`) keeps its samples until :meth:`take` (or a full
        PUSH_MAX_SAMPLES) collects them: a datagram costs a read and a decode, not a batch."""
        src = self.sources[i]
        try:
            n = src.poll()
            self._source_events(i, src)
            if n < 0:
                batches = src.read(0.0)
                return self.on_batches(i, batches) if batches else False
        except Exception as e:  # input must never stop the gateway (what the read had not decoded is lost: a gap)
            self.states[i].read_errors += 1
            self.report("ERROR", f"IMU {i}: internal error reading input: {type(e).__name__}: {e}", True)
            return False
        prev, self._buffered[i] = self._buffered.get(i, 0), n
        if n <= prev:
            return False
        now = time.monotonic()
        st = self.states[i]
        if st.lost:
            st.lost = False
            self.report("NOTICE", f"IMU {i} back after {now - st.last:.1f} s", False)
        st.last, st.arrival = now, src.sample_arrival_mono
        if i == self.active and not self.pending and not prev:
            self.pending_since = now
        if n >= PUSH_MAX_SAMPLES or i != self.active:
            self._collect(i)  # (a standby source's samples go to its recent buffer now)
        return i == self.active

    def _collect(self, i: int) -> None:
        """The samples source ``i`` buffered, as batches, into the pending buffer or, for a
        standby source, its recent samples."""
        src = self.sources[i]
        batches = src.take_polled()
        if batches:
            self.on_batches(i, batches, src.sample_arrival_mono)  # (pending_since stays the arrival time, see feed_active)
        self._buffered[i] = 0

    def drain_pump(self) -> bool:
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
            got |= self.on_batches(i, batches)

    def _source_events(self, i: int, src) -> None:
        for ev in src.drain_events():
            self.report(EVENT_SEVERITY[ev.kind], f"IMU {i}: {ev.message}", False)

    def on_batches(self, i: int, batches, arrival: Optional[float] = None) -> bool:
        """Batches of source ``i`` received now (``arrival``: the kernel's receive time of the
        newest, where the transport stamps it); True when they are the active source's."""
        now = time.monotonic()
        st = self.states[i]
        n = sum(map(len, batches))
        if st.lost:
            st.lost = False
            self.report("NOTICE", f"IMU {i} back after {now - st.last:.1f} s", False)
        st.last, st.arrival = now, arrival
        st.samples += n
        st.window += n
        if i != self.active:
            st.recent.extend((now, b) for b in batches)
            while st.recent and now - st.recent[0][0] > RECENT_S:
                st.recent.popleft()
            return False
        self.feed_active(batches)
        return True

    def feed_active(self, batches) -> None:
        for b in batches:
            if self.catchup:
                keep = b.t > self.last_pushed_t
                if not keep.any():
                    continue
                self.catchup = False
                b = type(b)(b.t[keep], b.gyro[keep], b.accel[keep])
            n = len(b)
            if not n:
                continue
            if not self.pending and not self._buffered.get(self.active, 0):
                self.pending_since = time.monotonic()
            self.pending.append(b)
            self.pending_n += n
            g = b.gyro[-1].tolist()  # (plain floats: numpy's per-call cost, paid cold ~100 times a second)
            if all(map(math.isfinite, g)):
                self.last_gyro = g
            t_last = float(b.t[-1])
            if math.isfinite(t_last):
                self.last_pushed_t = t_last  # follows the source's clock, also across a clock reset
        self.ever_had_samples = True

    @property
    def waiting(self) -> bool:
        """Samples of the active source wait for the core (in the buffer or in the source)."""
        return bool(self.pending) or self._buffered.get(self.active, 0) > 0

    def full(self) -> bool:
        return self.pending_n + self._buffered.get(self.active, 0) >= PUSH_MAX_SAMPLES

    def take(self):
        """The samples waiting for the core, as one batch (None if there are none)."""
        for i, n in list(self._buffered.items()):
            if n:
                self._collect(i)
        if not self.pending:
            return None
        batches, self.pending, self.pending_n = self.pending, [], 0
        if len(batches) == 1:
            return batches[0]
        return type(batches[0])(np.concatenate([x.t for x in batches]), np.concatenate([x.gyro for x in batches]),
                                np.concatenate([x.accel for x in batches]))

    # ------------------------------------------------------------------ state
    def fresh(self, now: Optional[float] = None) -> bool:
        now = time.monotonic() if now is None else now
        return self.states[self.active].age_s(now) <= self._timeout_s()

    def active_counters(self) -> dict:
        return self.sources[self.active].counters()

    def totals(self) -> dict:
        """Input errors summed over the sources (SYS_STATUS)."""
        t = {"link_errors": 0, "decode_errors": 0, "signing_rejected": 0, "foreign_imu": 0}
        for src in self.sources:
            c = src.input_counters()
            dec = c["crc_errors"] + c["truncated"]
            t["decode_errors"] += dec
            t["link_errors"] += dec + c["unknown_ids"] + c["mavlink1"] + c["signing_rejected"]
            t["signing_rejected"] += c["signing_rejected"]
            t["foreign_imu"] += c["foreign_imu"]
        return t

    # ------------------------------------------------------------------ housekeeping
    def service(self, now: float) -> None:
        """The sources' own housekeeping (those a pump thread does not read), and what it found
        (kernel drops, reconnects) said now, not at the next read."""
        for i, src in enumerate(self.sources):
            if i not in self._pumped:
                src.service(now)
                self._source_events(i, src)

    def check_lost(self, now: float) -> bool:
        """The lost-IMU rule; True when the active source has just been declared lost."""
        timeout = self._timeout_s()
        st = self.states[self.active]
        lost_now = False
        if st.last is not None and not st.lost and st.age_s(now) > timeout:
            st.lost = lost_now = True
            self.report("CRITICAL", f"IMU {self.active} lost: no samples for {st.age_s(now):.1f} s", False)
        for j, other in enumerate(self.states):  # standby sources going quiet
            if j != self.active and other.last is not None and not other.lost and other.age_s(now) > timeout:
                other.lost = True
        return lost_now

    def update_rates(self, now: float) -> None:
        """Once a second: the sources' sample rates, and their new input errors reported."""
        if now >= self._next_rate:
            dt = now - (self._next_rate - 1.0)
            for s in self.states:
                s.rate_hz, s.window = s.window / dt, 0
            self._next_rate = now + 1.0
            self._report_decode_errors()

    def failover_candidate(self, now: float) -> Optional[int]:
        """While the active source is lost: the next one that delivers, if any."""
        if not self.states[self.active].lost:
            return None
        for k in range(1, len(self.sources)):
            j = (self.active + k) % len(self.sources)
            if self.states[j].age_s(now) <= self._timeout_s():
                return j
        return None

    def switch_to(self, j: int, seamless: bool) -> int:
        """Make source ``j`` active; seamless: its recent samples continue the stream. Returns
        the source that was active."""
        old, self.active = self.active, j
        st = self.states[j]
        if seamless:
            self.catchup = True
            self.feed_active([b for _, b in st.recent])
        st.recent.clear()
        return old

    def _report_decode_errors(self) -> None:
        for i, src in enumerate(self.sources):
            c = src.input_counters()
            prev = self._reported_decode.get(i, {})
            d = {k: c[k] - prev.get(k, 0) for k in COUNTER_NAMES}
            self._reported_decode[i] = c
            parts = [f"{v} {k.replace('_', ' ')}" for k, v in d.items() if v > 0 and k != "foreign_imu"]
            if parts:
                self.report("WARNING", f"IMU {i} input: " + ", ".join(parts))

    def close(self) -> None:
        for p in self.pumps:
            p.stop.set()
        for p in self.pumps:
            p.join(timeout=1.0)
        for s in self.sources:
            s.close()
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass
