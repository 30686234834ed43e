"""Fault injection for the simulated IMU endpoints (one model for MAVLink and CAN).

Sample-level faults act on the IMU samples before they are encoded (NaN fields, a pause in
the stream, repeated or backward time stamps); frame-level faults act on encoded frames
(drop, duplicate, reorder with the next frame, corrupt one bit). Every injected fault is
counted, so tests can check that the receiver reports exactly what was injected.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..align.config import SettingsMixin


@dataclass
class FaultSpec(SettingsMixin):
    drop: float = 0.0  # probability per frame
    duplicate: float = 0.0
    reorder: float = 0.0  # probability a frame is swapped with the one after it
    corrupt: float = 0.0  # probability a frame gets one bit flipped
    nan: float = 0.0  # probability a sample gets a NaN field
    time_repeat: float = 0.0  # probability a sample repeats the previous time stamp
    time_backward: float = 0.0  # probability a sample's stamp steps back
    pause_at_s: Optional[float] = None  # sensor time at which the stream pauses...
    pause_s: float = 0.0  # ...for this long (samples in the pause are not sent)
    seed: int = 0

    @property
    def any(self) -> bool:
        return bool(
            self.drop or self.duplicate or self.reorder or self.corrupt or self.nan
            or self.time_repeat or self.time_backward or (self.pause_at_s is not None and self.pause_s > 0)
        )


@dataclass
class FaultCounters:
    frames_in: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    corrupted: int = 0
    samples_in: int = 0
    nan_samples: int = 0
    paused_samples: int = 0
    time_repeats: int = 0
    time_backwards: int = 0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class FaultInjector:
    def __init__(self, spec: Optional[FaultSpec] = None):
        self.spec = spec or FaultSpec()
        self.counters = FaultCounters()
        self._rng = np.random.default_rng([self.spec.seed, 4242])
        self._held: Optional[bytes] = None

    def samples(self, t, gyro, accel):
        """Apply sample-level faults; returns (t, gyro, accel) of the samples to send."""
        s = self.spec
        t = np.array(t, dtype=float)
        gyro = np.array(gyro, dtype=float)
        accel = np.array(accel, dtype=float)
        n = t.size
        self.counters.samples_in += n
        keep = np.ones(n, dtype=bool)
        if s.pause_at_s is not None and s.pause_s > 0:
            paused = (t >= s.pause_at_s) & (t < s.pause_at_s + s.pause_s)
            keep &= ~paused
            self.counters.paused_samples += int(paused.sum())
        if s.nan > 0:
            hit = (self._rng.random(n) < s.nan) & keep
            col = self._rng.integers(0, 6, n)
            for i in np.flatnonzero(hit):
                (gyro if col[i] < 3 else accel)[i, col[i] % 3] = np.nan
            self.counters.nan_samples += int(hit.sum())
        if s.time_repeat > 0 or s.time_backward > 0:
            u = self._rng.random(n)
            rep = (u < s.time_repeat) & keep
            back = (~rep) & (u < s.time_repeat + s.time_backward) & keep
            rep[0] = back[0] = False
            t[rep] = t[np.flatnonzero(rep) - 1]
            t[back] = t[np.flatnonzero(back) - 1] - 0.5 * np.diff(t[:2]).item() if n > 1 else t[back]
            self.counters.time_repeats += int(rep.sum())
            self.counters.time_backwards += int(back.sum())
        return t[keep], gyro[keep], accel[keep]

    def frames(self, frames):
        """Apply frame-level faults to a list of encoded frames (bytes); returns what to send."""
        s = self.spec
        out = []
        for fr in frames:
            self.counters.frames_in += 1
            if s.drop and self._rng.random() < s.drop:
                self.counters.dropped += 1
                continue
            if s.corrupt and self._rng.random() < s.corrupt and len(fr):
                b = bytearray(fr)
                bit = int(self._rng.integers(0, len(b) * 8))
                b[bit // 8] ^= 1 << (bit % 8)
                fr = bytes(b)
                self.counters.corrupted += 1
            copies = [fr]
            if s.duplicate and self._rng.random() < s.duplicate:
                copies.append(fr)
                self.counters.duplicated += 1
            for c in copies:
                if self._held is not None:
                    out.extend([c, self._held])  # the held frame goes out after its successor
                    self._held = None
                elif s.reorder and self._rng.random() < s.reorder:
                    self._held = c
                    self.counters.reordered += 1
                else:
                    out.append(c)
        return out

    def flush(self):
        """Frames still held back for reordering."""
        out = [] if self._held is None else [self._held]
        self._held = None
        return out
