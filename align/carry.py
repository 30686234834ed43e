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

import functools
from dataclasses import dataclass
from typing import NamedTuple, Optional

import numpy as np

from . import earth
from .levelling import fuse_heading
from ._carry_sums import carry_dcm
from .solution import Solution


class _EdgeFloats(NamedTuple):
    """An edge's constants as plain floats (rows of 3 x 3 matrices, tuples), for the carry."""

    q: tuple
    drift: Optional[tuple]
    c_e_n: tuple
    c_ib0_i: tuple
    c_ib0_fit: Optional[tuple]
    left: Optional[tuple]


def _rows(m) -> Optional[tuple]:
    return None if m is None else tuple(tuple(r) for r in np.asarray(m, dtype=float).tolist())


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

    @functools.cached_property
    def floats(self) -> _EdgeFloats:
        """The constants :func:`carry` uses, as plain floats (converted once per edge)."""
        return _EdgeFloats(tuple(float(x) for x in self.q),
                           None if self.drift_rad_s is None else tuple(float(x) for x in self.drift_rad_s),
                           _rows(self.c_e_n), _rows(self.c_ib0_i), _rows(self.c_ib0_fit), _rows(self.left))


def carry(est: EdgeEstimate, dtheta, dt_s: float, counters: dict, motion: bool) -> Solution:
    """The edge's solution carried ``dt_s`` seconds on by the body rotation ``dtheta`` [rad]
    (3 floats or an array, from :class:`.strapdown.RotationSince`; None or ``dt_s`` 0: at the
    edge itself), with the caller's ``counters`` and ``motion`` of now.

    One attitude per output at 50 Hz: the products run in C on plain doubles (the formulas of
    the module docstring, term for term), as numpy's per-call cost would be many times the sums."""
    f = est.floats
    t_rel = est.t_rel_s + dt_s
    # the products above in one C call (_carry_sums.carry_dcm: rotations.quat_from_rotvec_floats,
    # hamilton, quat_to_dcm_rows, mat3_mul_rows and earth.c_i_e_rows written out, the same bits)
    c_rows, ib0_rows = carry_dcm(f.q, f.drift, dtheta, dt_s, t_rel, f.c_e_n, f.c_ib0_i, f.left, f.c_ib0_fit,
                                 earth.OMEGA_IE)
    c = np.array(c_rows)
    ib0 = est.base.ib0_c_b_n if ib0_rows is None else np.array(ib0_rows)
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
