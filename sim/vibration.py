"""Pad vibration: what a launch pad adds on top of the sway, kinematically consistent.

* band-limited random specific force (Butterworth band-pass of white noise, each axis, scaled
  to the stated RMS): the IMU mount's translational vibration;
* a structural resonance at ``resonance_hz`` with
  - coning: the mount's attitude C_v = exp([theta x]) with theta(t) = a (cos wt, sin wt, 0),
    whose exact body rate is the right Jacobian of the rotation vector,
    omega_v = J_r(theta) theta' (C_v' = C_v [omega_v x]);
  - sculling: a linear acceleration s (cos wt, sin wt, 0) in phase with theta, so that
    omega_v x f rectifies into a steady velocity error along z for an integrator without
    sculling compensation.

The random part is drawn by seed with the filter state carried from chunk to chunk, the
resonance is a function of absolute time: samples do not depend on how a run is cut.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import sosfilt, sosfilt_zi, butter

G0 = 9.80665


def _skew(v):
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2)


def _exp_so3(theta):
    a = np.linalg.norm(theta, axis=-1)[..., None, None]
    k = _skew(theta)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(a > 0, np.sin(a) / a, 1.0)
        c = np.where(a > 0, (1.0 - np.cos(a)) / a**2, 0.5)
    return np.eye(3) + s * k + c * (k @ k)


class PadVibration:
    def __init__(self, sc, seed: int, dt: float):
        self.sc = sc
        self.dt = dt
        self.on_random = sc.vibration_rms_mg > 0
        self.on_resonance = bool(sc.resonance_coning_urad or sc.resonance_sculling_mg)
        if self.on_random:
            lo, hi = sc.vibration_band_hz
            self.sos = butter(4, [lo, hi], btype="bandpass", fs=1.0 / dt, output="sos")
            # white-noise gain of the filter, so the output has the stated RMS
            imp = np.zeros(int(20.0 / lo / dt) + 1000)
            imp[0] = 1.0
            self.gain = float(np.sqrt(np.sum(sosfilt(self.sos, imp) ** 2)))
            self.zi = np.repeat(sosfilt_zi(self.sos)[:, :, None], 3, axis=2) * 0.0
            self.rng = np.random.default_rng([int(seed), 4242])
        self.phase = float(np.random.default_rng([int(seed), 4243]).uniform(0, 2 * np.pi))

    @property
    def active(self):
        return self.on_random or self.on_resonance

    def attitude(self, t):
        """C_v (n, 3, 3): the mount's attitude relative to the swaying body."""
        if not self.on_resonance or not self.sc.resonance_coning_urad:
            return np.broadcast_to(np.eye(3), (np.size(t), 3, 3)).copy()
        return _exp_so3(self._theta(t)[0])

    def _theta(self, t):
        a = self.sc.resonance_coning_urad * 1e-6
        w = 2 * np.pi * self.sc.resonance_hz
        arg = w * np.asarray(t, dtype=float) + self.phase
        c, s = np.cos(arg), np.sin(arg)
        z = np.zeros_like(c)
        return a * np.stack([c, s, z], -1), a * w * np.stack([-s, c, z], -1), np.stack([c, s, z], -1)

    def apply(self, t, c_b_n, omega_ib_b, f_b):
        """Truth and ideal sensor outputs of the vibrating mount from the rigid sway's."""
        n = np.size(t)
        f = f_b.copy()
        w = omega_ib_b.copy()
        c = c_b_n
        if self.on_resonance:
            theta, theta_dot, unit = self._theta(t)
            if self.sc.resonance_coning_urad:
                cv = _exp_so3(theta)
                a = self.sc.resonance_coning_urad * 1e-6
                k = _skew(theta)
                jr = np.eye(3) - (1 - np.cos(a)) / a**2 * k + (a - np.sin(a)) / a**3 * (k @ k)
                cvt = np.swapaxes(cv, -1, -2)
                w = np.einsum("kij,kj->ki", cvt, w) + np.einsum("kij,kj->ki", jr, theta_dot)
                f = np.einsum("kij,kj->ki", cvt, f)
                c = c_b_n @ cv
            f = f + self.sc.resonance_sculling_mg * 1e-3 * G0 * unit
        if self.on_random:
            x = self.rng.standard_normal((n, 3))
            y, self.zi = sosfilt(self.sos, x, axis=0, zi=self.zi)
            f = f + y * (self.sc.vibration_rms_mg * 1e-3 * G0 / self.gain)
        return c, w, f
