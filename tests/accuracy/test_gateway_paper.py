"""The paper run through the whole MAVLink chain, as fast as TCP carries it: the attitude the
ground station receives at the end matches truth within the alignment core's bounds, the drift
messages decode with the dialect, and the gateway's tlog replays to the same attitude."""

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rocketalign.align.aligner import Aligner
from rocketalign.align.frames import frd_to_rfu, internal_attitude_from_mavlink
from rocketalign.config import Config
from rocketalign.gateway.loop import CORE_IDLE_FLUSH_S
from rocketalign.gateway.mavlink import dialect
from rocketalign.gateway.mavlink.client import MavlinkClient
from rocketalign.tools.harness import GatewayProcess, spawn_sim_imu, stop_process
from rocketalign.gateway.logs.tlog import read_imu_batches
from rocketalign.sim.imu import SimulatedImu
from rocketalign.sim.scenario import preset
from rocketalign.tools.paper import report
from rocketalign.tools.cli.common import align_config_for

ml = dialect.load()
SEED = 1


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("paper")
    sc = preset("paper")
    cfg = Config()
    cfg.align = align_config_for(sc)
    cfg.save(tmp / "gw.toml")
    cl = MavlinkClient("udpin:127.0.0.1:0")
    tlog = tmp / "gw.tlog"
    with GatewayProcess(["--imu", "tcpin:127.0.0.1:0", "--gcs", f"udpout:{cl.address.split(':', 1)[1]}",
                         "--config", tmp / "gw.toml", "--tlog", tlog, "--quiet"], tmp) as gw:
        sim = spawn_sim_imu(f"tcp:127.0.0.1:{gw.port()}", "--speed", "0", "--seed", SEED)
        try:
            assert cl.wait_for("HEARTBEAT", 10) is not None
            drift, vects, named = [], [], set()

            def note(m, now):
                if m.get_type() == dialect.DRIFT_ESTIMATE:
                    drift.append(m)
                elif m.get_type() == "DEBUG_VECT":
                    vects.append(m)
                elif m.get_type() == "NAMED_VALUE_FLOAT":
                    named.add(m.name)

            cl.on_message = note
            end_t = cl.wait_for(lambda m: m.get_type() == "ATTITUDE_QUATERNION" and m.time_boot_ms == 900000, 240)
            assert end_t is not None, "the final attitude never arrived"
            assert sim.wait(30) == 0
            # the IMU quiet: the gateway processes its last block of epochs (the alignment's
            # completion at the last sample among them) before the end state is asked for
            cl.run_for(3 * CORE_IDLE_FLUSH_S)
            _, status = cl.request_message(ml.MAVLINK_MSG_ID_ROCKETALIGN_ALIGN_STATUS)
            _, dr = cl.request_message(ml.MAVLINK_MSG_ID_ROCKETALIGN_DRIFT_ESTIMATE)
            hb = cl.wait_for("HEARTBEAT", 3)
        finally:
            stop_process(sim)
        gw.stop()
        summary = gw.summary()
    cl.close()
    return {"sc": sc, "aq": end_t, "status": status, "drift": dr, "drift_stream": drift, "vects": vects,
            "named": named, "hb": hb, "tlog": tlog, "summary": summary, "cfg": cfg}


def test_final_attitude_matches_truth_within_the_core_bounds(paper_run):
    sc, aq = paper_run["sc"], paper_run["aq"]
    c_est = internal_attitude_from_mavlink([aq.q1, aq.q2, aq.q3, aq.q4])
    c_true = SimulatedImu(sc, SEED).truth_at(aq.time_boot_ms / 1000.0)[0][0]
    e = report.attitude_errors(c_est, c_true)
    floor = report.scenario_floors(sc)["heading_arcmin"]
    assert abs(e["pitch_arcsec"]) <= 3.0 and abs(e["roll_arcsec"]) <= 3.0
    assert abs(e["heading_arcmin"]) <= floor + 0.5
    # the same numbers as the core alone gives offline (float32 on the wire changes nothing visible)
    assert e["pitch_arcsec"] == pytest.approx(2.03, abs=0.05) and e["roll_arcsec"] == pytest.approx(-2.19, abs=0.05)
    assert e["heading_arcmin"] == pytest.approx(-0.99, abs=0.01)


