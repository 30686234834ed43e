"""The Vehicle in-process, without a Gateway: messages built from a VehicleState, and every
ground-station request answered through the outbox, in order, with the state left untouched."""

import math

import pytest

from rocketalign.align.aligner import Aligner
from rocketalign.config import Config
from rocketalign.gateway.mavlink import dialect
from rocketalign.gateway.mavlink.codec import Packer
from rocketalign.gateway.mavlink.params import BY_NAME, get_value
from rocketalign.gateway.mavlink.vehicle import InputView, Vehicle, VehicleState
from rocketalign.tools.cli.common import align_config_for

ml = dialect.load()
GCS = Packer(255, 190)  # the ground station's side: builds the requests


@pytest.fixture(scope="module")
def aligned_solution(paper_run_cache):
    sc, run = paper_run_cache("paper", seed=1, yaw=30.0, duration_s=120.0)  # aligned after 120 s
    al = Aligner(align_config_for(sc))
    al.push(run.t, run.gyro, run.accel)
    return al.solution(), al


def state(sol=None, **over):
    cfg = Config()
    sol = sol if sol is not None else Aligner(cfg.align).solution()
    counters = {"samples": 10, "seq_lost": 0, "gyro_nonfinite": 0, "accel_nonfinite": 0, "crc_errors": 2,
                "truncated": 1, "bad_bytes": 0, "unknown_ids": 3, "mavlink1": 0, "signing_rejected": 0,
                "incomplete": 0, "foreign_imu": 0}
    shared = {k: counters[k] for k in ("crc_errors", "truncated", "bad_bytes", "unknown_ids", "mavlink1",
                                       "signing_rejected", "incomplete", "foreign_imu")}
    core = Aligner(cfg.align).counters
    kw = dict(phase=sol.phase, core=core, ever_had_samples=True, input_fresh=True, params_pending=False,
              signing=False, settings=cfg.gateway, params=cfg, mounting=(0.0, 0.0, 0.0),
              site=(cfg.align.lat_deg, cfg.align.lon_deg, cfg.align.height_m), last_gyro=None, active=0,
              intervals=lambda: {ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 0.02, ml.MAVLINK_MSG_ID_HEARTBEAT: 1.0},
              start_ns=0, solution=lambda: sol, inputs=lambda: [InputView(counters, shared, 0.01, 100.0, 10)],
              input_totals=lambda: {"link_errors": 6, "decode_errors": 3, "signing_rejected": 0, "foreign_imu": 0},
              active_counters=lambda: counters)
    kw.update(over)
    return VehicleState(**kw)


def vehicle():
    cfg = Config()
    return Vehicle(Packer(cfg.gateway.system_id, cfg.gateway.component_id).mav, cfg.gateway)


def decoded(msgs):
    """What a ground station would receive: each message packed and parsed back."""
    tx, rx = dialect.new_mavlink(1, 1), dialect.new_mavlink(255, 190)
    return [rx.decode(bytearray(m.pack(tx))) for m in msgs]


def test_heartbeat_follows_input_and_phase(aligned_solution):
    sol, _ = aligned_solution
    v = vehicle()
    assert v.heartbeat(state(ever_had_samples=False)).system_status == ml.MAV_STATE_BOOT
    assert v.heartbeat(state(input_fresh=False)).system_status == ml.MAV_STATE_CRITICAL
    assert v.heartbeat(state()).system_status == ml.MAV_STATE_CALIBRATING
    hb = v.heartbeat(state(sol))
    assert sol.phase == "aligned" and hb.system_status == ml.MAV_STATE_STANDBY
    assert hb.custom_mode == dialect.PHASE_CODE["aligned"] and hb.type == ml.MAV_TYPE_ROCKET


def test_attitude_only_while_valid_and_fresh(aligned_solution):
    sol, _ = aligned_solution
    v = vehicle()
    qid = ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
    assert v.stream(qid, state()) == []  # no alignment yet
    assert v.stream(qid, state(sol, input_fresh=False)) == []  # IMU lost: not propagated
    (q,) = decoded(v.stream(qid, state(sol)))
    assert math.isclose(q.q1 ** 2 + q.q2 ** 2 + q.q3 ** 2 + q.q4 ** 2, 1.0, rel_tol=1e-6)
    assert q.time_boot_ms == int(round(sol.time_s * 1000))


def test_attitudes_in_one_call_are_the_streams_messages(aligned_solution):
    sol, _ = aligned_solution
    v = vehicle()
    qid, aid = ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, ml.MAVLINK_MSG_ID_ATTITUDE
    gyro = [1e-4, -2e-4, 3e-5]
    s = state(sol, mounting=(1.0, -2.0, 90.0), last_gyro=gyro)
    both = v.attitudes((aid, qid), sol, True, s.mounting, gyro)
    assert [m.get_type() for m in both] == ["ATTITUDE", "ATTITUDE_QUATERNION"]  # (the order asked)
    assert both == v.stream(aid, s) + v.stream(qid, s)  # the same payloads, bit for bit
    att, q = decoded(both)
    assert att.rollspeed != 0.0 and (att.rollspeed, att.pitchspeed, att.yawspeed) == (
        q.rollspeed, q.pitchspeed, q.yawspeed)  # the rates of the newest gyro sample in both
    assert v.attitudes((qid,), sol, False, s.mounting, gyro) == []  # IMU lost
    assert v.attitudes((qid,), Aligner(Config().align).solution(), True, s.mounting, gyro) == []  # not valid
    assert v.attitudes((qid,), None, True, s.mounting, gyro) == []


