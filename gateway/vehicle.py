"""What the gateway is to a ground station: a MAVLink vehicle (component 1 of its system).

Outgoing: HEARTBEAT (MAV_TYPE_ROCKET, MAV_AUTOPILOT_GENERIC; system status BOOT until the first
sample, CALIBRATING while aligning, STANDBY once aligned, CRITICAL while the IMU is lost;
custom_mode = ROCKETALIGN_PHASE), SYS_STATUS (gyro/accel/AHRS health from the real input),
ATTITUDE_QUATERNION and ATTITUDE (body FRD relative to NED via align.frames), the drift
estimate as ROCKETALIGN_DRIFT_ESTIMATE plus NAMED_VALUE_FLOAT / DEBUG_VECT for ground stations
without our dialect, ROCKETALIGN_ALIGN_STATUS / ROCKETALIGN_INPUT_STATUS, STATUSTEXT.

Incoming: the parameter protocol, COMMAND_LONG / COMMAND_INT (every one ACKed), TIMESYNC.

Time stamps: ``time_boot_ms`` / ``time_usec`` of every estimate is the IMU's own clock at the
sample the estimate refers to (HIGHRES_IMU.time_usec), so a ground station can line attitude up
with the raw IMU exactly and a tlog replays deterministically. ``time_boot_ms`` wraps at 2^32 ms
(an IMU stamping Unix time wraps it at once; ``time_usec`` of our messages carries the whole).
"""

from __future__ import annotations

import math
import re
import time
from typing import Optional

import numpy as np

from .. import __version__
from ..align.frames import frd_to_rfu, mavlink_attitude, mounting_dcm
from . import dialect
from .mavlink_params import BY_NAME, PARAMS, as_float32, describe, get_value, with_value

DPH = math.pi / 180.0 / 3600.0
ARCSEC = math.pi / 180.0 / 3600.0
U16, U32 = 0xFFFF, 0xFFFFFFFF
I32_MAX = 0x7FFFFFFF
CMD_REPEAT_WINDOW_S = 3.0  # a retransmitted command (confirmation > 0) is ACKed again, not re-run


def u16(v) -> int:
    return int(min(max(v, 0), U16))


def u32(v) -> int:
    return int(min(max(v, 0), U32))


def f32(v) -> float:
    return float(v) if v is not None and math.isfinite(v) else float("nan")


class StatusTexts:
    """STATUSTEXT with repeats of one kind of fault limited to one per ``min_interval_s``; the
    ones held back are counted and said with the next ("+N more")."""

    def __init__(self, min_interval_s: float = 1.0):
        self.min_interval_s = min_interval_s
        self._last: dict = {}  # key -> monotonic time of the last one sent
        self._held: dict = {}  # key -> (severity, text, count)
        self.sent = 0
        self.suppressed = 0

    @staticmethod
    def key_of(text: str) -> str:
        return re.sub(r"[-+0-9.]+", "#", text)

    def add(self, severity: int, text: str, now: float, limit: bool = True) -> list:
        if not limit:
            self.sent += 1
            return [(severity, text)]
        key = self.key_of(text)
        last = self._last.get(key)
        if last is not None and now - last < self.min_interval_s:
            _, _, n = self._held.get(key, (severity, text, 0))
            self._held[key] = (severity, text, n + 1)
            self.suppressed += 1
            return []
        self._last[key] = now
        self.sent += 1
        return [(severity, text)]

    def flush(self, now: float) -> list:
        out = []
        for key, (sev, text, n) in list(self._held.items()):
            if now - self._last.get(key, 0.0) >= self.min_interval_s:
                del self._held[key]
                self._last[key] = now
                self.sent += 1
                out.append((sev, f"{text} (+{n - 1} more)" if n > 1 else text))
        return out


