"""End to end with separate processes on loopback: simulated IMU (real time) -> gateway ->
ground stations (UDP and several TCP clients). The vehicle, its streams, parameters, commands."""

import time

import pytest

from rocketalign.config import Config
from rocketalign.gateway.mavlink import dialect
from rocketalign.gateway.mavlink.client import MavlinkClient
from rocketalign.gateway.mavlink.params import PARAMS
from rocketalign.tools.harness import GatewayProcess, spawn_sim_imu, stop_process
from rocketalign.sim.scenario import preset
from rocketalign.tools.cli.common import align_config_for

ml = dialect.load()
SPEED = 4.0


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("gw")
    cfg = Config()
    cfg.align = align_config_for(preset("paper"))
    cfg_path = tmp / "gateway.toml"
    cfg.save(cfg_path)
    cl = MavlinkClient("udpin:127.0.0.1:0")
    t0 = time.monotonic()
    gw = GatewayProcess(["--imu", "udpin:127.0.0.1:0", "--gcs", f"udpout:{cl.address.split(':', 1)[1]}",
                         "--gcs", "tcpin:127.0.0.1:0", "--config", cfg_path, "--quiet"], tmp)
    # 4x real time: the attitude is there 2.5 s after start; the streams are paced by the wall clock
    sim = spawn_sim_imu(f"udpout:127.0.0.1:{gw.port()}", "--speed", SPEED, "--duration", "900")
    hb = cl.wait_for("HEARTBEAT", 10)
    first_hb_s = time.monotonic() - t0
    cl.heartbeat()
    cl.wait_for("ATTITUDE_QUATERNION", 10)
    yield {"gw": gw, "cl": cl, "sim": sim, "hb": hb, "first_hb_s": first_hb_s, "cfg_path": cfg_path}
    stop_process(sim)
    gw.stop()
    cl.close()


def latest(cl, name, timeout_s=3.0):
    return cl.last.get(name) or cl.wait_for(name, timeout_s)


def rate(cl, name, seconds):
    n0 = cl.counts[name]
    cl.run_for(seconds)
    return (cl.counts[name] - n0) / seconds


def test_vehicle_seen_within_3_s(rig):
    hb = rig["hb"]
    assert hb is not None and rig["first_hb_s"] < 3.0
    # what QGroundControl and MAVSDK need to accept a vehicle
    assert hb.get_srcComponent() == 1 and hb.get_srcSystem() == 1
    assert hb.type == ml.MAV_TYPE_ROCKET and hb.autopilot == ml.MAV_AUTOPILOT_GENERIC
    cl = rig["cl"]
    hb = cl.wait_for("HEARTBEAT", 3)
    assert hb.system_status == ml.MAV_STATE_CALIBRATING and hb.custom_mode in (1, 2)  # warmup/coarse
    times = []
    cl.wait_for(lambda m: m.get_type() == "HEARTBEAT" and times.append(time.monotonic()) is None and len(times) >= 4, 6)
    assert len(times) == 4 and 0.8 <= (times[-1] - times[0]) / 3 <= 1.2


def test_attitude_at_the_configured_rate_in_mavlink_frames(rig):
    cl = rig["cl"]
    # the heading checked below is the i_b0 fit's: wait (bounded) for the coarse phase, so the
    # test does not depend on how long the tests before it took
    coarse = dialect.PHASE_CODE["coarse"]
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline:
        st = cl.wait_for(dialect.ALIGN_STATUS, 3.0)
        if st is not None and st.phase >= coarse:
            break
    assert st is not None and st.phase >= coarse
    assert 44.0 <= rate(cl, "ATTITUDE_QUATERNION", 2.0) <= 55.0
    aq, att = cl.last["ATTITUDE_QUATERNION"], cl.last["ATTITUDE"]
    assert abs(aq.q1 ** 2 + aq.q2 ** 2 + aq.q3 ** 2 + aq.q4 ** 2 - 1.0) < 1e-5
    # the paper pad: yaw 30° counter-clockwise from north = heading 330°; MAVLink yaw is clockwise
    import math

    assert abs(math.degrees(att.yaw) + 30.0) < 2.0 and abs(math.degrees(att.roll)) < 1 and abs(math.degrees(att.pitch)) < 1
    # time_boot_ms is the IMU's clock (here SPEED times faster than the wall clock)
    t1 = cl.last["ATTITUDE_QUATERNION"].time_boot_ms
    cl.run_for(0.5)
    assert 0.8 * SPEED * 500 <= cl.last["ATTITUDE_QUATERNION"].time_boot_ms - t1 <= 1.2 * SPEED * 500


