"""Scenario model for the swaying-base simulator; the paper's numbers are the default preset.

Every number of the ``paper`` preset comes from ``shared/DESIGN.md`` (Zhu & Cheng 2013,
section 5, plus the stated assumptions). Angles in degrees, rates in °/h and accelerometer
errors in µg here at the edge; :mod:`rocketalign.sim.motion` converts to SI.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..align.config import SettingsMixin


@dataclass
class Scenario(SettingsMixin):
    # position of the IMU (the sway centre is the lever arm below it)
    lat_deg: float = 32.0
    lon_deg: float = 118.0
    height_m: float = 0.0
    # nominal attitude, PSINS Euler order; yaw counter-clockwise from north
    pitch0_deg: float = 0.0
    roll0_deg: float = 0.0
    yaw0_deg: float = 30.0
    # sway amplitudes [deg] and periods [s]: (pitch, roll, yaw)
    sway_amp_deg: tuple = (0.1, 0.15, 0.3)
    sway_period_s: tuple = (5.0, 6.0, 7.0)
    # sway phases [rad]; None draws them uniformly from the seed
    sway_phase_rad: Optional[tuple] = None
    # lever arm from sway centre to IMU, body axes (x right, y forward, z up) [m]
    lever_arm_m: tuple = (0.7, 0.7, 40.0)
    # sensor errors, body axes
    gyro_drift_dph: tuple = (0.01, 0.01, 0.01)
    accel_bias_ug: tuple = (10.0, 10.0, 10.0)
    gyro_white_sigma_dph: float = 0.005  # per-sample sigma, as the paper states it
    accel_white_sigma_ug: float = 50.0  # per-sample sigma
    # optional realism: random walks and Gauss-Markov bias instability
    gyro_arw_deg_rth: float = 0.0  # angle random walk [deg/sqrt(h)]
    accel_vrw_mps_rth: float = 0.0  # velocity random walk [m/s/sqrt(h)]
    gyro_bias_instability_dph: float = 0.0  # first-order Gauss-Markov sigma [deg/h]
    gyro_bias_tau_s: float = 300.0
    accel_bias_instability_ug: float = 0.0
    accel_bias_tau_s: float = 300.0
    # the world differing from the aligner's model: gravity at the site minus normal gravity
    # (an anomaly; positive = stronger) [µg]
    gravity_anomaly_ug: float = 0.0
    # pad vibration (sim/vibration.py): band-limited random specific force, each axis [mg RMS],
    # and a structural resonance with coning (angular, about x and y in quadrature) and
    # sculling (linear, in phase with the angle) content
    vibration_rms_mg: float = 0.0
    vibration_band_hz: tuple = (5.0, 50.0)
    resonance_hz: float = 12.0
    resonance_coning_urad: float = 0.0  # cone half-angle [µrad]
    resonance_sculling_mg: float = 0.0  # linear acceleration amplitude [mg]
    # sampling
    rate_hz: float = 100.0
    duration_s: float = 900.0
    t0_s: float = 0.0

    def validate(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            # a NaN attitude or site would simulate NaN data that every check downstream reads as garbage
            if f.type in ("float", "int") and (isinstance(v, bool) or not np.isfinite(float(v))):
                raise ValueError(f"scenario.{f.name} must be a finite number, got {v!r}")
        if self.sway_phase_rad is not None and (len(self.sway_phase_rad) != 3 or not np.all(np.isfinite(self.sway_phase_rad))):
            raise ValueError(f"scenario.sway_phase_rad must be three finite numbers, got {self.sway_phase_rad!r}")
        for name in ("sway_amp_deg", "sway_period_s", "lever_arm_m", "gyro_drift_dph", "accel_bias_ug"):
            v = getattr(self, name)
            if len(v) != 3 or not np.all(np.isfinite(v)):
                raise ValueError(f"scenario.{name} must be three finite numbers, got {v!r}")
        if any(p <= 0 for p in self.sway_period_s):
            raise ValueError("sway periods must be positive")
        if not (0 < self.rate_hz <= 100000):
            raise ValueError("rate_hz must be in (0, 100000]")
        if self.duration_s <= 0:
            raise ValueError("duration_s must be positive")
        lo, hi = self.vibration_band_hz
        if self.vibration_rms_mg > 0 and not 0 < lo < hi < self.rate_hz / 2:
            raise ValueError("vibration_band_hz must lie in (0, rate_hz/2)")
        if (self.resonance_coning_urad or self.resonance_sculling_mg) and not 0 < self.resonance_hz < self.rate_hz / 2:
            raise ValueError("resonance_hz must lie in (0, rate_hz/2)")
        if not -90.0 <= self.lat_deg <= 90.0:
            raise ValueError("lat_deg must be in [-90, 90]")

    def phases(self, seed: int) -> np.ndarray:
        if self.sway_phase_rad is not None:
            return np.asarray(self.sway_phase_rad, dtype=float)
        return np.random.default_rng([seed, 7]).uniform(0.0, 2.0 * np.pi, 3)


def _grade(drift_dph, bias_ug, arw_deg_rth, vrw_mps_rth) -> Scenario:
    """An IMU grade on the paper's pad: constant errors of the stated size on every axis (signs
    mixed so that no error hides in a symmetric case), white noise as ARW/VRW."""
    return Scenario(
        gyro_drift_dph=(drift_dph, -drift_dph, drift_dph),
        accel_bias_ug=(bias_ug, -bias_ug, bias_ug),
        gyro_white_sigma_dph=0.0,
        accel_white_sigma_ug=0.0,
        gyro_arw_deg_rth=arw_deg_rth,
        accel_vrw_mps_rth=vrw_mps_rth,
    )


PRESETS = {
    # Zhu & Cheng 2013, section 5, with DESIGN.md's assumptions (yaw 30°, 100 Hz, 900 s)
    "paper": Scenario(),
    # control case: the same IMU with no sway and no lever arm
    "still": Scenario(sway_amp_deg=(0.0, 0.0, 0.0), lever_arm_m=(0.0, 0.0, 0.0)),
    # error-free sensors on the swaying pad (for checking the pipeline itself)
    "ideal": Scenario(
        gyro_drift_dph=(0.0, 0.0, 0.0),
        accel_bias_ug=(0.0, 0.0, 0.0),
        gyro_white_sigma_dph=0.0,
        accel_white_sigma_ug=0.0,
    ),
    # sensor grades beside the paper's navigation grade (see _grade)
    "tactical": _grade(drift_dph=1.0, bias_ug=1000.0, arw_deg_rth=0.1, vrw_mps_rth=0.03),
    "mems": _grade(drift_dph=10.0, bias_ug=5000.0, arw_deg_rth=0.3, vrw_mps_rth=0.06),
    # the paper's IMU on a vibrating pad: 5 mg RMS from 5 to 50 Hz and a 12 Hz resonance
    # (sampled at 200 Hz so that the band lies below the Nyquist frequency)
    "vibration": Scenario(vibration_rms_mg=5.0, resonance_coning_urad=20.0, resonance_sculling_mg=2.0, rate_hz=200.0),
}


def preset(name: str, **overrides) -> Scenario:
    try:
        sc = PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown scenario preset {name!r}; known: {sorted(PRESETS)}") from None
    sc = dataclasses.replace(sc, **overrides)
    sc.validate()
    return sc
