"""Inertial-freezing (i_b0) coarse alignment, paper section 2, eq. (1)-(7).

    C_b^n(t) = C_e^n C_i^e(t) C_ib0^i C_b^ib0(t)                                    (1)

C_b^ib0 comes from the gyros; the unknown constant C_ib0^i is found from the velocity locus
of gravity: in the inertial frame V^i(t) = integral of -g^i (4)-(5) is known in closed form,
in the frozen body frame V~^ib0(t) = integral of C_b^ib0 f^b (3) is measured, and (6)
V~^ib0 = C_i^ib0 V^i. Three solvers:

* :func:`solve_two_epoch` is the paper's (7), from two epochs t_k1 < t_k2; the result is not
  orthonormal, and we offer its nearest rotation as well.
* :func:`solve_two_epoch_triad` makes (7) a rotation by TRIAD anchored on the later epoch.
* :func:`solve_wahba` is the orthonormal optimum over many epochs (Wahba's problem, solved by
  SVD as scipy's ``Rotation.align_vectors`` does), fed with accumulated outer products so a
  stream needs O(1) memory.
* The same solver on the position locus P(t) = integral of V, whose extra integration
  divides periodic sway residue by its angular frequency once more.

Times are seconds since t0, the instant the i_b0 frame was frozen. Angles in rad.
"""

from __future__ import annotations

import math

import numpy as np

from . import earth
from .rotations import orthonormalize


def _one_minus_cos(u):
    return 2.0 * np.sin(0.5 * u) ** 2


def _u_minus_sin(u):
    # u - sin(u) without cancellation for small u
    u = np.asarray(u, dtype=float)
    small = np.abs(u) < 1e-2
    u2 = u * u
    series = u * u2 / 6.0 * (1.0 - u2 / 20.0 * (1.0 - u2 / 42.0 * (1.0 - u2 / 72.0)))
    return np.where(small, series, u - np.sin(u))


def gravity_i(t_s, lat_rad, lon_rad, g):
    """g^i(t) of eq. (5), rows for each time [m/s^2]."""
    a = lon_rad + earth.OMEGA_IE * np.asarray(t_s, dtype=float)
    cl, sl = np.cos(lat_rad), np.sin(lat_rad)
    return -g * np.stack([cl * np.cos(a), cl * np.sin(a), np.full_like(a, sl)], -1)


def velocity_locus_i(t_s, lat_rad, lon_rad, g):
    """V^i(t) = integral_0^t -g^i dt, the closed form under eq. (5) [m/s], rows per time.

    Written with half-angle identities so it stays exact for small Omega t.
    """
    w = earth.OMEGA_IE
    u = w * np.asarray(t_s, dtype=float)
    cl, sl = np.cos(lat_rad), np.sin(lat_rad)
    s_half = np.sin(0.5 * u)
    # sin(l+u) - sin(l) = 2 cos(l+u/2) sin(u/2);  cos(l) - cos(l+u) = 2 sin(l+u/2) sin(u/2)
    x = g * cl * 2.0 * np.cos(lon_rad + 0.5 * u) * s_half / w
    y = g * cl * 2.0 * np.sin(lon_rad + 0.5 * u) * s_half / w
    z = g * sl * np.asarray(t_s, dtype=float)
    return np.stack([x, y, z], -1)


def position_locus_i(t_s, lat_rad, lon_rad, g):
    """P^i(t) = integral_0^t V^i dt [m], rows per time."""
    w = earth.OMEGA_IE
    t = np.asarray(t_s, dtype=float)
    u = w * t
    cl, sl = np.cos(lat_rad), np.sin(lat_rad)
    so, co = np.sin(lon_rad), np.cos(lon_rad)
    omc = _one_minus_cos(u)
    ums = _u_minus_sin(u)
    # integral of [sin(l+u)-sin(l)] du/w = [cos(l)(1-cos u) + sin(l)(sin u - u)] / w
    x = g * cl * (co * omc - so * ums) / w**2
    # integral of [cos(l)-cos(l+u)] du/w = [cos(l)(u - sin u) + sin(l)(1 - cos u)] / w
    y = g * cl * (co * ums + so * omc) / w**2
    z = 0.5 * g * sl * t * t
    return np.stack([x, y, z], -1)


def velocity_locus_interval(t_a, t_b, lat_rad, lon_rad, g, v_a=None):
    """V^i accumulated over [t_a, t_b] (integration started at t_a instead of t0).
    ``v_a``: V^i(t_a), when the caller keeps it (a stream's loci start at a fixed t_a)."""
    v_a = velocity_locus_i(t_a, lat_rad, lon_rad, g) if v_a is None else v_a
    return velocity_locus_i(t_b, lat_rad, lon_rad, g) - v_a


