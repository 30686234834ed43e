"""MAVSDK, a second ground-station stack independent of ours and of MAVProxy, against the real
gateway process over loopback UDP: discovery as an autopilot, telemetry (quaternion, Euler,
heading) equal to what the gateway sent, the parameter protocol, commands and their ACKs, and
our dialect loaded from the published XML.

The MAVSDK library runs in this process (the native binding, ``pip install mavsdk`` >= 4); our
own listener (:class:`MavlinkClient`) is a second ground-station link of the same gateway, so
every value MAVSDK reports is compared with the very message it came from (same time stamp).
"""

import json
import math
import threading
import time

import pytest

from rocketalign import __version__
from rocketalign.config import Config
from rocketalign.gateway.mavlink import dialect

ml = dialect.load()
from rocketalign.gateway.mavlink.client import MavlinkClient
from rocketalign.gateway.mavlink.params import PARAMS
from rocketalign.tools.harness import GatewayProcess, spawn_sim_imu, stop_process

mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK is not installed (pip install -e '.[test]' installs it)")
try:
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action, ActionError
    from mavsdk.plugins.info import Info
    from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
    from mavsdk.plugins.param import Param, ParamError
    from mavsdk.plugins.telemetry import Telemetry
except (ImportError, OSError) as e:  # the wheel's native library does not load on this machine
    pytest.skip(f"MAVSDK's native library cannot run here: {e}", allow_module_level=True)

MAVSDK_PORT_TRIES = 5



class Recorder:
    """Thread-safe list of what a MAVSDK subscription delivered."""

    def __init__(self):
        self.items = []
        self.lock = threading.Lock()

    def __call__(self, data, _user=None):
        with self.lock:
            self.items.append((time.monotonic(), data))

    def snapshot(self):
        with self.lock:
            return list(self.items)


@pytest.fixture(scope="module")
def rig(tmp_path_factory, free_udp_port):
    """gateway (two GCS links: MAVSDK and our listener) <- simulated IMU at 10x; MAVSDK connected."""
    tmp = tmp_path_factory.mktemp("mavsdk")
    ours = MavlinkClient("udpin:127.0.0.1:0")
    port = free_udp_port()
    gw = GatewayProcess(["--imu", "udpin:127.0.0.1:0", "--gcs", f"udpout:127.0.0.1:{port}",
                         "--gcs", f"udpout:{ours.address.split(':', 1)[1]}", "--quiet",
                         "--config", tmp / "gw.toml"], tmp)
    sim = spawn_sim_imu(f"udpout:127.0.0.1:{gw.port()}", "--speed", 10, "--duration", 900)
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        assert int(sdk.add_any_connection(f"udpin://127.0.0.1:{port}")) == 0  # ConnectionResult.SUCCESS
        system = sdk.first_autopilot(15.0)
        assert system is not None, "MAVSDK did not discover the gateway as an autopilot within 15 s"
        ours.heartbeat()
        yield {"sdk": sdk, "system": system, "ours": ours, "gw": gw, "tmp": tmp}
    finally:
        sdk.destroy()
        stop_process(sim)
        gw.stop()
        ours.close()


def listen(ours, seconds, during=None):
    end = time.monotonic() + seconds
    got = []
    while time.monotonic() < end:
        got.extend(ours.poll(0.02))
        if during is not None:
            during()
    return got


def test_discovered_as_autopilot_with_version(rig):
    system = rig["system"]
    assert system.has_autopilot()
    assert system.get_system_id() == 1
    assert 1 in system.component_ids()
    assert system.autopilot_type() == mavsdk.Autopilot.GENERIC
    version = Info(system).get_version()  # AUTOPILOT_VERSION, requested with MAV_CMD_REQUEST_MESSAGE
    major, minor, patch = (int(x) for x in __version__.split(".")[:3])
    assert (version.flight_sw_major, version.flight_sw_minor, version.flight_sw_patch) == (major, minor, patch)
    uid = int.from_bytes(dialect.library_hash8()[:4] + bytes([1, 0, 0, 1]), "big")  # dialect build, system 1
    assert Info(system).get_identification().legacy_uid == uid


