"""``rocketalign logdump``: a tlog of a real gateway run, our dialect decoded, mavlogdump's options;
and the same tlog in pymavlink's own mavlogdump.py, which does not know our dialect."""

import csv
import io
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from rocketalign.gateway.logs.tlog import iter_frames
from rocketalign.tools.cli.main import main


def run(capsys, *argv):
    assert main(["logdump", *map(str, argv)]) == 0
    cap = capsys.readouterr()
    return cap.out, cap.err


def strict_json(line):
    return json.loads(line, parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))


def test_standard_output_names_our_messages(gateway_tlog, capsys):
    out, _ = run(capsys, gateway_tlog, "--types", "ROCKETALIGN_*")
    lines = out.splitlines()
    assert lines and not any("UNKNOWN" in ln for ln in lines)
    names = {ln.split(": ", 1)[1].split(" {", 1)[0] for ln in lines}
    assert names == {"ROCKETALIGN_DRIFT_ESTIMATE", "ROCKETALIGN_ALIGN_STATUS", "ROCKETALIGN_INPUT_STATUS"}
    drift = [ln for ln in lines if "ROCKETALIGN_DRIFT_ESTIMATE" in ln][-1]
    assert "gyro_drift : [" in drift and "phase : 3" in drift  # fine alignment reached in the run
    # --show-types counts every type; --nottypes takes some away
    out, _ = run(capsys, gateway_tlog, "--show-types")
    counts = dict(ln.split() for ln in out.splitlines())
    assert int(counts["HIGHRES_IMU"]) > 1000 and int(counts["ATTITUDE"]) > 50 and "ROCKETALIGN_DRIFT_ESTIMATE" in counts
    out, _ = run(capsys, gateway_tlog, "--types", "ATTITUDE*", "--nottypes", "ATTITUDE_QUATERNION")
    assert out.count("ATTITUDE {") == int(counts["ATTITUDE"]) and "ATTITUDE_QUATERNION" not in out


def test_csv_one_column_per_field_and_element(gateway_tlog, capsys):
    out, _ = run(capsys, gateway_tlog, "--types", "ROCKETALIGN_DRIFT_ESTIMATE,ATTITUDE", "--format", "csv")
    rows = list(csv.reader(io.StringIO(out)))
    header, body = rows[0], rows[1:]
    assert header[0] == "timestamp"
    assert "ROCKETALIGN_DRIFT_ESTIMATE.gyro_drift[2]" in header and "ATTITUDE.yaw" in header
    assert all(len(r) == len(header) for r in body)
    col = {h: i for i, h in enumerate(header)}
    drift = [r for r in body if r[col["ROCKETALIGN_DRIFT_ESTIMATE.phase"]] != ""]
    att = [r for r in body if r[col["ATTITUDE.yaw"]] != ""]
    assert drift and len(att) > 50
    # the heading is unknown (yaw 0, flagged) until the coarse fit: check it from the fine phase on
    first_fine = next(i for i, r in enumerate(body) if r[col["ROCKETALIGN_DRIFT_ESTIMATE.phase"]] == "3")
    att_fine = [r for r in body[first_fine:] if r[col["ATTITUDE.yaw"]] != ""]
    assert len(att_fine) > 50
    for r in att:
        assert r[col["ROCKETALIGN_DRIFT_ESTIMATE.phase"]] == ""  # other types' columns stay empty
    for r in att_fine:
        assert abs(math.degrees(float(r[col["ATTITUDE.yaw"]])) + 30.0) < 1.0
    fine = [r for r in drift if r[col["ROCKETALIGN_DRIFT_ESTIMATE.phase"]] == "3"]
    assert fine and abs(float(fine[-1][col["ROCKETALIGN_DRIFT_ESTIMATE.gyro_drift[0]"]])) < 0.1  # deg/h
    assert fine[-1][col["ROCKETALIGN_DRIFT_ESTIMATE.accel_bias[2]"]] == ""  # NaN (not a state): empty cell
    ts = [float(r[0]) for r in body]
    assert ts == sorted(ts)
    out, _ = run(capsys, gateway_tlog, "--types", "ATTITUDE", "--format", "csv", "--csv-sep", "tab")
    assert out.splitlines()[0].split("\t")[:2] == ["timestamp", "ATTITUDE.time_boot_ms"]
    # csv without --types, or with a type the dialect does not have: a clear error, as mavlogdump's
    assert main(["logdump", str(gateway_tlog), "--format", "csv"]) == 2
    assert "needs --types" in capsys.readouterr().err
    assert main(["logdump", str(gateway_tlog), "--format", "csv", "--types", "NO_SUCH_TYPE*"]) == 2
    assert "no message type 'NO_SUCH_TYPE*'" in capsys.readouterr().err