class Vehicle:
    """Builds the vehicle's messages and answers ground stations. ``gw`` is the Gateway."""

    def __init__(self, gw):
        self.gw = gw
        self.ml = dialect.load()
        self.mav = gw.packer.mav  # *_encode() only builds message objects
        ml = self.ml
        self.texts = StatusTexts(gw.settings.statustext_min_interval_s)
        self._text_id = 0
        self._last_cmd: dict = {}
        self.gcs_seen: dict = {}
        self.counters = {"commands": 0, "commands_unsupported": 0, "command_repeats": 0, "param_sets": 0,
                         "param_rejected": 0, "param_unknown": 0, "param_saves": 0, "param_save_errors": 0,
                         "not_for_us": 0, "timesync": 0, "handler_errors": 0}
        self._health_prev = None
        self._att_cache = (None, None)
        self._cpu_prev = (time.monotonic(), time.process_time())
        self.load = 0.0
        self.health = {"gyro": False, "accel": False, "ahrs": False, "fresh": False}
        self.sensors = ml.MAV_SYS_STATUS_SENSOR_3D_GYRO | ml.MAV_SYS_STATUS_SENSOR_3D_ACCEL | ml.MAV_SYS_STATUS_AHRS
        self._handlers = {
            ml.MAVLink_param_request_list_message: self._param_request_list,
            ml.MAVLink_param_request_read_message: self._param_request_read,
            ml.MAVLink_param_set_message: self._param_set,
            ml.MAVLink_command_long_message: self._command_long,
            ml.MAVLink_command_int_message: self._command_int,
            ml.MAVLink_timesync_message: self._timesync,
            ml.MAVLink_heartbeat_message: self._heartbeat_in,
        }
        self._commands = {
            ml.MAV_CMD_PREFLIGHT_CALIBRATION: self._cmd_restart,
            ml.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_interval,
            ml.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_interval,
            ml.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            ml.MAV_CMD_REQUEST_PROTOCOL_VERSION: lambda *a: (ml.MAV_RESULT_ACCEPTED, [self.protocol_version()]),
            ml.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda *a: (ml.MAV_RESULT_ACCEPTED, [self.autopilot_version()]),
        }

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

    def system_status(self) -> int:
        ml, gw = self.ml, self.gw
        if not gw.ever_had_samples:
            return ml.MAV_STATE_BOOT
        if not gw.input_fresh():
            return ml.MAV_STATE_CRITICAL
        return ml.MAV_STATE_STANDBY if gw.aligner.phase == "aligned" else ml.MAV_STATE_CALIBRATING

    def heartbeat(self):
        ml = self.ml
        return self.mav.heartbeat_encode(ml.MAV_TYPE_ROCKET, ml.MAV_AUTOPILOT_GENERIC, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                         dialect.PHASE_CODE.get(self.gw.aligner.phase, 0), self.system_status())

    def _update_health(self, sol):
        """Health over the last status period (deltas of the counters since the previous call)."""
        gw = self.gw
        src = gw.active_source_counters()
        al = gw.aligner.counters
        snap = {"gyro_bad": src.get("gyro_nonfinite", al["nonfinite"]), "accel_bad": src.get("accel_nonfinite", al["nonfinite"]),
                "implausible": al["implausible"], "restarts": al["restarts"], "seq_lost": src.get("seq_lost", 0),
                "samples": src.get("samples", al["samples_in"])}
        prev = self._health_prev or snap
        d = {k: snap[k] - prev[k] for k in snap}
        self._health_prev = snap
        fresh = gw.input_fresh()
        gyro = fresh and d["gyro_bad"] == 0 and d["implausible"] == 0
        accel = fresh and d["accel_bad"] == 0 and d["implausible"] == 0
        ahrs = (gyro and accel and sol is not None and sol.valid and gw.aligner.phase in ("fine", "aligned")
                and d["restarts"] == 0 and not sol.motion)
        lost, n = d["seq_lost"], d["samples"]
        self.health = {"gyro": gyro, "accel": accel, "ahrs": ahrs, "fresh": fresh,
                       "drop_rate": 0.0 if lost + n == 0 else lost / (lost + n)}
        now, cpu = time.monotonic(), time.process_time()
        t0, c0 = self._cpu_prev
        if now - t0 > 0.05:
            self.load = (cpu - c0) / (now - t0)
            self._cpu_prev = (now, cpu)

    def sys_status(self, sol):
        self._update_health(sol)
        h, gw = self.health, self.gw
        # sensors we do not have are reported healthy: "0 = error" would read as a fault (MAVProxy
        # says "fence breach" for a clear GEOFENCE bit even when no fence is present)
        bits = (U32 & ~self.sensors) | ((self.ml.MAV_SYS_STATUS_SENSOR_3D_GYRO if h["gyro"] else 0)
                | (self.ml.MAV_SYS_STATUS_SENSOR_3D_ACCEL if h["accel"] else 0)
                | (self.ml.MAV_SYS_STATUS_AHRS if h["ahrs"] else 0))
        tot = gw.input_totals()
        al = gw.aligner.counters
        rejected = al["nonfinite"] + al["implausible"] + al["time_repeats"] + al["duplicates"] + al["time_backwards"]
        return self.mav.sys_status_encode(
            self.sensors, self.sensors, bits, u16(self.load * 1000), U16, -1, -1,
            u16(h["drop_rate"] * 10000), u16(tot["link_errors"]),
            u16(tot["decode_errors"]), u16(rejected), u16(tot["signing_rejected"]), u16(tot["foreign_imu"]))

    def _rates_frd(self):
        """Body rates of the vehicle (FRD) from the newest gyro sample, drift removed."""
        g = self.gw.last_gyro
        if g is None:
            return 0.0, 0.0, 0.0
        w = mounting_dcm(self.gw.mounting) @ np.asarray(g, dtype=float)
        r = frd_to_rfu(w)
        return float(r[0]), float(r[1]), float(r[2])

    def _mavlink_attitude(self, sol):
        """(q, roll, pitch, yaw, rates) of a solution, computed once for both attitude messages."""
        if self._att_cache[0] is not sol:
            q, roll, pitch, yaw = mavlink_attitude(sol.c_b_n, self.gw.mounting)
            self._att_cache = (sol, ([float(x) for x in q], float(roll), float(pitch), float(yaw), self._rates_frd()))
        return self._att_cache[1]

    def attitude_quaternion(self, sol):
        q, _, _, _, (p, qr, rr) = self._mavlink_attitude(sol)
        return self.mav.attitude_quaternion_encode(self.time_boot_ms(sol), q[0], q[1], q[2], q[3], p, qr, rr,
                                                   [1.0, 0.0, 0.0, 0.0])

    def attitude(self, sol):
        _, roll, pitch, yaw, (p, qr, rr) = self._mavlink_attitude(sol)
        return self.mav.attitude_encode(self.time_boot_ms(sol), roll, pitch, yaw, p, qr, rr)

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

    def status_flags(self, sol) -> int:
        ml, gw, h = self.ml, self.gw, self.health
        return ((ml.ROCKETALIGN_STATUS_IMU_FRESH if gw.input_fresh() else 0)
                | (ml.ROCKETALIGN_STATUS_ATTITUDE_VALID if sol is not None and sol.valid else 0)
                | (ml.ROCKETALIGN_STATUS_GYRO_HEALTHY if h["gyro"] else 0)
                | (ml.ROCKETALIGN_STATUS_ACCEL_HEALTHY if h["accel"] else 0)
                | (ml.ROCKETALIGN_STATUS_MOTION if sol is not None and sol.motion else 0)
                | (ml.ROCKETALIGN_STATUS_PARAMS_PENDING if gw.params_pending else 0)
                | (ml.ROCKETALIGN_STATUS_SIGNING if gw.signing is not None else 0))

    def align_status(self, sol):
        c = self.gw.aligner.counters
        s = np.asarray(sol.attitude_sigma_rad, dtype=float)
        return self.mav.rocketalign_align_status_encode(
            self.time_usec(sol), f32(sol.elapsed_s), f32(sol.progress), [f32(s[1]), f32(s[0]), f32(s[2])],
            dialect.PHASE_CODE.get(sol.phase, 0), self.status_flags(sol), u16(c["restarts"]), u32(c["samples_in"]),
            u32(c["samples_accepted"]), u32(c["nonfinite"]), u32(c["implausible"]),
            u32(c["time_repeats"] + c["duplicates"] + c["time_backwards"]), u32(c["gaps_bridged"]),
            u32(c["samples_missing"]), u16(c["gap_restarts"]), u16(c["time_resets"]), u32(c["motion_samples"]))

    def input_status(self) -> list:
        out = []
        gw = self.gw
        now = time.monotonic()
        for i, (src, st) in enumerate(zip(gw.sources, gw.source_states)):
            c = src.counters()
            lk = c.get("locked") or (0, 0, 0)
            age = st.age_s(now)
            out.append(self.mav.rocketalign_input_status_encode(
                i, int(i == gw.active), lk[0], lk[1], lk[2], U32 if not math.isfinite(age) else u32(age * 1000),
                f32(st.rate_hz), u32(c.get("samples", st.samples)), u32(c.get("frames", 0)), u32(c.get("bad_bytes", 0)),
                u32(c.get("crc_errors", 0) + c.get("truncated", 0)), u32(c.get("mavlink1", 0)), u32(c.get("unknown_ids", 0)),
                u32(c.get("signing_rejected", 0)), u32(c.get("foreign_imu", 0)), u32(c.get("incomplete", 0)),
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

    def autopilot_version(self):
        ml = self.ml
        caps = (ml.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | ml.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | ml.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
        parts = [int(x) for x in re.findall(r"\d+", __version__)[:3]] + [0, 0, 0]
        sw = (parts[0] << 24) | (parts[1] << 16) | (parts[2] << 8) | 255  # 255: FIRMWARE_VERSION_TYPE_OFFICIAL
        custom = list(dialect.library_hash8())
        uid = int.from_bytes(dialect.library_hash8()[:4] + bytes([self.gw.settings.system_id, 0, 0, 1]), "big")
        return self.mav.autopilot_version_encode(caps, sw, 0, 0, 0, custom, [0] * 8, [0] * 8, 0, 0, uid)

    def protocol_version(self):
        v1 = self.gw.settings.accept_mavlink1 and self.gw.signing is None
        return self.mav.protocol_version_encode(200, 100 if v1 else 200, 200, [0] * 8, list(dialect.library_hash8()))

    def param_value(self, p):
        return self.mav.param_value_encode(p.name.encode(), get_value(self.gw.pending, p), self.ml.MAV_PARAM_TYPE_REAL32,
                                           len(PARAMS), PARAMS.index(p))

    # ================================================================== incoming
    def handle(self, m, link_name: str = "") -> None:
        h = self._handlers.get(type(m))
        if h is not None:
            h(m)

    def _for_us(self, m) -> bool:
        s = self.gw.settings
        ts = getattr(m, "target_system", 0)
        tc = getattr(m, "target_component", 0)
        ok = ts in (0, s.system_id) and tc in (0, s.component_id)
        if not ok:
            self.counters["not_for_us"] += 1
        return ok

    def _heartbeat_in(self, m):
        key = (m.get_srcSystem(), m.get_srcComponent())
        if key not in self.gcs_seen:
            self.gw.log(f"ground station {key[0]}/{key[1]} heard")
        self.gcs_seen[key] = self.gcs_seen.get(key, 0) + 1

    def _timesync(self, m):
        if m.tc1 == 0:  # a request: answer with our clock (ns), echoing theirs
            self.counters["timesync"] += 1
            self.gw.broadcast([self.mav.timesync_encode(time.monotonic_ns() - self.gw.start_ns, m.ts1)])

    # ------------------------------------------------------------------ parameters
    def _param_request_list(self, m):
        if self._for_us(m):
            self.gw.broadcast([self.param_value(p) for p in PARAMS])

    def _param_request_read(self, m):
        if not self._for_us(m):
            return
        if m.param_index >= 0:
            p = PARAMS[m.param_index] if m.param_index < len(PARAMS) else None
        else:
            p = BY_NAME.get(m.param_id)
        if p is None:
            self.gw.report("WARNING", f"no parameter {m.param_id or m.param_index}")
            return
        self.gw.broadcast([self.param_value(p)])

    def _param_set(self, m):
        if not self._for_us(m):
            return
        self.counters["param_sets"] += 1
        p = BY_NAME.get(m.param_id)
        if p is None:
            self.counters["param_unknown"] += 1
            self.gw.report("WARNING", f"PARAM_SET: no parameter {m.param_id!r}")
            return
        try:
            cfg = with_value(self.gw.pending, p, m.param_value)
        except ValueError as e:
            self.counters["param_rejected"] += 1
            self.gw.report("WARNING", f"{p.name} rejected: {e}")
            self.gw.broadcast([self.param_value(p)])  # always answered: with the unchanged value
            return
        changed = get_value(cfg, p) != get_value(self.gw.pending, p)
        if not self._persist(cfg, p):
            self.gw.broadcast([self.param_value(p)])  # not saved: answered with the value in force
            return
        self.gw.pending = cfg
        if p.immediate:
            setattr(self.gw.config.gateway, p.field, getattr(cfg.gateway, p.field))
            self.gw.rates_changed()
        elif changed:
            self.gw.params_pending = True
        self.gw.broadcast([self.param_value(p)])
        if changed:
            when = "now" if p.immediate else "at next alignment"
            self.gw.report("INFO", f"{p.name}={as_float32(get_value(cfg, p)):g} {when}")

    def _persist(self, cfg, p) -> bool:
        """Write the parameter's setting (only it) into the user's config file; False if that
        failed, and then the parameter keeps its value."""
        path = self.gw.config_path
        if path is None:
            return True
        try:
            cfg.save(path, keys=[(p.section, p.field)])
            self.counters["param_saves"] += 1
        except OSError as e:
            self.counters["param_save_errors"] += 1
            self.gw.report("ERROR", f"{p.name} not set: {path} not saved: {e.strerror or e}", limit=False)
            return False
        return True

    # ------------------------------------------------------------------ commands
    def _command_long(self, m):
        self._command(m, m.command, m.confirmation, (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7))

    def _command_int(self, m):
        self._command(m, m.command, 0, (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z))

    def _command(self, m, command, confirmation, params):
        if not self._for_us(m):
            return
        ml = self.ml
        src = (m.get_srcSystem(), m.get_srcComponent())
        key = (src, command)
        now = time.monotonic()
        last = self._last_cmd.get(key)
        self.counters["commands"] += 1
        if confirmation > 0 and last is not None and now - last[0] < CMD_REPEAT_WINDOW_S:
            self.counters["command_repeats"] += 1  # a retransmission: our ACK was lost, do not run it twice
            self.gw.broadcast([self._ack(command, last[1], src)])
            return
        fn = self._commands.get(command)
        if fn is None:
            self.counters["commands_unsupported"] += 1
            result, extra = ml.MAV_RESULT_UNSUPPORTED, []
        else:
            try:
                result, extra = fn(params, src)
            except (ValueError, OverflowError):
                result, extra = ml.MAV_RESULT_DENIED, []
        self._last_cmd[key] = (now, result)
        self.gw.broadcast([self._ack(command, result, src)] + list(extra))  # ACK first, then the reply

    def _ack(self, command, result, src):
        return self.mav.command_ack_encode(command, result, 0, 0, src[0], src[1])

    def _cmd_restart(self, params, src):
        self.gw.restart_alignment(f"MAV_CMD_PREFLIGHT_CALIBRATION from {src[0]}/{src[1]}")
        return self.ml.MAV_RESULT_ACCEPTED, []

    def _stream_id(self, value) -> Optional[int]:
        if not math.isfinite(value) or value != int(value):
            return None
        i = int(value)
        return i if i in self.gw.streams else None

    def _cmd_set_interval(self, params, src):
        ml = self.ml
        mid = self._stream_id(params[0])
        iv = params[1]
        if mid is None or not math.isfinite(iv) or iv < -1 or (0 < iv < 1000) or iv > I32_MAX:
            return ml.MAV_RESULT_DENIED, []  # not a stream of ours, faster than 1 kHz, or beyond int32 µs
        self.gw.set_interval(mid, None if iv == -1 else (0.0 if iv == 0 else iv * 1e-6))
        return ml.MAV_RESULT_ACCEPTED, []

    def _message_interval(self, mid):
        iv = self.gw.interval_s(mid)
        return self.mav.message_interval_encode(mid, -1 if iv is None else min(int(round(iv * 1e6)), I32_MAX))

    def _cmd_get_interval(self, params, src):
        mid = self._stream_id(params[0])
        if mid is None:
            return self.ml.MAV_RESULT_DENIED, []
        return self.ml.MAV_RESULT_ACCEPTED, [self._message_interval(mid)]

    def _cmd_request_message(self, params, src):
        ml = self.ml
        if not math.isfinite(params[0]):
            return ml.MAV_RESULT_DENIED, []
        mid = int(params[0])
        if mid == ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return ml.MAV_RESULT_ACCEPTED, [self.autopilot_version()]
        if mid == ml.MAVLINK_MSG_ID_PROTOCOL_VERSION:
            return ml.MAV_RESULT_ACCEPTED, [self.protocol_version()]
        if mid == ml.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
            sid = self._stream_id(params[1])
            return (ml.MAV_RESULT_ACCEPTED, [self._message_interval(sid)]) if sid is not None else (ml.MAV_RESULT_DENIED, [])
        if mid in self.gw.streams:
            msgs = self.gw.build_stream(mid)
            return (ml.MAV_RESULT_ACCEPTED, msgs) if msgs else (ml.MAV_RESULT_TEMPORARILY_REJECTED, [])
        return ml.MAV_RESULT_DENIED, []


def param_docs() -> str:
    return "\n".join(describe(p) for p in PARAMS)
