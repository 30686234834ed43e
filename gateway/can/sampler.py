"""Increment samples -> the core's timed rate samples (time assignment and the batch), shared by
every CAN decoder (ours, DroneCAN's)."""

from __future__ import annotations

from typing import Optional

import numpy as np

from ...align.imu_batch import ImuBatch


class IncrementSampler:
    """Turns increment samples (count, sensor end time, dtheta, dv) into the core's rate
    samples: mean rate and force over the interval, stamped at its middle.

    The interval T is measured, not configured: from the first two samples, then over the
    longest consistent baseline (sensor time / sample count since an anchor), so the stamps'
    1 us resolution does not become a scale-factor error. A sample whose time disagrees with
    the count by more than a quarter interval (a repeated or stepped-back stamp) keeps the
    measured T for its rates and its own stamp for its time, so the core sees, counts and drops
    the bad stamp exactly as from any other transport; three disagreeing samples in a row that
    agree among themselves mean the sensor's clock or rate really changed: re-anchor.
    """

    def __init__(self, interval_s: Optional[float] = None):
        self.nominal = interval_s if interval_s and interval_s > 0 else None
        self._fixed = self.nominal is not None
        self._anchor = None  # (count, t_end_us)
        self._last = None  # (count, t_end_us) of the previous sample
        self._bad = []  # recent disagreeing samples (count, t_end_us)
        self._held = []  # samples waiting for the first interval estimate
        self.t, self.rows = [], []
        self.interval_changes = 0

    def reset(self):
        """Continuity lost (counter resync, bus reopened): re-anchor on the next sample."""
        self._anchor = None
        self._last = None
        self._bad = []

    def push(self, count, t_us, incr):
        """incr: 6 floats (dtheta rad, dv m/s), NaN where unusable."""
        if self.nominal is None:
            self._held.append((count, t_us, incr))
            if len(self._held) >= 2:
                (c0, t0, _), (c1, t1, _) = self._held[-2], self._held[-1]
                if c1 > c0 and t1 > t0:
                    self.nominal = (t1 - t0) * 1e-6 / (c1 - c0)
                    self._anchor = (c0, t0)
                    held, self._held = self._held, []
                    for c, tt, inc in held:
                        self._emit(c, tt, inc)
                    self._last = (c1, t1)
                else:
                    self._held = self._held[-1:]
            return
        if self._anchor is None:
            self._anchor = (count, t_us)
        else:
            ca, ta = self._anchor
            pred = ta + (count - ca) * self.nominal * 1e6
            if abs(t_us - pred) <= 0.25 * self.nominal * 1e6:
                self._bad = []
                if not self._fixed and count - ca >= 1:
                    self.nominal = (t_us - ta) * 1e-6 / (count - ca)
            else:
                self._bad.append((count, t_us))
                if len(self._bad) >= 3:
                    (c0, t0), (c1, t1), (c2, t2) = self._bad[-3:]
                    d1, d2 = (t1 - t0) / max(c1 - c0, 1), (t2 - t1) / max(c2 - c1, 1)
                    if d1 > 0 and d2 > 0 and abs(d1 - d2) <= 0.25 * max(d1, d2):
                        # a real change of rate or clock: adopt it
                        if not self._fixed:
                            self.nominal = (t2 - t1) * 1e-6 / max(c2 - c1, 1)
                        self._anchor = (c1, t1)
                        self.interval_changes += 1
                        self._bad = []
        self._last = (count, t_us)
        self._emit(count, t_us, incr)

    def flush_held(self, default_interval_s: Optional[float] = None):
        """A run that ended before two samples arrived: emit with a default interval, if any."""
        if self._held and default_interval_s:
            self.nominal = default_interval_s
            held, self._held = self._held, []
            for c, tt, inc in held:
                self._emit(c, tt, inc)
        else:
            self._held = []

    def _emit(self, count, t_us, incr):
        T = self.nominal
        self.t.append(t_us * 1e-6 - 0.5 * T)
        self.rows.append([v / T for v in incr])

    def push_interval(self, t_us, interval_s, incr):
        """A sample that states its own integration interval (DroneCAN RawIMU)."""
        self.t.append(t_us * 1e-6 - 0.5 * interval_s)
        self.rows.append([v / interval_s for v in incr])

    def push_point(self, t_us, rates):
        """A point sample (rate and force at t), for sensors that send no increments."""
        self.t.append(t_us * 1e-6)
        self.rows.append(list(rates))

    def take(self) -> Optional[ImuBatch]:
        if not self.t:
            return None
        rows = np.array(self.rows, dtype=float)
        b = ImuBatch(np.array(self.t), rows[:, :3], rows[:, 3:])
        self.t, self.rows = [], []
        return b
