"""The output schedule alone (no sockets, no clock: times are given): configured rates,
SET_MESSAGE_INTERVAL, the attitude's wait for a fresh sample, no bursts after a stall."""

import pytest

from rocketalign.gateway.mavlink import dialect
from rocketalign.gateway.settings import GatewaySettings
from rocketalign.gateway.streams import PREPUSH_S, SYNC_WAIT_MAX_S, OutputSchedule

ml = dialect.load()
Q, ATT, HB = ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, ml.MAVLINK_MSG_ID_ATTITUDE, ml.MAVLINK_MSG_ID_HEARTBEAT


def schedule(**rates):
    return OutputSchedule(ml, GatewaySettings(**rates))


def ids(streams):
    return [st.msg_id for st in streams]


def test_intervals_from_the_configured_rates_and_attitude_first():
    s = schedule(attitude_hz=50.0, heartbeat_hz=1.0, drift_hz=0.0)
    assert s.interval_s(Q) == pytest.approx(0.02) and s.interval_s(HB) == 1.0
    assert s.interval_s(ml.MAVLINK_MSG_ID_DEBUG_VECT) is None  # rate 0: off
    due = ids(s.due(10.0, fresh_sample=True))
    assert due[:2] == [Q, ATT] and HB in due and ml.MAVLINK_MSG_ID_DEBUG_VECT not in due


def test_attitude_waits_for_a_fresh_sample_but_not_for_long():
    s = schedule(attitude_hz=50.0)
    s.due(10.0, True)  # everything sent once; the attitude is next due at 10.02
    assert ids(s.due(10.02, fresh_sample=False)) == []  # due, but no new sample yet: wait
    assert ids(s.due(10.02 + 0.5 * 0.02 - 1e-6, fresh_sample=False)) == []
    assert ids(s.due(10.021, fresh_sample=True))[:2] == [Q, ATT]  # the sample came: out at once
    # without samples it goes out after half a period (at most SYNC_WAIT_MAX_S)
    s2 = schedule(attitude_hz=1.0)
    s2.due(0.0, True)
    late = ids(s2.due(1.0 + SYNC_WAIT_MAX_S - 1e-6, False))
    assert HB in late and Q not in late  # the other streams do not wait
    assert ids(s2.due(1.0 + SYNC_WAIT_MAX_S, False)) == [Q, ATT]


def test_the_attitude_due_time_served_is_kept_for_the_loop():
    s = schedule(attitude_hz=50.0)
    s.due(10.0, True)
    assert s.served_attitude_due == 0.0  # (the first output: both streams due from the start)
    due = s.attitude_due()
    assert due == pytest.approx(10.02)
    s.due(10.025, False)  # due, no sample yet: nothing served
    assert s.served_attitude_due is None
    assert ids(s.due(10.026, True))[:2] == [Q, ATT]
    assert s.served_attitude_due == due  # the time the output was due, not when it went
    s.set_interval(Q, 0.1, 10.03)  # the two attitude streams apart: the earlier due is kept
    s.due(10.03, True)
    assert s.served_attitude_due == pytest.approx(10.03)


def test_no_burst_after_a_stall():
    s = schedule(attitude_hz=50.0)
    s.due(0.0, True)
    assert ids(s.due(5.0, True)).count(Q) == 1  # five late seconds are not 250 attitudes
    assert s.streams[Q].next_due == pytest.approx(5.02)


def test_set_message_interval_off_back_to_default_and_rates_changed():
    settings = GatewaySettings(attitude_hz=50.0)
    s = OutputSchedule(ml, settings)
    s.set_interval(HB, 0.25, now=3.0)
    assert s.interval_s(HB) == 0.25 and s.streams[HB].next_due == 3.0
    s.set_interval(HB, None, now=3.0)
    assert s.interval_s(HB) is None and HB not in ids(s.due(100.0, True))
    s.set_interval(HB, 0.0, now=3.0)
    assert s.interval_s(HB) == 1.0  # the configured rate again
    s.due(4.0, True)
    settings.attitude_hz = 10.0  # a parameter changed the rate: applies at once
    s.rates_changed(now=4.001)
    assert s.interval_s(Q) == pytest.approx(0.1) and s.streams[Q].next_due == 4.001


