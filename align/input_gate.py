"""The aligner's input gate: every rule a hostile stream meets before its samples reach the
alignment, each outcome counted and reported (see :mod:`aligner` for the rules).

The gate owns the stream's state (last stamp and row, the run of backward stamps, the nominal
interval, recent motion) and talks to the aligner through three callables: ``event(t, kind,
message)``, ``restart(reason)`` (which resets the gate through :meth:`InputGate.reset`) and
``sink(t, gyro, accel)``, which takes the accepted samples in order.
"""

from __future__ import annotations

import math
from typing import Callable, Optional

import numpy as np


class InputGate:
    #: intervals per window over which the nominal rate is re-judged
    RATE_WINDOW = 200

    def __init__(self, config, counters: dict, event: Callable, restart: Callable, sink: Callable, g: float):
        self.counters = counters
        self.event = event
        self.restart = restart
        self.sink = sink
        self.reset(config, g)

    @property
    def nominal_dt_s(self) -> Optional[float]:
        """The IMU's nominal sample interval [s] as judged so far (None before it is known)."""
        return self._nominal_dt

    def reset(self, config, g: float):
        """A new alignment: forget the stream (the counters are kept)."""
        self.config = config
        self.g = g
        self.last_t: Optional[float] = None
        self._last_row: Optional[np.ndarray] = None
        self._back_run = 0
        self._nominal_dt: Optional[float] = None
        self._dt_window: list = []
        self.motion_recent = False

    def accept(self, t, g, a):
        if t.size == 1 and self._one(t, g, a):
            return
        if self._clean_block(t, g, a):
            return
        cfg = self.config
        finite = np.isfinite(t) & np.isfinite(g).all(axis=1) & np.isfinite(a).all(axis=1)
        n_nf = int((~finite).sum())
        if n_nf:
            self.counters["nonfinite"] += n_nf
            self.event(t[finite][0] if finite.any() else (self.last_t or float("nan")), "fault",
                        f"{n_nf} sample(s) with NaN/inf dropped")
        with np.errstate(invalid="ignore"):
            plaus = (np.abs(g).max(axis=1) <= cfg.max_rate_rad_s) & (
                np.linalg.norm(a, axis=1) <= cfg.max_specific_force_mps2
            )
        bad = finite & ~plaus
        if bad.any():
            self.counters["implausible"] += int(bad.sum())
            self.event(t[bad][0], "fault", f"{int(bad.sum())} sample(s) beyond sensor full scale dropped")
        ok = finite & plaus
        t, g, a = t[ok], g[ok], a[ok]
        while t.size:
            t, g, a = self._ordered(t, g, a)

    def _ordered(self, t, g, a):
        """Time checks on finite rows. Consumes the rows up to a clock reset (if any) and
        returns the rows that must be replayed on the new clock."""
        cfg = self.config
        last = -np.inf if self.last_t is None else self.last_t
        # accepted stamps increase, so the running max over all rows is the last accepted one
        prev_max = np.maximum.accumulate(np.concatenate([[last], t[:-1]]))
        fwd = t > prev_max
        back = t < prev_max
        idx = np.arange(t.size)
        last_other = np.maximum.accumulate(np.where(~back, idx, -1))
        run = np.where(back, idx - last_other + np.where(last_other < 0, self._back_run, 0), 0)
        hit = np.flatnonzero(run >= cfg.time_reset_samples)
        if hit.size:
            s = max(int(hit[0]) - cfg.time_reset_samples + 1, 0)
            self._ingest(t[:s], g[:s], a[:s], fwd[:s], prev_max[:s])
            self.counters["time_resets"] += 1
            self._back_run = 0
            self.restart("sensor clock went backwards: the source restarted")
            return t[s:], g[s:], a[s:]
        self._ingest(t, g, a, fwd, prev_max)
        self._back_run = int(run[-1])
        return t[:0], g[:0], a[:0]

    def _ingest(self, t, g, a, fwd, prev_max):
        if t.size == 0:
            return
        cfg = self.config
        rep = t == prev_max
        back = t < prev_max
        if rep.any():
            prev_rows = np.vstack([self._last_row[None, :] if self._last_row is not None else np.full((1, 6), np.nan),
                                   np.hstack([g, a])[:-1]])
            same = np.all(np.hstack([g, a]) == prev_rows, axis=1) & rep
            self.counters["duplicates"] += int(same.sum())
            self.counters["time_repeats"] += int((rep & ~same).sum())
            self.event(t[rep][0], "fault", f"{int(rep.sum())} sample(s) with a repeated time stamp dropped")
        if back.any():
            self.counters["time_backwards"] += int(back.sum())
            self.event(t[back][0], "fault", f"{int(back.sum())} sample(s) with a backward time stamp dropped")
        t, g, a = t[fwd], g[fwd], a[fwd]
        if t.size == 0:
            return
        # gaps: split at drop-outs longer than max_gap_s
        prev = np.concatenate([[self.last_t if self.last_t is not None else t[0]], t[:-1]])
        dts = t - prev
        if self.last_t is None:
            dts[0] = 0.0
        big = np.flatnonzero(dts > cfg.max_gap_s)
        start = 0
        for i in list(big) + [t.size]:
            if i > start:
                self._checked(t[start:i], g[start:i], a[start:i], dts[start:i])
            if i < t.size:
                self.counters["gap_restarts"] += 1
                self.restart(f"input gap of {dts[i]:.3f} s (> max_gap_s {cfg.max_gap_s} s)")
                dts[i] = 0.0
            start = i

    def _count_bridged(self, piece, nom, sign=1):
        b = piece > 1.5 * nom
        nb = int(b.sum())
        miss = int(np.sum(np.round(piece[b] / nom) - 1)) if nb else 0
        self.counters["gaps_bridged"] += sign * nb
        self.counters["samples_missing"] += sign * miss
        return nb, miss

    def _account_intervals(self, pos, t):
        i = 0
        while i < pos.size:
            if self._nominal_dt is None:
                piece = pos[i : i + 10 - len(self._dt_window)]
                i += piece.size
                self._dt_window.extend(piece.tolist())
                if len(self._dt_window) >= 10:
                    first = np.asarray(self._dt_window)
                    self._nominal_dt = float(np.median(first))
                    self._dt_window = []
                    self._count_bridged(first, self._nominal_dt)
                continue
            nom = self._nominal_dt
            piece = pos[i : i + self.RATE_WINDOW - len(self._dt_window)]
            i += piece.size
            self._count_bridged(piece, nom)
            self._dt_window.extend(piece.tolist())
            if len(self._dt_window) >= self.RATE_WINDOW:
                self._close_rate_window(float(t[-1]))

    def _close_rate_window(self, t_last):
        nom = self._nominal_dt
        win = np.asarray(self._dt_window)
        self._dt_window = []
        med = float(np.median(win))
        if abs(med - nom) > 0.2 * nom:
            # the window was judged against the old rate: judge it again
            self._count_bridged(win, nom, sign=-1)
            self._count_bridged(win, med)
            self.counters["rate_changes"] += 1
            self.event(t_last, "info", f"IMU rate changed from {1 / nom:.1f} Hz to {1 / med:.1f} Hz")
            self._nominal_dt = med

    def _one(self, t, g, a) -> bool:
        """The common case of one good sample after good ones, with plain floats (the arrays
        path costs ~0.3 ms per call). Returns False, touching nothing, for anything unusual;
        the general path then handles it with the same rules."""
        if self.last_t is None or self._nominal_dt is None or self._back_run:
            return False
        cfg = self.config
        tt = float(t[0])
        gx, gy, gz = g[0].tolist()
        ax, ay, az = a[0].tolist()
        dt = tt - self.last_t
        if not (0.0 < dt <= 1.5 * self._nominal_dt and dt <= cfg.max_gap_s):
            return False  # also False for NaN stamps
        mg = max(abs(gx), abs(gy), abs(gz))
        fa = math.sqrt(ax * ax + ay * ay + az * az)
        if not (mg <= cfg.max_rate_rad_s and fa <= cfg.max_specific_force_mps2):
            return False  # also False for NaN values
        self.counters["samples_accepted"] += 1
        self._dt_window.append(dt)
        if len(self._dt_window) >= self.RATE_WINDOW:
            self._close_rate_window(tt)
        motion = mg > cfg.motion_rate_rad_s or abs(fa - self.g) > cfg.motion_accel_dev_mps2
        if motion:
            self.counters["motion_samples"] += 1
            if not self.motion_recent:
                self.event(tt, "fault", "motion beyond a swaying pad: alignment accuracy at risk")
        self.motion_recent = motion
        self.last_t = tt
        self._last_row = np.array([gx, gy, gz, ax, ay, az])
        self.sink(t, g, a)
        return True

    def _clean_block(self, t, g, a) -> bool:
        """The common case of a block of good samples after good ones (a gateway's every
        edge): all finite and within full scale, stamps strictly increasing from the last one
        with no gap beyond max_gap_s. The general path would count nothing, drop nothing and
        split nothing for it and hand it whole to :meth:`_checked`; this goes there with a
        few whole-block tests instead of its per-rule reductions. Returns False, touching
        nothing, for anything unusual (the general path then applies the same rules)."""
        if self.last_t is None or self._back_run:
            return False
        cfg = self.config
        # (a NaN or inf anywhere fails one of these comparisons: no isfinite pass is needed)
        tt = np.concatenate(([self.last_t], t))
        dts = tt[1:] - tt[:-1]
        if not (dts.min() > 0.0 and dts.max() <= cfg.max_gap_s):
            return False
        rate, force = np.abs(g).max(axis=1), np.linalg.norm(a, axis=1)
        if not (rate.max() <= cfg.max_rate_rad_s and force.max() <= cfg.max_specific_force_mps2):
            return False
        self._checked(t, g, a, dts, rate, force)
        return True

    def _checked(self, t, g, a, dts, rate=None, force=None):
        """Ordered, gap-checked samples: count, flag motion, and pass them on. ``rate``,
        ``force``: each row's largest |rate| and |specific force|, when the caller has them."""
        cfg = self.config
        n = t.size
        self.counters["samples_accepted"] += n
        # nominal interval, bridged drop-outs, rate changes (window by window, so the counts
        # do not depend on how the stream was cut into pushes)
        pos = dts[dts > 0]
        if pos.size:
            self._account_intervals(pos, t)
        with np.errstate(invalid="ignore"):
            rate = np.abs(g).max(axis=1) if rate is None else rate
            force = np.linalg.norm(a, axis=1) if force is None else force
            motion = (rate > cfg.motion_rate_rad_s) | (np.abs(force - self.g) > cfg.motion_accel_dev_mps2)
        if motion.any():
            self.counters["motion_samples"] += int(motion.sum())
            if not self.motion_recent:
                self.event(t[motion][0], "fault", "motion beyond a swaying pad: alignment accuracy at risk")
        self.motion_recent = bool(motion[-1]) if n else self.motion_recent
        self.last_t = float(t[-1])
        self._last_row = np.concatenate([g[-1], a[-1]])
        self.sink(t, g, a)