def test_vehicle_state_at_the_end(paper_run):
    st, hb = paper_run["status"], paper_run["hb"]
    assert st.phase == ml.ROCKETALIGN_PHASE_ALIGNED and st.progress == 1.0 and st.restarts == 0
    assert st.samples_in == st.samples_accepted == 90001 and st.time_usec == 900_000_000
    assert hb.custom_mode == ml.ROCKETALIGN_PHASE_ALIGNED
    src = paper_run["summary"]["sources"][0]
    assert src["samples"] == 90001 and src["crc_errors"] == 0 and src["seq_lost"] == 0


def test_drift_messages_decode_and_agree(paper_run):
    dr, sc = paper_run["drift"], paper_run["sc"]
    drift_rfu = frd_to_rfu(np.asarray(dr.gyro_drift))
    sig = np.asarray(dr.gyro_drift_sigma)
    assert np.all(np.isfinite(drift_rfu)) and np.all(sig > 0)
    # the level axes are observable: within 3 sigma of the truth (0.01 °/h)
    assert np.all(np.abs(drift_rfu[:2] - np.asarray(sc.gyro_drift_dph)[:2]) <= 3 * sig[[1, 0]])
    assert math.isnan(dr.accel_bias[2]) and all(math.isfinite(x) for x in dr.accel_bias[:2])
    assert dr.phase == ml.ROCKETALIGN_PHASE_ALIGNED
    # streamed at ~1 Hz during the run, and mirrored for ground stations without our dialect
    assert len(paper_run["drift_stream"]) >= 3
    # (the copy and the message are two streams of the same rate, scheduled each on its own:
    # mostly in the same output, so of the same solution, but a loaded machine can put them in
    # outputs apart, and two outputs can share a solution time with estimates apart: with the
    # IMU quiet at the end the core still works through its last block. So a copy has a
    # message of the same time and the same values, for most copies; a copy encoded wrong has none)
    by_t: dict = {}
    for m in paper_run["drift_stream"]:
        by_t.setdefault(m.time_usec, []).append(m)
    vs = [m for m in paper_run["vects"] if m.name == "GDRIFT_DPH"]
    same = [v for v in vs if any(np.allclose([v.x, v.y, v.z], d.gyro_drift) for d in by_t.get(v.time_usec, []))]
    assert len(same) >= max(3, len(vs) // 2), (len(same), len(vs))
    assert {"GDRIFT_X", "GDRIFT_Y", "GDRIFT_Z", "GDSIG_X", "ABIAS_X", "ALN_PROG", "HDG_SIG_AM"} <= paper_run["named"]


def test_tlog_replays_to_the_same_attitude(paper_run):
    al = Aligner(paper_run["cfg"].align)
    reader = read_imu_batches(paper_run["tlog"])
    for b in reader:
        al.push(b)
    sol = al.solution(latest=True)
    aq = paper_run["aq"]
    c_live = internal_attitude_from_mavlink([aq.q1, aq.q2, aq.q3, aq.q4])
    d = report.attitude_errors(sol.c_b_n, c_live)
    assert abs(d["pitch_arcsec"]) < 0.1 and abs(d["roll_arcsec"]) < 0.1 and abs(d["heading_arcmin"]) < 0.01
    types = reader.status()["message_types"]
    assert types["HIGHRES_IMU"] == 90001 and types["ATTITUDE_QUATERNION"] > 100  # in and out, one log


def test_mavlogdump_reads_the_gateway_tlog(paper_run):
    import pymavlink

    tool = Path(pymavlink.__file__).parent / "tools" / "mavlogdump.py"
    out = subprocess.run([sys.executable, str(tool), "--types", "ATTITUDE_QUATERNION,STATUSTEXT", str(paper_run["tlog"])],
                         capture_output=True, text=True, timeout=120, env=dict(os.environ, MAVLINK20="1"))
    assert out.returncode == 0, out.stderr
    assert "align phase: aligned" in out.stdout and "time_boot_ms : 900000" in out.stdout