def test_several_tcp_clients(rig):
    port = rig["gw"].port("gcs", 1)
    a, b = MavlinkClient(f"tcp:127.0.0.1:{port}"), MavlinkClient(f"tcp:127.0.0.1:{port}")
    try:
        for c in (a, b):
            assert c.wait_for("HEARTBEAT", 3) is not None
            assert c.wait_for("ATTITUDE_QUATERNION", 3) is not None
        assert b.param_read("ALN_LAT_DEG").param_value == pytest.approx(32.0)
    finally:
        a.close()
        b.close()


def test_status_and_drift_messages_decode_with_the_dialect(rig):
    cl = rig["cl"]
    st = cl.wait_for(dialect.ALIGN_STATUS, 3.0)  # a fresh one: the attitude (and the rig) are ready at 0.5 s
    assert st.phase in (1, 2) and st.flags & ml.ROCKETALIGN_STATUS_IMU_FRESH and st.samples_accepted > 100
    assert st.samples_accepted == st.samples_in and st.restarts == 0
    dr = latest(cl, dialect.DRIFT_ESTIMATE)
    assert dr.time_usec > 0 and dr.phase == st.phase  # NaN drift until the fine phase
    ins = latest(cl, dialect.INPUT_STATUS)
    assert (ins.imu_sysid, ins.imu_compid, ins.active) == (1, 200, 1) and 0.9 * 100 * SPEED <= ins.rate <= 1.1 * 100 * SPEED
    assert ins.crc_errors == 0 and ins.foreign_imu == 0
    ss = cl.wait_for("SYS_STATUS", 3.0)
    st2 = cl.wait_for(dialect.ALIGN_STATUS, 3.0)
    sensors = ml.MAV_SYS_STATUS_SENSOR_3D_GYRO | ml.MAV_SYS_STATUS_SENSOR_3D_ACCEL | ml.MAV_SYS_STATUS_AHRS
    assert ss.onboard_control_sensors_present & sensors == sensors
    # clean input: gyro and accel healthy; AHRS only while the attitude is good to the limits - not
    # while the heading is unknown (no prior configured here: before the coarse fit at 10 s)
    gyro_accel = ml.MAV_SYS_STATUS_SENSOR_3D_GYRO | ml.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    assert ss.onboard_control_sensors_health & gyro_accel == gyro_accel
    unknown = [bool(m.flags & ml.ROCKETALIGN_STATUS_HEADING_UNOBSERVABLE) for m in (st, st2)]
    if unknown[0] == unknown[1]:  # (not across the moment the heading became known)
        assert bool(ss.onboard_control_sensors_health & ml.MAV_SYS_STATUS_AHRS) == (not unknown[0])
    assert cl.counts["NAMED_VALUE_FLOAT"] > 0 and cl.last["NAMED_VALUE_FLOAT"].name == "ALN_PROG"


def test_parameters_list_set_persist(rig):
    cl, path = rig["cl"], rig["cfg_path"]
    values = cl.param_list()
    assert len(values) == len(PARAMS) and values["ALN_LAT_DEG"] == pytest.approx(32.0)
    assert values["SR_ATT_HZ"] == pytest.approx(50.0) and values["ALN_LEVER_Z_M"] == pytest.approx(40.0)
    pv = cl.param_set("ALN_LAT_DEG", 31.25)
    assert pv is not None and pv.param_value == pytest.approx(31.25)
    assert Config.load(path).align.lat_deg == 31.25  # persisted to the configuration file
    st = cl.wait_for(dialect.ALIGN_STATUS, 3)  # the next one, sent after the change
    assert st.flags & ml.ROCKETALIGN_STATUS_PARAMS_PENDING  # waits for the next alignment
    # invalid: answered with the unchanged value, said in a STATUSTEXT, file untouched
    pv = cl.param_set("ALN_LAT_DEG", 89.0)
    assert pv.param_value == pytest.approx(31.25) and Config.load(path).align.lat_deg == 31.25
    assert any("ALN_LAT_DEG rejected" in t for _, t in cl.statustexts)
    assert cl.param_set("KF_RATE_HZ", float("nan")).param_value == pytest.approx(1.0)
    assert cl.param_set("NO_SUCH_PARAM", 1.0, timeout_s=1.0) is None
    assert any("no parameter" in t for _, t in cl.statustexts)
    # output rates take effect at once
    assert cl.param_set("SR_ATT_HZ", 10.0).param_value == pytest.approx(10.0)
    cl.run_for(0.5)
    assert 7.0 <= rate(cl, "ATTITUDE_QUATERNION", 2.0) <= 13.0
    cl.param_set("SR_ATT_HZ", 50.0)
    assert Config.load(path).gateway.attitude_hz == 50.0
    # a restart applies the pending alignment settings
    ack = cl.command_long(ml.MAV_CMD_PREFLIGHT_CALIBRATION, (1,))
    assert ack.result == ml.MAV_RESULT_ACCEPTED
    st = cl.wait_for(lambda m: m.get_type() == dialect.ALIGN_STATUS and m.restarts >= 1, 3)
    assert st is not None and not st.flags & ml.ROCKETALIGN_STATUS_PARAMS_PENDING
    assert any("restarted" in t for _, t in cl.statustexts)
    cl.param_set("ALN_LAT_DEG", 32.0)


