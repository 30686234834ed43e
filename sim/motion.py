"""True motion of an IMU on a swaying pad, and its ideal gyro and accelerometer outputs.

The rigid body (the rocket) rotates about a sway centre O that is fixed to the earth. Its
attitude is C_b^n(t) = Rz(yaw) Rx(pitch) Ry(roll) (PSINS order) with each Euler angle a
nominal value plus a sinusoid. The IMU sits at lever arm r (body axes) from O.

Exact kinematics, all in closed form (no numerical differentiation):

* body rate relative to n: omega_nb^b = yaw' Ry^T Rx^T e_z + pitch' Ry^T e_x + roll' e_y
* inertial rate: omega_ib^b = omega_nb^b + C_n^b omega_ie^n
* specific force at the IMU (paper eq. (9) in the inertial frame, exact for a rigid body in a
  gravitational field that is uniform over the sway excursion):
  f^b = -C_n^b g^n + (d omega_ib^b/dt) x r + omega_ib^b x (omega_ib^b x r)

The uniform-field assumption ignores the gravity gradient over the IMU's ~0.1 m sway
excursion, which turns the plumb line by about 3 milli-arc-seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..align import earth
from ..align.rotations import dcm_from_euler
from .scenario import Scenario


@dataclass
class Kinematics:
    t: np.ndarray  # (n,) s
    euler: np.ndarray  # (n, 3) [pitch, roll, yaw] rad
    c_b_n: np.ndarray  # (n, 3, 3)
    omega_nb_b: np.ndarray  # (n, 3) rad/s
    omega_ib_b: np.ndarray  # (n, 3) rad/s
    omega_ib_b_dot: np.ndarray  # (n, 3) rad/s^2
    f_b: np.ndarray  # (n, 3) m/s^2


def sway_euler(t, sc: Scenario, phases):
    """Euler angles and their first two time derivatives, each (n, 3): [pitch, roll, yaw]."""
    t = np.asarray(t, dtype=float)[:, None]
    amp = np.radians(np.asarray(sc.sway_amp_deg, dtype=float))
    w = 2.0 * np.pi / np.asarray(sc.sway_period_s, dtype=float)
    nominal = np.radians([sc.pitch0_deg, sc.roll0_deg, sc.yaw0_deg])
    arg = w * t + np.asarray(phases, dtype=float)
    s, c = np.sin(arg), np.cos(arg)
    e = nominal + amp * s
    ed = amp * w * c
    edd = -amp * w * w * s
    return e, ed, edd


def body_rate_from_euler(e, ed, edd):
    """omega_nb^b and its derivative for C_b^n = Rz(y) Rx(p) Ry(r); inputs (n, 3) [p, r, y].

    omega = y' a + p' b + r' e_y with a = Ry^T Rx^T e_z = (-sr cp, sp, cr cp) and
    b = Ry^T e_x = (cr, 0, sr); omega' adds y' a' + p' b'. Written per component (the zero
    and unit entries of a, b, e_y left out, the remaining terms summed in the same order as the
    vector form, so the result is the same to the bit; tested) because the simulator calls it
    on every sample.
    """
    p, r = e[:, 0], e[:, 1]
    pd, rd, yd = ed[:, 0], ed[:, 1], ed[:, 2]
    pdd, rdd, ydd = edd[:, 0], edd[:, 1], edd[:, 2]
    sp, cp, sr, cr = np.sin(p), np.cos(p), np.sin(r), np.cos(r)
    a0, a2 = -sr * cp, cr * cp
    a_dot0 = -cr * rd * cp + sr * sp * pd
    a_dot1 = cp * pd
    a_dot2 = -sr * rd * cp - cr * sp * pd
    w = np.empty(e.shape)
    w[:, 0] = yd * a0 + pd * cr
    w[:, 1] = yd * sp + rd
    w[:, 2] = yd * a2 + pd * sr
    w_dot = np.empty(e.shape)
    w_dot[:, 0] = ydd * a0 + yd * a_dot0 + pdd * cr + pd * (-sr * rd)
    w_dot[:, 1] = ydd * sp + yd * a_dot1 + rdd
    w_dot[:, 2] = ydd * a2 + yd * a_dot2 + pdd * sr + pd * (cr * rd)
    return w, w_dot


def kinematics(t, sc: Scenario, phases) -> Kinematics:
    """True attitude, angular rate and specific force at the IMU for sample times t [s]."""
    t = np.asarray(t, dtype=float)
    lat = np.radians(sc.lat_deg)
    e, ed, edd = sway_euler(t - sc.t0_s, sc, phases)
    c_b_n = dcm_from_euler(e)
    c_n_b = np.swapaxes(c_b_n, -1, -2)
    w_nb, w_nb_dot = body_rate_from_euler(e, ed, edd)
    w_ie_b = c_n_b @ earth.omega_ie_n(lat)
    w_ib = w_nb + w_ie_b
    w_ib_dot = w_nb_dot - np.cross(w_nb, w_ie_b)
    r = np.asarray(sc.lever_arm_m, dtype=float)
    g_n = earth.gravity_n(lat, sc.height_m) * (1.0 + sc.gravity_anomaly_ug * 1e-6 * earth.G0 / earth.normal_gravity(lat, sc.height_m))
    f_b = -(c_n_b @ g_n) + np.cross(w_ib_dot, r) + np.cross(w_ib, np.cross(w_ib, r))
    return Kinematics(t, e, c_b_n, w_nb, w_ib, w_ib_dot, f_b)
