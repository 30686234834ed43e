"""The CAN source on python-can's in-process ``virtual`` bus: endpoints and python-can's own
configuration, the simulated CAN IMU feeding it, a bus that fails and is reopened, error frames,
and the whole loop simulated CAN IMU -> gateway -> MAVLink on loopback -> a client."""

import contextlib
import io
import json
import threading
import time

import can
import numpy as np
import pytest

from rocketalign.align.aligner import Aligner
from rocketalign.config import Config
from rocketalign.gateway.can import encoder
from rocketalign.gateway.imu_source import open_source
from rocketalign.gateway.can.settings import CanSettings
from rocketalign.gateway.can.source import CanImuSource, bus_arguments, parse_can_spec
from rocketalign.tools.sim_imu.can import run_can_imu
from rocketalign.sim.faults import FaultSpec
from rocketalign.sim.imu import simulate
from rocketalign.sim.scenario import preset
from rocketalign.tools.cli.common import align_config_for

_n = [0]


def channel():
    _n[0] += 1
    return f"ra-test-{_n[0]}-{time.monotonic_ns()}"


def test_endpoint_forms():
    assert parse_can_spec("can:socketcan:vcan0") == ("socketcan", "vcan0", {})
    assert parse_can_spec("can:serial:socket://127.0.0.1:5555") == ("serial", "socket://127.0.0.1:5555", {})
    assert parse_can_spec("can:slcan:/dev/ttyACM0@115200?bitrate=500000") == ("slcan", "/dev/ttyACM0@115200", {"bitrate": 500000})
    assert parse_can_spec("can:") == (None, None, {})
    assert parse_can_spec("can") == (None, None, {})
    assert parse_can_spec("can:socketcand:can0?host=127.0.0.1&port=29536&fd=true") == (
        "socketcand", "can0", {"host": "127.0.0.1", "port": 29536, "fd": True})
    with pytest.raises(ValueError):
        parse_can_spec("udpin:1.2.3.4:5")
    s = CanSettings(interface="virtual", channel="x", bitrate=500000, bus_options={"receive_own_messages": False})
    iface, ch, kw, ours = bus_arguments("can:?format=dbc-fd&node=3", s)
    assert (iface, ch, ours) == ("virtual", "x", {"format": "dbc-fd", "node": 3})
    assert kw == {"receive_own_messages": False, "bitrate": 500000, "fd": True}
    assert bus_arguments("socketcan:vcan0", s)[:2] == ("socketcan", "vcan0")  # sim-imu's --can form


def test_settings_are_checked():
    with pytest.raises(ValueError):
        CanSettings(format="j1939").validate()
    with pytest.raises(ValueError):
        CanSettings(node_id=16).validate()
    CanSettings(format="dronecan", node_id=100).validate()
    with pytest.raises(ValueError):
        CanSettings(reopen_initial_s=0).validate()
    cfg = Config.from_dict({"can": {"interface": "virtual", "channel": "a", "bus_options": {"x": 1}}})
    assert cfg.can.bus_options == {"x": 1}


def test_python_can_config_file_and_environment_choose_the_bus(tmp_path, monkeypatch):
    """Like every python-can tool: with no interface on the endpoint or in [can], python-can's
    own config (here: the environment, then a config file with a context) decides."""
    ch = channel()
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", ch)
    src = open_source("can:", Config())
    tx = can.Bus(interface="virtual", channel=ch)
    try:
        frames = encoder.ImuFrameEncoder(fd=True).encode_rates([0.0, 0.01, 0.02], np.zeros((3, 3)), np.tile([0, 0, 9.8], (3, 1)), 0.01)
        for s in frames:
            for fid, d in s:
                tx.send(can.Message(arbitration_id=fid, data=d, is_extended_id=False, is_fd=True))
        got = sum(len(b) for _ in range(5) for b in src.read(0.02))
        src.decoder.flush(end_of_stream=True)
        got += sum(len(b) for b in src.read(0.0))
        assert got == 3
    finally:
        src.close()
        tx.shutdown()
    monkeypatch.delenv("CAN_INTERFACE")
    monkeypatch.delenv("CAN_CHANNEL")
    monkeypatch.setenv("HOME", str(tmp_path))  # python-can reads ~/.canrc (and ~/can.conf, /etc/can.conf)
    (tmp_path / ".canrc").write_text(f"[default]\ninterface = virtual\nchannel = other\n"
                                     f"[bench]\ninterface = virtual\nchannel = {ch}\n")
    for ctx, want in (("", "other"), ("bench", ch)):
        s = CanImuSource("can:", Config.from_dict({"can": {"config_context": ctx}}))
        try:
            assert want in str(s.bus.channel_info), (ctx, s.bus.channel_info)
        finally:
            s.close()


