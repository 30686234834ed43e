"""Hostile input on every link of a running gateway (separate process, loopback): everything is
counted and reported (SYS_STATUS, ROCKETALIGN_* status, STATUSTEXT), the process keeps running,
and the alignment is exactly what the valid samples alone give - never corrupted."""

import os
import random
import socket
import time

import numpy as np
import pytest

from rocketalign.align.aligner import Aligner
from rocketalign.align.frames import frd_to_rfu, internal_attitude_from_mavlink, rfu_to_frd
from rocketalign.config import Config
from rocketalign.gateway.mavlink import dialect
from rocketalign.gateway.mavlink.client import MavlinkClient
from rocketalign.gateway.mavlink.codec import Packer
from rocketalign.tools.harness import GatewayProcess, spawn_sim_imu, stop_process
from rocketalign.sim.imu import SimulatedImu
from rocketalign.sim.scenario import preset
from rocketalign.tools.paper import report
from rocketalign.tools.cli.common import align_config_for

ml = dialect.load()
SENSORS_GA = ml.MAV_SYS_STATUS_SENSOR_3D_GYRO | ml.MAV_SYS_STATUS_SENSOR_3D_ACCEL


def highres(packer, t, g, a, fields=0x3F, v1=False):
    msg = ml.MAVLink_highres_imu_message(int(round(t * 1e6)), a[0], a[1], a[2], g[0], g[1], g[2], 0, 0, 0, 0, 0, 0, 0, fields, 0)
    if v1:
        buf = bytes(msg.pack(packer.mav, force_mavlink1=True))
        packer.mav.seq = (packer.mav.seq + 1) & 0xFF
        return buf
    return packer.pack(msg)


def f32(v):
    return np.asarray(v, dtype=np.float32).astype(float)


