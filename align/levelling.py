"""Levelling: the attitude before the i_b0 fit exists (the first seconds of an alignment).

Tilt comes from the mean specific force, heading from a prior (a configured nominal heading,
or none: then the heading is unknown and says so). The mean is taken in the i_b0 frame, from
the start of the alignment: the velocity locus V~^ib0 of eq. (3) that the coarse fit will use
anyway. In i_b0 the body's sway is undone by the gyros and the lever-arm velocity by eq. (9),
so old data is as good as new; the earth's rotation over the window is known from eq. (1)
(C_i^n(t) applied to the inertial locus V^i of eq. (4)-(5)), so no lag is left either. Noise
and any uncompensated sway residue then fall with the window's length (1/sqrt(T) and 1/T).

Angles in rad, specific force in m/s^2, times in s.
"""

from __future__ import annotations

import math

import numpy as np

from .coarse import triad
from .rotations import euler_from_dcm, rot_z, wrap_pi

#: 1-sigma of a heading nothing is known about: a uniform distribution on (-pi, pi]
UNKNOWN_HEADING_SIGMA_RAD = math.pi / math.sqrt(3.0)


def levelling_attitude(up_b, up_n, yaw_rad):
    """C_b^n with C_b^n up_b parallel to up_n exactly (the tilt) and the body's y axis
    (forward) projected onto the horizontal at PSINS yaw ``yaw_rad`` (counter-clockwise from
    north; heading = -yaw). ``up_b`` is the mean specific force carried to the current body
    axes, ``up_n`` the same vector's direction in n (vertical up to the earth's rotation
    since the mean time). Analytic levelling: pitch = asin(f_y / |f|), roll = atan2(-f_x, f_z)
    for a vertical up_n (Titterton & Weston §10.2), written as TRIAD so that it holds for any
    body attitude and any up_n."""
    h_n = np.array([-math.sin(yaw_rad), math.cos(yaw_rad), 0.0])
    return triad(up_n, h_n, up_b, np.array([0.0, 1.0, 0.0]))


def levelling_tilt_sigma(window_s, g, accel_vrw_mps_rtsec, lever_arm_dv_mps=0.0):
    """1-sigma tilt [rad] (each level axis) of levelling over ``window_s`` of data from the
    random part of its errors: the accelerometers' white noise (velocity random walk
    ``accel_vrw_mps_rtsec``, m/s/sqrt(s)) averaged over the window, and the lever-arm velocity
    left in the data (``lever_arm_dv_mps``: the change of the uncompensated lever-arm velocity
    across the window, m/s), which biases the mean specific force by dv / T. The sensor
    biases' share (the floors, nabla / g) is added by the caller, as for every solution."""
    t = max(float(window_s), 1e-9)
    return math.hypot(accel_vrw_mps_rtsec / math.sqrt(t), lever_arm_dv_mps / t) / g


def levelling_scatter_sigma(f_epochs, g):
    """1-sigma tilt [rad] of the mean of per-epoch specific forces ``f_epochs`` (n x 3, i_b0,
    m/s^2) judged from their own scatter about the mean, across it: what the sensor model does
    not know of (pad vibration, the gyro noise in eq. (9)'s lever-arm velocity) shows here. As
    for white noise, std / sqrt(n); noise differenced from epoch to epoch, as a lever-arm
    velocity's is, averages faster, so this errs on the safe side."""
    f = np.asarray(f_epochs, dtype=float)
    n = f.shape[0]
    if n < 2:
        return 0.0
    m = f.mean(axis=0)
    u = m / np.linalg.norm(m)
    dev = f - m
    dev_h = dev - np.outer(dev @ u, u)  # across the mean: the two tilt axes
    var_axis = float(np.sum(dev_h * dev_h)) / (n - 1) / 2.0
    return math.sqrt(var_axis / n) / g


def fuse_heading(c_b_n, sigma_up, yaw_prior_rad, sigma_prior):
    """Inverse-variance fusion of the heading of C_b^n (1-sigma ``sigma_up``) with a prior
    heading (PSINS yaw, 1-sigma ``sigma_prior``): the attitude turned about the vertical to the
    fused heading and the fused 1-sigma. With no prior (sigma_prior inf) it is c_b_n itself."""
    if not math.isfinite(sigma_prior):
        return c_b_n, sigma_up
    w = sigma_up**2 / (sigma_up**2 + sigma_prior**2)  # the prior's weight
    d = float(wrap_pi(yaw_prior_rad - float(euler_from_dcm(c_b_n)[2])))
    return rot_z(w * d) @ c_b_n, math.sqrt(1.0 / (1.0 / sigma_up**2 + 1.0 / sigma_prior**2))
