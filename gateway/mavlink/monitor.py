"""What a ground station knows about an alignment, from the messages it receives.

:class:`AlignmentMonitor` is fed MAVLink messages (live from a link, or from a tlog) and keeps
the latest state of the vehicle - phase, progress, attitude with its 1-sigma, drift estimates,
input health per source, SYS_STATUS health, STATUSTEXT - and bounded histories for plots over
the sensor time of the current alignment. It has no I/O and no UI: ``rocketalign monitor``
draws it in a terminal and ``rocketalign plot`` draws it with matplotlib.
"""

from __future__ import annotations

import collections
import math
from typing import Optional

import numpy as np

from . import dialect
from .client import StatusTextAssembler

ARCSEC = math.pi / 180.0 / 3600.0
U32 = 1 << 32
HISTORY_MAX = 20000  # points per series (drift at 1 Hz: 5.5 h; attitude thinned to 5 Hz: 1.1 h)
ATTITUDE_HISTORY_DT_S = 0.2
TEXTS_MAX = 200
LINK_LOST_S = 3.0
SEVERITY_NAMES = ("EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING", "NOTICE", "INFO", "DEBUG")
STATE_NAMES = {0: "UNINIT", 1: "BOOT", 2: "CALIBRATING", 3: "STANDBY", 4: "ACTIVE", 5: "CRITICAL",
               6: "EMERGENCY", 7: "POWEROFF", 8: "TERMINATION"}
FLAG_NAMES = (("IMU_FRESH", 1), ("ATTITUDE_VALID", 2), ("GYRO_HEALTHY", 4), ("ACCEL_HEALTHY", 8),
              ("MOTION", 16), ("PARAMS_PENDING", 32), ("SIGNING", 64))


def phase_name(code) -> str:
    return dialect.PHASES[code] if isinstance(code, int) and 0 <= code < len(dialect.PHASES) else f"phase {code}"


def finite(x) -> Optional[float]:
    x = float(x)
    return x if math.isfinite(x) else None


class Series:
    """Samples ``(t, v1, v2, ...)`` of named values, at most ``maxlen`` (oldest dropped)."""

    def __init__(self, names, maxlen: int = HISTORY_MAX):
        self.names = tuple(names)
        self._rows: collections.deque = collections.deque(maxlen=maxlen)

    def append(self, t: float, *values) -> None:
        self._rows.append((float(t),) + tuple(float("nan") if v is None else float(v) for v in values))

    def __len__(self):
        return len(self._rows)

    @property
    def last_t(self) -> Optional[float]:
        return self._rows[-1][0] if self._rows else None

    def arrays(self, since: float = -math.inf):
        """``(t, {name: values})`` as float arrays, rows with ``t >= since``."""
        rows = [r for r in self._rows if r[0] >= since]
        a = np.array(rows, dtype=float).reshape(len(rows), len(self.names) + 1)
        return a[:, 0], {n: a[:, i + 1] for i, n in enumerate(self.names)}

    def clear(self) -> None:
        self._rows.clear()