def test_json_lines_strict_with_meta(gateway_tlog, capsys):
    out, _ = run(capsys, gateway_tlog, "--types", "ROCKETALIGN_DRIFT_ESTIMATE,NAMED_VALUE_FLOAT,STATUSTEXT",
                 "--format", "json", "--show-source")
    recs = [strict_json(ln) for ln in out.splitlines()]
    assert {r["meta"]["type"] for r in recs} == {"ROCKETALIGN_DRIFT_ESTIMATE", "NAMED_VALUE_FLOAT", "STATUSTEXT"}
    assert all((r["meta"]["srcSystem"], r["meta"]["srcComponent"]) == (1, 1) for r in recs)
    drift = [r["data"] for r in recs if r["meta"]["type"] == "ROCKETALIGN_DRIFT_ESTIMATE" and r["data"]["phase"] == 3]
    assert drift and drift[-1]["accel_bias"][2] is None and len(drift[-1]["gyro_drift"]) == 3
    # the NAMED_VALUE_FLOAT copy says what the dialect message says
    named = {(r["data"]["name"], r["data"]["time_boot_ms"]): r["data"]["value"] for r in recs
             if r["meta"]["type"] == "NAMED_VALUE_FLOAT"}
    last = drift[-1]
    key = ("GDRIFT_X", (last["time_usec"] // 1000) & 0xFFFFFFFF)
    assert named[key] == pytest.approx(last["gyro_drift"][0], rel=1e-6)
    texts = [r["data"]["text"] for r in recs if r["meta"]["type"] == "STATUSTEXT"]
    assert "align phase: fine" in texts


def test_condition_and_filtered_tlog(gateway_tlog, capsys, tmp_path):
    everything, _ = run(capsys, gateway_tlog, "--types", "ROCKETALIGN_ALIGN_STATUS", "--format", "json")
    out, _ = run(capsys, gateway_tlog, "--types", "ROCKETALIGN_ALIGN_STATUS", "--format", "json",
                 "--condition", "ROCKETALIGN_ALIGN_STATUS.phase >= 3")
    recs = [strict_json(ln)["data"] for ln in out.splitlines()]
    assert recs and all(r["phase"] >= 3 for r in recs)
    assert len(recs) < len(everything.splitlines())
    sub = tmp_path / "fine.tlog"
    run(capsys, gateway_tlog, "--types", "ATTITUDE,ROCKETALIGN_*", "-o", sub, "-q")
    out, _ = run(capsys, sub, "--show-types")
    assert {ln.split()[0] for ln in out.splitlines()} == {"ATTITUDE", "ROCKETALIGN_ALIGN_STATUS",
                                                         "ROCKETALIGN_DRIFT_ESTIMATE", "ROCKETALIGN_INPUT_STATUS"}


def test_damaged_log_is_shown_and_counted(gateway_tlog, capsys, tmp_path):
    data = gateway_tlog.read_bytes()
    bad = tmp_path / "bad.tlog"
    frames = list(iter_frames(gateway_tlog))
    bad.write_bytes(data[:5000] + b"\x00garbage\xfd\x09" + data[5000:-7])  # junk inside, cut-off end
    out, err = run(capsys, bad, "--show-types")
    assert "resyncs" in err and "truncated end" in err
    shown = sum(int(ln.split()[1]) for ln in out.splitlines())
    assert len(frames) - 2 <= shown < len(frames)  # (the record the junk is in, the one cut off)


def test_a_decoder_without_our_dialect_still_shows_attitude_and_the_copies(gateway_tlog):
    """pymavlink's mavlogdump.py with its stock dialects (ardupilotmega, common)."""
    import pymavlink

    tool = Path(pymavlink.__file__).parent / "tools" / "mavlogdump.py"
    for dia in ("ardupilotmega", "common"):
        res = subprocess.run([sys.executable, str(tool), "--dialect", dia, str(gateway_tlog)],
                             capture_output=True, text=True, timeout=120, env=dict(os.environ, MAVLINK20="1"))
        assert res.returncode == 0, res.stderr[-2000:]
        lines = res.stdout.splitlines()
        for what in ("ATTITUDE {", "ATTITUDE_QUATERNION {", "name : GDRIFT_X", "name : HDG_SIG_AM",
                     "DEBUG_VECT {name : GDRIFT_DPH", "DEBUG_VECT {name : GDSIG_DPH"):
            assert any(what in ln for ln in lines), f"{dia}: {what!r} not shown"
        assert any("UNKNOWN_50100" in ln for ln in lines)  # our own messages: only with the dialect
