"""The streaming aligner: one code path for a gateway feeding a few samples at a time and for
a whole log pushed at once (batch is one big push).

Pipeline (paper Fig. 4, with the choices measured in tools/experiments):

    samples --checks--> epoch increments (strapdown.py; lever arm, eq. (9), exactly integrated)
            --> C_b^ib0 from the gyros; dv projected into i_b0
            --> Kaiser FIR in i_b0 (fir.py; its group delay D is undone by re-indexing)
            --> i_b0 velocity locus --> coarse C_ib0^i (coarse.py, eq. (1)-(7))
            --> 10-state Kalman filter on the delayed stream (kalman.py, eq. (15)-(24)),
                misalignment fed back into C_ib0^i, gyro drift estimated
            --> attitude now = C_i^n(t) C_ib0^i C_b^ib0(t), corrected for the drift
                accumulated over the last D seconds; after alignment it is propagated from
                the gyros with the estimated drift removed.

Why it works on a delayed stream without a second attitude history: the alignment unknown,
C_ib0^i, is a constant. The filter refines it from data D seconds old, and the current
attitude needs only today's C_b^ib0(t).

Input rules (every outcome counted in ``counters`` and reported as an event):

* rows with NaN/inf, or beyond a sensor's full scale, are dropped;
* a repeated stamp is dropped (a duplicate if its values repeat too); a stamp behind the last
  one is dropped, unless ``time_reset_samples`` of them in a row say the source's clock was
  reset, which restarts the alignment on the new clock;
* a gap up to ``max_gap_s`` is bridged (rates and forces vary linearly across it); a longer
  gap restarts the alignment, because the rotation during the gap is unknown and an inertial
  attitude cannot be carried across it. The same rule holds after alignment.
"""

from __future__ import annotations

import collections
import math
from typing import Optional

import numpy as np

from . import coarse
from .config import AlignConfig
from .rotations import quat_from_rotvec, quat_to_dcm
from .imu_batch import ImuBatch, _FastBatch
from .solution import PHASES, Event, Solution
from .stages import DPH, MIN_COARSE_DATA_S, UG, FineStage, Ib0Stage, _propagate, _qmul
from .strapdown import epoch_increments, rotation_since

__all__ = ["Aligner", "ImuBatch", "Event", "Solution", "align_arrays", "PHASES", "COUNTER_NAMES"]

COUNTER_NAMES = (
    "samples_in",
    "samples_accepted",
    "nonfinite",
    "implausible",
    "time_repeats",
    "duplicates",
    "time_backwards",
    "time_resets",
    "gaps_bridged",
    "samples_missing",
    "gap_restarts",
    "rate_changes",
    "motion_samples",
    "restarts",
    "epochs",
)