class AlignmentMonitor:
    """State of one vehicle (``target`` = system, component id) from its messages."""

    def __init__(self, target=(1, 1)):
        self.target = tuple(target)
        self.counts: collections.Counter = collections.Counter()
        self.others = 0  # messages of other systems/components (not shown)
        self.first_heard: Optional[float] = None
        self.last_heard: Optional[float] = None
        self.heartbeat = None
        self.heartbeat_at: Optional[float] = None
        self.sys_status = None
        self.align = None  # latest ROCKETALIGN_ALIGN_STATUS
        self.drift = None  # latest ROCKETALIGN_DRIFT_ESTIMATE
        self.attitude = None  # latest ATTITUDE
        self.inputs: dict = {}  # source index -> (ROCKETALIGN_INPUT_STATUS, receive time)
        self.texts: collections.deque = collections.deque(maxlen=TEXTS_MAX)  # (time, severity, text)
        self.acks: dict = {}  # command -> (MAV_RESULT, receive time) of its latest COMMAND_ACK
        self._texts = StatusTextAssembler()
        self.t_sensor: Optional[float] = None  # newest IMU time heard [s]
        self.run_start: Optional[float] = None  # IMU time the current alignment started [s]
        self.runs = 0  # alignments seen start (restarts + 1)
        self._restarts = None
        self._clock_back = False
        self._euler_last_t = -math.inf
        self.sigma = Series(("tilt_n_asec", "tilt_e_asec", "heading_amin"))
        self.progress = Series(("progress",))
        self.gyro_drift = Series(("x", "y", "z", "sx", "sy", "sz"))
        self.accel_bias = Series(("x", "y", "sx", "sy"))
        self.euler = Series(("roll_deg", "pitch_deg", "heading_deg"))
        self._rate_window: collections.deque = collections.deque()

    # ------------------------------------------------------------------ input
    def feed(self, m, now: float) -> None:
        """One received message; ``now`` is the receive time (wall or monotonic, the caller's)."""
        name = m.get_type()
        if name == "BAD_DATA":
            return
        if (m.get_srcSystem(), m.get_srcComponent()) != self.target:
            self.others += 1
            return
        self.counts[name] += 1
        if self.first_heard is None:
            self.first_heard = now
        self.last_heard = now
        self._rate_window.append(now)
        while self._rate_window and now - self._rate_window[0] > 1.0:
            self._rate_window.popleft()
        handler = getattr(self, "_on_" + name.lower(), None)
        if handler is not None:
            handler(m, now)

    def _on_heartbeat(self, m, now):
        # a tlog also holds the gateway's heartbeat towards its IMU links (same ids, no custom
        # mode, state ACTIVE): the vehicle's own (phase in custom_mode) wins once heard
        custom = bool(m.base_mode & 1)  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if custom or self.heartbeat is None or not self.heartbeat.base_mode & 1:
            self.heartbeat, self.heartbeat_at = m, now

    def _on_command_ack(self, m, now):
        self.acks[m.command] = (m.result, now)

    def _on_sys_status(self, m, now):
        self.sys_status = m

    def _on_statustext(self, m, now):
        done = self._texts.add(m)
        if done is not None:
            self.texts.append((now, done[0], done[1]))

    def _new_time(self, t: float) -> None:
        if self.t_sensor is not None and t < self.t_sensor - 1.0:
            self._clock_back = True  # the sensor clock went back: a new alignment whatever the counters say
        self.t_sensor = t

    def _new_run(self, start: float) -> None:
        self.runs += 1
        self.run_start = start
        self._euler_last_t = -math.inf
        for s in (self.sigma, self.progress, self.gyro_drift, self.accel_bias, self.euler):
            s.clear()

    def _on_rocketalign_align_status(self, m, now):
        t = m.time_usec * 1e-6
        self._new_time(t)
        start = t - m.elapsed if math.isfinite(m.elapsed) else t
        if self._restarts is None or m.restarts != self._restarts or self._clock_back:
            self._new_run(start)
        self._clock_back = False
        self._restarts = m.restarts
        self.run_start = start
        self.align = m
        s = m.attitude_sigma
        self.sigma.append(t, finite(s[0] / ARCSEC), finite(s[1] / ARCSEC), finite(s[2] / ARCSEC / 60.0))
        self.progress.append(t, finite(m.progress))

    def _on_rocketalign_drift_estimate(self, m, now):
        t = m.time_usec * 1e-6
        self._new_time(t)
        self.drift = m
        g, gs, a, asg = m.gyro_drift, m.gyro_drift_sigma, m.accel_bias, m.accel_bias_sigma
        if all(math.isfinite(x) for x in g):
            self.gyro_drift.append(t, *g, *gs)
        if all(math.isfinite(x) for x in a[:2]):
            self.accel_bias.append(t, a[0], a[1], asg[0], asg[1])

    def _on_rocketalign_input_status(self, m, now):
        self.inputs[m.source] = (m, now)

    def _attitude_time(self, time_boot_ms: int) -> float:
        """ATTITUDE's 32-bit ms stamp placed on the IMU time of the newest time_usec (it wraps)."""
        if self.t_sensor is None:
            return time_boot_ms * 1e-3
        base_ms = int(round(self.t_sensor * 1000.0)) % U32
        d = (time_boot_ms - base_ms + U32 // 2) % U32 - U32 // 2
        return self.t_sensor + d * 1e-3

    def _on_attitude(self, m, now):
        self.attitude = m
        t = self._attitude_time(m.time_boot_ms)
        # thinned to one per ATTITUDE_HISTORY_DT_S (1 ms slack for the ms stamps), or the clock went back
        if not t - ATTITUDE_HISTORY_DT_S + 1e-3 < self._euler_last_t <= t:
            self._euler_last_t = t
            self.euler.append(t, math.degrees(m.roll), math.degrees(m.pitch), math.degrees(m.yaw) % 360.0)

    # ------------------------------------------------------------------ views of the state
    def rate_hz(self, now: Optional[float] = None) -> float:
        """Messages per second from the vehicle over the second before ``now`` (default: the
        last message), in the time base ``feed`` was given."""
        if now is None:
            return float(len(self._rate_window))
        return float(sum(1 for t in self._rate_window if 0.0 <= now - t <= 1.0))

    def link_ok(self, now: float) -> bool:
        return self.last_heard is not None and now - self.last_heard <= LINK_LOST_S

    @property
    def phase(self) -> str:
        if self.align is not None:
            return phase_name(self.align.phase)
        if self.heartbeat is not None:
            return phase_name(self.heartbeat.custom_mode)
        return "no vehicle"

    def state_name(self) -> str:
        return "-" if self.heartbeat is None else STATE_NAMES.get(self.heartbeat.system_status, str(self.heartbeat.system_status))

    def flags(self) -> list:
        if self.align is None:
            return []
        return [n for n, bit in FLAG_NAMES if self.align.flags & bit]

    def health(self) -> dict:
        """SYS_STATUS health bits of the sensors the gateway reports (None before one arrived)."""
        ss = self.sys_status
        if ss is None:
            return {}
        ml = dialect.load()
        out = {}
        for name, bit in (("gyro", ml.MAV_SYS_STATUS_SENSOR_3D_GYRO), ("accel", ml.MAV_SYS_STATUS_SENSOR_3D_ACCEL),
                          ("ahrs", ml.MAV_SYS_STATUS_AHRS)):
            if ss.onboard_control_sensors_present & bit:
                out[name] = bool(ss.onboard_control_sensors_health & bit)
        return out

    def attitude_deg(self) -> Optional[dict]:
        """roll, pitch, heading [deg] and their 1-sigma [arcsec] (None where unknown)."""
        a = self.attitude
        if a is None:
            return None
        s = self.align.attitude_sigma if self.align is not None else (float("nan"),) * 3
        # attitude_sigma is about north, east, down: on a pad standing near level the tilt about
        # north is roll's error and about east pitch's (to first order; exact for heading 0)
        return {"roll": math.degrees(a.roll), "pitch": math.degrees(a.pitch), "heading": math.degrees(a.yaw) % 360.0,
                "sigma_n_asec": finite(s[0] / ARCSEC), "sigma_e_asec": finite(s[1] / ARCSEC),
                "sigma_heading_asec": finite(s[2] / ARCSEC), "time_s": self._attitude_time(a.time_boot_ms)}

    def series_since_start(self):
        """Plot data of the current alignment, x = IMU time since it started [s]."""
        t0 = self.run_start if self.run_start is not None else -math.inf
        out = {}
        for key, s in (("sigma", self.sigma), ("progress", self.progress), ("gyro_drift", self.gyro_drift),
                       ("accel_bias", self.accel_bias), ("euler", self.euler)):
            t, v = s.arrays(since=t0)
            out[key] = (t - (t0 if math.isfinite(t0) else 0.0), v)
        return out


def monitor_from_tlog(path, target=(1, 1)) -> AlignmentMonitor:
    """An AlignmentMonitor fed with every message of a tlog (receive times = the log's)."""
    from ..logs.logdump import TlogMessages

    mon = AlignmentMonitor(target)
    for t, m in TlogMessages(path):
        mon.feed(m, t)
    return mon