@pytest.fixture(scope="module")
def hostile_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad")
    sc = preset("paper", duration_s=130.0)
    cfg = Config()
    cfg.align = align_config_for(preset("paper"))
    cfg.gateway.statustext_min_interval_s = 0.5
    cfg.save(tmp / "gw.toml")
    cl = MavlinkClient("udpin:127.0.0.1:0")
    statuses = []
    cl.on_message = lambda m, now: statuses.append(m) if m.get_type() == "SYS_STATUS" else None
    gw = GatewayProcess(["--imu", "udpin:127.0.0.1:0", "--gcs", f"udpout:{cl.address.split(':', 1)[1]}",
                         "--gcs", "udpin:127.0.0.1:0", "--gcs", "tcpin:127.0.0.1:0", "--config", tmp / "gw.toml",
                         "--quiet"], tmp)
    rnd = random.Random(5)
    imu, other = Packer(1, 200), Packer(1, 201)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    addr = ("127.0.0.1", gw.port())
    ch = SimulatedImu(sc, 2).next_chunk(10 ** 6)
    G, A = rfu_to_frd(ch.gyro), rfu_to_frd(ch.accel)
    n = {k: 0 for k in ("junk", "prefixed", "crc", "truncated", "v1", "unknown", "second", "incomplete",
                        "nan", "implausible", "repeat", "backward")}
    valid = []  # (t, gyro FRD, accel FRD) of every frame the decoder must pass on, in order
    try:
        assert cl.wait_for("HEARTBEAT", 10) is not None
        for k in range(ch.t.size):
            t, g, a = float(ch.t[k]), G[k].copy(), A[k].copy()
            faulty = 4000 <= k < 9000  # NaN and out-of-range rows only in the middle of the run
            if faulty and k % 113 == 57:
                g[k % 3] = np.nan if k % 2 else np.inf
                n["nan"] += 1
            elif faulty and k % 139 == 70:
                g[0] = 100.0  # rad/s: beyond any gyro's full scale
                n["implausible"] += 1
            main = highres(imu, t, g, a)
            valid.append((t, f32(g), f32(a)))
            if k % 89 == 11:
                sock.sendto(bytes(rnd.getrandbits(8) for _ in range(rnd.randint(1, 60))) + main, addr)
                n["prefixed"] += 1
            elif k % 103 == 13:
                bad = bytearray(main)
                bad[12] ^= 0x04
                sock.sendto(bytes(bad) + main, addr)
                n["crc"] += 1
            elif k % 101 == 17:
                sock.sendto(main[:30], addr)
                sock.sendto(main, addr)
                n["truncated"] += 1
            else:
                sock.sendto(main, addr)
            if k % 97 == 5:
                sock.sendto(bytes(rnd.getrandbits(8) for _ in range(rnd.randint(1, 300))), addr)
                n["junk"] += 1
            if k % 107 == 7:
                sock.sendto(highres(imu, t, g, a, v1=True), addr)
                n["v1"] += 1
            if k % 109 == 9:
                u = bytearray(highres(imu, t, g, a))
                u[7:10] = b"\x99\x99\x00"
                sock.sendto(bytes(u), addr)
                n["unknown"] += 1
            if k % 7 == 3:
                sock.sendto(highres(other, t + 1000.0, np.full(3, 5.0), np.full(3, -1.0)), addr)
                n["second"] += 1
            if k % 137 == 19:
                sock.sendto(highres(imu, t, g, a, fields=0x07), addr)
                n["incomplete"] += 1
            if k > 0 and k % 127 == 23:
                g2 = g + 1e-3
                sock.sendto(highres(imu, t, g2, a), addr)
                valid.append((t, f32(g2), f32(a)))
                n["repeat"] += 1
            if k > 0 and k % 131 == 29:
                sock.sendto(highres(imu, t - 0.005, g, a), addr)
                valid.append((t - 0.005, f32(g), f32(a)))
                n["backward"] += 1
            if k % 20 == 0:
                time.sleep(0.008)  # ~2500 samples/s
                cl.poll(0)
        aq_first = cl.wait_for(lambda m: m.get_type() == "ATTITUDE_QUATERNION" and m.time_boot_ms == 130000, 15)
        # the IMU quiet for CORE_IDLE_FLUSH_S: the samples of a block not complete are processed,
        # and the attitudes sent until the IMU is lost (imu_timeout_s) are of every sample
        cl.run_for(0.35)
        aq = cl.last.get("ATTITUDE_QUATERNION")
        alive = gw.alive()
        # and the ground-station links: garbage of every kind, then a valid request is still answered
        hostile = MavlinkClient(f"udpout:127.0.0.1:{gw.port('gcs', 1)}")
        tcp = MavlinkClient(f"tcp:127.0.0.1:{gw.port('gcs', 2)}")
        tcp.wait_for("HEARTBEAT", 5)
        for _ in range(50):
            hostile.send_raw(os.urandom(rnd.randint(1, 400)))
            tcp.send_raw(os.urandom(rnd.randint(1, 400)))
        req = hostile.packer.pack(hostile.mav.param_request_read_encode(1, 1, b"ALN_LAT_DEG", -1))
        hostile.send_raw(req[:20])
        bad = bytearray(req)
        bad[15] ^= 1
        hostile.send_raw(bytes(bad))
        hostile.send_raw(bytes(hostile.mav.heartbeat_encode(6, 8, 0, 0, 4).pack(hostile.mav, force_mavlink1=True)))
        tcp.send_raw(bytes(bad) + os.urandom(100) + bytes(300))
        pv = hostile.param_read("ALN_LAT_DEG")
        pv_tcp = tcp.param_read("ALN_LAT_DEG")  # the stream resynchronised after the garbage
        tcp.close()
        hostile.close()
        cl.run_for(1.2)
        alive = alive and gw.alive()
    finally:
        sock.close()
        gw.stop()
    summary = gw.summary()
    cl.close()
    return {"n": n, "valid": valid, "aq": aq, "aq_first": aq_first, "alive": alive, "summary": summary, "cl": cl, "statuses": statuses,
            "pv": pv, "pv_tcp": pv_tcp, "cfg": cfg, "sc": sc}


