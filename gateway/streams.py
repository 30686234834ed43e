"""The gateway's output schedule: which messages go out when (configured rates, changed at run
time by SET_MESSAGE_INTERVAL and by parameters), and when the loop must listen for the sample
that an attitude output waits for. Times are the monotonic clock in seconds.

An *output stream* here is one periodic message (ATTITUDE_QUATERNION at 50 Hz, ...); the byte
streams of a ground-station link are :class:`~.mavlink.codec.StreamDecoders`' business.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from typing import Optional

from .mavlink import dialect

# the loop listens per datagram from this long before an attitude is due: more than a timed
# wait overshoots here (~0.1 ms: the loop waits to the microsecond, not in epoll's whole
# milliseconds), and as few datagrams (wake-ups, ~45 µs of CPU each here) as that allows
PREPUSH_S = 0.0005
SYNC_WAIT_MAX_S = 0.02  # an attitude waits at most this (or half its period) for a fresh sample
# With the attitude at >= 20 Hz the other streams ride along with it: one that falls due waits
# for the next attitude output (at most one attitude period and its wait) and goes in the same
# datagram. On loopback a send costs the sender the receiver's wake-up (30-70 µs of CPU
# measured here), so one datagram per output instant, not one per stream, is the cheap way.
RIDE_ALONG_MAX_S = 0.05
_NEXT_DUE = operator.attrgetter("next_due")


@dataclass
class OutputStream:
    msg_id: int
    name: str
    rate_attr: str  # GatewaySettings attribute with the default rate
    sync: bool = False  # sent right after the next sample once due
    override: object = "default"  # SET_MESSAGE_INTERVAL: None (off) or an interval [s]
    next_due: float = 0.0
    interval: Optional[float] = None  # in force now (None: off)

    def sync_wait_s(self) -> float:
        return min(0.5 * self.interval, SYNC_WAIT_MAX_S)


def output_streams(ml) -> dict:
    """msg_id -> OutputStream, the attitude streams first (they go out at once, alone)."""
    return {st.msg_id: st for st in (
        OutputStream(ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, "ATTITUDE_QUATERNION", "attitude_hz", sync=True),
        OutputStream(ml.MAVLINK_MSG_ID_ATTITUDE, "ATTITUDE", "attitude_hz", sync=True),
        OutputStream(ml.MAVLINK_MSG_ID_HEARTBEAT, "HEARTBEAT", "heartbeat_hz"),
        OutputStream(ml.MAVLINK_MSG_ID_SYS_STATUS, "SYS_STATUS", "status_hz"),
        OutputStream(ml.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, "GLOBAL_POSITION_INT", "status_hz"),
        OutputStream(ml.MAVLINK_MSG_ID_ROCKETALIGN_DRIFT_ESTIMATE, dialect.DRIFT_ESTIMATE, "drift_hz"),
        OutputStream(ml.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, "NAMED_VALUE_FLOAT", "drift_hz"),
        OutputStream(ml.MAVLINK_MSG_ID_DEBUG_VECT, "DEBUG_VECT", "drift_hz"),
        OutputStream(ml.MAVLINK_MSG_ID_ROCKETALIGN_ALIGN_STATUS, dialect.ALIGN_STATUS, "status_hz"),
        OutputStream(ml.MAVLINK_MSG_ID_ROCKETALIGN_INPUT_STATUS, dialect.INPUT_STATUS, "status_hz"),
    )}


class OutputSchedule:
    """The periodic outputs of one gateway; ``settings`` (GatewaySettings) holds the configured
    rates and is read again whenever they may have changed."""

    def __init__(self, ml, settings):
        self.settings = settings
        self.streams = output_streams(ml)
        self.served_attitude_due: Optional[float] = None  # (due's, for the loop's latency count)
        self.update_intervals()

    def __contains__(self, msg_id) -> bool:
        return msg_id in self.streams

    def interval_s(self, msg_id: int) -> Optional[float]:
        """Current interval of a stream [s], None if off."""
        return self.streams[msg_id].interval

    def intervals(self) -> dict:
        return {mid: st.interval for mid, st in self.streams.items()}

    def update_intervals(self) -> None:
        for st in self.streams.values():
            if st.override != "default":
                st.interval = st.override
            else:
                hz = float(getattr(self.settings, st.rate_attr))
                st.interval = None if hz <= 0 else 1.0 / hz
        self._update_hold()

    def set_interval(self, msg_id: int, interval: Optional[float], now: float) -> None:
        """SET_MESSAGE_INTERVAL: None = off, 0.0 = back to the configured rate."""
        st = self.streams[msg_id]
        st.override = "default" if interval == 0.0 else interval
        st.next_due = now
        self.update_intervals()

    def rates_changed(self, now: float) -> None:
        self.update_intervals()
        for st in self.streams.values():
            st.next_due = min(st.next_due, now)

    def _ride_hold_s(self) -> Optional[float]:
        """How long a due stream may wait for the next attitude output (RIDE_ALONG_MAX_S), or
        None when the attitude is slower than that or off (kept until the intervals change)."""
        return self._hold

    def _update_hold(self) -> None:
        # the streams that are on, and the attitude streams among them, in the dict's order:
        # the loop asks when to listen and wake several times per wake-up (~100 a second at
        # 1 kHz), and the intervals change only through update_intervals
        self._on = [st for st in self.streams.values() if st.interval is not None]
        self._sync_on = [st for st in self._on if st.sync]
        iv = self._sync_on
        fastest = min(iv, key=lambda st: st.interval) if iv else None
        ok = fastest is not None and fastest.interval <= RIDE_ALONG_MAX_S
        self._hold = fastest.interval + fastest.sync_wait_s() if ok else None
        # what each stream that is on may wait past its due time (next_deadline's terms)
        self._on_waits = [st.sync_wait_s() if st.sync else (self._hold or 0.0) for st in self._on]

    def due(self, now: float, fresh_sample: bool) -> list:
        """The streams to send now (attitude streams first), each advanced to its next slot.
        An attitude stream that is due waits for the next sample (at most half a period) so
        that the attitude is fresh; the other streams ride along with the attitude outputs
        (:data:`RIDE_ALONG_MAX_S`). :attr:`served_attitude_due` keeps the due time of the
        attitude output sent (None when none was)."""
        out = []
        served = None
        hold = self._ride_hold_s()
        for st in self._on:  # (the attitude streams come first)
            iv = st.interval
            if now < st.next_due:
                continue
            if st.sync and not fresh_sample and now < st.next_due + st.sync_wait_s():
                continue
            if not st.sync and hold is not None and not (out and out[0].sync) and now < st.next_due + hold:
                continue  # waits for the next attitude output's datagram
            out.append(st)
            if st.sync and (served is None or st.next_due < served):
                served = st.next_due
            st.next_due += iv
            if st.next_due <= now:
                st.next_due = now + iv
        self.served_attitude_due = served
        return out

    def listen_at(self) -> float:
        """When the loop should start waking on every IMU datagram."""
        return min(map(_NEXT_DUE, self._sync_on), default=math.inf) - PREPUSH_S

    def attitude_due(self) -> Optional[float]:
        """When the next attitude output is due (None while the attitude streams are off)."""
        return min(map(_NEXT_DUE, self._sync_on), default=None)

    def shift_attitude_phase(self, period_s: float, now: float) -> bool:
        """Move the attitude outputs half an interval later, once, when their interval divides
        ``period_s`` (the epoch edges'): then the edges' work keeps clear of them from now on. A
        rate that does not divide it would meet the edges again and again: left alone. True if
        moved."""
        att = self._sync_on
        if not att:
            return False
        iv = min(st.interval for st in att)
        ratio = period_s / iv
        if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
            return False
        for st in att:
            st.next_due = max(st.next_due, now) + 0.5 * iv
        return True

    def attitude_soon(self, now: float) -> bool:
        """An attitude output falls due within PREPUSH_S."""
        for st in self._sync_on:
            if st.next_due - now < PREPUSH_S:
                return True
        return False

    def next_deadline(self) -> float:
        """The earliest time an output may have to go out."""
        # (C builtins over the streams, no Python frame per stream: the loop asks at every wake-up)
        return min(map(operator.add, map(_NEXT_DUE, self._on), self._on_waits), default=math.inf)
