"""The 10-state fine-alignment Kalman filter, paper section 4, eq. (15)-(24).

State (paper's order, SI units inside):

    x = [dV_E, dV_N, phi_E, phi_N, phi_U, nabla_x, nabla_y, eps_x, eps_y, eps_z]
         m/s   m/s   rad    rad    rad    m/s^2    m/s^2    rad/s  rad/s  rad/s

with phi the misalignment of the computed frame, C~_b^n = (I - [phi x]) C_b^n, nabla and eps
the accelerometer bias and gyro drift in body axes. Measurement (19): the horizontal
velocity of the (non-moving) sway centre, z = [V_E, V_N] computed.

The continuous model (15) is derived from phi' = phi x omega_in^n + d(omega_in^n) - C_b^n eps
and dV' = f^n x phi - (2 omega_ie^n + omega_en^n) x dV + C_b^n nabla. Differences from the
printed F matrix, all typographical:

* row 2 reads "F21 F21"; the second entry is F22 = -V_U/R_M, as its definition below it says;
* W_k and H_k are printed with 9 columns; the state has 10, so both have 10 here;
* the paper writes the two radii apart, R_e (prime vertical) and R_n (meridian), and uses them
  right everywhere but F11 = (V_n tan L - V_u)/R_n, where the east channel's radius is R_e
  (ours R_N); here the meridian radius R_M divides a north velocity, R_N an east one.

Discretisation (17): Phi = expm(F dt). The filter is filterpy's ``KalmanFilter``, whose
``update`` is the Joseph form of (24). States are scaled by their prior sigmas inside so that
the covariance is well conditioned (raw SI covariances span 1e-16 to 1e-4).
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.linalg import expm

from . import earth

N_STATES = 10
STATE_NAMES = ("dV_E", "dV_N", "phi_E", "phi_N", "phi_U", "nabla_x", "nabla_y", "eps_x", "eps_y", "eps_z")
H_VELOCITY = np.hstack([np.eye(2), np.zeros((2, 8))])


def system_matrix(lat_rad, height_m, c_b_n, f_n, v_n=(0.0, 0.0, 0.0)):
    """Continuous-time F(t) of eq. (15) for the ENU error model, 10 x 10."""
    c = np.asarray(c_b_n, dtype=float)
    fe, fn, fu = np.asarray(f_n, dtype=float)
    ve, vn, vu = np.asarray(v_n, dtype=float)
    r_m, r_n = earth.radii_of_curvature(lat_rad)
    r_m, r_n = r_m + height_m, r_n + height_m
    w = earth.OMEGA_IE
    sl, cl, tl = np.sin(lat_rad), np.cos(lat_rad), np.tan(lat_rad)
    f = np.zeros((N_STATES, N_STATES))
    f[0, 0] = (vn * tl - vu) / r_n  # F11
    f[0, 1] = 2 * w * sl + ve * tl / r_n  # F12
    f[0, 3] = -fu
    f[0, 4] = fn
    f[0, 5:7] = c[0, 0:2]
    f[1, 0] = -2.0 * (w * sl + ve * tl / r_n)  # F21
    f[1, 1] = -vu / r_m  # F22 (printed as F21)
    f[1, 2] = fu
    f[1, 4] = -fe
    f[1, 5:7] = c[1, 0:2]
    f34 = w * sl + ve * tl / r_n
    f35 = -(w * cl + ve / r_n)
    f[2, 1] = -1.0 / r_m
    f[2, 3] = f34
    f[2, 4] = f35
    f[2, 7:10] = -c[0, :]
    f[3, 0] = 1.0 / r_n
    f[3, 2] = -f34  # F43
    f[3, 4] = -vn / r_m
    f[3, 7:10] = -c[1, :]
    f[4, 0] = tl / r_n
    f[4, 2] = -f35  # F53
    f[4, 3] = vn / r_m
    f[4, 7:10] = -c[2, :]
    return f


def process_noise_psd(gyro_arw_rad_rts, accel_vrw_mps_rts, accel_bias_rw=0.0, gyro_bias_rw=0.0):
    """Diagonal continuous process-noise spectral density q (the Gamma Q Gamma^T of (23))."""
    q = np.zeros(N_STATES)
    q[0:2] = accel_vrw_mps_rts**2
    q[2:5] = gyro_arw_rad_rts**2
    q[5:7] = accel_bias_rw**2
    q[7:10] = gyro_bias_rw**2
    return q


def discretize(f, q_psd, dt, phi=None):
    """Phi = expm(F dt) and Q_k by the trapezoidal rule (Phi q Phi^T + q) dt / 2, eq. (17).
    ``phi``: Phi when the caller has it already (e.g. as a power of a shorter step's)."""
    phi = expm(f * dt) if phi is None else phi
    qc = np.diag(q_psd)
    qd = 0.5 * (phi @ qc @ phi.T + qc) * dt
    return phi, 0.5 * (qd + qd.T)


class FineAlignmentKf:
    """Scaled wrapper around filterpy's KalmanFilter for the 10-state model."""

    def __init__(self, sigma0, r_sigma_mps):
        self.scale = np.asarray(sigma0, dtype=float).copy()
        if self.scale.shape != (N_STATES,) or np.any(self.scale <= 0):
            raise ValueError("sigma0 must be 10 positive prior sigmas")
        self.kf = KalmanFilter(dim_x=N_STATES, dim_z=2)
        self.kf.x = np.zeros((N_STATES, 1))
        self.kf.P = np.eye(N_STATES)
        self.kf.H = H_VELOCITY * self.scale[None, :]
        self.kf.R = np.eye(2) * float(r_sigma_mps) ** 2

    # states and covariance in SI units
    @property
    def x(self) -> np.ndarray:
        return self.kf.x[:, 0] * self.scale

    @property
    def P(self) -> np.ndarray:
        return self.kf.P * np.outer(self.scale, self.scale)

    def sigma(self) -> np.ndarray:
        return np.sqrt(np.diag(self.P))

    def predict(self, phi, qd):
        s = self.scale
        self.kf.F = (phi / s[:, None]) * s[None, :]
        self.kf.Q = qd / np.outer(s, s)
        self.kf.predict()

    def update(self, z):
        self.kf.update(np.asarray(z, dtype=float).reshape(2, 1))
        return self.kf.y[:, 0].copy(), self.kf.S.copy()

    def set_covariance(self, p):
        """Set the covariance (SI units; the scaling is kept)."""
        p = np.asarray(p, dtype=float)
        self.kf.P = p / np.outer(self.scale, self.scale)

    def reset_states(self, idx):
        """Feedback: the estimate of these states has been applied; zero them."""
        self.kf.x[list(idx), 0] = 0.0
