"""The vehicle's outgoing MAVLink messages (HEARTBEAT, SYS_STATUS, ATTITUDE_QUATERNION /
ATTITUDE, the drift estimate and its NAMED_VALUE_FLOAT / DEBUG_VECT copies, ROCKETALIGN_*
status, STATUSTEXT, AUTOPILOT_VERSION...) from a read-only :class:`VehicleState`. What they
mean for a ground station: :mod:`.vehicle` and the README."""

from __future__ import annotations

import math
import re
import time
from typing import Callable, NamedTuple

import numpy as np

from ... import __version__
from ...align.frames import frd_to_rfu, mavlink_attitude_rates
from ...align.units import ARCSEC
from . import dialect
from .codec import Payload
from .params import PARAMS, get_value

U16, U32 = 0xFFFF, 0xFFFFFFFF
I32_MAX = 0x7FFFFFFF
ATT_REUSE_S = 0.25  # GLOBAL_POSITION_INT repeats an attitude computed this recently


def u16(v) -> int:
    return int(min(max(v, 0), U16))


def u32(v) -> int:
    return int(min(max(v, 0), U32))


def f32(v) -> float:
    return float(v) if v is not None and math.isfinite(v) else float("nan")


class VehicleState(NamedTuple):
    """What the vehicle knows of the gateway: a read-only snapshot (a tuple: cheap enough to
    take for every output) taken when messages are built or a ground station's message is handled. The costly parts (the solution, the
    per-source counters) are functions, evaluated only by the messages that need them."""

    phase: str  # the core's phase
    core: dict  # the core's counters
    ever_had_samples: bool
    input_fresh: bool  # the active IMU delivers
    params_pending: bool  # parameters changed that apply at the next alignment
    signing: bool
    settings: object  # GatewaySettings in force
    params: object  # the Config the parameters say (what PARAM_VALUE reports)
    mounting: tuple  # IMU -> vehicle rotation in force [deg]
    site: tuple  # (lat_deg, lon_deg, height_m) of the running alignment: where the pad is
    last_gyro: object  # newest valid gyro sample (IMU axes) or None
    active: int  # index of the active source
    intervals: Callable  # () -> {msg_id: interval [s] or None (off)} of the periodic outputs
    start_ns: int  # monotonic ns at start (TIMESYNC)
    solution: Callable  # () -> Solution, carried to the newest sample
    inputs: Callable  # () -> [InputView] per source
    input_totals: Callable  # () -> input errors summed over the sources
    active_counters: Callable  # () -> counters of the active source


class InputView(NamedTuple):
    counters: dict  # the source's counters
    shared: dict  # its COUNTER_NAMES (0 where the transport has none)
    age_s: float  # since its last batch
    rate_hz: float
    samples: int


