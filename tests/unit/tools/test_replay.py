"""``rocketalign replay``: damage is summarised in one stderr line and the JSON is always
written (null for the unknown); python-can's own warnings are folded into our counters; the
[can] table of --config is honoured; the frame set is detected; FD logs are named "dbc-fd"
throughout; a replay ends "aligned" where ``align`` on the same samples does."""

import json
import os

import numpy as np
import pytest

from rocketalign.gateway.logs.canlog import write_sim_candump
from rocketalign.sim.imu import SimulatedImu
from rocketalign.sim.scenario import preset
from rocketalign.tools.cli.main import main

SITE = ["--lat", "32", "--lon", "118", "--lever-arm", "0.7,0.7,40"]


@pytest.fixture(scope="module")
def run150():
    sc = preset("paper", duration_s=150.0)
    return SimulatedImu(sc, 2).next_chunk(10 ** 7)


def first(chunk, seconds):
    import types

    n = int(seconds * 100)
    return types.SimpleNamespace(t=chunk.t[:n], gyro=chunk.gyro[:n], accel=chunk.accel[:n])


def replay(capsys, *argv):
    rc = main(["replay", *map(str, argv), "--no-progress"])
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.mark.parametrize("suffix", [".tlog", ".blf", ".trc", ".log", ".asc"])
def test_random_log_one_line_and_json_written(tmp_path, capsys, suffix):
    p = tmp_path / f"rand{suffix}"
    p.write_bytes(np.random.default_rng(5).bytes(30000))
    out = tmp_path / "o.json"
    rc, _, err = replay(capsys, p, "--json", out)
    assert rc == 1  # no valid solution, but no crash
    assert err.count("\n") == 1 and str(p) in err and len(err) < 600, err
    assert "skipped" in err or "not a readable" in err or "no CAN frames" in err
    d = json.loads(out.read_text())  # written, with nulls for what is unknown
    assert d["phase"] == "waiting" and d["attitude"] is None and d["gyro_drift_dph"] == [None] * 3


def _write_tlog(path, chunk, seconds):
    from rocketalign.align.frames import rfu_to_frd
    from rocketalign.gateway.logs.tlog import TlogWriter
    from rocketalign.tools.sim_imu.mavlink import MavlinkImuStreamer

    class Null:
        def send(self, data):
            pass

    enc, w = MavlinkImuStreamer(Null()), TlogWriter(path)
    n = int(seconds * 100)
    g, a = rfu_to_frd(chunk.gyro[:n]), rfu_to_frd(chunk.accel[:n])
    for k in range(n):
        w.write(enc.encode(float(chunk.t[k]), g[k], a[k]), 1.7e9 + chunk.t[k])
    w.close()


def test_truncated_and_damaged_tlog(tmp_path, capsys, run150):
    p = tmp_path / "run.tlog"
    _write_tlog(p, run150, 10.0)
    data = p.read_bytes()
    p.write_bytes(data[:5000] + os.urandom(300) + data[5000:-20])
    rc, _, err = replay(capsys, p, *SITE, "--json", tmp_path / "o.json")
    assert err.count("\n") == 1 and "skipped in" in err
    p.write_bytes(data[:-20])
    rc, _, err = replay(capsys, p, *SITE)
    assert err.count("\n") == 1 and "truncated" in err
    p.write_bytes(data)
    rc, _, err = replay(capsys, p, *SITE)
    assert err == ""  # a clean log: nothing on stderr


def test_replay_ends_aligned_as_align_does(tmp_path, capsys, run150):
    csv = tmp_path / "run.csv"
    from rocketalign.gateway.logs.csvlog import write_imu_csv

    write_imu_csv(csv, run150.t, run150.gyro, run150.accel)
    assert main(["align", str(csv), *SITE, "--truth", "off", "--json", str(tmp_path / "a.json")]) == 0
    log = tmp_path / "run.log"
    write_sim_candump(log, run150)
    rc, _, err = replay(capsys, log, *SITE, "--json", tmp_path / "r.json")
    a, r = json.loads((tmp_path / "a.json").read_text()), json.loads((tmp_path / "r.json").read_text())
    assert rc == 0 and r["phase"] == a["phase"] == "aligned" and r["progress"] == 1.0
    assert r["config"]["alignment_duration_s"] == a["config"]["alignment_duration_s"]
    # the same samples up to the CAN frames' quantisation: the same attitude within 0.04 arcsec
    for k in ("pitch_deg", "roll_deg", "heading_deg"):
        assert abs(r["attitude"][k] - a["attitude"][k]) < 1e-5


def test_can_table_of_config_is_honoured_and_dronecan_detected(tmp_path, capsys, run150):
    log = tmp_path / "dc.log"
    write_sim_candump(log, first(run150, 20.0), can_format="dronecan", node_id=42)
    out = tmp_path / "o.json"
    rc, _, _ = replay(capsys, log, *SITE, "--json", out)  # no --can-format, no config: detected
    d = json.loads(out.read_text())["log"]
    assert d["format"] == "dronecan" and d.get("format_detected") and d["samples"] > 1900
    cfg = tmp_path / "C.toml"
    cfg.write_text('[can]\nformat = "dronecan"\nnode_id = 7\n')  # another node: nothing is used
    rc, _, err = replay(capsys, log, *SITE, "--config", cfg, "--json", out)
    d = json.loads(out.read_text())["log"]
    assert d["samples"] == 0 and d["decoder"]["foreign_imu"] > 0 and not d.get("format_detected")
    assert "no IMU samples" in err


def test_fd_log_is_dbc_fd_throughout(tmp_path, capsys, run150):
    log = tmp_path / "fd.log"
    write_sim_candump(log, first(run150, 20.0), can_format="dbc-fd")
    out = tmp_path / "o.json"
    for extra in ([], ["--can-format", "dbc"]):
        replay(capsys, log, *SITE, "--json", out, *extra)
        d = json.loads(out.read_text())["log"]
        assert d["format"] == d["decoder"]["format"] == "dbc-fd"