def test_when_to_listen_for_the_attitudes_sample():
    s = schedule(attitude_hz=50.0)
    s.due(1.0, True)
    assert s.listen_at() == pytest.approx(1.02 - PREPUSH_S)
    assert not s.attitude_soon(1.0) and s.attitude_soon(1.02 - PREPUSH_S / 2)
    assert s.next_deadline() == pytest.approx(min(1.02 + 0.01, s.streams[HB].next_due))
    s.set_interval(Q, None, 1.0)
    s.set_interval(ATT, None, 1.0)
    assert s.listen_at() == float("inf") and not s.attitude_soon(1.02)


def test_other_streams_ride_along_with_the_attitude_output():
    """With the attitude at 50 Hz a stream that falls due between attitude outputs waits for
    the next one and goes in its datagram (one send per output instant); with the attitude
    slow or off it goes out on its own time."""
    s = schedule(attitude_hz=50.0, heartbeat_hz=1.0)
    s.due(10.0, True)
    s.streams[HB].next_due = 10.011  # due half-way between attitude outputs (10.0, 10.02)
    assert ids(s.due(10.012, True)) == []  # held: no attitude goes now
    assert s.next_deadline() == pytest.approx(10.02 + 0.01)  # the loop wakes for the attitude, not the hold
    out = ids(s.due(10.0201, True))
    assert out[:2] == [Q, ATT] and HB in out
    assert s.streams[HB].next_due == pytest.approx(11.011)  # its own phase is kept
    # held at most one attitude period and its wait: never starved by a stalled attitude
    s.streams[HB].next_due = 10.05
    s.streams[Q].next_due = s.streams[ATT].next_due = 99.0
    assert ids(s.due(10.05 + 0.02 + 0.01 - 1e-6, True)) == []
    assert ids(s.due(10.05 + 0.02 + 0.01, True)) == [HB]
    # attitude off: nothing to ride with
    s.set_interval(Q, None, 11.0)
    s.set_interval(ATT, None, 11.0)
    s.streams[HB].next_due = 12.0
    out = ids(s.due(12.0, False))
    assert HB in out and Q not in out


def test_the_attitude_phase_moves_off_the_epoch_edges_once_when_the_rates_divide():
    """At 50 Hz (10 Hz edges: 5 outputs an edge) the attitude moves half an interval, once, and
    keeps its rate; at 15 Hz (1.5 outputs an edge) it is left alone: it would meet the edges again."""
    s = schedule(attitude_hz=50.0)
    s.due(1.0, True)
    assert s.attitude_due() == pytest.approx(1.02)
    assert s.shift_attitude_phase(0.1, now=1.005)
    assert s.attitude_due() == pytest.approx(1.03) and s.interval_s(Q) == pytest.approx(0.02)
    out = ids(s.due(1.0301, True))
    assert out[:2] == [Q, ATT] and s.attitude_due() == pytest.approx(1.05)
    s30 = schedule(attitude_hz=15.0)
    s30.due(1.0, True)
    before = s30.attitude_due()
    assert not s30.shift_attitude_phase(0.1, now=1.001) and s30.attitude_due() == before
    s.set_interval(Q, None, 2.0)
    s.set_interval(ATT, None, 2.0)
    assert s.attitude_due() is None and not s.shift_attitude_phase(0.1, now=2.0)


@pytest.mark.parametrize("rates", [dict(attitude_hz=50.0), dict(attitude_hz=5.0, heartbeat_hz=2.0),
                                   dict(attitude_hz=0.0), dict(attitude_hz=100.0, drift_hz=0.0)])
def test_deadlines_are_the_streams_own_over_random_due_times(rates):
    """next_deadline, listen_at and attitude_due against their definitions, stream by stream."""
    import random

    rng = random.Random(7)
    s = schedule(**rates)
    on = [st for st in s.streams.values() if st.interval is not None]
    sync = [st for st in on if st.sync]
    fastest = min((st.interval for st in sync), default=None)
    hold = (fastest + min(0.5 * fastest, SYNC_WAIT_MAX_S)) if fastest is not None and fastest <= 0.05 else 0.0
    for _ in range(50):
        for st in s.streams.values():
            st.next_due = rng.uniform(0.0, 10.0)
        want = min((st.next_due + (min(0.5 * st.interval, SYNC_WAIT_MAX_S) if st.sync else hold) for st in on),
                   default=float("inf"))
        assert s.next_deadline() == want
        assert s.attitude_due() == (min(st.next_due for st in sync) if sync else None)
        assert s.listen_at() == (min(st.next_due for st in sync) - PREPUSH_S if sync else float("inf"))
