"""Strapdown increments over fixed-length epochs: angle and velocity increments with coning
and sculling (rotation) compensation, from rate and specific-force samples at any rate.

Samples are treated as instantaneous values varying linearly between sample times; epoch
edges that fall between samples are interpolated, so epochs have an exact fixed length
whatever the IMU's rate, jitter or bridged drop-outs. Within an epoch the body rotation is
small (< 1e-3 rad on a pad), so second-order formulas are exact to ~1e-10 rad:

    dtheta = sum(alpha_j) + 1/2 sum(theta_{j-1} x alpha_j)          (Bortz, 2nd order)
    dv     = sum(beta_j)  + sum(theta_mid_j x beta_j)               (rotation + sculling)

with alpha_j, beta_j the trapezoidal angle and velocity increments of sub-interval j and
theta the angle accumulated since the epoch start; dv is resolved in the body axes at the
epoch start. Increments of each epoch are summed sequentially (cumsum), so an epoch gives
bit-identical results whether it is processed alone or with thousands of others.
"""

from __future__ import annotations

import numpy as np

from ._carry_sums import coning_sums
from .lever_arm import lever_arm_centrifugal, lever_arm_velocity
from .rotations import cross3, dcm_from_rotvec

LEVER_ARM_MODES = ("none", "centrifugal", "full")


def _interp_rows(t, y, tq, idx):
    t0, t1 = t[idx], t[idx + 1]
    w = ((tq - t0) / (t1 - t0))[:, None]
    return y[idx] + w * (y[idx + 1] - y[idx])


def epoch_increments(t, gyro, accel, edges, lever_arm_m=(0.0, 0.0, 0.0), lever_arm_mode="centrifugal"):
    """Angle and velocity increments of the epochs between consecutive ``edges``.

    Parameters
    ----------
    t : (m,) strictly increasing sample times [s]; ``t[0] <= edges[0]``, ``t[-1] >= edges[-1]``.
    gyro : (m, 3) angular rate omega_ib^b [rad/s].
    accel : (m, 3) specific force f^b [m/s^2].
    edges : (K+1,) epoch edge times [s].
    lever_arm_m : lever arm r from the sway centre to the IMU, body axes [m].
    lever_arm_mode : ``"none"``; ``"centrifugal"`` removes omega x (omega x r) from every
        accelerometer sample (paper eq. (9), the tangential part is left to the FIR);
        ``"full"`` removes the whole of (9) through its exact integral, the change of
        C (omega x r) over the epoch.

    Returns
    -------
    dtheta : (K, 3) rotation vector of each epoch [rad].
    dv : (K, 3) velocity increment in the body axes at the epoch start [m/s].

    References
    ----------
    Bortz rotation vector and rotation/sculling terms to second order: Savage, Strapdown
    Analytics (2000), ch. 7; Titterton & Weston (2004) §11.2. Lever arm: the paper, eq. (9).
    """
    t = np.asarray(t, dtype=float)
    gyro = np.asarray(gyro, dtype=float)
    accel = np.asarray(accel, dtype=float)
    edges = np.asarray(edges, dtype=float)
    if lever_arm_mode not in LEVER_ARM_MODES:
        raise ValueError(f"lever_arm_mode must be one of {LEVER_ARM_MODES}")
    k = edges.size - 1
    if k <= 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    if t.size < 2 or t[0] > edges[0] or t[-1] < edges[-1]:
        raise ValueError("samples must cover the epoch edges")
    r = np.asarray(lever_arm_m, dtype=float)
    if lever_arm_mode == "centrifugal" and np.any(r):
        accel = accel - lever_arm_centrifugal(gyro, r)

    m = t.size
    # rates and forces side by side (m, 6): every step below is the same for both, so
    # each costs one numpy call instead of two (a gateway integrates one epoch per call)
    y = np.concatenate([gyro, accel], axis=1)
    eidx = np.clip(np.searchsorted(t, edges, side="right") - 1, 0, m - 2)
    y_edge = _interp_rows(t, y, edges, eidx)

    # nodes of epoch i: edge i, the samples strictly inside, edge i+1; padded by repeating
    # the closing edge (zero-length sub-intervals contribute exactly zero)
    lo = np.searchsorted(t, edges[:-1], side="right")
    hi = np.searchsorted(t, edges[1:], side="left")
    if k == 1:  # one epoch (a streaming edge): no padding, the same nodes by concatenation
        i0, i1 = int(lo[0]), int(hi[0])
        tt = np.concatenate([edges[:1], t[i0:i1], edges[1:]])[None, :]
        yy = np.concatenate([y_edge[:1], y[i0:i1], y_edge[1:]])[None, :, :]
    else:
        cnt = hi - lo
        width = int(cnt.max()) + 2
        j = np.arange(width)[None, :]
        # index into the concatenation [samples ; edges]
        sample_pos = lo[:, None] + j - 1
        node = np.where(j == 0, m + np.arange(k)[:, None],
                        np.where(j <= cnt[:, None], sample_pos, m + 1 + np.arange(k)[:, None]))
        tt = np.concatenate([t, edges])[node]
        yy = np.concatenate([y, y_edge])[node]

    dtau = np.diff(tt, axis=1)[:, :, None]
    ab = 0.5 * (yy[:, 1:] + yy[:, :-1]) * dtau
    alpha, beta = ab[..., :3], ab[..., 3:]
    theta = np.cumsum(alpha, axis=1)
    theta_prev = np.concatenate([np.zeros((k, 1, 3)), theta[:, :-1]], axis=1)
    # coning theta_prev x alpha and rotation/sculling theta_mid x beta in one cross product
    cr = cross3(np.stack([theta_prev, theta_prev + 0.5 * alpha]), np.stack([alpha, beta]))
    coning, scull = np.cumsum(cr, axis=2)[:, :, -1]
    dtheta = theta[:, -1] + 0.5 * coning
    dv = np.cumsum(beta, axis=1)[:, -1] + scull
    w_edge = y_edge[:, :3]

    if lever_arm_mode == "full" and np.any(r):
        v_la = lever_arm_velocity(w_edge, r)  # (K+1, 3) at each edge, body axes of that edge
        c_end = dcm_from_rotvec(dtheta)  # C_{b(end)}^{b(start)}
        dv = dv - (np.einsum("kij,kj->ki", c_end, v_la[1:]) - v_la[:-1])
    return dtheta, dv


