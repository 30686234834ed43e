"""The aligner's two stages on the epoch stream: the i_b0 stage (attitude from the gyros,
projection, FIR, loci, coarse solve) and the fine stage (the 10-state Kalman filter)."""

from __future__ import annotations

import math
from typing import Optional

import numpy as np
from scipy.linalg import expm

from . import coarse, earth
from .config import AlignConfig
from .fir import StreamingFir, design_kaiser_lowpass
from .floors import bias_to_misalignment
from .kalman import FineAlignmentKf, discretize, process_noise_psd
from .kalman import system_matrix
from .levelling import levelling_attitude, levelling_scatter_sigma, levelling_tilt_sigma
from .rotations import cross3, dcm_from_rotvec, quat_from_rotvec, quat_propagate, quat_to_dcm
from .units import ARCSEC, DPH, UG  # noqa: F401  (the aligner imports them from here)

#: the loci must hold this much data before a coarse solution is given
MIN_COARSE_DATA_S = 10.0
#: levelling gives an attitude from this much data on (its sigma says how good it is)
LEVELLING_MIN_S = 0.5
#: levelling averages the specific force over the last this many seconds: longer would lower
#: the noise (1/sqrt(T)) but, while the heading is unknown, the earth's rotation over the
#: window tilts the result by up to Omega cos L T (12.7"/s at 32°)
LEVELLING_WINDOW_S = 1.0


