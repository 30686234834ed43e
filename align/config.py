"""AlignConfig: every setting of the alignment core, with units in the names.

Plain data with validation; reading and writing TOML lives in :mod:`rocketalign.config`.
Defaults are the measured best for the paper's scenario (see README, "Design").
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .strapdown import LEVER_ARM_MODES

def dataclass_from_dict(cls, d: dict):
    """Build a settings dataclass from a mapping (lists become tuples); unknown keys are
    errors, so a typo cannot silently fall back to a default. Validates when it can."""
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(d) - names
    if unknown:
        raise ValueError(f"unknown {cls.__name__} settings: {sorted(unknown)}; known: {sorted(names)}")
    obj = cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})
    if hasattr(obj, "validate"):
        obj.validate()
    return obj


def dataclass_to_dict(obj) -> dict:
    """The inverse of :func:`dataclass_from_dict` (tuples become lists, None is left out)."""
    d = dataclasses.asdict(obj)
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items() if v is not None}


class SettingsMixin:
    """replace / to_dict / from_dict / validate for the settings dataclasses (AlignConfig,
    Scenario, GatewaySettings, CanSettings, FaultSpec), written once. A subclass overrides
    :meth:`validate` with its checks; ``replace`` returns a validated copy."""

    def replace(self, **kw):
        c = dataclasses.replace(self, **kw)
        c.validate()
        return c

    def to_dict(self) -> dict:
        return dataclass_to_dict(self)

    @classmethod
    def from_dict(cls, d: dict):
        return dataclass_from_dict(cls, d)

    def validate(self) -> None:
        pass


COARSE_METHODS = ("wahba_gravity", "wahba_velocity", "wahba_position", "two_epoch", "two_epoch_triad", "two_epoch_raw")
FIR_FRAMES = ("ib0", "body", "off")
AFTER_ALIGNMENT = ("propagate", "continue")
KF_VERTICAL = ("zero", "free")
KF_PRIORS = ("coarse", "fixed")


#: the filter's sensor-error model for each grade of IMU (priors 2x the grade's stated
#: constant errors, so that a bias of the stated size is inside 1 sigma's reach)
SENSOR_GRADES = {
    "navigation": {},  # the paper's IMU: the defaults below
    "tactical": dict(kf_accel_bias_sigma0_ug=2000.0, accel_bias_z_sigma_ug=2000.0, kf_gyro_drift_sigma0_dph=2.0,
                     kf_gyro_arw_deg_rth=0.1, kf_accel_vrw_mps_rth=0.03),
    "mems": dict(kf_accel_bias_sigma0_ug=10000.0, accel_bias_z_sigma_ug=10000.0, kf_gyro_drift_sigma0_dph=20.0,
                 kf_gyro_arw_deg_rth=0.3, kf_accel_vrw_mps_rth=0.06),
}


@dataclass
class AlignConfig(SettingsMixin):
    # site (of the IMU)
    lat_deg: float = 32.0
    lon_deg: float = 118.0
    height_m: float = 0.0
    # lever arm from the sway centre to the IMU, body axes x right, y forward, z up [m]
    lever_arm_m: tuple = (0.7, 0.7, 40.0)
    lever_arm_mode: str = "full"  # eq. (9) integrated exactly; "centrifugal" is the paper's split
    # integration epochs: everything after the strapdown increments runs at this rate
    epoch_hz: float = 10.0
    # FIR prefilter (paper eq. (10)-(14))
    fir_frame: str = "ib0"  # filter the specific force after projecting it into i_b0
    fir_pass_hz: float = 0.01
    fir_stop_hz: float = 0.14
    fir_atten_db: float = 60.0
    # phases, in sensor seconds since the first sample
    coarse_method: str = "wahba_gravity"
    coarse_prefilter: bool = True  # FIR before the loci: makes the coarse solution robust to a wrong lever arm
    coarse_duration_s: float = 120.0
    alignment_duration_s: float = 900.0
    after_alignment: str = "propagate"
    # fine alignment Kalman filter (paper eq. (15)-(24))
    kf_rate_hz: float = 1.0
    kf_velocity_sigma0_mps: float = 0.01
    kf_tilt_sigma0_arcsec: float = 20.0
    kf_heading_sigma0_deg: float = 1.0
    kf_accel_bias_sigma0_ug: float = 20.0
    # the z accelerometer bias is not a filter state (it is inseparable from gravity); on a
    # tilted body it projects into the level axes, and the reported sigma counts it with this
    # 1-sigma: the top of the range of real IMUs (0.1-2 mg), since nothing on the pad can
    # tell which one this is (set it to the IMU's data sheet to tighten a tilted body's sigma)
    accel_bias_z_sigma_ug: float = 2000.0
    kf_gyro_drift_sigma0_dph: float = 0.02
    kf_gyro_arw_deg_rth: float = 1e-4
    kf_accel_vrw_mps_rth: float = 3e-3
    kf_velocity_meas_sigma_mps: float = 1e-3
    # the pad does not move vertically: "zero" holds the computed vertical velocity at zero,
    # "free" integrates it (any vertical specific-force mismatch then grows it without bound
    # and -2 Omega cos L v_U leaks into the east channel)
    kf_vertical: str = "zero"
    # prior of the fine stage: "coarse" from the coarse solution's own uncertainty (Cramér-Rao
    # of the locus fit plus the sensor errors' floors, from the sensor sigma0 settings above);
    # "fixed" uses kf_tilt_sigma0_arcsec and kf_heading_sigma0_deg instead (unused otherwise)
    kf_prior: str = "coarse"
    # added to the coarse prior's tilt: the coarse tilt itself is within its Cramér-Rao bound
    # (0.3", measured), but so tight a prior keeps the filter from absorbing what its model
    # leaves out during the fine stage; 1" lets it reach the floors at 900 s
    kf_prior_tilt_extra_arcsec: float = 1.0
    # output the i_b0 fit's heading up to this time since the start (it beats the filter's
    # slower gyrocompassing on a few minutes of data; measured crossover 300-600 s)
    heading_from_fit_until_s: float = 450.0
    # a heading whose 1-sigma exceeds this is declared not observable (flag, event, sigma):
    # with a tactical or MEMS gyro the east drift's floor eps_E / (Omega cos L) is degrees
    heading_sigma_limit_deg: float = 5.0
    # before the i_b0 fit exists (its first MIN_COARSE_DATA_S) the tilt comes from levelling and
    # the heading from this prior (clockwise from north, 1-sigma); the fit's heading is fused
    # with it while the fit is young. None: no prior, the heading is reported unknown
    nominal_heading_deg: Optional[float] = None
    nominal_heading_sigma_deg: float = 2.0
    # relative 1-sigma of the lever arm's length and direction the levelling's sigma allows
    # for (0.4 m on the paper's 40 m; issue 7 tests 15 %: set it so there); "none" and "centrifugal" modes: 1
    lever_arm_sigma_frac: float = 0.01
    # the attitude is good (SYS_STATUS AHRS healthy) while its tilt 1-sigma is within this
    # and the heading is observable (heading_sigma_limit_deg)
    tilt_sigma_limit_arcsec: float = 60.0
    # input checks
    max_gap_s: float = 0.05  # longer drop-outs restart the alignment
    max_rate_rad_s: float = 35.0  # beyond a sensor's full scale: the sample is garbage
    max_specific_force_mps2: float = 160.0
    motion_rate_rad_s: float = 0.1  # beyond a swaying pad: flagged as motion
    motion_accel_dev_mps2: float = 1.0
    time_reset_samples: int = 50  # this many consecutive backward stamps = the source restarted
    max_abs_lat_deg: float = 80.0  # gyrocompassing degenerates towards the poles
    history_max_s: float = 7200.0  # increments kept for the drift-compensated recomputation

    def for_grade(self, grade: str) -> "AlignConfig":
        """These settings with the filter's sensor model of an IMU grade (SENSOR_GRADES)."""
        try:
            return self.replace(**SENSOR_GRADES[grade])
        except KeyError:
            raise ValueError(f"unknown sensor grade {grade!r}; known: {sorted(SENSOR_GRADES)}") from None

    def validate(self) -> None:
        def fin(name):
            v = getattr(self, name)
            if isinstance(v, bool) or not np.all(np.isfinite(np.asarray(v, dtype=float))):
                raise ValueError(f"{name} must be finite, got {v!r}")

        for f in dataclasses.fields(self):
            if f.type in ("float", "int", "tuple"):
                fin(f.name)
        if len(self.lever_arm_m) != 3:
            raise ValueError("lever_arm_m must have three components")
        if abs(self.lat_deg) > self.max_abs_lat_deg:
            raise ValueError(
                f"lat_deg {self.lat_deg}° is beyond ±{self.max_abs_lat_deg}° (max_abs_lat_deg): the horizontal earth "
                "rate Omega cos L that gyrocompassing measures heading from vanishes towards the "
                "poles, so the heading would be meaningless"
            )
        if not -180.0 <= self.lon_deg <= 360.0:
            raise ValueError("lon_deg must be in [-180, 360]")
        if self.lever_arm_mode not in LEVER_ARM_MODES:
            raise ValueError(f"lever_arm_mode must be one of {LEVER_ARM_MODES}")
        if self.fir_frame not in FIR_FRAMES:
            raise ValueError(f"fir_frame must be one of {FIR_FRAMES}")
        if self.coarse_method not in COARSE_METHODS:
            raise ValueError(f"coarse_method must be one of {COARSE_METHODS}")
        if self.kf_vertical not in KF_VERTICAL:
            raise ValueError(f"kf_vertical must be one of {KF_VERTICAL}")
        if self.kf_prior not in KF_PRIORS:
            raise ValueError(f"kf_prior must be one of {KF_PRIORS}")
        if self.after_alignment not in AFTER_ALIGNMENT:
            raise ValueError(f"after_alignment must be one of {AFTER_ALIGNMENT}")
        if not 0.1 <= self.epoch_hz <= 1000.0:
            raise ValueError("epoch_hz must be in [0.1, 1000]")
        if not 0.0 < self.kf_rate_hz <= self.epoch_hz:
            raise ValueError("kf_rate_hz must be in (0, epoch_hz]")
        if abs(self.epoch_hz / self.kf_rate_hz - round(self.epoch_hz / self.kf_rate_hz)) > 1e-9:
            raise ValueError("epoch_hz must be a whole multiple of kf_rate_hz")
        if self.fir_frame != "off" and not 0 < self.fir_pass_hz < self.fir_stop_hz < self.epoch_hz / 2:
            raise ValueError("need 0 < fir_pass_hz < fir_stop_hz < epoch_hz/2")
        if self.coarse_duration_s <= 0 or self.alignment_duration_s < self.coarse_duration_s:
            raise ValueError("need 0 < coarse_duration_s <= alignment_duration_s")
        for name in (
            "kf_velocity_sigma0_mps", "kf_tilt_sigma0_arcsec", "kf_heading_sigma0_deg",
            "kf_accel_bias_sigma0_ug", "kf_gyro_drift_sigma0_dph", "kf_velocity_meas_sigma_mps",
            "max_gap_s", "max_rate_rad_s", "max_specific_force_mps2",
        ):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive")
        if self.nominal_heading_deg is not None and (isinstance(self.nominal_heading_deg, bool)
                                                     or not np.isfinite(float(self.nominal_heading_deg))):
            raise ValueError(f"nominal_heading_deg must be finite or absent, got {self.nominal_heading_deg!r}")
        for name in ("nominal_heading_sigma_deg", "tilt_sigma_limit_arcsec"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive")
        if self.lever_arm_sigma_frac < 0:
            raise ValueError("lever_arm_sigma_frac must not be negative")
        if self.time_reset_samples < 2:
            raise ValueError("time_reset_samples must be at least 2")
