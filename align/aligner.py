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

from . import coarse, earth, floors
from ._carry_sums import rows_clean
from .carry import EdgeEstimate, carry
from .config import AlignConfig
from .rotations import dcm_from_rotvec, quat_from_rotvec, quat_mul, quat_propagate, quat_to_dcm, rotvec_from_dcm
from .imu_batch import ImuBatch
from .input_gate import InputGate
from .levelling import UNKNOWN_HEADING_SIGMA_RAD, fuse_heading
from .solution import PHASES, Event, Solution
from .stages import ARCSEC, DPH, MIN_COARSE_DATA_S, UG, FineStage, Ib0Stage
from .strapdown import RotationSince, epoch_increments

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

    def __init__(self, config: Optional[AlignConfig] = None, inbox_samples: Optional[int] = None):
        self.config = config or AlignConfig()
        self.config.validate()
        if inbox_samples is not None and (isinstance(inbox_samples, bool) or not isinstance(inbox_samples, int) or inbox_samples < 1):
            raise ValueError(f"inbox_samples must be a positive integer, got {inbox_samples!r}")
        # (a caller that processes several epochs per flush needs an inbox that holds them)
        self.inbox_samples = self.INBOX_SAMPLES if inbox_samples is None else inbox_samples
        self._counters = {n: 0 for n in COUNTER_NAMES}
        self._inbox: list = []  # small pushes wait here and are checked as one block
        self._inbox_n = 0
        self._inbox_last_t = -math.inf  # the newest stamp pushed into the inbox
        self.events: collections.deque = collections.deque(maxlen=256)
        self._new_events: list = []
        self._start()

    # ------------------------------------------------------------------ state
    def _start(self):
        cfg = self.config
        self.dt_epoch = 1.0 / cfg.epoch_hz
        self._phase = "waiting"
        self.t0: Optional[float] = None
        self._pend_t = np.zeros(0)
        self._pend_g = np.zeros((0, 3))
        self._pend_a = np.zeros((0, 3))
        self.ib0 = Ib0Stage(cfg, self.dt_epoch)
        self.fine: Optional[FineStage] = None
        self.k_coarse = int(round(cfg.coarse_duration_s * cfg.epoch_hz))
        # real edge at which the loci first hold MIN_COARSE_DATA_S of data
        self.k_warm = int(round(MIN_COARSE_DATA_S * cfg.epoch_hz))
        self.k_aligned = int(round(cfg.alignment_duration_s * cfg.epoch_hz))
        self.coarse_c_b_n = None
        self.coarse_time = float("nan")
        self._nav = None  # (c_ib0_i, q) after alignment with drift compensation
        self._nav_drift = np.zeros(3)
        self._final = None  # frozen estimates at alignment
        self._hist_dtheta: list = []
        self._hist_dv: list = []
        self._hist_n = 0
        self._generation = getattr(self, "_generation", -1) + 1  # (a new alignment: new edge estimates)
        self._edge_cache = None
        self._floor_consts = None  # the sensor-error prior variances of _prior_floor_cov
        self._rot_pend = None  # (generation, k, rows, RotationSince over _pend from edge k)
        self._peek = None  # solution_now's checks of the inbox so far (see there)
        if getattr(self, "gate", None) is None:
            self.gate = InputGate(cfg, self._counters, self._event, self.restart, self._take, self.ib0.g)
        else:
            self.gate.reset(cfg, self.ib0.g)

    #: pushes smaller than this wait in an inbox and are processed together (results are the
    #: same as pushing them one by one: every step is order-preserving and chunk-invariant);
    #: the default of ``inbox_samples``
    INBOX_SAMPLES = 128

    @property
    def phase(self) -> str:
        self._flush()
        return self._phase

    @property
    def phase_processed(self) -> str:
        """The phase as of the samples processed so far (the inbox left waiting)."""
        return self._phase

    @property
    def counters(self) -> dict:
        """Cumulative input and processing counters (the live dict)."""
        self._flush()
        return self._counters

    def flush(self):
        """Process the samples waiting in the inbox now (readers do it anyway; a gateway calls
        this ahead of a latency-critical output so that only the newest sample is left), and
        the estimates of the edge reached (:meth:`edge_estimate`, cached): otherwise the first
        output after each edge would compute them (~0.3 ms, one output in five at 50 Hz)."""
        self._flush()
        self.edge_estimate()

    def edge_waiting(self, edges: int = 1) -> bool:
        """True when the samples waiting in the inbox reach the next ``edges`` epoch edges (or
        start the alignment's epoch grid): processing them does those edges' work (filters,
        phase changes). A scheduling hint for a gateway that does that work between its
        outputs, one edge or a block of them at a time; the stamps are not checked yet here."""
        if not self._inbox or self.t0 is None:
            return bool(self._inbox) and self.t0 is None
        return self._inbox_last_t >= self.next_edge_time(edges)

    def next_edge_time(self, n: int = 1) -> Optional[float]:
        """Sensor time [s] of the n-th epoch edge not processed yet (None before the first
        sample), by _integrate's own rule: a gateway can expect the work of the edges up to it
        once a sample at or after it arrived."""
        if self.t0 is None:
            return None
        k_done = self.ib0.k if self._nav is None else self._nav_k
        return self.t0 + (k_done + n) * self.dt_epoch

    @property
    def events_waiting(self) -> bool:
        """Events raised since the last :meth:`drain_events` (without processing the inbox)."""
        return bool(self._new_events)

    def _flush(self):
        if not self._inbox:
            return
        box, self._inbox, self._inbox_n = self._inbox, [], 0
        self._peek = None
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
        t = self.gate.last_t if self.gate.last_t is not None else float("nan")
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
            b = ImuBatch.checked(t, gyro, accel)
        else:
            if gyro is None or accel is None:
                raise TypeError("push needs an ImuBatch or t, gyro, accel")
            tt = np.asarray(t, dtype=float)
            if tt.ndim == 0:
                tt = tt.reshape(1)
                gyro = np.asarray(gyro, dtype=float).reshape(1, -1)
                accel = np.asarray(accel, dtype=float).reshape(1, -1)
            b = ImuBatch(tt, gyro, accel)
        n = len(b)  # (ImuBatch.__len__ is a Python call: once, not four times per push)
        if n == 0:
            return
        self._counters["samples_in"] += n
        if not self._inbox and n >= self.inbox_samples:
            self._accept(b.t, b.gyro, b.accel)
            return
        # copies: the caller may reuse its buffers before the inbox is processed
        self._inbox.append((b.t.copy(), b.gyro.copy(), b.accel.copy()))
        self._inbox_n += n
        t_last = float(b.t[-1])
        if t_last == t_last:  # (NaN: keep the last finite stamp)
            self._inbox_last_t = t_last
        if self._inbox_n >= self.inbox_samples:
            self._flush()

    def _accept(self, t, g, a):
        self.gate.accept(t, g, a)

    def _take(self, t, g, a):
        """Samples the gate accepted, in order: into the epoch integration."""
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
            i = max(self.fine.j_update - int(j_idx[0]), 0)  # (consecutive epochs: a slice)
            if i < j_idx.size:
                self.fine.push(j_idx[i:], a[i:], q_s[i:], q_e[i:])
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
                self._check_heading(t)
        if self.fine is not None and k >= self.k_aligned and self._phase == "fine":
            self._set_phase("aligned", t)
            self._check_heading(t)
            if self.config.after_alignment == "propagate":
                self._enter_nav()

    def _check_heading(self, t):
        sol = self.solution()
        if not sol.heading_observable:
            self._event(t, "fault", f"heading not observable: 1σ {math.degrees(sol.attitude_sigma_rad[2]):.1f}° > "
                                    f"{self.config.heading_sigma_limit_deg:g}°")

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
        q_edges = quat_propagate(q, dq)
        self._nav = (c_ib0_i, q_edges[-1])
        self._nav_k += dtheta.shape[0]

    # ------------------------------------------------------------------ output
    def _rotation_since_edge(self) -> RotationSince:
        """The rotation from the last processed edge over the samples processed since
        (for latest=True). Kept as running sums: each output adds only the samples that
        arrived since the previous one."""
        k = self._nav_k if self._nav is not None else self.ib0.k
        c = self._rot_pend
        if c is None or c[0] != self._generation or c[1] != k or c[2] > self._pend_t.size:
            c = (self._generation, k, 0, RotationSince(self.t0 + k * self.dt_epoch))
        n, rot = c[2], c[3]
        if self._pend_t.size > n:
            rot = rot.copy().extend(self._pend_t[n:], self._pend_g[n:])
        self._rot_pend = (self._generation, k, self._pend_t.size, rot)
        return rot

    def solution(self, latest: bool = False) -> Solution:
        """The current solution. By default it refers to the last epoch edge (deterministic
        whatever the push sizes); ``latest=True`` carries the attitude on to the newest sample
        with the gyros (for low-latency output). The edge's estimates are computed once per
        edge (:meth:`edge_estimate`); a carry costs a few 3 x 3 products (:mod:`.carry`)."""
        self._flush()
        if self.t0 is None:
            nan3 = np.full(3, np.nan)
            return Solution(
                phase="waiting", time_s=float("nan"), elapsed_s=0.0, progress=0.0, c_b_n=None,
                attitude_sigma_rad=nan3, gyro_drift_dph=nan3, gyro_drift_sigma_dph=nan3, accel_bias_ug=nan3,
                accel_bias_sigma_ug=nan3, coarse_c_b_n=None, coarse_time_s=float("nan"), ib0_c_b_n=None,
                counters=dict(self._counters), restarts=self._counters["restarts"], motion=False,
            )
        return self._carried(self._rotation_since_edge() if latest else None)

    def _carried(self, rot: Optional[RotationSince]) -> Solution:
        """The last edge's solution, carried over the rotation ``rot`` (None: at the edge)."""
        est = self.edge_estimate()
        if rot is None or rot.t_last is None:
            dth, dt_extra = np.zeros(3), 0.0
        else:
            dth, dt_extra = rot.rotvec_floats(), rot.t_last - rot.t_from
        if est is None:  # levelling: tilt from the newest data, not a function of the edge alone
            return self._levelling_solution(dth, dt_extra)
        return carry(est, dth, dt_extra, dict(self._counters), self.gate.motion_recent)

    def _edge_key(self):
        return (self._generation, self.ib0.k, self._nav_k if self._nav is not None else -1, self._phase,
                self.fine is not None)

    def edge_estimate(self) -> Optional[EdgeEstimate]:
        """The estimates at the last processed epoch edge (cached until the next edge, phase
        change or restart); None before the first edge and while the attitude is levelled."""
        if self.t0 is None:
            return None
        key = self._edge_key()
        if self._edge_cache is None or self._edge_cache[0] != key:
            self._edge_cache = (key, self._make_edge_estimate())
        return self._edge_cache[1]

    def _make_edge_estimate(self) -> Optional[EdgeEstimate]:
        ib0 = self.ib0
        counters = dict(self._counters)
        k = self._nav_k if self._nav is not None else ib0.k
        t_rel = k * self.dt_epoch
        common = dict(phase=self._phase, time_s=self.t0 + t_rel, elapsed_s=t_rel, counters=counters,
                      restarts=self._counters["restarts"], motion=self.gate.motion_recent,
                      coarse_c_b_n=self.coarse_c_b_n)
        c_e_n = earth.c_e_n(ib0.lat, ib0.lon)
        if self._nav is not None:
            c_ib0_i, q = self._nav
            f = self._final
            base = Solution(
                progress=1.0, c_b_n=None, attitude_sigma_rad=f.attitude_sigma_rad, gyro_drift_dph=f.gyro_drift_dph,
                gyro_drift_sigma_dph=f.gyro_drift_sigma_dph, accel_bias_ug=f.accel_bias_ug,
                accel_bias_sigma_ug=f.accel_bias_sigma_ug, coarse_time_s=self.coarse_time, ib0_c_b_n=f.ib0_c_b_n,
                gyro_drift_cov_dph2=f.gyro_drift_cov_dph2, heading_observable=f.heading_observable,
                attitude_source="propagated", heading_source=f.heading_source, attitude_good=f.attitude_good, **common)
            return EdgeEstimate(k, self.t0, t_rel, base, c_e_n, q.copy(), c_ib0_i, drift_rad_s=self._nav_drift.copy())
        nan3 = np.full(3, np.nan)
        q = ib0.q.copy()
        c_ib0 = ib0.solve()
        if c_ib0 is None and self.fine is None:
            return None  # levelling
        c_i_n, c_b_ib0 = ib0.attitude_factors(t_rel, q)  # eq. (1)'s factors, for each C_ib0^i below
        ib0_att = None if c_ib0 is None else c_i_n @ c_ib0 @ c_b_ib0
        progress = min(1.0, k / max(self.k_aligned, 1))
        if self.fine is None:
            # the coarse solution's own sigma: its Cramér-Rao bound and the sensor errors'
            # floors; its young heading fused with the prior, when there is one
            sig_c = np.sqrt(np.diag(ib0.misalignment_cov_n() + self._prior_floor_cov(ib0_att)))
            yaw_prior, sig_prior = self._heading_prior()
            fuse, hsrc = None, "ib0"
            if yaw_prior is not None:
                fuse = (float(sig_c[2]), yaw_prior, sig_prior)
                sig_c[2] = fuse_heading(ib0_att, *fuse)[1]
                hsrc = "ib0+nominal"
            heading_ok = bool(sig_c[2] <= math.radians(self.config.heading_sigma_limit_deg))
            base = Solution(
                progress=progress, c_b_n=None, attitude_sigma_rad=sig_c, gyro_drift_dph=nan3,
                gyro_drift_sigma_dph=nan3, accel_bias_ug=nan3, accel_bias_sigma_ug=nan3,
                coarse_time_s=float("nan"), ib0_c_b_n=ib0_att, heading_observable=heading_ok, attitude_source="ib0",
                heading_source=hsrc, attitude_good=self._good(ib0_att, sig_c, heading_ok), **common)
            return EdgeEstimate(k, self.t0, t_rel, base, c_e_n, q, c_ib0, c_ib0_fit=c_ib0, yaw_prior=fuse)
        c_filter = c_i_n @ self.fine.c_ib0_i @ c_b_ib0  # eq. (1) with the filter's C_ib0^i
        c, sig_phi = self.fine.correct(k, c_filter)
        floor = self._prior_floor_cov(c)
        sig_phi = np.maximum(sig_phi, np.sqrt(np.diag(floor)))
        heading_ok = bool(sig_phi[2] <= math.radians(self.config.heading_sigma_limit_deg))
        # a heading the filter cannot observe is the fit's (the filter's linear model with a
        # heading degrees off only adds its own error to the floor)
        hsrc = "fine"
        if ib0_att is not None and (t_rel < self.config.heading_from_fit_until_s or not heading_ok):
            c, sig_phi = self._fit_heading(c, sig_phi, ib0_att, float(floor[2, 2]))
            sig_phi = np.maximum(sig_phi, self._floor_sigma(c))
            hsrc = "ib0"
        base = Solution(
            progress=progress, c_b_n=None, attitude_sigma_rad=sig_phi, coarse_time_s=self.coarse_time,
            ib0_c_b_n=ib0_att, heading_observable=heading_ok, attitude_source="fine", heading_source=hsrc,
            attitude_good=self._good(c, sig_phi, heading_ok), **self.fine.sensor_estimates(), **common)
        # the filter's correction (and the fitted heading) as one left factor D in n, eq. (1)
        left = c @ c_filter.T
        return EdgeEstimate(k, self.t0, t_rel, base, c_e_n, q, self.fine.c_ib0_i, c_ib0_fit=c_ib0, left=left)

    def _levelling_solution(self, dth, dt_extra) -> Solution:
        """Before the i_b0 fit: tilt by levelling, heading from the prior (or unknown)."""
        ib0 = self.ib0
        nan3 = np.full(3, np.nan)
        k = ib0.k
        t_rel = k * self.dt_epoch + dt_extra
        q = ib0.q if dt_extra == 0.0 else quat_mul(ib0.q, quat_from_rotvec(dth))
        yaw_prior, sig_prior = self._heading_prior()
        sig_h = UNKNOWN_HEADING_SIGMA_RAD if yaw_prior is None else sig_prior
        c, sig_tilt = ib0.levelling(0.0 if yaw_prior is None else yaw_prior, sig_h, t_rel, q,
                                    self.gate.nominal_dt_s or self.dt_epoch)
        if c is None:
            sig_c = nan3
            src, hsrc = "none", "none"
        else:
            floor = np.sqrt(np.diag(self._prior_floor_cov(c)))
            sig_c = np.array([math.hypot(sig_tilt, floor[0]), math.hypot(sig_tilt, floor[1]), sig_h])
            src, hsrc = "levelling", "unknown" if yaw_prior is None else "nominal"
        heading_ok = bool(sig_c[2] <= math.radians(self.config.heading_sigma_limit_deg))
        return Solution(
            phase=self._phase, time_s=self.t0 + t_rel, elapsed_s=t_rel, progress=min(1.0, k / max(self.k_aligned, 1)),
            c_b_n=c, attitude_sigma_rad=sig_c, gyro_drift_dph=nan3, gyro_drift_sigma_dph=nan3, accel_bias_ug=nan3,
            accel_bias_sigma_ug=nan3, coarse_c_b_n=None, coarse_time_s=float("nan"), ib0_c_b_n=None,
            counters=dict(self._counters), restarts=self._counters["restarts"], motion=self.gate.motion_recent,
            heading_observable=heading_ok, attitude_source=src, heading_source=hsrc,
            attitude_good=self._good(c, sig_c, heading_ok),
        )

    def _heading_prior(self):
        """(PSINS yaw, 1-sigma) [rad] of the configured nominal heading, or (None, inf)."""
        h = self.config.nominal_heading_deg
        if h is None:
            return None, math.inf
        return -math.radians(float(h)), math.radians(self.config.nominal_heading_sigma_deg)

    def _good(self, c, sig, heading_ok) -> bool:
        """Good to the configured limits: tilt 1-sigma and heading observability."""
        lim = self.config.tilt_sigma_limit_arcsec * ARCSEC
        return bool(c is not None and heading_ok and sig[0] <= lim and sig[1] <= lim)

    def _prior_floor_cov(self, c):
        """Covariance of the misalignment the unobservable sensor errors leave (the floors of
        floors.py with the filter's sensor-error priors), for attitude c."""
        cfg = self.config
        if self._floor_consts is None:  # (of the configuration: once per alignment)
            self._floor_consts = (
                np.array([cfg.kf_accel_bias_sigma0_ug * UG] * 2 + [cfg.kf_gyro_drift_sigma0_dph * DPH] * 3) ** 2,
                (cfg.accel_bias_z_sigma_ug * UG) ** 2)
        return floors.prior_misalignment_cov(c, self.ib0.lat, self.ib0.g, *self._floor_consts)

    def _floor_sigma(self, c):
        """No reported sigma goes below what the unobservable sensor errors leave: on a fixed
        base no filter can learn them (a filter that seems to, as one with a degrees-wrong
        heading does, is fooling itself)."""
        return np.sqrt(np.diag(self._prior_floor_cov(c)))

    def _fit_heading(self, c, sig_phi, ib0_att, floor_var):
        """Never output a heading worse than the best one held: on a few minutes of data the
        i_b0 fit's heading beats the filter's slower gyrocompassing (measured: 1.1' against
        1.4' RMS at 200 s, 1.4' against 1.7' at 300 s; the filter wins from ~600 s), so until
        ``heading_from_fit_until_s`` the heading comes from the fit and the tilt from the
        filter. The heading sigma is then the fit's Cramér-Rao bound plus the floor's share
        of the sensor-error priors (which both solutions carry alike): ``floor_var``, the
        heading variance of :meth:`_prior_floor_cov` for c."""
        ib0 = self.ib0
        fit_var = float(ib0.misalignment_cov_n()[2, 2])
        # turn the filter's attitude about the vertical onto the fit's heading
        d_up = float(rotvec_from_dcm(ib0_att @ c.T)[2])
        c = dcm_from_rotvec(np.array([0.0, 0.0, d_up])) @ c
        sig = np.array(sig_phi, dtype=float)
        sig[2] = math.sqrt(fit_var + floor_var)
        return c, sig

    def solution_now(self, edges_behind: int = 0) -> Solution:
        """The solution at the newest sample pushed, without processing the samples waiting in
        the inbox when no more than ``edges_behind`` epoch edges lie among them: the estimates
        of the last processed edge, carried with the gyros to the newest sample. Then no epoch
        work (filters, phase changes, recomputes) runs here and a low-latency output is not held
        up by it; the next :meth:`flush` (or any reader) processes the waiting samples as usual.

        With ``edges_behind=0`` (the default) it equals :meth:`solution` ``(latest=True)`` bit
        for bit: an edge that waits is processed first. With ``edges_behind=k`` the estimates
        (the i_b0 fit, the filter's correction, the sigmas, the phase) may be those of up to k
        edges before the newest sample's, the attitude still carried by the gyros to it: an
        older estimate with its own sigma, lagging by the refinement those edges bring (on the
        paper run with k = 5: at most 0.01 sigma in the fine phase, up to 1.5 sigma of heading in
        the coarse phase where the fit itself moves most; after alignment the edges only
        propagate, as the carry does, and nothing lags). Samples processed later give the same
        results either way. The carry uses only the waiting rows that pass the cheap checks (finite, within
        full scale, later than the last one, no gap)."""
        box, n = self._inbox, self._inbox_n
        if not box or self.t0 is None:
            return self.solution(latest=True)
        last, rot = self._peek_inbox()
        if last >= self.next_edge_time(edges_behind + 1):
            return self.solution(latest=True)  # more edges wait than allowed: process them first
        sol = self._carried(rot)
        sol.counters["samples_in"] -= n  # (the counters, like the estimates, as processed so far)
        return sol

    def peek(self) -> None:
        """Check the waiting rows and carry the rotation over them now, as :meth:`solution_now`
        does first: a later solution_now then adds only the rows pushed after this call. No
        epoch work, no effect on any result; for a caller with time before an output (the
        gateway, as a listen window opens) to take that work off the output's latency."""
        if self._inbox and self.t0 is not None:
            self._peek_inbox()

    def _peek_inbox(self):
        """(newest stamp kept, rotation carried over the kept waiting rows)."""
        box = self._inbox
        # The inbox only grows until the next flush (which drops _peek): the checks and the
        # carry's sums run over the entries pushed since the last call only. _peek is
        # (rotation over the processed samples it extends, entries checked, newest stamp
        # kept, stopped at a gap, rotation carried over the kept rows).
        base = self._rotation_since_edge()
        if self._peek is None or self._peek[0] is not base:
            last = float(self._pend_t[-1]) if self._pend_t.size else -math.inf
            self._peek = (base, 0, last, False, base)
        _, done, last, stopped, rot = self._peek
        if done < len(box) and not stopped:
            new = box[done:]
            t = new[0][0] if len(new) == 1 else np.concatenate([b[0] for b in new])
            g = new[0][1] if len(new) == 1 else np.concatenate([b[1] for b in new])
            t, g, stopped = self._peek_rows(t, g, last)
            if t.size:
                rot = rot.copy().extend(t, g)
                last = float(t[-1])
        self._peek = (base, len(box), last, stopped, rot)
        return last, rot

    def _peek_rows(self, t, g, last):
        """The rows of a waiting block the carry may use, after the newest stamp ``last``:
        finite, within full scale, later than every earlier one, up to a gap (then also
        True: carry no further). A clean block (every step positive and within max_gap_s,
        every rate finite and within full scale) is used whole: the usual block, checked in one
        C loop (numpy's per-call cost, paid cold at every output, is more than the comparisons)."""
        cfg = self.config
        if rows_clean(t, g, last, cfg.max_gap_s, cfg.max_rate_rad_s):
            return t, g, False
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(t) & np.isfinite(g).all(axis=1) & (np.abs(g).max(axis=1) <= cfg.max_rate_rad_s)
        t, g = t[ok], g[ok]
        prev = np.maximum.accumulate(np.concatenate([[last], t]))[:-1]
        later = t > prev
        t, g, step = t[later], g[later], t[later] - prev[later]
        if step.size and not math.isfinite(last):
            step[0] = 0.0
        gap = np.nonzero(step > cfg.max_gap_s)[0]
        if gap.size:  # (a gap will restart the alignment: carry no further than it)
            return t[:gap[0]], g[:gap[0]], True
        return t, g, False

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
