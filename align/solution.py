"""What comes out of the core: solutions and events (IMU batches go in: :mod:`.imu_batch`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .rotations import dcm_to_quat, euler_from_dcm, heading_from_yaw
from .units import ARCSEC

#: the phases of an alignment, in order (Solution.phase; the MAVLink dialect numbers them)
PHASES = ("waiting", "warmup", "coarse", "fine", "aligned")



@dataclass
class Event:
    time_s: float
    kind: str  # "phase", "restart", "fault", "info"; sources also "recovered" (time_s NaN: no sample time)
    message: str


@dataclass
class Solution:
    phase: str
    time_s: float  # sensor time the attitude refers to
    elapsed_s: float  # since this alignment started
    progress: float  # 0..1 towards "aligned"
    c_b_n: Optional[np.ndarray]  # C_b^n, body RFU -> ENU
    attitude_sigma_rad: np.ndarray  # 1-sigma misalignment (E, N, U); NaN where unknown
    gyro_drift_dph: np.ndarray
    gyro_drift_sigma_dph: np.ndarray
    accel_bias_ug: np.ndarray  # z is not a state: NaN
    accel_bias_sigma_ug: np.ndarray
    coarse_c_b_n: Optional[np.ndarray]
    coarse_time_s: float
    ib0_c_b_n: Optional[np.ndarray]  # the i_b0 (coarse-method) solution at time_s
    counters: dict
    restarts: int
    motion: bool
    gyro_drift_cov_dph2: np.ndarray = field(default_factory=lambda: np.full((3, 3), np.nan))
    #: False when the heading's 1-sigma exceeds the configured limit: the heading is then
    #: only as good as its sigma says (never a confident wrong heading)
    heading_observable: bool = True
    #: where the attitude came from: "levelling" (tilt from the mean specific force, before
    #: the i_b0 fit exists), "ib0" (the coarse fit), "fine" (the Kalman filter), "propagated"
    #: (after alignment, from the gyros with the drift removed); "none" while there is none
    attitude_source: str = "none"
    #: where the heading came from: "unknown" (no prior: yaw 0 with sigma pi/sqrt(3)),
    #: "nominal" (the configured prior), "ib0+nominal" (the fit fused with the prior),
    #: "ib0" (the fit's), "fine" (the filter's); "none" while there is no attitude
    heading_source: str = "none"
    #: tilt 1-sigma within the configured limit and the heading observable (AHRS healthy)
    attitude_good: bool = False

    @property
    def valid(self) -> bool:
        return self.c_b_n is not None

    @staticmethod
    def _att(c):
        if c is None:
            return None
        e = euler_from_dcm(c)
        q = dcm_to_quat(c)
        return {
            "pitch_deg": math.degrees(e[0]),
            "roll_deg": math.degrees(e[1]),
            "yaw_deg": math.degrees(e[2]),
            "heading_deg": math.degrees(float(heading_from_yaw(e[2]))),
            "quaternion_wxyz": [float(x) for x in q],
        }

    def gyro_drift_enu(self):
        """Drift resolved in ENU (east, north, up) with 1-sigma: the east component is the one
        no stationary alignment can observe."""
        if self.c_b_n is None or not np.all(np.isfinite(self.gyro_drift_cov_dph2)):
            return np.full(3, np.nan), np.full(3, np.nan)
        c = self.c_b_n
        return c @ self.gyro_drift_dph, np.sqrt(np.diag(c @ self.gyro_drift_cov_dph2 @ c.T))

    @property
    def euler_rad(self):
        return None if self.c_b_n is None else euler_from_dcm(self.c_b_n)

    @property
    def quaternion_wxyz(self):
        return None if self.c_b_n is None else dcm_to_quat(self.c_b_n)

    def to_dict(self) -> dict:
        def lst(a):
            return [None if not np.isfinite(x) else float(x) for x in np.asarray(a, dtype=float)]

        sig = np.asarray(self.attitude_sigma_rad, dtype=float)
        return {
            "phase": self.phase,
            "time_s": self.time_s,
            "elapsed_s": self.elapsed_s,
            "progress": self.progress,
            "attitude": self._att(self.c_b_n),
            "attitude_sigma_arcsec": {
                "east": None if not np.isfinite(sig[0]) else float(sig[0] / ARCSEC),
                "north": None if not np.isfinite(sig[1]) else float(sig[1] / ARCSEC),
                "up": None if not np.isfinite(sig[2]) else float(sig[2] / ARCSEC),
            },
            "gyro_drift_dph": lst(self.gyro_drift_dph),
            "gyro_drift_sigma_dph": lst(self.gyro_drift_sigma_dph),
            "gyro_drift_enu_dph": lst(self.gyro_drift_enu()[0]),
            "gyro_drift_enu_sigma_dph": lst(self.gyro_drift_enu()[1]),
            "accel_bias_ug": lst(self.accel_bias_ug),
            "accel_bias_sigma_ug": lst(self.accel_bias_sigma_ug),
            "coarse": None
            if self.coarse_c_b_n is None
            else {"time_s": self.coarse_time_s, "attitude": self._att(self.coarse_c_b_n)},
            "ib0_attitude": self._att(self.ib0_c_b_n),
            "counters": dict(self.counters),
            "restarts": self.restarts,
            "motion": self.motion,
            "heading_observable": self.heading_observable,
            "attitude_source": self.attitude_source,
            "heading_source": self.heading_source,
            "attitude_good": self.attitude_good,
        }