class Telemetry:
    """The vehicle's outgoing messages, built from a :class:`VehicleState` (and the solution).
    Keeps only what the messages themselves need between calls (health deltas, CPU load, the
    attitude of the last solution, the STATUSTEXT chunk id)."""

    def __init__(self, mav):
        self.ml = ml = dialect.load()
        self.mav = mav  # a pymavlink MAVLink object: *_encode() only builds message objects
        # (Payload.of takes the fields in wire order: for these two it is the declared order)
        self._aq, self._att = ml.MAVLink_attitude_quaternion_message, ml.MAVLink_attitude_message
        self._text_id = 0
        self._health_prev = None
        self._att_cache = (None, None)
        self._att_at = -math.inf
        self._cpu_prev = (time.monotonic(), time.process_time())
        self.load = 0.0
        self.health = {"gyro": False, "accel": False, "ahrs": False, "fresh": False}
        # PREARM_CHECK healthy only once aligned: ground stations (QGC's "Ready", MAVSDK's
        # is_armable) must not call a vehicle ready while its attitude is still converging
        self.sensors = (ml.MAV_SYS_STATUS_SENSOR_3D_GYRO | ml.MAV_SYS_STATUS_SENSOR_3D_ACCEL | ml.MAV_SYS_STATUS_AHRS
                        | ml.MAV_SYS_STATUS_PREARM_CHECK)

    # ================================================================== outgoing messages
    def time_boot_ms(self, sol) -> int:
        if sol is None or not math.isfinite(sol.time_s):
            return 0
        return int(round(sol.time_s * 1000.0)) & U32

    @staticmethod
    def time_usec(sol) -> int:
        if sol is None or not math.isfinite(sol.time_s) or sol.time_s < 0:
            return 0
        return int(round(sol.time_s * 1e6))

    def system_status(self, s: VehicleState) -> int:
        ml = self.ml
        if not s.ever_had_samples:
            return ml.MAV_STATE_BOOT
        if not s.input_fresh:
            return ml.MAV_STATE_CRITICAL
        return ml.MAV_STATE_STANDBY if s.phase == "aligned" else ml.MAV_STATE_CALIBRATING

    def heartbeat(self, s: VehicleState):
        ml = self.ml
        return self.mav.heartbeat_encode(ml.MAV_TYPE_ROCKET, ml.MAV_AUTOPILOT_GENERIC, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                         dialect.PHASE_CODE.get(s.phase, 0), self.system_status(s))

    def _update_health(self, s: VehicleState, sol):
        """Health over the last status period (deltas of the counters since the previous call)."""
        src = s.active_counters()
        al = s.core
        snap = {"gyro_bad": src.get("gyro_nonfinite", al["nonfinite"]), "accel_bad": src.get("accel_nonfinite", al["nonfinite"]),
                "implausible": al["implausible"], "restarts": al["restarts"], "seq_lost": src.get("seq_lost", 0),
                "samples": src.get("samples", al["samples_in"])}
        prev = self._health_prev or snap
        d = {k: snap[k] - prev[k] for k in snap}
        self._health_prev = snap
        fresh = s.input_fresh
        gyro = fresh and d["gyro_bad"] == 0 and d["implausible"] == 0
        accel = fresh and d["accel_bad"] == 0 and d["implausible"] == 0
        # AHRS healthy only while the attitude is good to the configured limits (the core's
        # verdict: tilt sigma, heading observable), whatever the phase
        ahrs = (gyro and accel and sol is not None and sol.valid and sol.attitude_good
                and d["restarts"] == 0 and not sol.motion)
        lost, n = d["seq_lost"], d["samples"]
        self.health = {"gyro": gyro, "accel": accel, "ahrs": ahrs, "fresh": fresh,
                       "drop_rate": 0.0 if lost + n == 0 else lost / (lost + n)}
        now, cpu = time.monotonic(), time.process_time()
        t0, c0 = self._cpu_prev
        if now - t0 > 0.05:
            self.load = (cpu - c0) / (now - t0)
            self._cpu_prev = (now, cpu)

    def sys_status(self, s: VehicleState, sol):
        self._update_health(s, sol)
        h = self.health
        # sensors we do not have are reported healthy: "0 = error" would read as a fault (MAVProxy
        # says "fence breach" for a clear GEOFENCE bit even when no fence is present)
        bits = (U32 & ~self.sensors) | ((self.ml.MAV_SYS_STATUS_SENSOR_3D_GYRO if h["gyro"] else 0)
                | (self.ml.MAV_SYS_STATUS_SENSOR_3D_ACCEL if h["accel"] else 0)
                | (self.ml.MAV_SYS_STATUS_AHRS if h["ahrs"] else 0)
                | (self.ml.MAV_SYS_STATUS_PREARM_CHECK if h["ahrs"] and s.phase == "aligned" else 0))
        tot = s.input_totals()
        al = s.core
        rejected = al["nonfinite"] + al["implausible"] + al["time_repeats"] + al["duplicates"] + al["time_backwards"]
        return self.mav.sys_status_encode(
            self.sensors, self.sensors, bits, u16(self.load * 1000), U16, -1, -1,
            u16(h["drop_rate"] * 10000), u16(tot["link_errors"]),
            u16(tot["decode_errors"]), u16(rejected), u16(tot["signing_rejected"]), u16(tot["foreign_imu"]))

    def _mavlink_attitude(self, sol, mounting, last_gyro):
        """(q, roll, pitch, yaw, rates) of a solution, computed once for both attitude messages:
        the rates are the newest gyro sample's (drift not removed), turned to the vehicle's FRD."""
        if self._att_cache[0] is not sol:
            self._att_cache = (sol, mavlink_attitude_rates(sol.c_b_n, mounting, last_gyro))
            self._att_at = time.monotonic()
        return self._att_cache[1]

    # The two attitude messages go out at 50 Hz: built as payloads (codec.Payload, framed byte
    # for byte as pymavlink would), not as message objects, both in one call
    def attitudes(self, msg_ids, sol, input_fresh: bool, mounting, last_gyro) -> list:
        """ATTITUDE_QUATERNION and/or ATTITUDE (``msg_ids``, in their order) of ``sol``; [] when
        the attitude is not valid (:meth:`attitude_valid`). The loop calls this at every output
        with the few fields it needs, not a :class:`VehicleState`: at 50 Hz each call layer
        is paid cold, ~2-5 µs here."""
        if not self.attitude_valid(sol, input_fresh):
            return []
        q, roll, pitch, yaw, (p, qr, rr) = self._mavlink_attitude(sol, mounting, last_gyro)
        t = self.time_boot_ms(sol)
        aq, att = self._aq, self._att
        out = []
        for mid in msg_ids:
            if mid == aq.id:
                out.append(Payload.of(aq, t, q[0], q[1], q[2], q[3], p, qr, rr, 1.0, 0.0, 0.0, 0.0))
            elif mid == att.id:
                out.append(Payload.of(att, t, roll, pitch, yaw, p, qr, rr))
        return out

    def global_position_int(self, s: VehicleState, sol):
        """The pad as ground stations place a vehicle on their map: GLOBAL_POSITION_INT with the
        site of the running alignment (a surveyed input, not a measurement - alt is that height,
        which is above the ellipsoid), zero velocity (a pad), and ``hdg`` = our heading in
        centidegrees (UINT16_MAX while no attitude is valid), of the ATTITUDE just sent (same time
        stamp) when there is one. MAVSDK's heading telemetry comes from this message only."""
        lat_deg, lon_deg, height_m = s.site
        hdg = U16
        if self._att_cache[0] is not None and time.monotonic() - self._att_at <= ATT_REUSE_S:
            sol = self._att_cache[0]  # the heading (and time stamp) of the attitude just sent, not a third one
        if self.attitude_valid(sol, s.input_fresh):
            yaw = self._mavlink_attitude(sol, s.mounting, s.last_gyro)[3]
            hdg = int(round(math.degrees(yaw) % 360.0 * 100.0)) % 36000
        return self.mav.global_position_int_encode(self.time_boot_ms(sol), int(round(lat_deg * 1e7)),
                                                   int(round(lon_deg * 1e7)), int(round(height_m * 1000.0)),
                                                   0, 0, 0, 0, hdg)

    @staticmethod
    def drift_frd(sol):
        """Drift and bias estimates in the IMU's FRD axes (sigmas stay positive)."""
        gd = frd_to_rfu(np.asarray(sol.gyro_drift_dph, dtype=float))
        gs = np.abs(frd_to_rfu(np.asarray(sol.gyro_drift_sigma_dph, dtype=float)))
        ab = frd_to_rfu(np.asarray(sol.accel_bias_ug, dtype=float))
        asg = np.abs(frd_to_rfu(np.asarray(sol.accel_bias_sigma_ug, dtype=float)))
        return gd, gs, ab, asg

    def drift_estimate(self, sol):
        gd, gs, ab, asg = self.drift_frd(sol)
        return self.mav.rocketalign_drift_estimate_encode(
            self.time_usec(sol), [f32(x) for x in gd], [f32(x) for x in gs], [f32(x) for x in ab], [f32(x) for x in asg],
            dialect.PHASE_CODE.get(sol.phase, 0))

    def named_values(self, sol) -> list:
        gd, gs, ab, _ = self.drift_frd(sol)
        t = self.time_boot_ms(sol)
        out = [self.mav.named_value_float_encode(t, b"ALN_PROG", float(sol.progress))]
        if not np.isfinite(gd).all():
            return out
        for name, v in ((b"GDRIFT_X", gd[0]), (b"GDRIFT_Y", gd[1]), (b"GDRIFT_Z", gd[2]),
                        (b"GDSIG_X", gs[0]), (b"GDSIG_Y", gs[1]), (b"GDSIG_Z", gs[2]),
                        (b"ABIAS_X", ab[0]), (b"ABIAS_Y", ab[1]),
                        (b"HDG_SIG_AM", sol.attitude_sigma_rad[2] / ARCSEC / 60.0)):
            out.append(self.mav.named_value_float_encode(t, name, f32(v)))
        return out

    def debug_vects(self, sol) -> list:
        gd, gs, ab, _ = self.drift_frd(sol)
        if not np.isfinite(gd).all():
            return []
        t = self.time_usec(sol)
        return [self.mav.debug_vect_encode(b"GDRIFT_DPH", t, *map(f32, gd)),
                self.mav.debug_vect_encode(b"GDSIG_DPH", t, *map(f32, gs)),
                self.mav.debug_vect_encode(b"ABIAS_UG", t, *map(f32, ab))]

    def status_flags(self, s: VehicleState, sol) -> int:
        ml, h = self.ml, self.health
        return ((ml.ROCKETALIGN_STATUS_IMU_FRESH if s.input_fresh else 0)
                | (ml.ROCKETALIGN_STATUS_ATTITUDE_VALID if sol is not None and sol.valid else 0)
                | (ml.ROCKETALIGN_STATUS_GYRO_HEALTHY if h["gyro"] else 0)
                | (ml.ROCKETALIGN_STATUS_ACCEL_HEALTHY if h["accel"] else 0)
                | (ml.ROCKETALIGN_STATUS_MOTION if sol is not None and sol.motion else 0)
                | (ml.ROCKETALIGN_STATUS_PARAMS_PENDING if s.params_pending else 0)
                | (ml.ROCKETALIGN_STATUS_SIGNING if s.signing else 0)
                | (ml.ROCKETALIGN_STATUS_HEADING_UNOBSERVABLE if sol is not None and not sol.heading_observable else 0))

    def align_status(self, s: VehicleState, sol):
        c = s.core
        sig = np.asarray(sol.attitude_sigma_rad, dtype=float)
        return self.mav.rocketalign_align_status_encode(
            self.time_usec(sol), f32(sol.elapsed_s), f32(sol.progress), [f32(sig[1]), f32(sig[0]), f32(sig[2])],
            dialect.PHASE_CODE.get(sol.phase, 0), self.status_flags(s, sol), u16(c["restarts"]), u32(c["samples_in"]),
            u32(c["samples_accepted"]), u32(c["nonfinite"]), u32(c["implausible"]),
            u32(c["time_repeats"] + c["duplicates"] + c["time_backwards"]), u32(c["gaps_bridged"]),
            u32(c["samples_missing"]), u16(c["gap_restarts"]), u16(c["time_resets"]), u32(c["motion_samples"]))

    def input_status(self, s: VehicleState) -> list:
        out = []
        for i, v in enumerate(s.inputs()):
            c, x = v.counters, v.shared
            lk = c.get("locked") or (0, 0, 0)
            age = v.age_s
            out.append(self.mav.rocketalign_input_status_encode(
                i, int(i == s.active), lk[0], lk[1], lk[2], U32 if not math.isfinite(age) else u32(age * 1000),
                f32(v.rate_hz), u32(c.get("samples", v.samples)), u32(c.get("frames", 0)), u32(x["bad_bytes"]),
                u32(x["crc_errors"] + x["truncated"]), u32(x["mavlink1"]), u32(x["unknown_ids"]),
                u32(x["signing_rejected"]), u32(x["foreign_imu"]), u32(x["incomplete"]),
                u32(c.get("seq_lost", 0))))
        return out

    def statustexts(self, severity: int, text: str) -> list:
        """STATUSTEXT message(s): texts over 50 characters go out in chunks (id, chunk_seq)."""
        data = text.encode("ascii", "replace")
        if len(data) <= 50:
            return [self.mav.statustext_encode(severity, data, 0, 0)]
        self._text_id = self._text_id % 0xFFFF + 1
        chunks = [data[i:i + 50] for i in range(0, len(data), 50)]
        if len(chunks[-1]) == 50:
            chunks.append(b"")  # a receiver knows the text ended from a chunk shorter than 50
        return [self.mav.statustext_encode(severity, c, self._text_id, k) for k, c in enumerate(chunks)]

    def autopilot_version(self, s: VehicleState):
        ml = self.ml
        caps = (ml.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | ml.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | ml.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
        parts = [int(x) for x in re.findall(r"\d+", __version__)[:3]] + [0, 0, 0]
        sw = (parts[0] << 24) | (parts[1] << 16) | (parts[2] << 8) | 255  # 255: FIRMWARE_VERSION_TYPE_OFFICIAL
        custom = list(dialect.library_hash8())
        uid = int.from_bytes(dialect.library_hash8()[:4] + bytes([s.settings.system_id, 0, 0, 1]), "big")
        return self.mav.autopilot_version_encode(caps, sw, 0, 0, 0, custom, [0] * 8, [0] * 8, 0, 0, uid)

    def protocol_version(self, s: VehicleState):
        v1 = s.settings.accept_mavlink1 and not s.signing
        return self.mav.protocol_version_encode(200, 100 if v1 else 200, 200, [0] * 8, list(dialect.library_hash8()))

    def param_value(self, p, cfg):
        return self.mav.param_value_encode(p.name.encode(), get_value(cfg, p), self.ml.MAV_PARAM_TYPE_REAL32,
                                           len(PARAMS), PARAMS.index(p))

    # ================================================================== periodic outputs
    def stream(self, msg_id: int, s: VehicleState) -> list:
        """The messages of one periodic output (OutputSchedule) now; [] for an attitude that is
        not valid (an attitude that is not being propagated is not sent)."""
        ml = self.ml
        if msg_id == ml.MAVLINK_MSG_ID_HEARTBEAT:
            return [self.heartbeat(s)]
        if msg_id == ml.MAVLINK_MSG_ID_ROCKETALIGN_INPUT_STATUS:
            return self.input_status(s)
        sol = s.solution()
        if msg_id == ml.MAVLINK_MSG_ID_SYS_STATUS:
            return [self.sys_status(s, sol)]
        if msg_id in (ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, ml.MAVLINK_MSG_ID_ATTITUDE):
            return self.attitudes((msg_id,), sol, s.input_fresh, s.mounting, s.last_gyro)
        if msg_id == ml.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return [self.global_position_int(s, sol)]
        if msg_id == ml.MAVLINK_MSG_ID_ROCKETALIGN_DRIFT_ESTIMATE:
            return [self.drift_estimate(sol)]
        if msg_id == ml.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
            return self.named_values(sol)
        if msg_id == ml.MAVLINK_MSG_ID_DEBUG_VECT:
            return self.debug_vects(sol)
        if msg_id == ml.MAVLINK_MSG_ID_ROCKETALIGN_ALIGN_STATUS:
            return [self.align_status(s, sol)]
        return []

    @staticmethod
    def attitude_valid(sol, input_fresh: bool) -> bool:
        """An attitude is sent only while it is valid and propagated (the active IMU delivers)."""
        return sol is not None and sol.valid and input_fresh
