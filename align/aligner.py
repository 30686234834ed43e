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
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from . import coarse, earth
from .config import AlignConfig
from .fir import StreamingFir, design_kaiser_lowpass
from .kalman import FineAlignmentKf, discretize, process_noise_psd, system_matrix
from .rotations import (
    dcm_from_rotvec,
    euler_from_dcm,
    heading_from_yaw,
    quat_from_rotvec,
    quat_to_dcm,
    dcm_to_quat,
)
from .strapdown import epoch_increments

DPH = math.pi / 180.0 / 3600.0
UG = 1e-6 * earth.G0
ARCSEC = math.pi / 180.0 / 3600.0

PHASES = ("waiting", "warmup", "coarse", "fine", "aligned")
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
MIN_COARSE_DATA_S = 10.0


@dataclass
class ImuBatch:
    """A block of IMU samples: sensor time [s], rate omega_ib^b [rad/s], specific force [m/s^2],
    body axes x right, y forward, z up."""

    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray

    def __post_init__(self):
        t = np.asarray(self.t, dtype=float)
        if t.ndim > 1 and not (t.ndim == 2 and t.shape[1] == 1):
            raise ValueError(f"ImuBatch needs t of shape (n,) or (n, 1), got {t.shape}")
        self.t = t.reshape(-1)
        self.gyro = np.asarray(self.gyro, dtype=float)
        self.accel = np.asarray(self.accel, dtype=float)
        n = self.t.size
        if self.gyro.shape != (n, 3) or self.accel.shape != (n, 3):
            raise ValueError(
                f"ImuBatch needs t (n,), gyro (n, 3), accel (n, 3); got {self.t.shape}, "
                f"{self.gyro.shape}, {self.accel.shape}"
            )

    def __len__(self):
        return self.t.size


class _FastBatch:
    """Already-checked arrays (the hot path of small pushes skips ImuBatch's conversions)."""

    __slots__ = ("t", "gyro", "accel")

    def __init__(self, t, gyro, accel):
        self.t, self.gyro, self.accel = t, gyro, accel

    def __len__(self):
        return self.t.size


@dataclass
class Event:
    time_s: float
    kind: str  # "phase", "restart", "fault", "info"
    message: str


@dataclass
class Solution:
    phase: str
    time_s: float  # sensor time the attitude refers to
    elapsed_s: float  # since this alignment started
    progress: float  # 0..1 towards "aligned"
    c_b_n: Optional[np.ndarray]  # C_b^n, body RFU -> ENU
    attitude_sigma_rad: np.ndarray  # 1-sigma misalignment (E, N, U); NaN where unknown
    gyro_drift_dph: np.ndarray
    gyro_drift_sigma_dph: np.ndarray
    accel_bias_ug: np.ndarray  # z is not a state: NaN
    accel_bias_sigma_ug: np.ndarray
    coarse_c_b_n: Optional[np.ndarray]
    coarse_time_s: float
    ib0_c_b_n: Optional[np.ndarray]  # the i_b0 (coarse-method) solution at time_s
    counters: dict
    restarts: int
    motion: bool
    gyro_drift_cov_dph2: np.ndarray = field(default_factory=lambda: np.full((3, 3), np.nan))

    @property
    def valid(self) -> bool:
        return self.c_b_n is not None

    @staticmethod
    def _att(c):
        if c is None:
            return None
        e = euler_from_dcm(c)
        q = dcm_to_quat(c)
        return {
            "pitch_deg": math.degrees(e[0]),
            "roll_deg": math.degrees(e[1]),
            "yaw_deg": math.degrees(e[2]),
            "heading_deg": math.degrees(float(heading_from_yaw(e[2]))),
            "quaternion_wxyz": [float(x) for x in q],
        }

    def gyro_drift_enu(self):
        """Drift resolved in ENU (east, north, up) with 1-sigma: the east component is the one
        no stationary alignment can observe."""
        if self.c_b_n is None or not np.all(np.isfinite(self.gyro_drift_cov_dph2)):
            return np.full(3, np.nan), np.full(3, np.nan)
        c = self.c_b_n
        return c @ self.gyro_drift_dph, np.sqrt(np.diag(c @ self.gyro_drift_cov_dph2 @ c.T))

    @property
    def euler_rad(self):
        return None if self.c_b_n is None else euler_from_dcm(self.c_b_n)

    @property
    def quaternion_wxyz(self):
        return None if self.c_b_n is None else dcm_to_quat(self.c_b_n)

    def to_dict(self) -> dict:
        def lst(a):
            return [None if not np.isfinite(x) else float(x) for x in np.asarray(a, dtype=float)]

        sig = np.asarray(self.attitude_sigma_rad, dtype=float)
        return {
            "phase": self.phase,
            "time_s": self.time_s,
            "elapsed_s": self.elapsed_s,
            "progress": self.progress,
            "attitude": self._att(self.c_b_n),
            "attitude_sigma_arcsec": {
                "east": None if not np.isfinite(sig[0]) else float(sig[0] / ARCSEC),
                "north": None if not np.isfinite(sig[1]) else float(sig[1] / ARCSEC),
                "up": None if not np.isfinite(sig[2]) else float(sig[2] / ARCSEC),
            },
            "gyro_drift_dph": lst(self.gyro_drift_dph),
            "gyro_drift_sigma_dph": lst(self.gyro_drift_sigma_dph),
            "gyro_drift_enu_dph": lst(self.gyro_drift_enu()[0]),
            "gyro_drift_enu_sigma_dph": lst(self.gyro_drift_enu()[1]),
            "accel_bias_ug": lst(self.accel_bias_ug),
            "accel_bias_sigma_ug": lst(self.accel_bias_sigma_ug),
            "coarse": None
            if self.coarse_c_b_n is None
            else {"time_s": self.coarse_time_s, "attitude": self._att(self.coarse_c_b_n)},
            "ib0_attitude": self._att(self.ib0_c_b_n),
            "counters": dict(self.counters),
            "restarts": self.restarts,
            "motion": self.motion,
        }


