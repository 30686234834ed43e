"""Theoretical accuracy floors of self-alignment on a stationary base.

Steady state of the error model in :mod:`rocketalign.align.kalman` with dV' = 0 and
phi' = 0 (Titterton & Weston ch. 10; Groves section 5.6):

    phi_E = -nabla_N / g,   phi_N = nabla_E / g,
    phi_U = tan(L) nabla_E / g - eps_E / (Omega cos L)

No stationary self-alignment can do better: these combinations are what the unobservable
sensor errors leave behind. Inputs are the nav-frame (ENU) components of the true errors.
"""

from __future__ import annotations

import math

import numpy as np

from . import earth
from .rotations import dcm_from_rotvec, euler_from_dcm, wrap_pi


def misalignment_floor(accel_bias_n, gyro_drift_n, lat_rad, g):
    """Steady-state misalignment (phi_E, phi_N, phi_U) [rad] for true biases in ENU."""
    be, bn = accel_bias_n[0], accel_bias_n[1]
    ee = gyro_drift_n[0]
    return np.array([-bn / g, be / g, np.tan(lat_rad) * be / g - ee / (earth.OMEGA_IE * np.cos(lat_rad))])


def tilt_floor_body(accel_bias_b, g):
    """Pitch and roll floors |nabla_y|/g and |nabla_x|/g [rad] (body axes, near-level body)."""
    return np.abs(np.array([accel_bias_b[1], accel_bias_b[0]])) / g


def attitude_floor(c_b_n, accel_bias_b, gyro_drift_b, lat_rad, g):
    """Signed floors of the Euler tilt errors [pitch, roll] [rad] for a body at any attitude:
    the misalignment of :func:`misalignment_floor` for all three bias axes resolved in n (so
    a z bias on a tilted body counts: 2 mg at 4° of roll is 29"), turned into Euler
    differences of C~ = (I - [phi x]) C."""
    c = np.asarray(c_b_n, dtype=float)
    phi = misalignment_floor(c @ np.asarray(accel_bias_b, dtype=float), c @ np.asarray(gyro_drift_b, dtype=float), lat_rad, g)
    phi[2] = 0.0  # the heading's floor is heading_floor(); degrees of it would mix into the Euler tilt
    c_est = dcm_from_rotvec(-phi) @ c
    return wrap_pi(euler_from_dcm(c_est) - euler_from_dcm(c))[:2]


def heading_floor(accel_bias_n, gyro_drift_n, lat_rad, g):
    """|phi_U| floor [rad]: |eps_E/(Omega cos L) - tan L nabla_E/g|."""
    return float(abs(misalignment_floor(accel_bias_n, gyro_drift_n, lat_rad, g)[2]))


def bias_to_misalignment(c_b_n, lat_rad, g):
    """The 3 x 5 matrix A with phi = A [nabla_x, nabla_y, eps_x, eps_y, eps_z]: the
    misalignment that unobservable sensor errors leave in a stationary alignment (the
    floors of :func:`misalignment_floor`, linear in the body-axis errors, for any body attitude;
    the z accelerometer bias is :func:`prior_misalignment_cov`'s second term)."""
    # (written out in plain floats: every epoch edge's floors need it)
    (c00, c01, c02), (c10, c11, _), _ = np.asarray(c_b_n, dtype=float).tolist()
    w_cos = earth.OMEGA_IE * math.cos(lat_rad)
    tl = math.tan(lat_rad)
    return np.array([
        [-c10 / g, -c11 / g, 0.0, 0.0, 0.0],  # phi_E = -nabla_N / g
        [c00 / g, c01 / g, 0.0, 0.0, 0.0],  # phi_N = nabla_E / g
        # phi_U = tan L nabla_E / g - eps_E / (Omega cos L)
        [tl * c00 / g, tl * c01 / g, -c00 / w_cos, -c01 / w_cos, -c02 / w_cos],
    ])


def prior_misalignment_cov(c_b_n, lat_rad, g, sensor_var, accel_z_var):
    """Covariance [rad^2] of the misalignment the unobservable sensor errors leave, for errors
    drawn from their priors: ``sensor_var`` the variances of [nabla_x, nabla_y, eps_x, eps_y,
    eps_z] (SI: (m/s^2)^2, (rad/s)^2), ``accel_z_var`` that of nabla_z. A diag(sensor_var) A^T
    (:func:`bias_to_misalignment`) plus the z bias, which a tilted body resolves into the
    horizontal through the third column of C_b^n (phi_E = -nabla_N/g, phi_N = nabla_E/g,
    phi_U = tan L nabla_E/g)."""
    c = np.asarray(c_b_n, dtype=float)
    a = bias_to_misalignment(c, lat_rad, g)
    a_z = np.array([-c[1, 2], c[0, 2], math.tan(lat_rad) * c[0, 2]]) / g
    return (a * np.asarray(sensor_var, dtype=float)) @ a.T + np.outer(a_z, a_z) * accel_z_var
