"""A second, independent generator of swaying-pad IMU data, for the tests.

It shares nothing numerical with :mod:`rocketalign.align` or :mod:`rocketalign.sim.motion`
(only the scenario's definition): its own WGS-84 gravity and earth rotation, its own Euler
convention, and no closed-form body rates or lever-arm cross products:

* the body's inertial attitude is C_b^i(t) = C_e^i(t) C_n^e C_b^n(t) with C_b^n(t) from the
  scenario's Euler angles; its rate omega_ib^b is found by complex-step differentiation,
  [omega x] = C^T dC/dt (exact to rounding, no closed form);
* the attitude truth is then *integrated* from omega_ib^b with scipy's ``solve_ivp`` (DOP853,
  rtol 1e-12) as a unit quaternion, so a convention slip between the rate and the attitude
  shows as a drift of the truth;
* the specific force is the IMU's inertial acceleration less gravitation, with the IMU at
  d_i = C_b^i l from the sway centre: d_i'' by a fourth-order central difference of the
  complex-step d_i', and f_i = d_i'' - Omega x (Omega x d_i) - g_i. The last term matters:
  gravity (gravitation plus centrifugal) is evaluated at the IMU, while the sway centre turns
  with the earth about its own point; sim/motion.py leaves it out (0.02 µg on a 40 m arm).

Pad vibration is not modelled here (it is sim/'s); sensor errors are constant biases plus
white noise and random walks drawn from the seed.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from .scenario import Scenario

# WGS-84 (NIMA TR8350.2 tables 3.1, 3.3): literal values, not align/earth's derivations
_A = 6378137.0
_F = 1.0 / 298.257223563
_OMEGA = 7.2921151467e-5  # rad/s
_GAMMA_E = 9.7803253359
_K = 0.00193185265241  # Somigliana's constant
_E2 = 0.00669437999014
_M = 0.00344978650684  # omega^2 a^2 b / GM
_G0 = 9.80665
_DEG_H = np.pi / 180.0 / 3600.0


def normal_gravity(lat_rad: float, h_m: float) -> float:
    """Somigliana normal gravity with the second-order height series [m/s^2]."""
    s2 = np.sin(lat_rad) ** 2
    g0 = _GAMMA_E * (1.0 + _K * s2) / np.sqrt(1.0 - _E2 * s2)
    return float(g0 * (1.0 - 2.0 * h_m / _A * (1.0 + _F + _M - 2.0 * _F * s2) + 3.0 * h_m**2 / _A**2))


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.array([[c, -s, z], [s, c, z], [z, z, o]])


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.array([[o, z, z], [z, c, -s], [z, s, c]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.array([[c, z, s], [z, o, z], [-s, z, c]])


class IndependentPad:
    """Ideal (error-free) IMU outputs and integrated truth for a scenario's sway."""

    def __init__(self, sc: Scenario, seed: int):
        self.sc = sc
        self.phases = np.asarray(sc.phases(seed), dtype=float)
        lat, lon = np.radians(sc.lat_deg), np.radians(sc.lon_deg)
        sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
        # columns: east, north, up in earth-fixed axes
        self.c_n_e = np.array([[-so, -sl * co, cl * co], [co, -sl * so, cl * so], [0.0, cl, sl]])
        g = normal_gravity(lat, sc.height_m) + sc.gravity_anomaly_ug * 1e-6 * _G0
        self.g_n = np.array([0.0, 0.0, -g])
        self.lever = np.asarray(sc.lever_arm_m, dtype=float)

    def c_b_n(self, t):
        """C_b^n from the scenario's Euler angles (yaw about up, then pitch about x, roll about y);
        t may be complex (for the complex step)."""
        sc = self.sc
        amp = np.radians(np.asarray(sc.sway_amp_deg, dtype=float))
        w = 2.0 * np.pi / np.asarray(sc.sway_period_s, dtype=float)
        nom = np.radians([sc.pitch0_deg, sc.roll0_deg, sc.yaw0_deg])
        tt = np.asarray(t) - sc.t0_s
        e = nom[:, None] + amp[:, None] * np.sin(w[:, None] * tt[None, :] + self.phases[:, None])
        p, r, y = e
        c = np.einsum("ijk,jlk->ilk", np.einsum("ijk,jlk->ilk", _rz(y), _rx(p)), _ry(r))
        return np.moveaxis(c, -1, 0)

    def c_b_i(self, t):
        t = np.atleast_1d(t)
        c_e_i = np.moveaxis(_rz(_OMEGA * t), -1, 0)
        return c_e_i @ self.c_n_e @ self.c_b_n(t)

    def c_n_i(self, t):
        t = np.atleast_1d(t)
        return np.moveaxis(_rz(_OMEGA * t), -1, 0) @ self.c_n_e

    def _dcdt(self, t, h=1e-20):
        return np.imag(self.c_b_i(np.asarray(t, dtype=complex) + 1j * h)) / h

    def omega_ib_b(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        c = self.c_b_i(t)
        k = np.swapaxes(c, -1, -2) @ self._dcdt(t)  # [omega x]
        return 0.5 * np.stack([k[:, 2, 1] - k[:, 1, 2], k[:, 0, 2] - k[:, 2, 0], k[:, 1, 0] - k[:, 0, 1]], -1)

    def specific_force_b(self, t, step=1e-3):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        l = self.lever

        def d_dot(tq):
            return self._dcdt(tq) @ l

        dd = (-d_dot(t + 2 * step) + 8 * d_dot(t + step) - 8 * d_dot(t - step) + d_dot(t - 2 * step)) / (12 * step)
        c = self.c_b_i(t)
        d = c @ l
        om = np.array([0.0, 0.0, _OMEGA])
        centripetal = np.cross(om, np.cross(om, d))
        g_i = self.c_n_i(t) @ self.g_n
        f_i = dd - centripetal - g_i
        return np.einsum("kji,kj->ki", c, f_i)  # C_i^b f_i

    def integrated_truth(self, t):
        """C_b^n at times t, integrated from omega_ib^b (quaternion, DOP853)."""
        t = np.asarray(t, dtype=float)

        def rhs(tt, q):
            w = self.omega_ib_b(tt)[0]
            qw, qx, qy, qz = q
            wx, wy, wz = w
            return 0.5 * np.array([
                -qx * wx - qy * wy - qz * wz,
                qw * wx + qy * wz - qz * wy,
                qw * wy - qx * wz + qz * wx,
                qw * wz + qx * wy - qy * wx,
            ])

        q0 = _quat_from_dcm(self.c_b_i(t[:1])[0])
        sol = solve_ivp(rhs, (t[0], t[-1]), q0, method="DOP853", t_eval=t, rtol=1e-12, atol=1e-13)
        q = sol.y.T / np.linalg.norm(sol.y.T, axis=1)[:, None]
        return np.swapaxes(self.c_n_i(t), -1, -2) @ _dcm_from_quat(q)


def _quat_from_dcm(c):
    w = 0.5 * np.sqrt(max(1.0 + c[0, 0] + c[1, 1] + c[2, 2], 0.0))
    return np.array([w, (c[2, 1] - c[1, 2]) / (4 * w), (c[0, 2] - c[2, 0]) / (4 * w), (c[1, 0] - c[0, 1]) / (4 * w)])


def _dcm_from_quat(q):
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def generate(sc: Scenario, seed: int):
    """(t, gyro, accel, c_b_n truth (integrated)) with the scenario's sensor errors (constant
    biases, per-sample white noise, ARW/VRW) drawn from the seed with this module's streams."""
    n = int(round(sc.duration_s * sc.rate_hz)) + 1
    t = sc.t0_s + np.arange(n) / sc.rate_hz
    pad = IndependentPad(sc, seed)
    gyro = pad.omega_ib_b(t)
    accel = pad.specific_force_b(t)
    truth = pad.integrated_truth(t)
    rng = np.random.default_rng([int(seed), 90210])
    dt = 1.0 / sc.rate_hz
    ug = 1e-6 * _G0
    gyro = gyro + np.asarray(sc.gyro_drift_dph) * _DEG_H + rng.standard_normal((n, 3)) * (
        sc.gyro_white_sigma_dph * _DEG_H + np.radians(sc.gyro_arw_deg_rth) / 60.0 / np.sqrt(dt))
    accel = accel + np.asarray(sc.accel_bias_ug) * ug + rng.standard_normal((n, 3)) * (
        sc.accel_white_sigma_ug * ug + sc.accel_vrw_mps_rth / 60.0 / np.sqrt(dt))
    return t, gyro, accel, truth