def _qmul(p, q):
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    )


def _propagate(q0, dq):
    """Sequential q_k+1 = q_k * dq_k; returns (edges (K+1, 4))."""
    out = np.empty((dq.shape[0] + 1, 4))
    q = tuple(float(x) for x in q0)
    out[0] = q
    for i, d in enumerate(dq.tolist()):
        w, x, y, z = _qmul(q, d)
        n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
        q = (w * n, x * n, y * n, z * n)
        out[i + 1] = q
    return out


class Ib0Stage:
    """C_b^ib0 from the gyros, dv projected into i_b0, the FIR prefilter, and the loci.

    ``push(dtheta, dv)`` takes the increments of consecutive real epochs. Two streams leave it:

    * the i_b0 loci (coarse alignment) are accumulated from the projected increments, through
      the FIR when ``coarse_prefilter`` is set (needed when the tangential lever-arm term is
      left in the data) and straight otherwise (no start-up transient, no delay);
    * the prefiltered stream for the Kalman filter, delayed by the FIR's D epochs, is
      returned as ``(j, a, q_start, q_end)``: delayed epoch indices, their i_b0 velocity
      increments, and C_b^ib0 (as quaternions) at their two edges.
    """

    def __init__(self, cfg: AlignConfig, dt_epoch: float, gyro_comp_rad_s=(0.0, 0.0, 0.0)):
        self.cfg = cfg
        self.dt = dt_epoch
        self.lat = math.radians(cfg.lat_deg)
        self.lon = math.radians(cfg.lon_deg)
        self.g = float(earth.normal_gravity(self.lat, cfg.height_m))
        self.gyro_comp = np.asarray(gyro_comp_rad_s, dtype=float)
        if cfg.fir_frame == "off":
            self.fir = None
            self.delay = 0
            self.warmup_epochs = 0
        else:
            self.design = design_kaiser_lowpass(1.0 / dt_epoch, cfg.fir_pass_hz, cfg.fir_stop_hz, cfg.fir_atten_db)
            self.fir = StreamingFir(self.design, 3)
            self.delay = self.design.delay_samples
            self.warmup_epochs = self.design.numtaps - 1
        self.coarse_filtered = bool(cfg.coarse_prefilter) and self.fir is not None
        self.k = 0  # real epochs processed
        self.q = np.array([1.0, 0.0, 0.0, 0.0])  # C_b^ib0 at real edge k
        # C_b^ib0 at the most recent real edges (oldest first); enough for the delayed stream
        self._qbuf = self.q[None, :].copy()
        self._qbuf_first = 0
        # loci (coarse alignment)
        self.j_start: Optional[int] = None  # first epoch in the loci
        self.j = None  # edge the loci have reached
        self.V = np.zeros(3)
        self.P = np.zeros(3)
        self.B_g = np.zeros((3, 3))
        self.B_v = np.zeros((3, 3))
        self.B_p = np.zeros((3, 3))
        self.hist_j: list = []
        self.hist_V: list = []
        self._hist_every = max(1, int(round(1.0 / dt_epoch)))
        self._solve_cache = None

    def edge_time(self, k):
        """Seconds since t0 of real edge k."""
        return np.asarray(k, dtype=float) * self.dt

    def q_at_edges(self, idx):
        idx = np.asarray(idx) - self._qbuf_first
        if np.any(idx < 0) or np.any(idx >= self._qbuf.shape[0]):
            raise IndexError("attitude history does not reach that edge")
        return self._qbuf[idx]

    def push(self, dtheta, dv):
        kn = dtheta.shape[0]
        if kn == 0:
            return None
        dq = quat_from_rotvec(dtheta - self.gyro_comp * self.dt)
        q_edges = _propagate(self.q, dq)  # real edges k .. k+kn
        q_start = q_edges[:-1]
        self.q = q_edges[-1]
        k0 = self.k
        self.k += kn
        self._qbuf = np.concatenate([self._qbuf, q_edges[1:]])
        real_idx = np.arange(k0, k0 + kn)

        if self.fir is None:
            a_raw = np.einsum("kij,kj->ki", quat_to_dcm(q_start), dv)
            a_f, j_f = a_raw, real_idx
        elif self.cfg.fir_frame == "ib0":
            a_raw = np.einsum("kij,kj->ki", quat_to_dcm(q_start), dv)
            a_f, j_f = self.fir(a_raw), real_idx - self.delay
        else:  # "body": filter in body axes, project with the attitude D epochs back
            a_raw = np.einsum("kij,kj->ki", quat_to_dcm(q_start), dv)
            y = self.fir(dv)
            j_f = real_idx - self.delay
            a_f = np.zeros_like(y)
            ok = j_f >= 0
            if np.any(ok):
                a_f[ok] = np.einsum("kij,kj->ki", quat_to_dcm(self.q_at_edges(j_f[ok])), y[ok])
        # filtered row i is delayed epoch j_f[i]; valid once the FIR has seen a full window
        valid = real_idx >= self.warmup_epochs
        out = None
        if np.any(valid):
            jv, av = j_f[valid], a_f[valid]
            out = (jv, av, self.q_at_edges(jv), self.q_at_edges(jv + 1))
            if self.coarse_filtered:
                self._accumulate(jv, av)
        if not self.coarse_filtered:
            self._accumulate(real_idx, a_raw)
        keep = self.delay + 2
        if self._qbuf.shape[0] > keep:
            self._qbuf = self._qbuf[-keep:]
        self._qbuf_first = self.k + 1 - self._qbuf.shape[0]
        return out

    def _accumulate(self, j_idx, a):
        """Add epochs j_idx with i_b0 velocity increments a to the loci of eq. (3)-(6)."""
        if self.j_start is None:
            self.j_start = int(j_idx[0])
            self.j = self.j_start
        t_a = float(self.edge_time(self.j_start))
        vi_end = coarse.velocity_locus_interval(t_a, self.edge_time(j_idx + 1), self.lat, self.lon, self.g)
        vi_start = coarse.velocity_locus_interval(t_a, self.edge_time(j_idx), self.lat, self.lon, self.g)
        v_edges = self.V + np.cumsum(a, axis=0)  # V~^ib0 at edges j+1
        v_prev = np.vstack([self.V[None, :], v_edges[:-1]])
        p_edges = self.P + np.cumsum(0.5 * (v_prev + v_edges) * self.dt, axis=0)
        pi = coarse.position_locus_interval(t_a, self.edge_time(j_idx + 1), self.lat, self.lon, self.g)
        self.B_g += coarse.wahba_outer(vi_end - vi_start, a)
        self.B_v += coarse.wahba_outer(vi_end, v_edges)
        self.B_p += coarse.wahba_outer(pi, p_edges)
        self.V = v_edges[-1].copy()
        self.P = p_edges[-1].copy()
        self.j = int(j_idx[-1]) + 1
        sel = ((j_idx + 1 - self.j_start) % self._hist_every) == 0
        if np.any(sel):
            self.hist_j.extend((j_idx[sel] + 1).tolist())
            self.hist_V.extend(v_edges[sel].tolist())

    @property
    def data_s(self) -> float:
        """Seconds of data in the loci."""
        return 0.0 if self.j_start is None else (self.j - self.j_start) * self.dt

    def solve(self, method: Optional[str] = None):
        """C_ib0^i from the loci so far, or None when there is too little data."""
        method = method or self.cfg.coarse_method
        key = (self.j, method)
        if self._solve_cache is not None and self._solve_cache[0] == key:
            return self._solve_cache[1]
        c = self._solve(method)
        self._solve_cache = (key, c)
        return c

    def _solve(self, method):
        if self.data_s < MIN_COARSE_DATA_S:
            return None
        if method == "wahba_gravity":
            return coarse.solve_wahba(self.B_g)
        if method == "wahba_velocity":
            return coarse.solve_wahba(self.B_v)
        if method == "wahba_position":
            return coarse.solve_wahba(self.B_p)
        # paper (7): epochs t_k1 ~ t_k2 / 2 and t_k2 = now
        if len(self.hist_j) < 2:
            return None
        t_a = float(self.edge_time(self.j_start))
        target = self.j_start + (self.j - self.j_start) / 2.0
        i1 = int(np.argmin(np.abs(np.asarray(self.hist_j) - target)))
        vi = coarse.velocity_locus_interval(
            t_a, self.edge_time(np.array([self.hist_j[i1], self.j])), self.lat, self.lon, self.g
        )
        return coarse.solve_two_epoch(
            vi[0], vi[1], np.asarray(self.hist_V[i1]), self.V, orthonormal=(method == "two_epoch")
        )

    def attitude(self, c_ib0_i, t_rel=None, q=None):
        """C_b^n at t_rel seconds since t0 (default: the last real edge) from C_ib0^i, eq. (1)."""
        t_rel = float(self.edge_time(self.k)) if t_rel is None else float(t_rel)
        q = self.q if q is None else q
        return coarse.attitude_from_ib0(c_ib0_i, quat_to_dcm(q), t_rel, self.lat, self.lon)