def test_unknown_interface_is_a_configuration_error():
    with pytest.raises(ValueError, match="cannot open CAN bus"):
        CanImuSource("can:nosuchinterface:x", Config())


def test_a_missing_interface_is_retried_with_backoff_not_raised(monkeypatch):
    calls = []

    def failing(interface, channel, kwargs):
        calls.append(time.monotonic())
        raise can.CanOperationError("No such device")

    monkeypatch.setattr("rocketalign.gateway.can.source.open_bus", failing)
    src = CanImuSource("can:socketcan:vcan9", Config.from_dict({"can": {"reopen_initial_s": 0.02, "reopen_max_s": 0.08}}))
    t_end = time.monotonic() + 0.6
    while time.monotonic() < t_end:
        assert src.read(0.05) == []
    c = src.counters()
    assert c["bus_open_failures"] == len(calls) and 4 <= len(calls) <= 12  # 20, 40, 80, 80 ... ms
    assert not src.healthy() and not c["bus_open"] and "No such device" in c["last_error"]
    gaps = np.diff(calls)
    assert gaps[-1] >= 0.07
    ev = src.drain_events()
    assert ev and all(e.kind == "fault" for e in ev) and "retrying" in ev[0].message


def _send(bus, frames, fd):
    for s in frames:
        for fid, d in s:
            bus.send(can.Message(arbitration_id=fid, data=d, is_extended_id=False, is_fd=fd))


def test_bus_failure_is_reported_and_the_bus_reopened(monkeypatch):
    ch = channel()
    src = CanImuSource(f"can:virtual:{ch}", Config.from_dict({"can": {"reopen_initial_s": 0.05}}))
    tx = can.Bus(interface="virtual", channel=ch)
    enc = encoder.ImuFrameEncoder(fd=True)
    t = np.arange(60) * 0.01
    frames = enc.encode_rates(t, np.zeros((60, 3)), np.tile([0, 0, 9.8], (60, 1)), 0.01)
    try:
        _send(tx, frames[:20], True)
        n = sum(len(b) for _ in range(3) for b in src.read(0.02))
        bus = src.bus

        def broken(timeout=None):
            raise can.CanOperationError("Network is down [Errno 100]")

        monkeypatch.setattr(bus, "recv", broken)
        assert src.read(0.01) == [] and src.bus is None
        c = src.counters()
        assert c["bus_down"] == 1 and not c["bus_open"]
        time.sleep(0.06)
        src.read(0.0)  # reopened
        assert src.bus is not None and src.counters()["bus_opens"] == 2
        _send(tx, frames[20:], True)
        for _ in range(10):
            n += sum(len(b) for b in src.read(0.02))
        src.decoder.flush(end_of_stream=True)
        n += sum(len(b) for b in src.read(0.0))
        assert n >= 59  # at most the sample held at the failure is lost
        texts = [e.message for e in src.drain_events()]
        assert any("down" in x for x in texts) and any("reopened" in x for x in texts)
    finally:
        src.close()
        tx.shutdown()


def test_error_frames_are_counted_and_bus_off_reopens():
    ch = channel()
    src = CanImuSource(f"can:virtual:{ch}", Config.from_dict({"can": {"reopen_initial_s": 0.01}}))
    tx = can.Bus(interface="virtual", channel=ch)
    try:
        for _ in range(3):
            tx.send(can.Message(is_error_frame=True, arbitration_id=0x4, data=bytes(8)))  # controller problem
        src.read(0.05)
        c = src.counters()
        assert c["bus_error_frames"] == 3 and c["controller_errors"] == 3 and c["bus_down"] == 0
        tx.send(can.Message(is_error_frame=True, arbitration_id=0x40, data=bytes(8)))  # bus-off
        src.read(0.05)
        c = src.counters()
        assert c["bus_off"] == 1 and c["bus_down"] == 1
        time.sleep(0.02)
        src.read(0.0)
        assert src.counters()["bus_opens"] == 2
    finally:
        src.close()
        tx.shutdown()


def _sim_into_source(fmt, sc, faults, spec_extra=""):
    ch = channel()
    src = open_source(f"can:virtual:{ch}?format={fmt}{spec_extra}", Config())
    out = io.StringIO()
    done = threading.Event()
    rc = []

    def sim():
        with contextlib.redirect_stdout(out):
            rc.append(run_can_imu(f"virtual:{ch}", fmt, sc, 3, 0.0, faults))
        done.set()

    th = threading.Thread(target=sim, daemon=True)
    th.start()
    batches = []
    idle = 0
    while idle < 10:
        got = src.read(0.02)
        batches += got
        idle = 0 if (got or not done.is_set()) else idle + 1
    src.decoder.flush(end_of_stream=True)
    batches += src.read(0.0)
    th.join(5)
    summary = json.loads(out.getvalue().split("sim-imu: ", 1)[1])
    counters = src.counters()
    src.close()
    return batches, summary, counters, rc