def test_process_kept_running_and_answered(hostile_run):
    assert hostile_run["alive"] and hostile_run["aq"] is not None
    assert hostile_run["pv"] is not None and hostile_run["pv"].param_value == pytest.approx(32.0)
    assert hostile_run["pv_tcp"] is not None and hostile_run["pv_tcp"].param_value == pytest.approx(32.0)


def test_every_kind_of_bad_imu_input_is_counted(hostile_run):
    n, s = hostile_run["n"], hostile_run["summary"]
    src, core = s["sources"][0], s["solution"]["counters"]
    assert src["foreign_imu"] == n["second"] and src["locked"] == [1, 200, 0]
    assert src["mavlink1"] == n["v1"] and src["incomplete"] == n["incomplete"]
    assert src["unknown_ids"] >= n["unknown"]  # (random junk may end in something shaped like one)
    assert src["crc_errors"] >= n["crc"] and src["truncated"] >= n["truncated"] and src["bad_bytes"] > 0
    assert src["gyro_nonfinite"] == core["nonfinite"] and src["accel_nonfinite"] == 0
    # the core counts exactly what it counts when fed the valid frames offline
    ref = offline(hostile_run).counters
    for k in ("nonfinite", "implausible", "time_repeats", "duplicates", "time_backwards", "gaps_bridged",
              "samples_missing", "samples_in", "samples_accepted", "restarts"):
        assert core[k] == ref[k], k
    assert core["nonfinite"] >= n["nan"] > 0 and core["implausible"] >= n["implausible"] > 0  # (extras copy some)
    assert core["time_repeats"] > 0 and core["time_backwards"] > 0
    assert core["gaps_bridged"] > 0 and s["solution"]["restarts"] == 0
    assert src["samples"] == len(hostile_run["valid"])  # every valid frame got through, none twice


def test_bad_input_is_reported_to_the_ground_station(hostile_run):
    texts = [t for _, t in hostile_run["cl"].statustexts]
    assert any("2nd IMU 1/201" in t for t in texts)
    assert any("NaN/inf" in t for t in texts) and any("full scale" in t for t in texts)
    assert any("repeated time stamp" in t for t in texts) and any("backward time stamp" in t for t in texts)
    assert any("IMU 0 input:" in t and "crc errors" in t for t in texts)
    ss = hostile_run["statuses"]
    # gyro health reflects the NaN rows: unhealthy in the periods that had them, not always
    gyro_ok = [bool(m.onboard_control_sensors_health & ml.MAV_SYS_STATUS_SENSOR_3D_GYRO) for m in ss]
    assert not all(gyro_ok) and any(gyro_ok)
    last = ss[-1]
    assert last.errors_count1 > 0 and last.errors_count2 > 0 and last.errors_count4 > 0 and last.errors_comm > 0
    ins = hostile_run["cl"].last[dialect.INPUT_STATUS]
    assert ins.foreign_imu > 0 and ins.mavlink1 > 0 and ins.unknown_ids > 0 and ins.crc_errors > 0


def test_bad_input_on_ground_station_links_counted(hostile_run):
    udp, tcp = hostile_run["summary"]["gcs"][1], hostile_run["summary"]["gcs"][2]
    assert udp["bad_bytes"] > 0 and udp["crc_errors"] >= 1 and udp["truncated"] >= 1 and udp["mavlink1"] == 1
    assert tcp["bad_bytes"] > 0 and tcp["crc_errors"] + tcp["unknown_ids"] >= 1 and tcp["accepted"] >= 1


def offline(run):
    v = run["valid"]
    t = np.array([r[0] for r in v])
    g = frd_to_rfu(np.array([r[1] for r in v]))
    a = frd_to_rfu(np.array([r[2] for r in v]))
    al = Aligner(run["cfg"].align)
    al.push(t, g, a)
    return al