def test_not_armable_while_aligning(rig):
    """SYS_STATUS's PREARM_CHECK is healthy only once aligned: MAVSDK's health says so."""
    tel = Telemetry(rig["system"])
    end = time.monotonic() + 5.0
    health = tel.health()
    while not health.is_gyrometer_calibration_ok and time.monotonic() < end:  # SYS_STATUS comes at 1 Hz
        time.sleep(0.1)
        health = tel.health()
    assert health.is_gyrometer_calibration_ok and health.is_accelerometer_calibration_ok
    assert not health.is_armable


def test_telemetry_equals_what_the_gateway_sent(rig):
    system, ours = rig["system"], rig["ours"]
    # the heading is unknown (yaw 0, flagged) until the coarse fit at 10 s sensor time: wait for it
    known = ours.wait_for(lambda m: m.get_type() == "ROCKETALIGN_ALIGN_STATUS" and m.flags & ml.ROCKETALIGN_STATUS_ATTITUDE_VALID
                          and not m.flags & ml.ROCKETALIGN_STATUS_HEADING_UNOBSERVABLE, 20.0)
    assert known is not None
    tel = Telemetry(system)
    quats, eulers, headings = Recorder(), Recorder(), Recorder()
    subs = [tel.subscribe_attitude_quaternion(quats), tel.subscribe_attitude_euler(eulers), tel.subscribe_heading(headings)]
    try:
        msgs = listen(ours, 4.0)
    finally:
        tel.unsubscribe_attitude_quaternion(subs[0])
        tel.unsubscribe_attitude_euler(subs[1])
        tel.unsubscribe_heading(subs[2])
    msgs += listen(ours, 0.3)  # what was on its way to both when MAVSDK stopped listening
    att = {m.time_boot_ms: m for m in msgs if m.get_type() == "ATTITUDE"}
    attq = {m.time_boot_ms: m for m in msgs if m.get_type() == "ATTITUDE_QUATERNION"}
    assert len(att) > 50 and len(attq) > 50

    # the same time stamps: MAVSDK's value is the gateway's message, nothing lost or transformed
    q_pairs = [(q, attq[q.timestamp_us // 1000]) for _, q in quats.snapshot() if q.timestamp_us // 1000 in attq]
    assert len(q_pairs) > 50, f"{len(quats.items)} MAVSDK quaternions, {len(q_pairs)} matched"
    for q, m in q_pairs:
        assert max(abs(q.w - m.q1), abs(q.x - m.q2), abs(q.y - m.q3), abs(q.z - m.q4)) < 1e-6
    e_pairs = [(e, att[e.timestamp_us // 1000]) for _, e in eulers.snapshot() if e.timestamp_us // 1000 in att]
    assert len(e_pairs) > 50
    for e, m in e_pairs:
        assert abs(e.roll_deg - math.degrees(m.roll)) < 1e-4
        assert abs(e.pitch_deg - math.degrees(m.pitch)) < 1e-4
        assert abs(e.yaw_deg - math.degrees(m.yaw)) < 1e-4
        # the paper pad: heading 330°, level within the sway (an early coarse heading: 1σ 0.5°)
        assert abs(e.yaw_deg + 30.0) < 2.0 and abs(e.roll_deg) < 0.5 and abs(e.pitch_deg) < 0.5

    # heading: MAVSDK takes it from GLOBAL_POSITION_INT.hdg (cdeg), which repeats the yaw of the
    # ATTITUDE just sent (same time stamp): within the 0.005° of its rounding
    gpi = [m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT" and m.hdg != 0xFFFF]
    assert len(gpi) >= 2
    for m in gpi:
        assert m.time_boot_ms in att, "GLOBAL_POSITION_INT without the ATTITUDE of its time stamp"
        yaw = math.degrees(att[m.time_boot_ms].yaw) % 360.0
        assert abs(m.hdg / 100.0 - yaw) <= 0.005 + 1e-4, (m.hdg, yaw)
        assert m.lat == 320000000 and m.lon == 1180000000 and m.vx == m.vy == m.vz == 0  # the configured pad
    sent = {m.hdg / 100.0 for m in gpi}
    seen = [h.heading_deg for _, h in headings.snapshot() if math.isfinite(h.heading_deg)]
    assert seen, "MAVSDK reported no heading"
    for h in seen[-3:]:  # the latest ones came from hdg values our listener saw as well
        assert min(abs(h - s) for s in sent) < 0.005


def test_param_plugin_reads_and_writes_aln_parameters(rig):
    param, ours = Param(rig["system"]), rig["ours"]
    assert param.get_param_float("ALN_LAT_DEG") == pytest.approx(32.0)
    assert param.get_param_float("ALN_LEVER_Z_M") == pytest.approx(40.0)
    every = {p.name: p.value for p in param.get_all_params().float_params}
    assert set(every) == {p.name for p in PARAMS}
    assert every["ALN_LON_DEG"] == pytest.approx(118.0)

    param.set_param_float("ALN_LEVER_X_M", 0.75)
    assert param.get_param_float("ALN_LEVER_X_M") == pytest.approx(0.75)
    listen(ours, 0.3)  # (PARAM_VALUEs of MAVSDK's requests reach every link: drop those)
    reply = ours.param_read("ALN_LEVER_X_M")  # the gateway itself holds the new value
    assert reply is not None and reply.param_value == pytest.approx(0.75)
    assert Config.load(rig["tmp"] / "gw.toml").align.lever_arm_m[0] == pytest.approx(0.75)  # persisted

    with pytest.raises(ParamError):  # invalid: answered with the unchanged value, MAVSDK reports failure
        param.set_param_float("ALN_EPOCH_HZ", -5.0)
    listen(ours, 0.3)
    assert ours.param_read("ALN_EPOCH_HZ").param_value > 0
    with pytest.raises(ParamError):
        param.get_param_float("NO_SUCH_PARAM")


def test_commands_are_acked(rig):
    system, ours = rig["system"], rig["ours"]
    direct = MavlinkDirect(system)
    n_texts = len(ours.statustexts)
    ack = direct.send_command(MavlinkMessage(
        "COMMAND_LONG", 0, 0, 1, 1,
        json.dumps({"target_system": 1, "target_component": 1, "command": 241, "confirmation": 0,  # PREFLIGHT_CALIBRATION
                    "param1": 1, "param2": 0, "param3": 0, "param4": 0, "param5": 0, "param6": 0, "param7": 0})))
    fields = json.loads(ack.fields_json)
    assert ack.message_name == "COMMAND_ACK" and fields["command"] == 241 and fields["result"] == 0  # ACCEPTED
    listen(ours, 1.0)
    assert any("restarted" in t and "PREFLIGHT_CALIBRATION from 245/190" in t for _, t in ours.statustexts[n_texts:])

    # a command a rocket's alignment gateway must refuse: ACKed UNSUPPORTED, which MAVSDK passes on
    with pytest.raises(ActionError) as err:
        Action(system).arm()
    assert "UNSUPPORTED" in str(err.value)

    # SET_MESSAGE_INTERVAL through the telemetry plugin, then back to the configured rate
    tel = Telemetry(system)
    tel.set_rate_attitude_euler(10.0)
    n = sum(1 for m in listen(ours, 1.0) if m.get_type() == "ATTITUDE")
    tel.set_rate_attitude_euler(50.0)
    assert 6 <= n <= 14


def test_dialect_messages_with_the_published_xml(rig):
    direct = MavlinkDirect(rig["system"])
    direct.load_custom_xml(dialect.XML_PATH.read_text(encoding="utf-8"))
    got = Recorder()
    sub = direct.subscribe_message(dialect.ALIGN_STATUS, got)
    try:
        end = time.monotonic() + 5.0
        while not got.items and time.monotonic() < end:
            time.sleep(0.05)
    finally:
        direct.unsubscribe_message(sub)
    assert got.items, "MAVSDK decoded no ROCKETALIGN_ALIGN_STATUS with our XML"
    fields = json.loads(got.items[-1][1].fields_json)
    assert 0.0 <= fields["progress"] <= 1.0 and fields["samples_in"] > 0 and fields["phase"] in range(5)
