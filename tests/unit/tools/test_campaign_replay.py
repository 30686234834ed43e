"""``replay --many``: recorded logs on the campaign engine (an embedded one-worker cluster),
one row per log, the same alignment as ``replay LOG``; bad logs are rows; resume; baseline."""

from __future__ import annotations

import json

import pytest

from rocketalign.gateway.logs.canlog import write_sim_candump
from rocketalign.sim.imu import simulate
from rocketalign.sim.scenario import preset
from rocketalign.tools.campaign import results
from rocketalign.tools.cli.main import main


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    d = tmp_path_factory.mktemp("fleet")
    (d / "pad-a").mkdir()
    (d / "pad-b").mkdir()
    for i, yaw in enumerate((30.0, 0.0)):
        write_sim_candump(d / ("pad-a" if i == 0 else "pad-b") / f"run{i}.log",
                          simulate(preset("paper", yaw0_deg=yaw, duration_s=30.0), seed=i + 1))
    (d / "pad-b" / "garbage.log").write_bytes(b"\x00\xffnot a candump line\n" * 50)
    (d / "pad-b" / "empty.asc").write_text("")
    (d / "pad-b" / "notes.txt").write_text("not a log")
    return d


def table(out):
    t = results.read_table(out).to_pydict()
    return {p.split("/")[-1]: {k: t[k][i] for k in t} for i, p in enumerate(t["log"])}


def test_fleet_replay_rows_match_single_replay_and_bad_logs_are_rows(fleet, tmp_path, capsys):
    out = tmp_path / "r1"
    rc = main(["replay", "--many", str(fleet / "**" / "*"), "--out", str(out), "--workers", "1", "--no-progress",
               "--duration", "30"])
    assert rc == 1  # some logs failed; the others have their rows
    rows = table(out)
    assert set(rows) == {"run0.log", "run1.log", "garbage.log", "empty.asc", "notes.txt"}
    for name in ("run0.log", "run1.log"):
        assert rows[name]["error"] == "" and rows[name]["phase"] == "aligned" and rows[name]["samples"] == 3001
        assert len(rows[name]["log_sha256"]) == 64 and json.loads(rows[name]["log_report"])["samples"] == 3001
    assert "unknown log type" in rows["notes.txt"]["error"]
    for name in ("garbage.log", "empty.asc"):
        assert rows[name]["error"], name
    # the single-log command gives the same alignment
    js = tmp_path / "one.json"
    main(["replay", str(fleet / "pad-a" / "run0.log"), "--duration", "30", "--json", str(js), "--no-progress"])
    one = json.loads(js.read_text())
    assert rows["run0.log"]["heading_deg"] == one["attitude"]["heading_deg"]
    assert rows["run0.log"]["gyro_drift_x_dph"] == one["gyro_drift_dph"][0]
    s = json.loads((out / "summary.json").read_text())
    assert s["logs"] == 5 and s["failed"] == 3

    # resume: nothing to do (no cluster is even started), then only a new log runs
    assert main(["replay", "--many", str(fleet / "**" / "*.log"), "--out", str(out), "--resume", "--no-progress",
                 "--duration", "30"]) == 1
    assert results.read_table(out).num_rows == 5
    # a changed alignment setting is a different job: refused in the same folder
    assert main(["replay", "--many", str(fleet / "**" / "*.log"), "--out", str(out), "--resume",
                 "--duration", "25"]) == 2
    assert "different job" in capsys.readouterr().err

    # the same logs with a wrong lever arm, compared with the first replay
    out2 = tmp_path / "r2"
    main(["replay", "--many", str(fleet / "pad-a" / "*.log"), "--out", str(out2), "--workers", "1", "--no-progress",
          "--duration", "30", "--lever-arm", "0,0,20", "--baseline", str(out)])
    b = json.loads((out2 / "summary.json").read_text())["baseline"]
    assert b["compared"] == 1 and b["changed"] == 1 and b["delta"]["heading"]["worst"] > 0