def test_status_messages_carry_the_input_counters(aligned_solution):
    sol, _ = aligned_solution
    v = vehicle()
    (st,) = v.stream(ml.MAVLINK_MSG_ID_SYS_STATUS, state(sol))
    assert st.errors_comm == 6 and st.errors_count1 == 3  # link errors, decode errors
    (inp,) = v.stream(ml.MAVLINK_MSG_ID_ROCKETALIGN_INPUT_STATUS, state(sol))
    assert inp.crc_errors == 3 and inp.unknown_ids == 3 and inp.active == 1


def test_param_set_goes_through_the_outbox_in_order():
    v = vehicle()
    s = state()
    before = get_value(s.params, BY_NAME["SR_ATT_HZ"])
    v.handle(GCS.mav.param_set_encode(1, 1, b"SR_ATT_HZ", 20.0, ml.MAV_PARAM_TYPE_REAL32), s)
    out = v.take_outbox()
    assert [a[0] for a in out] == ["params"]  # no answer before the gateway has saved it
    _, cfg, p, changed = out[0]
    assert p.name == "SR_ATT_HZ" and changed and cfg.gateway.attitude_hz == 20.0
    assert get_value(s.params, p) == before  # the snapshot is not written to
    v.param_saved(p, cfg, changed)
    out = v.take_outbox()
    assert [a[0] for a in out] == ["send", "report"]
    (pv,) = out[0][1]
    assert pv.param_id == "SR_ATT_HZ" and pv.param_value == 20.0
    assert out[1][1] == "INFO" and "SR_ATT_HZ=20" in out[1][2]
    assert v.take_outbox() == []


def test_a_parameter_whose_save_failed_is_answered_with_the_value_in_force():
    v = vehicle()
    s = state()
    v.handle(GCS.mav.param_set_encode(1, 1, b"SR_ATT_HZ", 20.0, ml.MAV_PARAM_TYPE_REAL32), s)
    ((_, cfg, p, _),) = v.take_outbox()
    v.param_not_saved(p, s.params, "C.toml not saved: No such file or directory")
    out = v.take_outbox()
    assert [a[0] for a in out] == ["report", "send"]
    assert out[0][1:] == ("ERROR", "SR_ATT_HZ not set: C.toml not saved: No such file or directory", False)
    assert out[1][1][0].param_value == s.params.gateway.attitude_hz != 20.0


def test_a_rejected_parameter_is_answered_with_the_unchanged_value():
    v = vehicle()
    s = state()
    v.handle(GCS.mav.param_set_encode(1, 1, b"SR_ATT_HZ", float("nan"), ml.MAV_PARAM_TYPE_REAL32), s)
    out = v.take_outbox()
    assert [a[0] for a in out] == ["report", "send"] and v.counters["param_rejected"] == 1
    assert out[1][1][0].param_value == s.params.gateway.attitude_hz


def test_commands_are_acked_and_asked_of_the_gateway():
    v = vehicle()
    s = state()
    qid = ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
    v.handle(GCS.mav.command_long_encode(1, 1, ml.MAV_CMD_SET_MESSAGE_INTERVAL, 0, qid, 40000, 0, 0, 0, 0, 0), s)
    out = v.take_outbox()
    assert out[0] == ("interval", qid, 0.04)
    assert out[1][0] == "send" and out[1][1][0].result == ml.MAV_RESULT_ACCEPTED
    # faster than 1 kHz, and an unknown command: refused, and nothing asked of the gateway
    v.handle(GCS.mav.command_long_encode(1, 1, ml.MAV_CMD_SET_MESSAGE_INTERVAL, 0, qid, 500, 0, 0, 0, 0, 0), s)
    v.handle(GCS.mav.command_long_encode(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0), s)
    out = v.take_outbox()
    assert [a[0] for a in out] == ["send", "send"]
    assert [a[1][0].result for a in out] == [ml.MAV_RESULT_DENIED, ml.MAV_RESULT_UNSUPPORTED]
    # a restart, then its retransmission (confirmation 1): run once, ACKed twice
    for conf in (0, 1):
        v.handle(GCS.mav.command_long_encode(1, 1, ml.MAV_CMD_PREFLIGHT_CALIBRATION, conf, 0, 0, 0, 0, 0, 0, 0), s)
    out = v.take_outbox()
    assert [a[0] for a in out] == ["restart", "send", "send"]  # (its signing timestamp is saved by the verifier)
    assert v.counters["command_repeats"] == 1
    # GET_MESSAGE_INTERVAL reads the snapshot's intervals
    v.handle(GCS.mav.command_long_encode(1, 1, ml.MAV_CMD_GET_MESSAGE_INTERVAL, 0, qid, 0, 0, 0, 0, 0, 0), s)
    (ack, mi), = [a[1] for a in v.take_outbox()]
    assert ack.result == ml.MAV_RESULT_ACCEPTED and mi.interval_us == 20000


def test_messages_for_another_system_are_counted_and_ignored():
    v = vehicle()
    v.handle(GCS.mav.param_set_encode(7, 1, b"SR_ATT_HZ", 20.0, ml.MAV_PARAM_TYPE_REAL32), state())
    assert v.take_outbox() == [] and v.counters["not_for_us"] == 1