def test_alignment_not_corrupted(hostile_run):
    """The live attitude, once every sample is processed (the IMU quiet for 0.1 s), equals the
    core fed with exactly the valid frames, offline; the first one carried to the last sample
    (from the last processed block of epochs) is within the blocks' lag in the fine phase."""
    sol = offline(hostile_run).solution(latest=True)
    aq, first = hostile_run["aq"], hostile_run["aq_first"]
    assert aq is not None and aq.time_boot_ms == first.time_boot_ms == 130000
    c_live = internal_attitude_from_mavlink([aq.q1, aq.q2, aq.q3, aq.q4])
    d = report.attitude_errors(sol.c_b_n, c_live)
    assert abs(d["pitch_arcsec"]) < 0.1 and abs(d["roll_arcsec"]) < 0.1 and abs(d["heading_arcmin"]) < 0.01
    d1 = report.attitude_errors(sol.c_b_n, internal_attitude_from_mavlink([first.q1, first.q2, first.q3, first.q4]))
    assert abs(d1["pitch_arcsec"]) < 0.5 and abs(d1["roll_arcsec"]) < 0.5 and abs(d1["heading_arcmin"]) < 5.0 / 60
    c_true = SimulatedImu(hostile_run["sc"], 2).truth_at(130.0)[0][0]
    e = report.attitude_errors(c_live, c_true)
    assert abs(e["pitch_arcsec"]) < 10 and abs(e["roll_arcsec"]) < 10  # 10 s into the fine alignment


# ---------------------------------------------------------------------------------- the IMU stopping
def test_imu_stopping_and_coming_back(tmp_path):
    cfg = Config()
    cfg.align = align_config_for(preset("paper"))
    cfg.save(tmp_path / "gw.toml")
    cl = MavlinkClient("udpin:127.0.0.1:0")
    seen = []
    cl.on_message = lambda m, now: seen.append((now, m))
    with GatewayProcess(["--imu", "udpin:127.0.0.1:0", "--gcs", f"udpout:{cl.address.split(':', 1)[1]}",
                         "--config", tmp_path / "gw.toml", "--quiet"], tmp_path) as gw:
        # 10x real time; 25 sensor seconds of silence = 2.5 s on the wall; dropped and duplicated frames
        sim = spawn_sim_imu(f"udpout:127.0.0.1:{gw.port()}", "--speed", 10, "--duration", 70, "--pause-at", 25,
                            "--pause", 25, "--drop", 0.01, "--duplicate", 0.01, "--fault-seed", 3)
        try:
            assert cl.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "lost" in m.text, 20) is not None
            lost_at = time.monotonic()
            assert cl.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "back after" in m.text, 10) is not None
            back_at = time.monotonic()
            assert sim.wait(20) == 0
            _, st = cl.request_message(ml.MAVLINK_MSG_ID_ROCKETALIGN_ALIGN_STATUS)
            alive = gw.alive()
        finally:
            stop_process(sim)
        gw.stop()
        summary = gw.summary()
    cl.close()
    assert alive
    during = [m for t, m in seen if lost_at < t < back_at - 0.1]
    assert during and not any(m.get_type() in ("ATTITUDE_QUATERNION", "ATTITUDE") for m in during)
    hbs = [m for m in during if m.get_type() == "HEARTBEAT"]
    assert hbs and all(m.system_status == ml.MAV_STATE_CRITICAL for m in hbs)
    for m in (m for m in during if m.get_type() == "SYS_STATUS"):
        assert m.onboard_control_sensors_health & (SENSORS_GA | ml.MAV_SYS_STATUS_AHRS) == 0
    # the documented rule: a gap longer than max_gap_s restarts the alignment, nothing else does
    assert st.gap_restarts == 1 and st.restarts == 1 and st.time_resets == 0
    assert st.time_faults > 0  # the duplicated frames
    src = summary["sources"][0]
    assert src["seq_lost"] > 0 and src["seq_repeats"] > 0
    after = [m for t, m in seen if t > back_at and m.get_type() == "ATTITUDE_QUATERNION"]
    assert after  # attitude output resumes with the new alignment