class Loci:
    """The i_b0 loci of eq. (3)-(6) and the sums the coarse solvers need (O(1) memory)."""

    def __init__(self, stage: "Ib0Stage"):
        self.st = stage
        self.j_start: Optional[int] = None  # first epoch in the loci
        self.j = None  # edge the loci have reached
        self.V = np.zeros(3)
        self.P = np.zeros(3)
        self.B_g = np.zeros((3, 3))
        self.B_v = np.zeros((3, 3))
        self.B_p = np.zeros((3, 3))
        self.M_g = np.zeros((3, 3))  # sum of r r^T of the gravity locus (its Fisher information)
        self.M1_g = np.zeros((3, 3))  # the same weighted by time (the fit's response to a drift)
        self.hist_j: list = []
        self.hist_V: list = []
        self._hist_every = max(1, int(round(1.0 / stage.dt)))

    @property
    def data_s(self) -> float:
        """Seconds of data in the loci."""
        return 0.0 if self.j_start is None else (self.j - self.j_start) * self.st.dt

    def accumulate(self, j_idx, a):
        """Add epochs j_idx with i_b0 velocity increments a to the loci of eq. (3)-(6)."""
        st = self.st
        if self.j_start is None:
            self.j_start = int(j_idx[0])
            self.j = self.j_start
            # the loci's start is fixed: V^i and P^i there once, and V^i at the edge reached
            # (each epoch's start is the previous one's end: computed once, kept)
            t_a = float(st.edge_time(self.j_start))
            self._at_start = (coarse.velocity_locus_i(t_a, st.lat, st.lon, st.g),
                              coarse.position_locus_i(t_a, st.lat, st.lon, st.g))
            self._vi_reached = (self.j_start, None)
        t_a = float(st.edge_time(self.j_start))
        v_a, p_a = self._at_start
        t_end = st.edge_time(j_idx + 1)
        vi_end = coarse.velocity_locus_interval(t_a, t_end, st.lat, st.lon, st.g, v_a)
        j_r, vi_r = self._vi_reached
        if vi_r is not None and j_r == int(j_idx[0]):  # (epochs j_idx are consecutive)
            vi_start = vi_r if j_idx.size == 1 else np.concatenate([vi_r, vi_end[:-1]])
        else:
            vi_start = coarse.velocity_locus_interval(t_a, st.edge_time(j_idx), st.lat, st.lon, st.g, v_a)
        self._vi_reached = (int(j_idx[-1]) + 1, vi_end[-1:])
        v_edges = self.V + np.cumsum(a, axis=0)  # V~^ib0 at edges j+1
        v_prev = np.concatenate([self.V[None, :], v_edges[:-1]])
        p_edges = self.P + np.cumsum(0.5 * (v_prev + v_edges) * st.dt, axis=0)
        pi = coarse.position_locus_interval(t_a, t_end, st.lat, st.lon, st.g, v_a, p_a)
        self.B_g += coarse.wahba_outer(vi_end - vi_start, a)
        r = vi_end - vi_start
        self.M_g += coarse.wahba_outer(r, r)
        self.M1_g += coarse.wahba_outer(r, r, st.edge_time(j_idx + 0.5))
        self.B_v += coarse.wahba_outer(vi_end, v_edges)
        self.B_p += coarse.wahba_outer(pi, p_edges)
        self.V = v_edges[-1].copy()
        self.P = p_edges[-1].copy()
        self.j = int(j_idx[-1]) + 1
        # every _hist_every-th edge since the start (j_idx are consecutive: a strided slice)
        first = -(int(j_idx[0]) + 1 - self.j_start) % self._hist_every
        if first < j_idx.size:
            self.hist_j.extend((j_idx[first :: self._hist_every] + 1).tolist())
            self.hist_V.extend(v_edges[first :: self._hist_every].tolist())

    def solve(self, method):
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
        st = self.st
        t_a = float(st.edge_time(self.j_start))
        target = self.j_start + (self.j - self.j_start) / 2.0
        i1 = int(np.argmin(np.abs(np.asarray(self.hist_j) - target)))
        vi = coarse.velocity_locus_interval(
            t_a, st.edge_time(np.array([self.hist_j[i1], self.j])), st.lat, st.lon, st.g
        )
        if method == "two_epoch_triad":
            return coarse.solve_two_epoch_triad(vi[0], vi[1], np.asarray(self.hist_V[i1]), self.V)
        return coarse.solve_two_epoch(
            vi[0], vi[1], np.asarray(self.hist_V[i1]), self.V, orthonormal=(method == "two_epoch")
        )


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
        self._comp = bool(np.any(self.gyro_comp))  # (subtracting zeros changes nothing)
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
        # loci (coarse alignment): straight from the projected increments, and (with
        # coarse_prefilter) through the FIR; the filtered ones are used once they hold
        # MIN_COARSE_DATA_S of data (the FIR's start-up costs its length), so a short
        # alignment still has a coarse solution
        self.loci_raw = Loci(self)
        self.loci_fir = Loci(self) if self.coarse_filtered else None
        self._solve_cache = None
        # the last LEVELLING_WINDOW_S of projected increments and mean body rates, kept while
        # no coarse solution can exist (the levelling's data)
        self._lev_n = max(1, int(round(LEVELLING_WINDOW_S / dt_epoch)))
        self._lev_until = int(round(MIN_COARSE_DATA_S / dt_epoch)) + self._lev_n
        self._lev_a = np.zeros((0, 3))
        self._lev_w = np.zeros((0, 3))
        self._lev_cache = None  # (edge, its _levelling_window)

    def edge_time(self, k):
        """Seconds since t0 of real edge k."""
        return np.asarray(k, dtype=float) * self.dt

    def q_at_edges(self, idx):
        idx = np.asarray(idx) - self._qbuf_first
        if idx.size and (idx.min() < 0 or idx.max() >= self._qbuf.shape[0]):
            raise IndexError("attitude history does not reach that edge")
        return self._qbuf[idx]

    def _q_span(self, j0, n):
        """C_b^ib0 at the n + 1 consecutive edges j0 .. j0 + n (a view of the history)."""
        i0 = j0 - self._qbuf_first
        if i0 < 0 or i0 + n + 1 > self._qbuf.shape[0]:
            raise IndexError("attitude history does not reach that edge")
        return self._qbuf[i0 : i0 + n + 1]

    def push(self, dtheta, dv):
        kn = dtheta.shape[0]
        if kn == 0:
            return None
        dq = quat_from_rotvec(dtheta - self.gyro_comp * self.dt if self._comp else dtheta)
        q_edges = quat_propagate(self.q, dq)  # real edges k .. k+kn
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
        if k0 < self._lev_until:
            self._lev_a = np.concatenate([self._lev_a, a_raw])[-self._lev_n:]
            self._lev_w = np.concatenate([self._lev_w, dtheta / self.dt])[-self._lev_n:]
        # filtered row i is delayed epoch j_f[i]; valid once the FIR has seen a full window
        # (rows are consecutive epochs: the valid ones are those from n_skip on)
        n_skip = max(self.warmup_epochs - k0, 0)
        # the raw loci take the epochs up to the one at which the filtered loci come to hold
        # MIN_COARSE_DATA_S (then they are frozen: see `loci`), counted epoch by epoch, so
        # that where they stop does not depend on how the epochs were cut into pushes
        n_raw = kn if self.loci_fir is None else self._raw_epochs(n_skip, j_f[n_skip:])
        out = None
        if n_skip < kn:
            jv, av = j_f[n_skip:], a_f[n_skip:]
            qv = self._q_span(int(jv[0]), jv.size)
            out = (jv, av, qv[:-1], qv[1:])
            if self.loci_fir is not None:
                self.loci_fir.accumulate(jv, av)
        if n_raw:
            self.loci_raw.accumulate(real_idx[:n_raw], a_raw[:n_raw])
        keep = self.delay + 2
        if self._qbuf.shape[0] > keep:
            self._qbuf = self._qbuf[-keep:]
        self._qbuf_first = self.k + 1 - self._qbuf.shape[0]
        return out

    def _raw_epochs(self, n_skip: int, jv) -> int:
        """How many of a push's epochs go into the raw loci: those after which the filtered
        loci (before this push's delayed epochs ``jv``, the FIR's valid output from the
        push's epoch ``n_skip`` on, are added) still hold less than MIN_COARSE_DATA_S."""
        f = self.loci_fir
        if f.data_s >= MIN_COARSE_DATA_S:
            return 0
        if jv.size == 0:
            return n_skip
        j_start = f.j_start if f.j_start is not None else int(jv[0])
        # (the same product as Loci.data_s: the count is that of edge-by-edge pushes)
        return n_skip + int(np.count_nonzero((jv + 1 - j_start) * self.dt < MIN_COARSE_DATA_S))

    @property
    def loci(self) -> "Loci":
        """The loci the coarse solution comes from now: the raw ones (frozen once the filtered
        ones hold MIN_COARSE_DATA_S) until the filtered ones hold as much data, so that the
        switch never throws information away (switching at MIN_COARSE_DATA_S made the heading
        sigma jump from 6.6' to 29' at 41 s of the paper run)."""
        f = self.loci_fir
        if f is not None and f.data_s >= MIN_COARSE_DATA_S and f.data_s >= self.loci_raw.data_s:
            return f
        return self.loci_raw

    @property
    def data_s(self) -> float:
        """Seconds of data in the loci."""
        return self.loci.data_s

    def solve(self, method: Optional[str] = None):
        """C_ib0^i from the loci so far, or None when there is too little data."""
        method = method or self.cfg.coarse_method
        loci = self.loci
        key = (loci is self.loci_fir, loci.j, method)
        if self._solve_cache is not None and self._solve_cache[0] == key:
            return self._solve_cache[1]
        c = loci.solve(method)
        self._solve_cache = (key, c)
        return c

    def _fisher(self):
        var = (self.cfg.kf_accel_vrw_mps_rth / 60.0) ** 2 * self.dt
        m = self.loci.M_g
        return (np.trace(m) * np.eye(3) - m) / var, var

    def misalignment_cov_n(self):
        """Cramér-Rao covariance [rad^2] of the gravity-locus fit's misalignment, resolved in
        n at the last real edge, for white velocity noise of the configured VRW: the fit
        a_k = C_i^ib0 r_k + n_k has Fisher information sum([r_k x]^T [r_k x]) / sigma^2 for a
        small rotation of C_ib0^i. The FIR adds no information (the signal lies far inside its
        pass band), so the raw-increment sigma holds with the prefilter too. The sensor
        errors' share is :func:`coarse_prior`'s."""
        info, _ = self._fisher()
        c = coarse.c_i_n(float(self.edge_time(self.k)), self.lat, self.lon)
        return c @ np.linalg.inv(info) @ c.T

    def drift_response_n(self, c_b_n):
        """3 x 3 matrix: the misalignment (n, at the last real edge) that a constant gyro drift
        eps (body axes) leaves in the gravity-locus fit, phi = R eps. The drift turns the
        i_b0 frame by eps t; the linearised fit averages that with the weights of its Fisher
        information, (sum t_k [r_k x]^T [r_k x]) F^-1, and the attitude now carries the rest
        up to T. Its heading row is the gyrocompass floor -eps_E / (Omega cos L), its tilt
        rows the drift since the fit's weighted mean time (measured: both to 1 %)."""
        info, var = self._fisher()
        m1 = self.loci.M1_g
        n1 = (np.trace(m1) * np.eye(3) - m1) / var
        t = float(self.edge_time(self.k))
        c = coarse.c_i_n(t, self.lat, self.lon)
        return c @ (np.linalg.solve(info, n1) - t * np.eye(3)) @ c.T @ np.asarray(c_b_n, dtype=float)

    def levelling(self, yaw_rad, heading_sigma, t_rel=None, q=None, sample_dt_s=0.01):
        """C_b^n by levelling (:mod:`.levelling`) from the i_b0 velocity increments of the last
        LEVELLING_WINDOW_S (fewer at the start), at yaw ``yaw_rad``, and the tilt 1-sigma [rad]
        of its noise, sway residue and the earth's rotation since the window's mean time seen
        through a heading of 1-sigma ``heading_sigma``; (None, nan) before LEVELLING_MIN_S of
        data or once its data are no longer kept. ``sample_dt_s``: the IMU's sample interval (the
        gyro noise of the lever-arm velocity at the window's two edges is one sample's)."""
        n = self._lev_a.shape[0]
        if n * self.dt < LEVELLING_MIN_S - 1e-9 or self.k >= self._lev_until:
            return None, float("nan")
        t_rel = float(self.edge_time(self.k)) if t_rel is None else float(t_rel)
        q = self.q if q is None else q
        t_a, t_b, v_i, sum_a, sig = self._levelling_window(sample_dt_s)
        up_b = quat_to_dcm(q).T @ sum_a  # the window's mean, in today's body axes
        up_n = coarse.c_i_n(t_rel, self.lat, self.lon) @ v_i  # its direction in n: vertical but for
        c = levelling_attitude(up_b, up_n, yaw_rad)  # the earth's turn since the mean time
        # up_n leans from the vertical by Omega cos L (t - t_mean); turning about it by a
        # heading error d tilts by 2 sin(d/2) times that (rms sqrt(2) for an unknown heading)
        lean = earth.OMEGA_IE * math.cos(self.lat) * (t_rel - 0.5 * (t_a + t_b))
        return c, math.hypot(sig, lean * min(heading_sigma, math.sqrt(2.0)))

    def _levelling_window(self, sample_dt_s):
        """What :meth:`levelling` takes from its window, which changes only at an edge (kept
        until the next, as every output between edges asks for it): the window's times t_a,
        t_b, the inertial locus over it, the sum of its i_b0 increments, and the tilt 1-sigma
        of its noise and sway residue."""
        key = (self.k, sample_dt_s)
        if self._lev_cache is not None and self._lev_cache[0] == key:
            return self._lev_cache[1]
        n = self._lev_a.shape[0]
        t_a, t_b = float(self.edge_time(self.k - n)), float(self.edge_time(self.k))
        v_i = coarse.velocity_locus_interval(t_a, t_b, self.lat, self.lon, self.g)
        r = np.asarray(self.cfg.lever_arm_m, dtype=float)
        frac = self.cfg.lever_arm_sigma_frac if self.cfg.lever_arm_mode == "full" else 1.0
        dv_la = frac * float(np.linalg.norm(cross3(self._lev_w[-1] - self._lev_w[0], r)))
        if self.cfg.lever_arm_mode == "full":
            # eq. (9)'s velocity at the two edges, from one gyro sample each: its white noise
            w_noise = math.radians(self.cfg.kf_gyro_arw_deg_rth) / 60.0 / math.sqrt(sample_dt_s)
            dv_la = math.hypot(dv_la, math.sqrt(2.0) * w_noise * float(np.linalg.norm(r)))
        sig = levelling_tilt_sigma(n * self.dt, self.g, self.cfg.kf_accel_vrw_mps_rth / 60.0, dv_la)
        sig = max(sig, levelling_scatter_sigma(self._lev_a / self.dt, self.g))
        self._lev_cache = (key, (t_a, t_b, v_i, self._lev_a.sum(axis=0), sig))
        return self._lev_cache[1]

    def attitude(self, c_ib0_i, t_rel=None, q=None):
        """C_b^n at t_rel seconds since t0 (default: the last real edge) from C_ib0^i, eq. (1)."""
        c_i_n, c_b_ib0 = self.attitude_factors(t_rel, q)
        return c_i_n @ c_ib0_i @ c_b_ib0

    def attitude_factors(self, t_rel=None, q=None):
        """(C_i^n(t_rel), C_b^ib0) of eq. (1), C_b^n = C_i^n C_ib0^i C_b^ib0, for a caller that
        builds the attitude of several C_ib0^i at one instant (the same products as
        :func:`.coarse.attitude_from_ib0`, in its order)."""
        t_rel = float(self.edge_time(self.k)) if t_rel is None else float(t_rel)
        q = self.q if q is None else q
        return coarse.c_i_n(t_rel, self.lat, self.lon), quat_to_dcm(q)