class Aligner:
    """Streaming swaying-base alignment. ``push`` samples, read ``solution()`` at any time."""

    def __init__(self, config: Optional[AlignConfig] = None):
        self.config = config or AlignConfig()
        self.config.validate()
        self._counters = {n: 0 for n in COUNTER_NAMES}
        self._inbox: list = []  # small pushes wait here and are checked as one block
        self._inbox_n = 0
        self.events: collections.deque = collections.deque(maxlen=256)
        self._new_events: list = []
        self._start()

    # ------------------------------------------------------------------ state
    def _start(self):
        cfg = self.config
        self.dt_epoch = 1.0 / cfg.epoch_hz
        self._phase = "waiting"
        self.t0: Optional[float] = None
        self._last_t: Optional[float] = None
        self._last_row: Optional[np.ndarray] = None
        self._back_run = 0
        self._nominal_dt: Optional[float] = None
        self._dt_window: list = []
        self._pend_t = np.zeros(0)
        self._pend_g = np.zeros((0, 3))
        self._pend_a = np.zeros((0, 3))
        self.ib0 = Ib0Stage(cfg, self.dt_epoch)
        self.fine: Optional[FineStage] = None
        self.k_coarse = int(round(cfg.coarse_duration_s * cfg.epoch_hz))
        # real edge at which the loci first hold MIN_COARSE_DATA_S of data
        self.k_warm = int(round(MIN_COARSE_DATA_S * cfg.epoch_hz)) + (
            self.ib0.warmup_epochs + self.ib0.delay if self.ib0.coarse_filtered else 0
        )
        self.k_aligned = int(round(cfg.alignment_duration_s * cfg.epoch_hz))
        self.coarse_c_b_n = None
        self.coarse_time = float("nan")
        self._nav = None  # (c_ib0_i, q) after alignment with drift compensation
        self._nav_drift = np.zeros(3)
        self._final = None  # frozen estimates at alignment
        self._hist_dtheta: list = []
        self._hist_dv: list = []
        self._hist_n = 0
        self._motion_recent = False

    #: pushes smaller than this wait in an inbox and are processed together (results are the
    #: same as pushing them one by one: every step is order-preserving and chunk-invariant)
    INBOX_SAMPLES = 128

    @property
    def phase(self) -> str:
        self._flush()
        return self._phase

    @property
    def counters(self) -> dict:
        """Cumulative input and processing counters (the live dict)."""
        self._flush()
        return self._counters

    def flush(self):
        """Process the samples waiting in the inbox now (readers do it anyway; a gateway calls
        this ahead of a latency-critical output so that only the newest sample is left)."""
        self._flush()

    def _flush(self):
        if not self._inbox:
            return
        box, self._inbox, self._inbox_n = self._inbox, [], 0
        if len(box) == 1:
            t, g, a = box[0]
        else:
            t = np.concatenate([b[0] for b in box])
            g = np.concatenate([b[1] for b in box])
            a = np.concatenate([b[2] for b in box])
        self._accept(t, g, a)

    def restart(self, reason: str = "command", config: Optional[AlignConfig] = None):
        """Start a new alignment (counters are kept); optionally with a new configuration."""
        self._flush()
        t = self._last_t if self._last_t is not None else float("nan")
        if config is not None:
            config.validate()
            self.config = config
        self._counters["restarts"] += 1
        self._event(t, "restart", f"alignment restarted: {reason}")
        self._start()

    def _event(self, t, kind, msg):
        e = Event(float(t), kind, msg)
        self.events.append(e)
        self._new_events.append(e)

    def drain_events(self):
        """Events since the last call (phase changes, restarts, input faults)."""
        self._flush()
        ev, self._new_events = self._new_events, []
        return ev

    def _set_phase(self, phase, t):
        if phase != self._phase:
            self._phase = phase
            self._event(t, "phase", f"phase {phase}")

    # ------------------------------------------------------------------ input
    def push(self, t, gyro=None, accel=None):
        """Add samples: ``push(ImuBatch)`` or ``push(t (n,), gyro (n, 3), accel (n, 3))``."""
        if isinstance(t, ImuBatch):
            b = t
        elif (
            isinstance(t, np.ndarray) and t.ndim == 1 and isinstance(gyro, np.ndarray)
            and isinstance(accel, np.ndarray) and gyro.shape == (t.size, 3) and accel.shape == (t.size, 3)
            and t.dtype == np.float64 and gyro.dtype == np.float64 and accel.dtype == np.float64
        ):
            b = _FastBatch(t, gyro, accel)
        else:
            if gyro is None or accel is None:
                raise TypeError("push needs an ImuBatch or t, gyro, accel")
            tt = np.asarray(t, dtype=float)
            if tt.ndim == 0:
                tt = tt.reshape(1)
                gyro = np.asarray(gyro, dtype=float).reshape(1, -1)
                accel = np.asarray(accel, dtype=float).reshape(1, -1)
            b = ImuBatch(tt, gyro, accel)
        if len(b) == 0:
            return
        self._counters["samples_in"] += len(b)
        if not self._inbox and len(b) >= self.INBOX_SAMPLES:
            self._accept(b.t, b.gyro, b.accel)
            return
        # copies: the caller may reuse its buffers before the inbox is processed
        self._inbox.append((b.t.copy(), b.gyro.copy(), b.accel.copy()))
        self._inbox_n += len(b)
        if self._inbox_n >= self.INBOX_SAMPLES:
            self._flush()

    def _accept(self, t, g, a):
        if t.size == 1 and self._accept_one(t, g, a):
            return
        cfg = self.config
        finite = np.isfinite(t) & np.isfinite(g).all(axis=1) & np.isfinite(a).all(axis=1)
        n_nf = int((~finite).sum())
        if n_nf:
            self._counters["nonfinite"] += n_nf
            self._event(t[finite][0] if finite.any() else (self._last_t or float("nan")), "fault",
                        f"{n_nf} sample(s) with NaN/inf dropped")
        with np.errstate(invalid="ignore"):
            plaus = (np.abs(g).max(axis=1) <= cfg.max_rate_rad_s) & (
                np.linalg.norm(a, axis=1) <= cfg.max_specific_force_mps2
            )
        bad = finite & ~plaus
        if bad.any():
            self._counters["implausible"] += int(bad.sum())
            self._event(t[bad][0], "fault", f"{int(bad.sum())} sample(s) beyond sensor full scale dropped")
        ok = finite & plaus
        t, g, a = t[ok], g[ok], a[ok]
        while t.size:
            t, g, a = self._accept_ordered(t, g, a)

    def _accept_ordered(self, t, g, a):
        """Time checks on finite rows. Consumes the rows up to a clock reset (if any) and
        returns the rows that must be replayed on the new clock."""
        cfg = self.config
        last = -np.inf if self._last_t is None else self._last_t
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
            self._counters["time_resets"] += 1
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
            self._counters["duplicates"] += int(same.sum())
            self._counters["time_repeats"] += int((rep & ~same).sum())
            self._event(t[rep][0], "fault", f"{int(rep.sum())} sample(s) with a repeated time stamp dropped")
        if back.any():
            self._counters["time_backwards"] += int(back.sum())
            self._event(t[back][0], "fault", f"{int(back.sum())} sample(s) with a backward time stamp dropped")
        t, g, a = t[fwd], g[fwd], a[fwd]
        if t.size == 0:
            return
        # gaps: split at drop-outs longer than max_gap_s
        prev = np.concatenate([[self._last_t if self._last_t is not None else t[0]], t[:-1]])
        dts = t - prev
        if self._last_t is None:
            dts[0] = 0.0
        big = np.flatnonzero(dts > cfg.max_gap_s)
        start = 0
        for i in list(big) + [t.size]:
            if i > start:
                self._feed(t[start:i], g[start:i], a[start:i], dts[start:i])
            if i < t.size:
                self._counters["gap_restarts"] += 1
                self.restart(f"input gap of {dts[i]:.3f} s (> max_gap_s {cfg.max_gap_s} s)")
                dts[i] = 0.0
            start = i

    RATE_WINDOW = 200

    def _count_bridged(self, piece, nom, sign=1):
        b = piece > 1.5 * nom
        nb = int(b.sum())
        miss = int(np.sum(np.round(piece[b] / nom) - 1)) if nb else 0
        self._counters["gaps_bridged"] += sign * nb
        self._counters["samples_missing"] += sign * miss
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
            self._counters["rate_changes"] += 1
            self._event(t_last, "info", f"IMU rate changed from {1 / nom:.1f} Hz to {1 / med:.1f} Hz")
            self._nominal_dt = med

    def _accept_one(self, t, g, a) -> bool:
        """The common case of one good sample after good ones, with plain floats (the arrays
        path costs ~0.3 ms per call). Returns False, touching nothing, for anything unusual;
        the general path then handles it with the same rules."""
        if self._last_t is None or self._nominal_dt is None or self._back_run:
            return False
        cfg = self.config
        tt = float(t[0])
        gx, gy, gz = g[0].tolist()
        ax, ay, az = a[0].tolist()
        dt = tt - self._last_t
        if not (0.0 < dt <= 1.5 * self._nominal_dt and dt <= cfg.max_gap_s):
            return False  # also False for NaN stamps
        mg = max(abs(gx), abs(gy), abs(gz))
        fa = math.sqrt(ax * ax + ay * ay + az * az)
        if not (mg <= cfg.max_rate_rad_s and fa <= cfg.max_specific_force_mps2):
            return False  # also False for NaN values
        self._counters["samples_accepted"] += 1
        self._dt_window.append(dt)
        if len(self._dt_window) >= self.RATE_WINDOW:
            self._close_rate_window(tt)
        motion = mg > cfg.motion_rate_rad_s or abs(fa - self.ib0.g) > cfg.motion_accel_dev_mps2
        if motion:
            self._counters["motion_samples"] += 1
            if not self._motion_recent:
                self._event(tt, "fault", "motion beyond a swaying pad: alignment accuracy at risk")
        self._motion_recent = motion
        self._last_t = tt
        self._last_row = np.array([gx, gy, gz, ax, ay, az])
        self._pend_t = np.concatenate([self._pend_t, t])
        self._pend_g = np.concatenate([self._pend_g, g])
        self._pend_a = np.concatenate([self._pend_a, a])
        self._integrate()
        return True

    def _feed(self, t, g, a, dts):
        """Accept ordered, gap-checked samples into the alignment."""
        cfg = self.config
        n = t.size
        self._counters["samples_accepted"] += n
        # nominal interval, bridged drop-outs, rate changes (window by window, so the counts
        # do not depend on how the stream was cut into pushes)
        pos = dts[dts > 0]
        if pos.size:
            self._account_intervals(pos, t)
        with np.errstate(invalid="ignore"):
            motion = (np.abs(g).max(axis=1) > cfg.motion_rate_rad_s) | (
                np.abs(np.linalg.norm(a, axis=1) - self.ib0.g) > cfg.motion_accel_dev_mps2
            )
        if motion.any():
            self._counters["motion_samples"] += int(motion.sum())
            if not self._motion_recent:
                self._event(t[motion][0], "fault", "motion beyond a swaying pad: alignment accuracy at risk")
        self._motion_recent = bool(motion[-1]) if n else self._motion_recent
        self._last_t = float(t[-1])
        self._last_row = np.concatenate([g[-1], a[-1]])
        if self.t0 is None:
            self.t0 = float(t[0])
            self._set_phase("warmup", self.t0)
        self._pend_t = np.concatenate([self._pend_t, t])
        self._pend_g = np.concatenate([self._pend_g, g])
        self._pend_a = np.concatenate([self._pend_a, a])
        self._integrate()

    # ------------------------------------------------------------------ epochs
    def _integrate(self):
        k_done = self.ib0.k if self._nav is None else self._nav_k
        rel_last = self._pend_t[-1] - self.t0
        k_avail = int(math.floor(rel_last / self.dt_epoch + 1e-9))
        # an edge is usable only once a sample at or after it has arrived
        while k_avail > k_done and self.t0 + k_avail * self.dt_epoch > self._pend_t[-1]:
            k_avail -= 1
        if k_avail <= k_done:
            return
        edges = self.t0 + np.arange(k_done, k_avail + 1) * self.dt_epoch
        i0 = max(int(np.searchsorted(self._pend_t, edges[0], side="right")) - 1, 0)
        i1 = int(np.searchsorted(self._pend_t, edges[-1], side="left")) + 1
        t = self._pend_t[i0:i1]
        dtheta, dv = epoch_increments(
            t, self._pend_g[i0:i1], self._pend_a[i0:i1], edges, self.config.lever_arm_m, self.config.lever_arm_mode
        )
        keep = max(int(np.searchsorted(self._pend_t, edges[-1], side="right")) - 1, 0)
        self._pend_t = self._pend_t[keep:]
        self._pend_g = self._pend_g[keep:]
        self._pend_a = self._pend_a[keep:]
        self._epochs(k_done, dtheta, dv)

    def _epochs(self, k_done, dtheta, dv):
        self._counters["epochs"] += dtheta.shape[0]
        if self._nav is not None:
            self._nav_propagate(dtheta)
            return
        # keep the increments for the drift-compensated recomputation
        if self._hist_n < self.config.history_max_s * self.config.epoch_hz:
            self._hist_dtheta.append(dtheta)
            self._hist_dv.append(dv)
            self._hist_n += dtheta.shape[0]
        # split the block at the phase boundaries (real edges k_coarse and k_aligned)
        k = k_done
        kn = dtheta.shape[0]
        i = 0
        while i < kn:
            nxt = kn
            for b in (self.k_warm, self.k_coarse, self.k_aligned):
                if k + i < b < k + kn:
                    nxt = min(nxt, b - k)
            self._run_epochs(dtheta[i:nxt], dv[i:nxt])
            i = nxt
            self._transitions()
            if self._nav is not None and i < kn:
                self._nav_propagate(dtheta[i:])
                return

    def _run_epochs(self, dtheta, dv):
        out = self.ib0.push(dtheta, dv)
        if out is not None and self.fine is not None:
            j_idx, a, q_s, q_e = out
            sel = j_idx >= self.fine.j_update
            if np.any(sel):
                self.fine.push(j_idx[sel], a[sel], q_s[sel], q_e[sel])
        t = self.t0 + self.ib0.k * self.dt_epoch
        if self._phase == "warmup" and self.ib0.data_s >= MIN_COARSE_DATA_S:
            self._set_phase("coarse", t)

    def _transitions(self):
        k = self.ib0.k
        t = self.t0 + k * self.dt_epoch
        if self.fine is None and k >= self.k_coarse:
            c = self.ib0.solve()
            if c is not None:
                self.coarse_c_b_n = self.ib0.attitude(c)
                self.coarse_time = t
                self.fine = FineStage(self.config, self.ib0, c)
                self._set_phase("fine", t)
        if self.fine is not None and k >= self.k_aligned and self._phase == "fine":
            self._set_phase("aligned", t)
            if self.config.after_alignment == "propagate":
                self._enter_nav()

    def _enter_nav(self):
        """Freeze the estimates; from now on propagate with the drift removed."""
        sol = self.solution()
        self._final = sol
        k = self.ib0.k
        drift = self.fine.kf.x[7:10]
        c_now = sol.c_b_n
        q = self.ib0.q.copy()
        c_i_n = coarse.c_i_n(k * self.dt_epoch, self.ib0.lat, self.ib0.lon)
        c_ib0_i = c_i_n.T @ c_now @ quat_to_dcm(q).T
        self._nav = (c_ib0_i, q)
        self._nav_k = k
        self._nav_drift = drift.copy()

    def _nav_propagate(self, dtheta):
        c_ib0_i, q = self._nav
        dq = quat_from_rotvec(dtheta - self._nav_drift * self.dt_epoch)
        q_edges = _propagate(q, dq)
        self._nav = (c_ib0_i, q_edges[-1])
        self._nav_k += dtheta.shape[0]

    # ------------------------------------------------------------------ output
    def _since_last_edge(self, k):
        """Rotation vector and time from real edge k to the newest sample (for latest=True)."""
        t_edge = self.t0 + k * self.dt_epoch
        if self._pend_t.size < 2 or self._pend_t[-1] <= t_edge:
            return np.zeros(3), 0.0
        return rotation_since(self._pend_t, self._pend_g, t_edge), float(self._pend_t[-1] - t_edge)

    def solution(self, latest: bool = False) -> Solution:
        """The current solution. By default it refers to the last epoch edge (deterministic
        whatever the push sizes); ``latest=True`` carries the attitude on to the newest sample
        with the gyros (for low-latency output)."""
        self._flush()
        nan3 = np.full(3, np.nan)
        ib0 = self.ib0
        counters = dict(self._counters)
        if self.t0 is None:
            return Solution("waiting", float("nan"), 0.0, 0.0, None, nan3, nan3, nan3, nan3, nan3,
                            None, float("nan"), None, counters, self._counters["restarts"], False)
        k = self._nav_k if self._nav is not None else ib0.k
        dth, dt_extra = self._since_last_edge(k) if latest else (np.zeros(3), 0.0)
        t_rel = k * self.dt_epoch + dt_extra
        t = self.t0 + t_rel

        def carried(q, drift=None):
            if dt_extra == 0.0:
                return q
            d = dth if drift is None else dth - drift * dt_extra
            return np.asarray(_qmul(q, quat_from_rotvec(d)))

        if self._nav is not None:
            c_ib0_i, q = self._nav
            c = coarse.attitude_from_ib0(c_ib0_i, quat_to_dcm(carried(q, self._nav_drift)), t_rel, ib0.lat, ib0.lon)
            f = self._final
            return Solution(
                self._phase, t, t_rel, 1.0, c, f.attitude_sigma_rad,
                f.gyro_drift_dph, f.gyro_drift_sigma_dph, f.accel_bias_ug, f.accel_bias_sigma_ug,
                self.coarse_c_b_n, self.coarse_time, f.ib0_c_b_n, counters, self._counters["restarts"],
                self._motion_recent, f.gyro_drift_cov_dph2,
            )
        q = carried(ib0.q)
        c_ib0 = ib0.solve()
        ib0_att = None if c_ib0 is None else ib0.attitude(c_ib0, t_rel, q)
        progress = min(1.0, k / max(self.k_aligned, 1))
        if self.fine is None:
            return Solution(self._phase, t, t_rel, progress, ib0_att, nan3, nan3, nan3, nan3, nan3,
                            None, float("nan"), ib0_att, counters, self._counters["restarts"], self._motion_recent)
        c, sig_phi = self.fine.attitude(k, t_rel, q)
        x = self.fine.kf.x
        p = self.fine.kf.P
        sig = np.sqrt(np.diag(p))
        acc = np.array([x[5], x[6], np.nan]) / UG
        acc_s = np.array([sig[5], sig[6], np.nan]) / UG
        return Solution(
            self._phase, t, t_rel, progress, c, sig_phi, x[7:10] / DPH, sig[7:10] / DPH, acc, acc_s,
            self.coarse_c_b_n, self.coarse_time, ib0_att, counters, self._counters["restarts"], self._motion_recent,
            p[7:10, 7:10] / DPH**2,
        )

    def solution_now(self) -> Solution:
        """:meth:`solution` ``(latest=True)`` without processing the samples waiting in the inbox:
        the estimates of the last processed epoch edge, carried with the gyros to the newest
        sample pushed. No epoch work (filters, the phase changes and their recomputes) runs
        here, so a low-latency output is not held up by it; the next :meth:`flush` (or any
        reader) processes the waiting samples as usual. The carry uses only the waiting rows
        that pass the cheap checks (finite, within full scale, later than the last one, no gap):
        an output, never the alignment, is what it serves."""
        box, n = self._inbox, self._inbox_n
        if not box or self.t0 is None:
            return self.solution(latest=True)
        cfg = self.config
        t = np.concatenate([b[0] for b in box])
        g = np.concatenate([b[1] for b in box])
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(t) & np.isfinite(g).all(axis=1) & (np.abs(g).max(axis=1) <= cfg.max_rate_rad_s)
        t, g = t[ok], g[ok]
        last = self._pend_t[-1] if self._pend_t.size else -math.inf
        prev = np.maximum.accumulate(np.concatenate([[last], t]))[:-1]
        later = t > prev
        t, g, step = t[later], g[later], t[later] - prev[later]
        if step.size and not math.isfinite(last):
            step[0] = 0.0
        gap = np.nonzero(step > cfg.max_gap_s)[0]
        if gap.size:  # (a gap will restart the alignment: carry no further than it)
            t, g = t[:gap[0]], g[:gap[0]]
        pend_t, pend_g = self._pend_t, self._pend_g
        self._inbox, self._inbox_n = [], 0  # hidden from this call's flush, kept for the next
        try:
            self._pend_t, self._pend_g = np.concatenate([pend_t, t]), np.concatenate([pend_g, g])
            sol = self.solution(latest=True)
            sol.counters["samples_in"] -= n  # (the counters, like the estimates, as processed so far)
            return sol
        finally:
            self._pend_t, self._pend_g = pend_t, pend_g
            self._inbox, self._inbox_n = box, n

    # ------------------------------------------------------------------ paper's final step
    def recompute_ib0_drift_compensated(self, gyro_drift_rad_s=None, method: Optional[str] = None):
        """The paper's last step: the i_b0 alignment recomputed over the whole record with the
        estimated gyro drift removed. Returns C_b^n at the last processed edge, or None."""
        self._flush()
        if not self._hist_dtheta:
            return None
        if gyro_drift_rad_s is None:
            if self.fine is None:
                return None
            gyro_drift_rad_s = self.fine.kf.x[7:10]
        stage = Ib0Stage(self.config, self.dt_epoch, gyro_drift_rad_s)
        stage.push(np.concatenate(self._hist_dtheta), np.concatenate(self._hist_dv))
        c = stage.solve(method)
        return None if c is None else stage.attitude(c)


def align_arrays(t, gyro, accel, config: Optional[AlignConfig] = None) -> Aligner:
    """Batch alignment: one push of the whole record. Returns the aligner (read its solution)."""
    al = Aligner(config)
    al.push(t, gyro, accel)
    return al
