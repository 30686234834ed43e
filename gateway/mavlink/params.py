"""The MAVLink parameters of the gateway: a view of the one config model.

Each parameter names one setting of :class:`rocketalign.config.Config` ([align] or [gateway]).
A PARAM_SET is validated by the config's own ``validate()``, written back to the configuration
file (atomically, ``Config.save``) and answered with PARAM_VALUE. Alignment settings (ALN_*,
FIR_*, KF_*, MNT_*) take effect at the next alignment; output rates (SR_*) and the IMU timeout
at once. Values travel as MAV_PARAM_TYPE_REAL32; choices are the index into the listed names.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ...align.config import AFTER_ALIGNMENT, COARSE_METHODS, FIR_FRAMES
from ...align.strapdown import LEVER_ARM_MODES


@dataclass(frozen=True)
class ParamDef:
    name: str  # at most 16 characters (PARAM_VALUE.param_id)
    section: str  # "align" | "gateway"
    field: str
    index: Optional[int] = None  # element of a tuple setting
    choices: Optional[tuple] = None  # the value is the index of one of these
    immediate: bool = False  # else: at the next alignment
    doc: str = ""
    #: the value that stands for an unset (None) setting: MAVLink parameters are numbers
    none_value: Optional[float] = None
    #: the values allowed besides ``none_value`` (lo <= v < hi), checked before the config's own rules
    value_range: Optional[tuple] = None


P = ParamDef
PARAMS = (
    P("ALN_LAT_DEG", "align", "lat_deg", doc="latitude of the IMU [deg]"),
    P("ALN_LON_DEG", "align", "lon_deg", doc="longitude [deg]"),
    P("ALN_HEIGHT_M", "align", "height_m", doc="height above the ellipsoid [m]"),
    P("ALN_LEVER_X_M", "align", "lever_arm_m", 0, doc="lever arm sway centre -> IMU, body x right [m]"),
    P("ALN_LEVER_Y_M", "align", "lever_arm_m", 1, doc="lever arm, body y forward [m]"),
    P("ALN_LEVER_Z_M", "align", "lever_arm_m", 2, doc="lever arm, body z up [m]"),
    P("ALN_LEVER_MODE", "align", "lever_arm_mode", choices=LEVER_ARM_MODES, doc="lever-arm compensation"),
    P("ALN_EPOCH_HZ", "align", "epoch_hz", doc="integration epoch rate [Hz]"),
    P("ALN_COARSE_S", "align", "coarse_duration_s", doc="coarse alignment length [s]"),
    P("ALN_DURATION_S", "align", "alignment_duration_s", doc="whole alignment length [s]"),
    P("ALN_COARSE_MTH", "align", "coarse_method", choices=COARSE_METHODS, doc="coarse alignment method"),
    P("ALN_AFTER", "align", "after_alignment", choices=AFTER_ALIGNMENT, doc="after alignment: propagate/continue"),
    P("ALN_MAX_GAP_S", "align", "max_gap_s", doc="longer input gaps restart the alignment [s]"),
    P("ALN_HDG_DEG", "align", "nominal_heading_deg", none_value=-1.0, value_range=(0.0, 360.0),
      doc="nominal heading of the IMU, clockwise from north, fused with the coarse fit's until the filter "
          "runs [deg]; -1: none"),
    P("ALN_HDG_SIG_DEG", "align", "nominal_heading_sigma_deg", doc="1-sigma of the nominal heading [deg]"),
    P("FIR_FRAME", "align", "fir_frame", choices=FIR_FRAMES, doc="frame of the FIR prefilter"),
    P("FIR_PASS_HZ", "align", "fir_pass_hz", doc="FIR pass-band edge [Hz]"),
    P("FIR_STOP_HZ", "align", "fir_stop_hz", doc="FIR stop-band edge [Hz]"),
    P("FIR_ATTEN_DB", "align", "fir_atten_db", doc="FIR stop-band attenuation [dB]"),
    P("KF_RATE_HZ", "align", "kf_rate_hz", doc="Kalman update rate [Hz]"),
    P("KF_VEL0_MPS", "align", "kf_velocity_sigma0_mps", doc="initial velocity 1-sigma [m/s]"),
    P("KF_TILT0_ASEC", "align", "kf_tilt_sigma0_arcsec", doc="initial tilt 1-sigma [arcsec]"),
    P("KF_HEAD0_DEG", "align", "kf_heading_sigma0_deg", doc="initial heading 1-sigma [deg]"),
    P("KF_ABIAS0_UG", "align", "kf_accel_bias_sigma0_ug", doc="initial accel bias 1-sigma [ug]"),
    P("KF_GDRIFT0_DPH", "align", "kf_gyro_drift_sigma0_dph", doc="initial gyro drift 1-sigma [deg/h]"),
    P("KF_GYRO_ARW", "align", "kf_gyro_arw_deg_rth", doc="gyro angle random walk [deg/sqrt(h)]"),
    P("KF_ACC_VRW", "align", "kf_accel_vrw_mps_rth", doc="accel velocity random walk [m/s/sqrt(h)]"),
    P("KF_VELMEAS_MPS", "align", "kf_velocity_meas_sigma_mps", doc="velocity measurement 1-sigma [m/s]"),
    P("MNT_PITCH_DEG", "gateway", "mounting_deg", 0, doc="IMU -> vehicle mounting pitch [deg]"),
    P("MNT_ROLL_DEG", "gateway", "mounting_deg", 1, doc="mounting roll [deg]"),
    P("MNT_YAW_DEG", "gateway", "mounting_deg", 2, doc="mounting yaw [deg]"),
    P("SR_ATT_HZ", "gateway", "attitude_hz", immediate=True, doc="ATTITUDE(_QUATERNION) rate [Hz]"),
    P("SR_DRIFT_HZ", "gateway", "drift_hz", immediate=True, doc="drift messages rate [Hz]"),
    P("SR_STATUS_HZ", "gateway", "status_hz", immediate=True, doc="status messages rate [Hz]"),
    P("SR_HB_HZ", "gateway", "heartbeat_hz", immediate=True, doc="HEARTBEAT rate [Hz]"),
    P("IMU_TIMEOUT_S", "gateway", "imu_timeout_s", immediate=True, doc="IMU lost after this silence [s]"),
)
del P

BY_NAME = {p.name: p for p in PARAMS}
assert all(len(p.name) <= 16 for p in PARAMS)


def as_float32(value: float) -> float:
    """The value a ground station sees (PARAM_VALUE is float32), shortest decimal form."""
    return float(str(np.float32(value)))


def get_value(config, p: ParamDef) -> float:
    v = getattr(getattr(config, p.section), p.field)
    if p.index is not None:
        v = v[p.index]
    if v is None and p.none_value is not None:
        return p.none_value
    if p.choices is not None:
        return float(p.choices.index(v))
    return float(v)


def with_value(config, p: ParamDef, value: float):
    """A copy of ``config`` with the parameter set; ``ValueError`` if the result is invalid."""
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{p.name}: value must be finite")
    if p.none_value is not None and value == p.none_value:
        new = None
    elif p.choices is not None:
        i = int(round(value))
        if i != value or not 0 <= i < len(p.choices):
            raise ValueError(f"{p.name}: choose 0..{len(p.choices) - 1} ({', '.join(p.choices)})")
        new = p.choices[i]
    else:
        if p.value_range is not None and not p.value_range[0] <= value < p.value_range[1]:
            none = "" if p.none_value is None else f" or {p.none_value:g} (none)"
            raise ValueError(f"{p.name}: must be in [{p.value_range[0]:g}, {p.value_range[1]:g}){none}")
        new = as_float32(value)
    cfg = copy.deepcopy(config)
    section = getattr(cfg, p.section)
    if p.index is not None:
        vec = list(getattr(section, p.field))
        vec[p.index] = new
        new = tuple(vec)
    setattr(section, p.field, new)
    section.validate()
    return cfg


def describe(p: ParamDef) -> str:
    extra = f" (0..{len(p.choices) - 1}: {', '.join(p.choices)})" if p.choices else ""
    when = "immediately" if p.immediate else "at the next alignment"
    return f"{p.name}: {p.doc}{extra}; takes effect {when}"