def coarse_prior(cfg: AlignConfig, ib0: "Ib0Stage", c_ib0_i, sigma0):
    """Prior covariance of the 10 states at the start of the fine stage, from what the coarse
    solution knows: the locus fit's Cramér-Rao covariance, plus the misalignment the sensor
    errors (priors sigma0[5:10]) leave in it, correlated with those sensor-error states.

    A fixed prior (the old 1° heading) throws the coarse heading away, so a short alignment
    came out worse than the coarse solution it started from."""
    c_b_n = ib0.attitude(c_ib0_i)
    a = bias_to_misalignment(c_b_n, ib0.lat, ib0.g)
    if cfg.coarse_method == "wahba_gravity":
        a[:, 2:5] = ib0.drift_response_n(c_b_n)
    s_sens = np.diag(np.asarray(sigma0[5:10], dtype=float) ** 2)
    p = np.zeros((10, 10))
    p[0:2, 0:2] = np.diag(np.asarray(sigma0[0:2], dtype=float) ** 2)
    extra = cfg.kf_prior_tilt_extra_arcsec * ARCSEC
    p[2:5, 2:5] = ib0.misalignment_cov_n() + a @ s_sens @ a.T + np.diag([extra**2, extra**2, 0.0])
    p[2:5, 5:10] = a @ s_sens
    p[5:10, 2:5] = (a @ s_sens).T
    p[5:10, 5:10] = s_sens
    return p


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
        if cfg.kf_prior == "coarse":
            p0 = coarse_prior(cfg, ib0, c_ib0_i, sigma0)
            sigma0 = np.sqrt(np.diag(p0))
        self.kf = FineAlignmentKf(sigma0, cfg.kf_velocity_meas_sigma_mps)
        if cfg.kf_prior == "coarse":
            self.kf.set_covariance(p0)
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
        self._phi_pow = None  # (n_updates, n, Phi(n dt), Phi(dt)) since the last update
        self._sens_cache = None
        self._state_cache = None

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
        self.v = self.v + dv_n.sum(axis=0) + (self.g_n - 2.0 * cross3(self.w_ie_n, self.v)) * self.dt_kf
        self.last_innovation, self.last_innovation_cov = self.kf.update(self.v[:2])
        x = self.kf.x
        self.v[:2] -= x[0:2]
        if self.cfg.kf_vertical == "zero":
            self.v[2] = 0.0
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

    def state(self):
        """(x, P) of the filter in SI units (they change only at an update: kept until the
        next one; not to be written)."""
        if self._state_cache is None or self._state_cache[0] != self.n_updates:
            self._state_cache = (self.n_updates, self.kf.x, self.kf.P)
        return self._state_cache[1], self._state_cache[2]

    def _correction_to(self, k):
        x, p = self.state()
        n = k - self.j_update
        if self.last_f is None or n <= 0:
            return x, p
        phi, qd = discretize(self.last_f, self.q_psd, n * self.dt, self._phi_epochs(n))
        return phi @ x, phi @ p @ phi.T + qd

    def _phi_epochs(self, n):
        """Phi over n epochs since the last update, F held at the update's (eq. (17)). The
        edges between two updates ask for n, n + 1, ...: Phi((n + 1) dt) = Phi(n dt) Phi(dt),
        so they cost two expm per update, not one each (the same matrix to rounding, ~1e-15)."""
        c = self._phi_pow
        if c is not None and c[0] == self.n_updates and c[1] == n:
            return c[2]
        if c is not None and c[0] == self.n_updates and c[1] == n - 1:
            step = expm(self.last_f * self.dt) if c[3] is None else c[3]
            phi = c[2] @ step
        else:
            phi, step = expm(self.last_f * (n * self.dt)), None
        self._phi_pow = (self.n_updates, n, phi, step)
        return phi

    def attitude(self, k, t_rel, q):
        """C_b^n at t_rel (attitude q, near real edge k) with the drift accumulated since the
        last update removed, and the misalignment 1-sigma."""
        return self.correct(k, self.ib0.attitude(self.c_ib0_i, t_rel, q))

    def correct(self, k, c):
        """:meth:`attitude` from the uncorrected C_b^n ``c`` = eq. (1) with C_ib0^i of the
        filter (for a caller that needs ``c`` as well)."""
        x, p = self.correction_to(k)
        return dcm_from_rotvec(x[2:5]) @ c, np.sqrt(np.diag(p)[2:5])

    def sensor_estimates(self) -> dict:
        """The sensor-error estimates as Solution fields (they change only at an update:
        kept until the next one; the arrays are shared, not to be written)."""
        if self._sens_cache is None or self._sens_cache[0] != self.n_updates:
            x, p = self.state()
            sig = np.sqrt(np.diag(p))
            self._sens_cache = (self.n_updates, dict(
                gyro_drift_dph=x[7:10] / DPH, gyro_drift_sigma_dph=sig[7:10] / DPH,
                accel_bias_ug=np.array([x[5], x[6], np.nan]) / UG,
                accel_bias_sigma_ug=np.array([sig[5], sig[6], np.nan]) / UG,
                gyro_drift_cov_dph2=p[7:10, 7:10] / DPH**2))
        return self._sens_cache[1]
