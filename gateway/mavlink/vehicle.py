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
import time
from typing import Optional

from .params import BY_NAME, PARAMS, as_float32, describe, get_value, with_value
from .statustext import StatusTexts
from .telemetry import I32_MAX, InputView, Telemetry, VehicleState

__all__ = ["Vehicle", "VehicleState", "InputView", "param_docs"]

CMD_REPEAT_WINDOW_S = 3.0  # a retransmitted command (confirmation > 0) is ACKed again, not re-run


class Vehicle(Telemetry):
    """Builds the vehicle's messages and answers ground stations, from a :class:`VehicleState`.
    What it wants done goes into :attr:`outbox`, in order, as ``(action, *args)``: ``send``
    (messages), ``report`` (severity, text[, limit]), ``log`` (text), ``restart`` (reason), ``interval``
    (msg_id, interval or None or 0.0), ``params`` (new Config, Param, changed: save, apply, then
    call :meth:`param_saved` or :meth:`param_not_saved`). The gateway carries them out after each
    message; the vehicle never touches it."""

    def __init__(self, mav, settings):
        super().__init__(mav)
        ml = self.ml
        self.outbox: list = []
        self.texts = StatusTexts(settings.statustext_min_interval_s)
        self._last_cmd: dict = {}
        self.gcs_seen: dict = {}
        self.counters = {"commands": 0, "commands_unsupported": 0, "command_repeats": 0, "param_sets": 0,
                         "param_rejected": 0, "param_unknown": 0, "not_for_us": 0, "timesync": 0, "handler_errors": 0}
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
            ml.MAV_CMD_REQUEST_PROTOCOL_VERSION: lambda p, src, s: (ml.MAV_RESULT_ACCEPTED, [self.protocol_version(s)]),
            ml.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda p, src, s: (ml.MAV_RESULT_ACCEPTED, [self.autopilot_version(s)]),
        }

    # ================================================================== incoming
    def take_outbox(self) -> list:
        out, self.outbox = self.outbox, []
        return out

    def _send(self, msgs) -> None:
        self.outbox.append(("send", msgs))

    def _report(self, severity: str, text: str) -> None:
        self.outbox.append(("report", severity, text))

    def handle(self, m, s: VehicleState) -> None:
        h = self._handlers.get(type(m))
        if h is not None:
            h(m, s)

    def _for_us(self, m, s: VehicleState) -> bool:
        ts = getattr(m, "target_system", 0)
        tc = getattr(m, "target_component", 0)
        ok = ts in (0, s.settings.system_id) and tc in (0, s.settings.component_id)
        if not ok:
            self.counters["not_for_us"] += 1
        return ok

    def _heartbeat_in(self, m, s):
        key = (m.get_srcSystem(), m.get_srcComponent())
        if key not in self.gcs_seen:
            self.outbox.append(("log", f"ground station {key[0]}/{key[1]} heard"))
        self.gcs_seen[key] = self.gcs_seen.get(key, 0) + 1

    def _timesync(self, m, s):
        if m.tc1 == 0:  # a request: answer with our clock (ns), echoing theirs
            self.counters["timesync"] += 1
            self._send([self.mav.timesync_encode(time.monotonic_ns() - s.start_ns, m.ts1)])

    # ------------------------------------------------------------------ parameters
    def _param_request_list(self, m, s):
        if self._for_us(m, s):
            self._send([self.param_value(p, s.params) for p in PARAMS])

    def _param_request_read(self, m, s):
        if not self._for_us(m, s):
            return
        if m.param_index >= 0:
            p = PARAMS[m.param_index] if m.param_index < len(PARAMS) else None
        else:
            p = BY_NAME.get(m.param_id)
        if p is None:
            self._report("WARNING", f"no parameter {m.param_id or m.param_index}")
            return
        self._send([self.param_value(p, s.params)])

    def _param_set(self, m, s):
        if not self._for_us(m, s):
            return
        self.counters["param_sets"] += 1
        p = BY_NAME.get(m.param_id)
        if p is None:
            self.counters["param_unknown"] += 1
            self._report("WARNING", f"PARAM_SET: no parameter {m.param_id!r}")
            return
        try:
            cfg = with_value(s.params, p, m.param_value)
        except ValueError as e:
            self.counters["param_rejected"] += 1
            self._report("WARNING", f"{p.name} rejected: {e}")
            self._send([self.param_value(p, s.params)])  # always answered: with the unchanged value
            return
        changed = get_value(cfg, p) != get_value(s.params, p)
        # answered once saved: a ground station must never be told a value the file does not hold
        self.outbox.append(("params", cfg, p, changed))

    def param_saved(self, p, cfg, changed: bool) -> None:
        """The gateway saved and applied a PARAM_SET: answer with the new value."""
        self._send([self.param_value(p, cfg)])
        if changed:
            when = "now" if p.immediate else "at next alignment"
            self._report("INFO", f"{p.name}={as_float32(get_value(cfg, p)):g} {when}")

    def param_not_saved(self, p, in_force, why: str) -> None:
        """The save of a PARAM_SET failed: the value in force stays, is the answer, and why is said."""
        self.outbox.append(("report", "ERROR", f"{p.name} not set: {why}", False))
        self._send([self.param_value(p, in_force)])

    # ------------------------------------------------------------------ commands
    def _command_long(self, m, s):
        self._command(m, s, m.command, m.confirmation, (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7))

    def _command_int(self, m, s):
        self._command(m, s, m.command, 0, (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z))

    def _command(self, m, s, command, confirmation, params):
        if not self._for_us(m, s):
            return
        ml = self.ml
        src = (m.get_srcSystem(), m.get_srcComponent())
        key = (src, command)
        now = time.monotonic()
        last = self._last_cmd.get(key)
        self.counters["commands"] += 1
        if confirmation > 0 and last is not None and now - last[0] < CMD_REPEAT_WINDOW_S:
            self.counters["command_repeats"] += 1  # a retransmission: our ACK was lost, do not run it twice
            self._send([self._ack(command, last[1], src)])
            return
        fn = self._commands.get(command)
        if fn is None:
            self.counters["commands_unsupported"] += 1
            result, extra = ml.MAV_RESULT_UNSUPPORTED, []
        else:
            try:
                result, extra = fn(params, src, s)
            except (ValueError, OverflowError):
                result, extra = ml.MAV_RESULT_DENIED, []
        self._last_cmd[key] = (now, result)
        self._send([self._ack(command, result, src)] + list(extra))  # ACK first, then the reply

    def _ack(self, command, result, src):
        return self.mav.command_ack_encode(command, result, 0, 0, src[0], src[1])

    def _cmd_restart(self, params, src, s):
        self.outbox.append(("restart", f"MAV_CMD_PREFLIGHT_CALIBRATION from {src[0]}/{src[1]}"))
        return self.ml.MAV_RESULT_ACCEPTED, []

    @staticmethod
    def _stream_id(value, s) -> Optional[int]:
        if not math.isfinite(value) or value != int(value):
            return None
        i = int(value)
        return i if i in s.intervals() else None

    def _cmd_set_interval(self, params, src, s):
        ml = self.ml
        mid = self._stream_id(params[0], s)
        iv = params[1]
        if mid is None or not math.isfinite(iv) or iv < -1 or (0 < iv < 1000) or iv > I32_MAX:
            return ml.MAV_RESULT_DENIED, []  # not a stream of ours, faster than 1 kHz, or beyond int32 µs
        self.outbox.append(("interval", mid, None if iv == -1 else (0.0 if iv == 0 else iv * 1e-6)))
        return ml.MAV_RESULT_ACCEPTED, []

    def _message_interval(self, mid, s):
        iv = s.intervals()[mid]
        return self.mav.message_interval_encode(mid, -1 if iv is None else min(int(round(iv * 1e6)), I32_MAX))

    def _cmd_get_interval(self, params, src, s):
        mid = self._stream_id(params[0], s)
        if mid is None:
            return self.ml.MAV_RESULT_DENIED, []
        return self.ml.MAV_RESULT_ACCEPTED, [self._message_interval(mid, s)]

    def _cmd_request_message(self, params, src, s):
        ml = self.ml
        if not math.isfinite(params[0]):
            return ml.MAV_RESULT_DENIED, []
        mid = int(params[0])
        if mid == ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return ml.MAV_RESULT_ACCEPTED, [self.autopilot_version(s)]
        if mid == ml.MAVLINK_MSG_ID_PROTOCOL_VERSION:
            return ml.MAV_RESULT_ACCEPTED, [self.protocol_version(s)]
        if mid == ml.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
            sid = self._stream_id(params[1], s)
            return (ml.MAV_RESULT_ACCEPTED, [self._message_interval(sid, s)]) if sid is not None else (ml.MAV_RESULT_DENIED, [])
        if mid in s.intervals():
            msgs = self.stream(mid, s)
            return (ml.MAV_RESULT_ACCEPTED, msgs) if msgs else (ml.MAV_RESULT_TEMPORARILY_REJECTED, [])
        return ml.MAV_RESULT_DENIED, []


def param_docs() -> str:
    return "\n".join(describe(p) for p in PARAMS)