class RotationSince:
    """The rotation vector from ``t_from`` to the newest sample, kept up to date as samples
    arrive: the trapezoid and second-order coning term of :func:`epoch_increments` for a
    partial epoch,

        theta = sum(alpha_j),   dtheta = theta + 1/2 sum(theta_{j-1} x alpha_j)

    with the first node interpolated at ``t_from``. A low-latency output needs it for every
    block of ~20 samples: kept as running sums, an output costs the new samples only, and
    the result does not depend on how the samples were cut into blocks (bit for bit). The
    sums run in C, one call per block (``_carry_sums.coning_sums``): on a block that small
    numpy's per-call cost is ~3x the whole loop's, and a Python loop pays a step and a float
    object per value (the arithmetic and its order are those of the array formulas above).
    """

    __slots__ = ("t_from", "_t", "_w", "_started", "_theta", "_coning", "t_last")

    def __init__(self, t_from: float):
        self.t_from = float(t_from)
        self._t = None  # last node: time and rate (floats)
        self._w = None
        self._started = False  # a node at or after t_from exists
        self._theta = (0.0, 0.0, 0.0)
        self._coning = (0.0, 0.0, 0.0)
        self.t_last = None  # newest sample time past t_from (None: none yet)

    def copy(self) -> "RotationSince":
        c = RotationSince.__new__(RotationSince)
        c.t_from, c._t, c._w, c._started = self.t_from, self._t, self._w, self._started
        c._theta, c._coning, c.t_last = self._theta, self._coning, self.t_last
        return c

    def extend(self, t, gyro):
        """Add samples (increasing times, later than those already added) [s], [rad/s]."""
        if t.size == 0:
            return self
        if not self._started:
            i = int(np.searchsorted(t, self.t_from, side="right"))
            if i == 0 and self._t is None:
                raise ValueError("the first sample must be at or before t_from")
            if i >= t.size:  # still before t_from: only the interpolation's left sample
                self._t, self._w = float(t[-1]), tuple(gyro[-1].tolist())
                return self
            t_p, w_p = (self._t, self._w) if i == 0 else (float(t[i - 1]), gyro[i - 1].tolist())
            t_i, w_i = float(t[i]), gyro[i].tolist()
            f = (self.t_from - t_p) / (t_i - t_p)
            self._t, self._w, self._started = self.t_from, tuple(p + f * (q - p) for p, q in zip(w_p, w_i)), True
            t, gyro = t[i:], gyro[i:]
        # alpha_j = (w_j + w_{j-1})/2 (t_j - t_{j-1});  coning += theta x alpha_j;  theta += alpha_j
        tp, px, py, pz, thx, thy, thz, cx, cy, cz = coning_sums(t, gyro, self._t, *self._w, *self._theta,
                                                                *self._coning)
        self._t, self._w = tp, (px, py, pz)
        self._theta, self._coning = (thx, thy, thz), (cx, cy, cz)
        self.t_last = tp
        return self

    def rotvec(self):
        """(3,) rotation vector from the body axes at ``t_from`` to those at the newest sample [rad]."""
        return np.array(self.rotvec_floats())

    def rotvec_floats(self) -> tuple:
        """:meth:`rotvec` as three floats (for the carry of one output)."""
        (tx, ty, tz), (cx, cy, cz) = self._theta, self._coning  # (no generator: once per output)
        return (tx + 0.5 * cx, ty + 0.5 * cy, tz + 0.5 * cz)


def rotation_since(t, gyro, t_from):
    """Rotation vector from ``t_from`` to the last sample (:class:`RotationSince` in one call).

    Parameters
    ----------
    t : (m,) increasing sample times [s], ``t[0] <= t_from``.
    gyro : (m, 3) angular rate omega_ib^b [rad/s].
    t_from : start of the rotation [s].

    Returns
    -------
    (3,) rotation vector from the body axes at ``t_from`` to those at ``t[-1]`` [rad].
    """
    return RotationSince(t_from).extend(np.asarray(t, dtype=float), np.asarray(gyro, dtype=float)).rotvec()
