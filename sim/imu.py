"""Sensor error model and the simulated IMU: truth in, measured samples out, by seed.

Measured gyro  = omega_ib^b + eps      + white + ARW + Gauss-Markov
Measured accel = f^b        + nabla    + white + VRW + Gauss-Markov

``white`` is drawn with the paper's per-sample sigma (0.005 °/h, 50 µg); ARW/VRW are given as
spectral densities and scaled by 1/sqrt(dt) so that they mean the same at any rate. Every
noise source has its own random stream spawned from the seed, so the samples do not depend on
how the run is cut into chunks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from ..align.units import DPH, UG
from ..align.rotations import euler_from_dcm
from .motion import kinematics
from .vibration import PadVibration
from .scenario import Scenario



@dataclass
class SimChunk:
    t: np.ndarray  # (n,) sensor time [s]
    gyro: np.ndarray  # (n, 3) rad/s, body x right y forward z up
    accel: np.ndarray  # (n, 3) m/s^2 specific force
    c_b_n: np.ndarray  # (n, 3, 3) true attitude
    euler: np.ndarray  # (n, 3) true [pitch, roll, yaw] rad
    gyro_bias: np.ndarray  # (n, 3) true total gyro bias (constant + Gauss-Markov) rad/s
    accel_bias: np.ndarray  # (n, 3) true total accel bias m/s^2


class SimulatedImu:
    """Generates a scenario's samples in order, chunk by chunk, reproducibly from a seed."""

    def __init__(self, scenario: Scenario, seed: int = 0):
        scenario.validate()
        self.scenario = scenario
        self.seed = int(seed)
        self.phases = scenario.phases(self.seed)
        self.dt = 1.0 / scenario.rate_hz
        self.n_total = int(round(scenario.duration_s * scenario.rate_hz)) + 1
        self._k = 0
        ss = np.random.SeedSequence([self.seed, 1013])
        streams = [np.random.default_rng(s) for s in ss.spawn(6)]
        (self._rng_gw, self._rng_aw, self._rng_arw, self._rng_vrw, self._rng_ggm, self._rng_agm) = streams
        self._gm_g = np.zeros(3)
        self._gm_a = np.zeros(3)
        self.gyro_drift = np.asarray(scenario.gyro_drift_dph, dtype=float) * DPH
        self.accel_bias = np.asarray(scenario.accel_bias_ug, dtype=float) * UG
        self.vibration = PadVibration(scenario, self.seed, self.dt)

    @property
    def done(self) -> bool:
        return self._k >= self.n_total

    def truth_at(self, t):
        """True attitude at arbitrary times (the same closed form the samples come from)."""
        t = np.atleast_1d(t)
        kin = kinematics(t, self.scenario, self.phases)
        if self.vibration.on_resonance:
            c = kin.c_b_n @ self.vibration.attitude(t)
            return c, euler_from_dcm(c)
        return kin.c_b_n, kin.euler

    def _gauss_markov(self, rng, state, sigma, tau, n):
        if sigma <= 0.0:
            return np.zeros((n, 3)), state
        a = np.exp(-self.dt / tau)
        drive = rng.standard_normal((n, 3)) * sigma * np.sqrt(1.0 - a * a)
        zi = (a * state)[None, :]
        out, zf = lfilter([1.0], [1.0, -a], drive, axis=0, zi=zi)
        return out, zf[0]

    def next_chunk(self, n: int) -> SimChunk:
        n = int(min(n, self.n_total - self._k))
        if n <= 0:
            raise StopIteration("simulation finished")
        sc = self.scenario
        k = np.arange(self._k, self._k + n)
        self._k += n
        t = sc.t0_s + k * self.dt
        kin = kinematics(t, sc, self.phases)
        c_b_n, euler, w_ib, f_b = kin.c_b_n, kin.euler, kin.omega_ib_b, kin.f_b
        if self.vibration.active:
            c_b_n, w_ib, f_b = self.vibration.apply(t, c_b_n, w_ib, f_b)
            if self.vibration.on_resonance:
                euler = euler_from_dcm(c_b_n)
        sq = np.sqrt(self.dt)
        g_noise = self._rng_gw.standard_normal((n, 3)) * sc.gyro_white_sigma_dph * DPH
        a_noise = self._rng_aw.standard_normal((n, 3)) * sc.accel_white_sigma_ug * UG
        if sc.gyro_arw_deg_rth > 0:
            g_noise += self._rng_arw.standard_normal((n, 3)) * np.radians(sc.gyro_arw_deg_rth) / 60.0 / sq
        if sc.accel_vrw_mps_rth > 0:
            a_noise += self._rng_vrw.standard_normal((n, 3)) * sc.accel_vrw_mps_rth / 60.0 / sq
        gm_g, self._gm_g = self._gauss_markov(
            self._rng_ggm, self._gm_g, sc.gyro_bias_instability_dph * DPH, sc.gyro_bias_tau_s, n
        )
        gm_a, self._gm_a = self._gauss_markov(
            self._rng_agm, self._gm_a, sc.accel_bias_instability_ug * UG, sc.accel_bias_tau_s, n
        )
        gyro_bias = self.gyro_drift + gm_g
        accel_bias = self.accel_bias + gm_a
        return SimChunk(
            t=t,
            gyro=w_ib + gyro_bias + g_noise,
            accel=f_b + accel_bias + a_noise,
            c_b_n=c_b_n,
            euler=euler,
            gyro_bias=gyro_bias,
            accel_bias=accel_bias,
        )

    def chunks(self, n: int = 1000):
        while not self.done:
            yield self.next_chunk(n)


def simulate(scenario: Scenario, seed: int = 0) -> SimChunk:
    """The whole run as one chunk (fine up to a few million samples)."""
    imu = SimulatedImu(scenario, seed)
    return imu.next_chunk(imu.n_total)