def position_locus_interval(t_a, t_b, lat_rad, lon_rad, g, v_a=None, p_a=None):
    """P^i of a velocity integration started at t_a, evaluated at t_b. ``v_a``, ``p_a``:
    V^i(t_a) and P^i(t_a), when the caller keeps them."""
    t_b = np.asarray(t_b, dtype=float)
    v_a = velocity_locus_i(t_a, lat_rad, lon_rad, g) if v_a is None else v_a
    p_a = position_locus_i(t_a, lat_rad, lon_rad, g) if p_a is None else p_a
    return position_locus_i(t_b, lat_rad, lon_rad, g) - p_a - v_a * (t_b - t_a)[..., None]


def solve_two_epoch(v1_i, v2_i, v1_ib0, v2_ib0, orthonormal: bool = False):
    """C_ib0^i from two epochs, paper eq. (7).

    ``orthonormal=False`` returns (7) exactly as printed (a matrix close to, but not, a
    rotation); ``True`` returns its nearest rotation.
    """
    a = np.stack([v1_i, v2_i, np.cross(v1_i, v2_i)])
    b = np.stack([v1_ib0, v2_ib0, np.cross(v1_ib0, v2_ib0)])
    # rows of (6) transposed: V^T C_ib0^i = V~^T, so (7) is C_ib0^i = A^{-1} B
    c = np.linalg.solve(a, b)
    return orthonormalize(c) if orthonormal else c


def solve_two_epoch_triad(v1_i, v2_i, v1_ib0, v2_ib0):
    """C_ib0^i from the paper's two epochs (7) made a rotation by TRIAD anchored on the later
    epoch: V(t_k2) is matched exactly, V(t_k1) only fixes the rotation about it. The nearest
    rotation (SVD) of (7) spreads the ill-conditioned third row (the cross product of two
    nearly parallel vectors) into the tilt; TRIAD keeps the tilt on the better measured
    vector, the one that carries the most integrated gravity."""

    return triad(v2_i, v1_i, v2_ib0, v1_ib0)


def _triad_frame(a, b):
    """Columns t1 = a/|a|, t2 = (a x b)/|a x b|, t1 x t2 of two 3-vectors. In plain floats:
    levelling asks for two frames at every output of its first seconds, and numpy's per-call
    cost on 3-vectors is ~20x the arithmetic."""
    (a0, a1, a2), (b0, b1, b2) = a.tolist(), b.tolist()
    n = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    x0, x1, x2 = a0 / n, a1 / n, a2 / n
    y0, y1, y2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    n = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
    y0, y1, y2 = y0 / n, y1 / n, y2 / n
    z0, z1, z2 = x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0
    return np.array([[x0, y0, z0], [x1, y1, z1], [x2, y2, z2]])


def triad(anchor_ref, second_ref, anchor_obs, second_obs):
    """TRIAD: the rotation C with C anchor_obs parallel to anchor_ref exactly; the second pair
    only fixes the rotation about the anchor (C second_obs lies in the plane of anchor_ref
    and second_ref, on second_ref's side)."""
    return _triad_frame(np.asarray(anchor_ref, float), np.asarray(second_ref, float)) @ _triad_frame(
        np.asarray(anchor_obs, float), np.asarray(second_obs, float)).T


def wahba_outer(ref_i, obs_ib0, weights=None):
    """Attitude profile matrix B = sum_k w_k ref_k obs_k^T of vector pairs (rows)."""
    if getattr(ref_i, "ndim", 0) != 2 or getattr(obs_ib0, "ndim", 0) != 2:
        ref_i, obs_ib0 = np.atleast_2d(ref_i), np.atleast_2d(obs_ib0)
    if weights is None:
        return ref_i.T @ obs_ib0
    return (ref_i * np.asarray(weights, dtype=float)[:, None]).T @ obs_ib0


def solve_wahba(b_matrix):
    """Rotation C minimising sum_k w_k |ref_k - C obs_k|^2 from B (SVD solution of Wahba's
    problem; identical to ``scipy.spatial.transform.Rotation.align_vectors``)."""
    u, _, vt = np.linalg.svd(np.asarray(b_matrix, dtype=float))
    # C = U diag(1, 1, det U det V) V^T; U and V are orthogonal, so only the determinants'
    # signs matter (3 x 3 in plain floats: every epoch edge solves this)
    if _det3(u) * _det3(vt) < 0.0:
        u[:, 2] = -u[:, 2]
    return u @ vt


def _det3(m):
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def attitude_from_ib0(c_ib0_i, c_b_ib0, t_s, lat_rad, lon_rad):
    """C_b^n(t) = C_e^n C_i^e(t) C_ib0^i C_b^ib0(t), eq. (1)."""
    return earth.c_e_n(lat_rad, lon_rad) @ earth.c_i_e(t_s) @ c_ib0_i @ c_b_ib0


def c_i_n(t_s, lat_rad, lon_rad):
    """C_i^n(t) = C_e^n C_i^e(t): inertial -> navigation at time t since t0."""
    return earth.c_e_n(lat_rad, lon_rad) @ earth.c_i_e(t_s)