class FineStage:
    """The 10-state Kalman filter on the delayed filtered stream, closed loop on the
    misalignment (fed into C_ib0^i) and the velocity, open loop on the sensor errors."""

    def __init__(self, cfg: AlignConfig, ib0: Ib0Stage, c_ib0_i):
        self.cfg = cfg
        self.ib0 = ib0
        self.c_ib0_i = np.array(c_ib0_i, dtype=float)
        self.lat, self.lon, self.g = ib0.lat, ib0.lon, ib0.g
        self.dt = ib0.dt
        self.m = int(round(cfg.epoch_hz / cfg.kf_rate_hz))
        self.dt_kf = self.m * self.dt
        self.g_n = earth.gravity_n(self.lat, cfg.height_m)
        self.w_ie_n = earth.omega_ie_n(self.lat)
        self.v = np.zeros(3)
        sigma0 = np.array(
            [cfg.kf_velocity_sigma0_mps] * 2
            + [cfg.kf_tilt_sigma0_arcsec * ARCSEC] * 2
            + [math.radians(cfg.kf_heading_sigma0_deg)]
            + [cfg.kf_accel_bias_sigma0_ug * UG] * 2
            + [cfg.kf_gyro_drift_sigma0_dph * DPH] * 3
        )
        self.kf = FineAlignmentKf(sigma0, cfg.kf_velocity_meas_sigma_mps)
        self.q_psd = process_noise_psd(
            math.radians(cfg.kf_gyro_arw_deg_rth) / 60.0, cfg.kf_accel_vrw_mps_rth / 60.0
        )
        self.j_update = max(ib0.k - ib0.delay, 0)  # delayed edge of the last update
        self._pend_j: list = []
        self._pend_a: list = []
        self._pend_q: list = []
        self.last_f = None
        self.n_updates = 0
        self.last_innovation = np.zeros(2)
        self.last_innovation_cov = np.eye(2)
        self._corr_cache = None

    def push(self, j_idx, a, q_s, q_e):
        self._pend_j.append(j_idx)
        self._pend_a.append(a)
        self._pend_q.append(q_e)
        n = sum(x.size for x in self._pend_j)
        if n < self.m:
            return
        jj = np.concatenate(self._pend_j)
        aa = np.concatenate(self._pend_a)
        qq = np.concatenate(self._pend_q)
        nb = n // self.m
        for b in range(nb):
            sl = slice(b * self.m, (b + 1) * self.m)
            self._step(jj[sl], aa[sl], qq[sl])
        rest = slice(nb * self.m, n)
        self._pend_j = [jj[rest]]
        self._pend_a = [aa[rest]]
        self._pend_q = [qq[rest]]

    def _step(self, jj, aa, q_end):
        t_mid = (jj + 0.5) * self.dt
        c_in = coarse.c_i_n(t_mid, self.lat, self.lon)  # (m, 3, 3)
        dv_n = np.einsum("kij,kj->ki", c_in @ self.c_ib0_i, aa)
        f_n = dv_n.sum(axis=0) / self.dt_kf
        h = len(jj) // 2  # the block's middle edge is the end of epoch h-1
        j_mid = int(jj[h - 1]) + 1 if h > 0 else int(jj[0]) + 1
        q_mid = q_end[h - 1] if h > 0 else q_end[0]
        c_b_n = coarse.attitude_from_ib0(self.c_ib0_i, quat_to_dcm(q_mid), j_mid * self.dt, self.lat, self.lon)
        f = system_matrix(self.lat, self.cfg.height_m, c_b_n, f_n, self.v)
        phi, qd = discretize(f, self.q_psd, self.dt_kf)
        self.kf.predict(phi, qd)
        self.v = self.v + dv_n.sum(axis=0) + (self.g_n - 2.0 * np.cross(self.w_ie_n, self.v)) * self.dt_kf
        self.last_innovation, self.last_innovation_cov = self.kf.update(self.v[:2])
        x = self.kf.x
        self.v[:2] -= x[0:2]
        j_end = int(jj[-1]) + 1
        c_n_i = coarse.c_i_n(j_end * self.dt, self.lat, self.lon).T
        self.c_ib0_i = dcm_from_rotvec(c_n_i @ x[2:5]) @ self.c_ib0_i
        self.kf.reset_states(range(5))
        self.j_update = j_end
        self.last_f = f
        self.n_updates += 1

    def correction_to(self, k):
        """Mean and covariance of the error state propagated from the last update to real edge k."""
        key = (k, self.n_updates)
        if self._corr_cache is not None and self._corr_cache[0] == key:
            return self._corr_cache[1]
        self._corr_cache = (key, self._correction_to(k))
        return self._corr_cache[1]

    def _correction_to(self, k):
        x = self.kf.x
        p = self.kf.P
        dt = (k - self.j_update) * self.dt
        if self.last_f is None or dt <= 0:
            return x, p
        phi, qd = discretize(self.last_f, self.q_psd, dt)
        return phi @ x, phi @ p @ phi.T + qd

    def attitude(self, k, t_rel, q):
        """C_b^n at t_rel (attitude q, near real edge k) with the drift accumulated since the
        last update removed, and the misalignment 1-sigma."""
        x, p = self.correction_to(k)
        c = self.ib0.attitude(self.c_ib0_i, t_rel, q)
        return dcm_from_rotvec(x[2:5]) @ c, np.sqrt(np.diag(p)[2:5])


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
                win = np.asarray(self._dt_window)
                self._dt_window = []
                med = float(np.median(win))
                if abs(med - nom) > 0.2 * nom:
                    # the window was judged against the old rate: judge it again
                    self._count_bridged(win, nom, sign=-1)
                    self._count_bridged(win, med)
                    self._counters["rate_changes"] += 1
                    self._event(t[-1], "info", f"IMU rate changed from {1 / nom:.1f} Hz to {1 / med:.1f} Hz")
                    self._nominal_dt = med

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
        t_last = self._pend_t[-1] if self._pend_t.size else t_edge
        if t_last <= t_edge or self._pend_t.size < 2:
            return np.zeros(3), 0.0
        dth, _ = epoch_increments(
            self._pend_t, self._pend_g, self._pend_a, np.array([t_edge, t_last]),
            self.config.lever_arm_m, self.config.lever_arm_mode,
        )
        return dth[0], float(t_last - t_edge)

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