@pytest.mark.parametrize("fmt", ["dbc", "dbc-fd", "dronecan"])
def test_simulated_can_imu_feeds_the_source_like_the_in_memory_run(fmt):
    sc = preset("paper", duration_s=30.0)
    batches, summary, c, rc = _sim_into_source(fmt, sc, FaultSpec())
    ref = simulate(sc, 3)
    t = np.concatenate([b.t for b in batches])
    g = np.vstack([b.gyro for b in batches])
    assert rc == [0] and summary["samples"] == ref.t.size and summary["send_errors"] == 0
    np.testing.assert_allclose(t, ref.t, atol=1e-9)
    np.testing.assert_allclose(g, ref.gyro, atol=2e-8, rtol=1e-6)  # one quantisation step / interval
    assert c["samples_out"] == ref.t.size and c["samples_missing"] == 0


def test_simulated_faults_reach_the_core_exactly_as_injected():
    """Sample-level faults through the CAN path: NaN fields become "no data" (the core counts
    them non-finite), repeated and stepped-back stamps arrive as such, a pause is a counted
    gap; frame faults are counted by the decoder."""
    sc = preset("paper", duration_s=40.0)
    f = FaultSpec(nan=0.002, time_repeat=0.002, time_backward=0.002, pause_at_s=20.0, pause_s=0.03,
                  drop=0.005, duplicate=0.005, corrupt=0.002, seed=4)
    batches, summary, c, rc = _sim_into_source("dbc-fd", sc, f)
    inj = summary["faults"]
    al = Aligner(align_config_for(sc))
    for b in batches:
        al.push(b)
    k = al.counters
    # (exact accounting is test_can_alignment's; here a corrupted frame that was also
    # duplicated is two bad frames and no duplicate)
    assert inj["corrupted"] > 0 and inj["corrupted"] <= c["crc_errors"] <= inj["corrupted"] + inj["duplicated"]
    assert c["duplicate_frames"] + (c["crc_errors"] - inj["corrupted"]) == inj["duplicated"]
    assert c["no_data_fields"] >= 1
    # every NaN sample that was not lost on the way is dropped by the core as non-finite
    assert 0 < k["nonfinite"] <= inj["nan_samples"]
    assert k["time_repeats"] + k["duplicates"] > 0 and k["time_backwards"] > 0
    assert c["samples_missing"] >= inj["paused_samples"] == 3


