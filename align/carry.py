"""The solution at an epoch edge, and its carry to a later sample.

The aligner's estimates change only at epoch edges (10 Hz by default); an output between
edges is the last edge's estimates with the attitude carried on by the gyros. Everything that
depends only on the edge (the i_b0 fit, the filter's correction and covariance, the floors,
the heading source) is computed once per edge into an :class:`EdgeEstimate`; :func:`carry`
then costs a few 3 x 3 products per output. That is eq. (1) read as it is meant: the alignment
unknown C_ib0^i is a constant, so the attitude at any t is

    C_b^n(t) = D  C_i^n(t)  C_ib0^i  C_b^ib0(t)

with D the edge's left correction in n (the filter's misalignment, eq. (23)-(24), and the
fitted heading while the fit is the better one) and C_b^ib0(t) the gyros' attitude carried
from the edge. D is evaluated at the edge: the earth turns the frames by Omega_ie dt (7e-6 rad
in 0.1 s) under a correction of arc-minutes, a change below 1e-9 rad (0.0002").
No I/O; arrays in, arrays out.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from . import earth
from .levelling import fuse_heading
from .rotations import quat_from_rotvec, quat_mul, quat_to_dcm
from .solution import Solution


@dataclass(frozen=True)
class EdgeEstimate:
    """What the alignment holds at real epoch edge ``k`` (``t_rel_s`` seconds after t0).

    ``base`` is the Solution at the edge with no attitude yet (the fields that do not move
    between edges); ``left`` is D above (None: identity); ``c_ib0_i`` the alignment unknown
    the attitude is built from, ``c_ib0_fit`` the i_b0 fit's (for ``ib0_c_b_n``; None before
    the fit: ``base.ib0_c_b_n`` is kept); ``q`` C_b^ib0 at the edge; ``drift_rad_s`` the drift removed from the carry (after
    alignment); ``yaw_prior`` the arguments ``(sigma_up, yaw_prior_rad, sigma_prior)`` of
    :func:`.levelling.fuse_heading` when, before the filter, the fit's heading is fused with a
    configured nominal heading (``base`` holds the fused sigma already)."""

    k: int
    t0: float
    t_rel_s: float
    base: Solution
    c_e_n: np.ndarray
    q: np.ndarray
    c_ib0_i: np.ndarray
    c_ib0_fit: Optional[np.ndarray] = None
    left: Optional[np.ndarray] = None
    drift_rad_s: Optional[np.ndarray] = None
    yaw_prior: Optional[tuple] = None


def _c_i_n(est: EdgeEstimate, t_rel: float) -> np.ndarray:
    """C_i^n(t) = C_e^n C_i^e(t), with C_e^n of the edge (the site does not move)."""
    return est.c_e_n @ earth.c_i_e(t_rel)


def carry(est: EdgeEstimate, dtheta: Optional[np.ndarray], dt_s: float, counters: dict, motion: bool) -> Solution:
    """The edge's solution carried ``dt_s`` seconds on by the body rotation ``dtheta`` [rad]
    (from :func:`.strapdown.rotation_since`; None or ``dt_s`` 0: at the edge itself), with the
    caller's ``counters`` and ``motion`` of now."""
    q = est.q
    if dt_s != 0.0 and dtheta is not None:
        d = dtheta if est.drift_rad_s is None else dtheta - est.drift_rad_s * dt_s
        q = quat_mul(q, quat_from_rotvec(d))
    t_rel = est.t_rel_s + dt_s
    c_i_n = _c_i_n(est, t_rel)
    c_b_ib0 = quat_to_dcm(q)
    c = c_i_n @ est.c_ib0_i @ c_b_ib0
    if est.left is not None:
        c = est.left @ c
    ib0 = est.base.ib0_c_b_n if est.c_ib0_fit is None else c_i_n @ est.c_ib0_fit @ c_b_ib0
    if est.yaw_prior is not None:  # the fit's young heading fused with the prior, as it stands now
        c = fuse_heading(c, *est.yaw_prior)[0]
    # a shallow copy with five fields set (dataclasses.replace runs __init__ over every field,
    # and copy.copy goes through __reduce_ex__: each several times this, on every output;
    # the base's arrays are shared and never written)
    out = object.__new__(Solution)
    out.__dict__.update(est.base.__dict__)
    out.time_s, out.elapsed_s, out.c_b_n, out.ib0_c_b_n = est.t0 + t_rel, t_rel, c, ib0
    out.counters, out.motion = counters, motion
    return out
