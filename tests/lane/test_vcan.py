"""Hardware-in-the-loop on a real SocketCAN vcan0 (run by tools/vcan-lane inside User-Mode Linux,
or directly on a Linux machine with ``ip link add dev vcan0 type vcan``):

* simulated CAN IMU (a process) -> vcan0 -> ``rocketalign gateway`` (another process) -> MAVLink
  on loopback -> a client that checks the attitude against truth, while ``candump -L`` records
  the bus; ``rocketalign replay`` of that recording gives the live alignment;
* ``canplayer`` (can-utils) plays a candump log of the paper run onto vcan0 while the gateway
  listens, with the same check;
* our classic frames and DroneCAN through the gateway process equal the in-memory alignment;
* the interface taken down and removed under a running source: reported, reopened, and the
  alignment follows the core's gap rule.

The 900 s paper runs go 5x faster than real time: the frames carry sensor time, so the
alignment is that of a real-time run; only the bus load grows (500 CAN FD frames/s). At 10x the
gateway took 88 % of the guest's one CPU (82 s of 93, measured in the lane), and in 3 of 5 CI
lanes a busy host pushed it behind: its receive buffer filled, the kernel dropped frames, and the
alignment restarted at the holes. The source now counts those drops (``kernel_dropped_frames``)
and the tests assert there were none, so a lane that falls behind says so.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from rocketalign.tools.bench.can import socketcan_available

IFACE = "vcan0"
SPEED = 5.0

pytestmark = pytest.mark.vcan


@pytest.fixture(scope="module", autouse=True)
def need_vcan():
    if not socketcan_available(IFACE):
        reason = f"no SocketCAN interface {IFACE} here (this kernel has no CAN support): run tools/vcan-lane"
        if os.environ.get("ROCKETALIGN_REQUIRE_VCAN") == "1":
            pytest.fail(reason)
        pytest.skip(reason)


def need_tool(name):
    if shutil.which(name) is None:
        reason = f"{name} (can-utils) is not installed"
        if os.environ.get("ROCKETALIGN_REQUIRE_VCAN") == "1":
            pytest.fail(reason)
        pytest.skip(reason)


def rocketalign(*args):
    return [sys.executable, "-m", "rocketalign", *map(str, args)]


def stop(proc, sig=signal.SIGINT):
    """End a process we started, by its PID."""
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def truth_errors(q_wxyz, t_s, seed=1):
    from rocketalign.align.frames import internal_attitude_from_mavlink
    from rocketalign.sim.imu import SimulatedImu
    from rocketalign.sim.scenario import preset
    from rocketalign.tools.paper import report

    sc = preset("paper")
    imu = SimulatedImu(sc, seed)
    c_true = imu.truth_at(t_s)[0][0]
    e = report.attitude_errors(internal_attitude_from_mavlink(q_wxyz), c_true)
    return e, report.scenario_floors(sc)


def assert_within_core_bounds(e, floors, summary=None):
    # (what the gateway counted, when it fails: restarts, gaps, the source's drops)
    sol = {} if summary is None else summary.get("solution", {})
    # the core's counters first, the sources' last: a cut keeps what says why the alignment broke
    said = "" if summary is None else json.dumps(
        {"phase": sol.get("phase"), "time_s": sol.get("time_s"), "counters": sol.get("counters"),
         "core_errors": summary.get("core_errors"), "sources": summary.get("sources")}, default=str)[:6000]
    assert abs(e["pitch_arcsec"]) <= 3.0 and abs(e["roll_arcsec"]) <= 3.0, (e, said)
    assert abs(e["heading_arcmin"]) <= floors["heading_arcmin"] + 0.5, (e, floors, said)


# The guest's one CPU runs every system call through the host's ptrace: the gateway's imports
# (scipy.signal alone: 1.0 s on the host) take 10-20 s there, and a CI host under load took
# more than 30 s twice. What a start costs in the lane is not what this lane tests.
GATEWAY_START_S = 180.0


def watch_gateway(extra_args, run_sender, end_time_ms, timeout_s):
    """Gateway process listening on vcan0 with a MAVLink client; ``run_sender()`` produces the
    traffic. Returns (last ATTITUDE_QUATERNION at end_time_ms, gateway summary)."""
    from rocketalign.gateway.mavlink.client import MavlinkClient
    from rocketalign.tools.harness import GatewayProcess

    client = MavlinkClient("udpin:127.0.0.1:0")
    port = int(client.address.rsplit(":", 1)[1])
    last = {}

    def on_msg(m, now):
        if m.get_type() == "ATTITUDE_QUATERNION":
            last["att"] = m

    client.on_message = on_msg
    with GatewayProcess(["--imu", *extra_args, "--gcs", f"udpout:127.0.0.1:{port}", "--quiet"],
                        timeout_s=GATEWAY_START_S) as gw:
        sender = threading.Thread(target=run_sender, daemon=True)
        sender.start()
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            client.poll(0.05)
            a = last.get("att")
            if a is not None and a.time_boot_ms >= end_time_ms:
                break
            if not sender.is_alive() and not gw.alive():
                break
        client.run_for(0.5)
        sender.join(timeout_s)
        gw.stop()
        summary = gw.summary()
    client.close()
    return last.get("att"), summary


@pytest.fixture(scope="module")
def live_paper_run(tmp_path_factory):
    """The paper run from the simulated CAN IMU process (CAN FD, 5x) into the gateway process,
    recorded by candump -L."""
    need_tool("candump")
    work = tmp_path_factory.mktemp("live")
    rec = work / "recorded.log"
    dump = subprocess.Popen(["candump", "-L", "-r", "8388608", IFACE], stdout=open(rec, "w"), stderr=subprocess.DEVNULL)
    time.sleep(0.3)
    out = {}

    def sender():
        p = subprocess.run(rocketalign("sim-imu", "--can", f"socketcan:{IFACE}", "--can-format", "dbc-fd",
                                       "--scenario", "paper", "--seed", 1, "--speed", SPEED),
                           capture_output=True, text=True, timeout=900 / SPEED + 120)
        out["sim"] = p

    try:
        att, summary = watch_gateway([f"can:socketcan:{IFACE}?format=dbc-fd"], sender, 899_990, 900 / SPEED + 120)
    finally:
        time.sleep(0.3)
        stop(dump)
    return {"att": att, "summary": summary, "recording": rec, "sim": out.get("sim"), "work": work}


def test_sim_imu_process_to_gateway_process_over_vcan0_meets_the_core_bounds(live_paper_run):
    r = live_paper_run
    assert r["sim"] is not None and r["sim"].returncode == 0, r["sim"] and r["sim"].stderr[-2000:]
    sim = json.loads(r["sim"].stdout.rsplit("sim-imu: ", 1)[1])
    assert sim["samples"] == 90001 and sim["send_errors"] == 0
    att = r["att"]
    assert att is not None, r["summary"].get("solution", {}).get("phase")
    e, floors = truth_errors([att.q1, att.q2, att.q3, att.q4], att.time_boot_ms / 1000.0)
    assert_within_core_bounds(e, floors, r["summary"])
    src = r["summary"]["sources"][0]
    assert src["format"] == "dbc-fd" and src["crc_errors"] == 0 and src["unknown_ids"] == 0
    assert src["samples_out"] + src["samples_missing"] == 90001
    assert src["kernel_dropped_frames"] == 0, src
    assert r["summary"]["solution"]["phase"] == "aligned"


def test_replay_of_the_candump_recording_gives_the_live_alignment(live_paper_run):
    r = live_paper_run
    out = r["work"] / "replay.json"
    p = subprocess.run(rocketalign("replay", r["recording"], "--can-format", "dbc-fd", "--json", out, "--no-progress"),
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    rep = json.loads(out.read_text())
    live = r["summary"]["solution"]
    src = r["summary"]["sources"][0]
    dec = rep["log"]["decoder"]
    assert rep["log"]["skipped_lines"] == 0 and dec["crc_errors"] == 0
    assert min(dec["samples_out"], src["samples_out"]) >= 0.99 * 90001  # both saw (nearly) every sample
    assert rep["phase"] == live["phase"] == "aligned" and rep["time_s"] == pytest.approx(live["time_s"])
    if dec["samples_out"] == src["samples_out"]:  # the same samples: the same numbers
        np.testing.assert_allclose(rep["attitude"]["quaternion_wxyz"], live["attitude"]["quaternion_wxyz"], atol=1e-12)
        np.testing.assert_allclose(rep["gyro_drift_dph"], live["gyro_drift_dph"], atol=1e-9)
    else:  # a few samples one of them missed: still the same alignment to a small fraction
        from rocketalign.align.rotations import quat_to_dcm
        from rocketalign.tools.paper import report

        e = report.attitude_errors(quat_to_dcm(np.array(rep["attitude"]["quaternion_wxyz"])),
                                   quat_to_dcm(np.array(live["attitude"]["quaternion_wxyz"])))
        assert abs(e["pitch_arcsec"]) < 0.5 and abs(e["roll_arcsec"]) < 0.5 and abs(e["heading_arcmin"]) < 0.1


def test_canplayer_plays_a_paper_run_log_while_the_gateway_listens(tmp_path):
    need_tool("canplayer")
    from rocketalign.gateway.logs.canlog import write_sim_candump
    from rocketalign.sim.imu import simulate
    from rocketalign.sim.scenario import preset

    log = tmp_path / "paper.log"
    write_sim_candump(log, simulate(preset("paper"), 1), can_format="dbc-fd", channel=IFACE, speed=SPEED)
    res = {}

    def player():
        res["p"] = subprocess.run(["canplayer", "-I", str(log)], capture_output=True, text=True, timeout=900 / SPEED + 120)

    att, summary = watch_gateway([f"can:socketcan:{IFACE}?format=dbc-fd"], player, 899_990, 900 / SPEED + 120)
    assert res["p"].returncode == 0, res["p"].stderr
    assert att is not None, summary.get("solution", {}).get("phase")
    e, floors = truth_errors([att.q1, att.q2, att.q3, att.q4], att.time_boot_ms / 1000.0)
    assert summary["sources"][0]["crc_errors"] == 0
    assert summary["sources"][0]["kernel_dropped_frames"] == 0, summary["sources"][0]
    assert_within_core_bounds(e, floors, summary)


@pytest.mark.parametrize("fmt,speed", [("dbc", 5.0), ("dronecan", 3.0)])
def test_classic_frames_and_dronecan_through_the_gateway_process_equal_the_in_memory_alignment(fmt, speed):
    from rocketalign.align.aligner import Aligner
    from rocketalign.align.config import AlignConfig
    from rocketalign.align.rotations import quat_to_dcm
    from rocketalign.sim.imu import simulate
    from rocketalign.sim.scenario import preset
    from rocketalign.tools.paper import report

    duration = 150.0
    res = {}

    def sender():
        res["p"] = subprocess.run(rocketalign("sim-imu", "--can", f"socketcan:{IFACE}", "--can-format", fmt,
                                              "--scenario", "paper", "--seed", 2, "--duration", duration, "--speed", speed),
                                  capture_output=True, text=True, timeout=duration / speed + 120)

    att, summary = watch_gateway([f"can:socketcan:{IFACE}?format={fmt}"], sender, int(duration * 1000) - 10,
                                 duration / speed + 120)
    assert res["p"].returncode == 0, res["p"].stderr[-2000:]
    src = summary["sources"][0]
    assert src["format"] == fmt and src["samples_out"] == 15001 and src["samples_missing"] == 0, src
    run = simulate(preset("paper", duration_s=duration), 2)
    al = Aligner(AlignConfig())
    al.push(run.t, run.gyro, run.accel)
    ref = al.solution()
    live = summary["solution"]
    assert live["phase"] == ref.phase and live["time_s"] == pytest.approx(ref.time_s)
    e = report.attitude_errors(quat_to_dcm(np.array(live["attitude"]["quaternion_wxyz"])), ref.c_b_n)
    assert abs(e["pitch_arcsec"]) < 0.01 and abs(e["roll_arcsec"]) < 0.01 and abs(e["heading_arcmin"]) < 0.01, e


def _ip(*args):
    subprocess.run(["ip", "link", *args], check=True, capture_output=True, timeout=10)


def test_interface_down_and_removed_under_a_running_source():
    """vcan0 set down, then deleted and created again, while frames stream: the source reports
    each failure, reopens the bus with backoff, and samples flow again; the core restarts the
    alignment after the gaps, by its gap rule."""
    import can

    from rocketalign.align.aligner import Aligner
    from rocketalign.config import Config
    from rocketalign.gateway.can import encoder
    from rocketalign.gateway.imu_source import open_source
    from rocketalign.sim.imu import simulate
    from rocketalign.sim.scenario import preset

    run = simulate(preset("paper", duration_s=8.0), 3)
    frames = encoder.ImuFrameEncoder(fd=True).encode_rates(run.t, run.gyro, run.accel, 0.01)
    stop_ev = threading.Event()
    sent = {"ok": 0, "err": 0}

    def sender():
        bus = None
        t0 = time.perf_counter()
        for k, s in enumerate(frames):
            if stop_ev.is_set():
                break
            due = t0 + k * 0.01
            time.sleep(max(due - time.perf_counter(), 0))
            try:
                if bus is None:
                    bus = can.Bus(interface="socketcan", channel=IFACE, fd=True)
                for fid, d in s:
                    bus.send(can.Message(arbitration_id=fid, data=d, is_extended_id=False, is_fd=True), timeout=0.1)
                sent["ok"] += 1
            except (can.CanError, OSError):
                sent["err"] += 1
                if bus is not None:
                    bus.shutdown()
                bus = None
        if bus is not None:
            bus.shutdown()

    src = open_source(f"can:socketcan:{IFACE}?format=dbc-fd", Config.from_dict({"can": {"reopen_initial_s": 0.05, "reopen_max_s": 0.2}}))
    al = Aligner()
    th = threading.Thread(target=sender, daemon=True)
    th.start()
    t0 = time.monotonic()
    phases = {"before": 0, "after_down": 0, "after_removed": 0}
    try:
        script = [(1.5, ("set", IFACE, "down")), (2.2, ("set", IFACE, "up")), (3.5, ("delete", IFACE)),
                  (4.2, ("add", "dev", IFACE, "type", "vcan")), (4.3, ("set", IFACE, "mtu", "72")), (4.4, ("set", IFACE, "up"))]
        while th.is_alive() or src.decoder.holding():
            now = time.monotonic() - t0
            while script and now >= script[0][0]:
                _ip(*script.pop(0)[1])
            for b in src.read(0.02):
                al.push(b)
                key = "before" if now < 1.5 else "after_down" if now < 3.5 else "after_removed"
                phases[key] += len(b)
            if not th.is_alive():
                src.decoder.flush(end_of_stream=True)
                for b in src.read(0.05):
                    al.push(b)
                break
    finally:
        stop_ev.set()
        th.join(10)
        c = src.counters()
        events = src.drain_events()
        src.close()
        if not socketcan_available(IFACE):  # leave vcan0 as we found it
            subprocess.run(["ip", "link", "add", "dev", IFACE, "type", "vcan"], capture_output=True)
            subprocess.run(["ip", "link", "set", IFACE, "mtu", "72"], capture_output=True)
            subprocess.run(["ip", "link", "set", IFACE, "up"], capture_output=True)
    assert all(v > 0 for v in phases.values()), phases
    assert c["bus_down"] >= 2 and c["bus_opens"] >= 3, c
    texts = " | ".join(e.message for e in events)
    assert "down" in texts and "reopened" in texts
    assert al.counters["gap_restarts"] >= 1


def test_frames_the_kernel_drops_for_a_reader_that_falls_behind_are_counted_and_said():
    """A source that stops reading while a burst of frames arrives: its receive buffer fills,
    the kernel drops the rest, and the source counts exactly those (SO_RXQ_OVFL) and says so,
    where python-can's recv would only have shown a stream with a hole."""
    import can

    from rocketalign.config import Config
    from rocketalign.gateway.imu_source import open_source

    # 64 KiB: some tens of FD frames, so a burst of 3000 overruns it for sure
    src = open_source(f"can:socketcan:{IFACE}?format=dbc-fd", Config.from_dict({"can": {"rcvbuf_bytes": 65536}}))
    assert src.reader is not None and src.reader.counts_drops
    tx = can.Bus(interface="socketcan", channel=IFACE, fd=True)
    sent = 0
    try:
        for k in range(3000):
            try:
                tx.send(can.Message(arbitration_id=0x7F0, data=k.to_bytes(4, "little"), is_extended_id=False, is_fd=True),
                        timeout=0.5)
                sent += 1
            except can.CanError:
                time.sleep(0.001)  # the sender's own queue full: not what this test counts
        time.sleep(0.5)
        got = 0
        for _ in range(200):  # the source reads what the buffer kept...
            src.read(0.0)
            c = src.counters()
            if c["frames_in"] == got:
                break
            got = c["frames_in"]
        tx.send(can.Message(arbitration_id=0x7F0, data=b"\xff\xff\xff\xff", is_extended_id=False, is_fd=True))
        sent += 1
        end = time.monotonic() + 5.0  # ...and the next frame carries the kernel's drop count
        while src.counters()["frames_in"] == got and time.monotonic() < end:
            src.read(0.1)
        c = src.counters()
        events = " | ".join(e.message for e in src.drain_events())
    finally:
        tx.shutdown()
        src.close()
    assert sent >= 2900, sent
    assert 0 < c["frames_in"] < sent, c
    assert c["kernel_dropped_frames"] > 0 and c["frames_in"] + c["kernel_dropped_frames"] == sent, c
    assert "the kernel dropped" in events, events