def test_gateway_in_process_over_a_virtual_can_bus_to_a_mavlink_client():
    """Simulated CAN IMU -> CanImuSource inside the gateway -> MAVLink on loopback -> client:
    the attitude the client receives is the in-memory alignment of the same samples.

    The first attitude at the last sample is a carry from the last processed epoch edge, which
    may be up to a block of edges (GatewaySettings.alignment_update_s) behind the newest sample
    (Aligner.solution_now): it must equal the carry from one of those edges. Once the IMU is
    quiet the gateway processes every sample, and the attitude then equals the core's own."""
    import copy

    from rocketalign.align.frames import internal_attitude_from_mavlink
    from rocketalign.gateway.mavlink.client import MavlinkClient
    from rocketalign.gateway.loop import CORE_IDLE_FLUSH_S, Gateway
    from rocketalign.tools.paper import report

    sc = preset("paper", duration_s=130.0)
    ch = channel()
    cfg = Config()
    cfg.align = align_config_for(sc)
    client = MavlinkClient("udpin:127.0.0.1:0")
    port = int(client.address.rsplit(":", 1)[1])
    gw = Gateway(cfg, [f"can:virtual:{ch}?format=dbc-fd"], [f"udpout:127.0.0.1:{port}"])
    stop = threading.Event()

    def serve():
        while not stop.is_set():
            gw.step(0.02)

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    out = io.StringIO()
    first = settled = None
    try:
        with contextlib.redirect_stdout(out):
            run_can_imu(f"virtual:{ch}", "dbc-fd", sc, 5, 0.0, FaultSpec())
        end = time.monotonic() + 60
        while time.monotonic() < end and first is None:
            client.poll(0.05)
            m = client.last.get("ATTITUDE_QUATERNION")
            if m is not None and m.time_boot_ms >= 129_990:
                first = m
        # the IMU is quiet now: after CORE_IDLE_FLUSH_S every sample is processed
        end = time.monotonic() + 10 * CORE_IDLE_FLUSH_S + 1.0
        while time.monotonic() < end:
            client.poll(0.05)
        settled = client.last.get("ATTITUDE_QUATERNION")
    finally:
        stop.set()
        th.join(5)
        summary = gw.summary()
        edges_per_block = gw._edges_per_update()
        gw.close()
        client.close()
    assert first is not None, summary["solution"]["phase"]
    run = simulate(sc, 5)
    assert settled is not None and settled.time_boot_ms == int(round(run.t[-1] * 1000)) and edges_per_block >= 1

    def received(m):
        return internal_attitude_from_mavlink([m.q1, m.q2, m.q3, m.q4], cfg.gateway.mounting_deg)

    def close(c, ref):  # float32 quaternion on the wire: ~1e-7 rad = 0.02 arcsec
        e = report.attitude_errors(c, ref)
        return abs(e["pitch_arcsec"]) < 0.1 and abs(e["roll_arcsec"]) < 0.1 and abs(e["heading_arcmin"]) < 0.001, e

    al = Aligner(cfg.align)
    al.push(run.t, run.gyro, run.accel)
    ok, e = close(received(settled), al.solution(latest=True).c_b_n)
    assert ok, e
    k = int(round(first.time_boot_ms / 10))
    # the carries from each of the last edges_per_block + 1 edges to sample k (adjacent ones
    # differ by >= 0.002 arcmin here, so the match says which edge the gateway carried from)
    al, pushed = Aligner(cfg.align), 1
    al.push(run.t[:1], run.gyro[:1], run.accel[:1])
    al.flush()

    def process_to(i):
        nonlocal pushed
        al.push(run.t[pushed:i], run.gyro[pushed:i], run.accel[pushed:i])
        al.flush()
        pushed = i

    def after(edge_t):  # samples up to and including the first at or after the edge
        return int(np.searchsorted(run.t, edge_t, side="left")) + 1

    while run.t[k] >= al.next_edge_time(edges_per_block + 1):
        process_to(after(al.next_edge_time(1)))
    results = []
    while pushed <= k + 1:
        b = copy.deepcopy(al)
        b.push(run.t[pushed: k + 1], run.gyro[pushed: k + 1], run.accel[pushed: k + 1])
        results.append(close(received(first), b.solution_now(edges_behind=edges_per_block).c_b_n))
        if after(al.next_edge_time(1)) > k + 1:
            break
        process_to(after(al.next_edge_time(1)))
    assert any(ok for ok, _ in results), [e for _, e in results]
    src = summary["sources"][0]
    assert src["samples_out"] == run.t.size and src["frames_missing"] == 0 and src["format"] == "dbc-fd"


def test_samples_a_can_imu_loses_show_in_sys_status_and_input_status():
    """A CAN IMU's missing samples (its own sample counter) are what a ground station reads
    as the drop rate in SYS_STATUS and as seq_lost in ROCKETALIGN_INPUT_STATUS, as for a
    MAVLink IMU; before, a CAN source reported 0 there whatever it lost."""
    from rocketalign.gateway.loop import Gateway

    ch = channel()
    sc = preset("paper", duration_s=20.0)
    gw = Gateway(Config(), [f"can:virtual:{ch}?format=dbc-fd"], [])
    try:
        state0 = gw.vehicle_state()
        gw.vehicle.sys_status(state0, None)  # (the health is over the counters' change since the last call)
        before = dict(gw.vehicle._health_prev)
        out = io.StringIO()
        done = threading.Event()

        def sim():
            with contextlib.redirect_stdout(out):
                run_can_imu(f"virtual:{ch}", "dbc-fd", sc, 3, 0.0, FaultSpec(drop=0.05, seed=2))
            done.set()

        th = threading.Thread(target=sim, daemon=True)
        th.start()
        end = time.monotonic() + 60
        while time.monotonic() < end and not (done.is_set() and gw.inputs.sources[0].counters()["frames_in"] > 1500):
            gw.step(0.02)
        th.join(10)
        for _ in range(20):
            gw.step(0.01)
        c = gw.inputs.sources[0].counters()
        assert c["seq_lost"] == c["samples_missing"] > 0 and c["samples"] == c["samples_out"] > 1500
        st = gw.vehicle_state()
        gw.vehicle._health_prev = before  # (the whole run as one status period: the loop sent its own meanwhile)
        m = gw.vehicle.sys_status(st, st.solution())
        lost, n = c["seq_lost"], c["samples"]
        assert m.drop_rate_comm == int(lost / (lost + n) * 10000) > 0
        (inp,) = gw.vehicle.input_status(st)
        assert (inp.seq_lost, inp.samples, inp.frames) == (lost, n, c["frames_in"])
    finally:
        gw.close()