def test_commands_are_acked(rig):
    cl = rig["cl"]
    ack, av = cl.request_message(ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == ml.MAV_RESULT_ACCEPTED and av.capabilities & ml.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    ack, pv = cl.request_message(ml.MAVLINK_MSG_ID_PROTOCOL_VERSION)
    assert ack.result == ml.MAV_RESULT_ACCEPTED and pv.version == 200 and pv.max_version == 200
    ack = cl.command_long(ml.MAV_CMD_REQUEST_PROTOCOL_VERSION)
    assert ack.result == ml.MAV_RESULT_ACCEPTED
    # SET_MESSAGE_INTERVAL / GET_MESSAGE_INTERVAL
    ack = cl.command_long(ml.MAV_CMD_SET_MESSAGE_INTERVAL, (ml.MAVLINK_MSG_ID_SYS_STATUS, 200000))
    assert ack.result == ml.MAV_RESULT_ACCEPTED
    cl.run_for(0.3)
    assert 4.0 <= rate(cl, "SYS_STATUS", 2.0) <= 6.5
    ack, mi = cl.command_reply(ml.MAV_CMD_GET_MESSAGE_INTERVAL, (ml.MAVLINK_MSG_ID_SYS_STATUS,), "MESSAGE_INTERVAL")
    assert ack.result == ml.MAV_RESULT_ACCEPTED and mi.interval_us == 200000
    cl.command_long(ml.MAV_CMD_SET_MESSAGE_INTERVAL, (ml.MAVLINK_MSG_ID_SYS_STATUS, 0))  # back to default
    ack = cl.command_long(ml.MAV_CMD_SET_MESSAGE_INTERVAL, (ml.MAVLINK_MSG_ID_ATTITUDE, -1))
    assert ack.result == ml.MAV_RESULT_ACCEPTED
    cl.run_for(0.3)
    assert rate(cl, "ATTITUDE", 1.0) == 0 and cl.counts["ATTITUDE_QUATERNION"] > 0
    cl.command_long(ml.MAV_CMD_SET_MESSAGE_INTERVAL, (ml.MAVLINK_MSG_ID_ATTITUDE, 0))
    # what we do not do is said so
    assert cl.command_long(ml.MAV_CMD_NAV_TAKEOFF).result == ml.MAV_RESULT_UNSUPPORTED
    assert cl.command_long(ml.MAV_CMD_REQUEST_MESSAGE, (12345,)).result == ml.MAV_RESULT_DENIED
    assert cl.command_long(ml.MAV_CMD_SET_MESSAGE_INTERVAL, (ml.MAVLINK_MSG_ID_SYS_STATUS, 10)).result == ml.MAV_RESULT_DENIED
    # COMMAND_INT is answered too
    cl.send(cl.mav.command_int_encode(1, 1, 0, ml.MAV_CMD_REQUEST_PROTOCOL_VERSION, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    assert cl.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == ml.MAV_CMD_REQUEST_PROTOCOL_VERSION, 2)
    # a command for another system is not ours to answer
    cl.send(cl.mav.command_long_encode(7, 1, ml.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 0))
    assert cl.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == ml.MAV_CMD_NAV_TAKEOFF, 1.0) is None


def test_retransmitted_command_is_acked_not_run_twice(rig):
    cl = rig["cl"]
    r0 = cl.wait_for(dialect.ALIGN_STATUS, 3).restarts
    for confirmation in (0, 1, 2):  # a ground station retrying because it missed our ACK
        cl.send(cl.mav.command_long_encode(1, 1, ml.MAV_CMD_PREFLIGHT_CALIBRATION, confirmation, 1, 0, 0, 0, 0, 0, 0))
        assert cl.wait_for(lambda m: m.get_type() == "COMMAND_ACK", 2).result == ml.MAV_RESULT_ACCEPTED
    cl.run_for(1.2)
    assert cl.last[dialect.ALIGN_STATUS].restarts == r0 + 1
