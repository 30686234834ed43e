"""CAN logs: candump -L format both ways, the four formats python-can reads, hostile files
(garbage lines, truncation, unknown ids) counted with line numbers, replay onto a bus."""

import json
import re
import subprocess
import sys

import can
import numpy as np
import pytest

from rocketalign.gateway.can import dbc_decoder, encoder
from rocketalign.gateway.logs import canlog, canreplay
from rocketalign.sim.imu import simulate
from rocketalign.sim.scenario import preset

CANDUMP_L = re.compile(r"^\(\d{10}\.\d{6}\) \S+ (?:[0-9A-F]{3}|[0-9A-F]{8})(?:#[0-9A-F]*|##[0-9A-F][0-9A-F]*|#R\d?)$")


@pytest.fixture(scope="module")
def run60():
    sc = preset("paper", duration_s=20.0)
    return sc, simulate(sc, 2)


@pytest.fixture(scope="module")
def log60(run60, tmp_path_factory):
    sc, run = run60
    p = tmp_path_factory.mktemp("logs") / "run.log"
    canlog.write_sim_candump(p, run)
    return p


def direct(run, fd=False):
    dec = dbc_decoder.DbcImuDecoder()
    for s in encoder.ImuFrameEncoder(fd=fd).encode_rates(run.t, run.gyro, run.accel, 0.01):
        for fid, d in s:
            dec.feed(fid, d)
    dec.flush(end_of_stream=True)
    return dec.take()


def read_all(path, fmt="dbc"):
    r = canlog.read_imu_batches(path, fmt, progress=False)
    bs = list(r)
    t = np.concatenate([b.t for b in bs]) if bs else np.zeros(0)
    g = np.vstack([b.gyro for b in bs]) if bs else np.zeros((0, 3))
    return t, g, r.status()


def test_our_log_is_candump_L_format_and_python_can_reads_the_same_frames(run60, log60):
    sc, run = run60
    lines = log60.read_text().splitlines()
    assert len(lines) == 4 * run.t.size and all(CANDUMP_L.match(x) for x in lines)
    assert lines[0].startswith("(0000000000.005000) vcan0 101#")
    frames = [f for s in encoder.ImuFrameEncoder().encode_rates(run.t, run.gyro, run.accel, 0.01) for f in s]
    msgs = list(can.LogReader(str(log60)))
    assert [(m.arbitration_id, bytes(m.data)) for m in msgs] == frames
    assert np.all(np.diff([m.timestamp for m in msgs]) > 0)


def test_candump_lines_as_can_utils_writes_them_are_read(tmp_path):
    """Lines in the exact forms can-utils' candump -L prints (lib.c sprint_canframe): standard
    and extended ids, CAN FD with its flags nibble, a remote frame, an error frame; the IMU
    frames among them are used, the rest counted, nothing fails."""
    enc = encoder.ImuFrameEncoder(fd=True)
    (fid, data), = enc.encode_increments([0.01], [[1e-5, 0, 0]], [[0, 0, 0.098]])[0]
    (fid2, data2), = enc.encode_increments([0.02], [[1e-5, 0, 0]], [[0, 0, 0.098]])[0]
    text = (
        "(1436509052.249713) vcan0 044#2A366C2BBA\n"
        "(1436509052.449847) vcan0 0F6#7ADFE07BD2\n"
        "(1436509052.650004) vcan0 1E4BB7CA#\n"
        "(1436509052.850255) vcan0 5D6#R\n"
        f"(1436509053.050360) vcan0 {fid:03X}##1{data.hex().upper()}\n"
        "(1436509053.250455) vcan0 20000080#0000000000000000\n"
        f"(1436509053.450551) vcan0 {fid2:03X}##0{data2.hex().upper()}\n"
    )
    p = tmp_path / "candump.log"
    p.write_text(text)
    t, g, rep = read_all(p, "dbc-fd")
    assert len(t) == 2 and rep["skipped_lines"] == 0
    d = rep["decoder"]
    assert d["unknown_ids"] == 3 and d["remote_frames"] == 1 and d["error_frames"] == 1


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".trc"])
def test_vector_asc_blf_and_peak_trc_give_the_samples_of_the_candump_log(run60, log60, tmp_path, suffix):
    sc, run = run60
    p = tmp_path / f"run{suffix}"
    with can.Logger(str(p)) as w:
        for m in can.LogReader(str(log60)):
            m.channel = 0 if suffix != ".trc" else 1
            w.on_message_received(m)
    t, g, rep = read_all(p)
    ref = direct(run)
    assert rep["decoder"]["samples_out"] == run.t.size and rep["decoder"]["crc_errors"] == 0
    np.testing.assert_allclose(t, ref.t, atol=2e-6 if suffix == ".trc" else 1e-9)
    np.testing.assert_array_equal(g, ref.gyro)


def test_garbage_lines_are_skipped_with_their_numbers_and_nothing_else_is_lost(run60, log60, tmp_path):
    sc, run = run60
    lines = log60.read_text().splitlines(keepends=True)
    bad = {
        100: "this is not a frame\n",
        200: "(abc) vcan0 101#00\n",
        300: "\x00\x01\x02\xff\xfe binary junk\n",
        400: "(12.5) vcan0\n",
        500: "\n",  # an empty line is no garbage
    }
    out = []
    for i, line in enumerate(lines):
        if i in bad:
            out.append(bad[i])
        out.append(line)
    out.append("(0000000099.000000) vcan0 7FF#0011\n")  # an unknown id
    out.append(lines[-1][:20])  # and the file truncated in the middle of a line
    p = tmp_path / "hostile.log"
    p.write_bytes("".join(out).encode("latin-1"))  # \xff\xfe: not even UTF-8
    t, g, rep = read_all(p)
    n = len(out)
    assert rep["skipped_lines"] == 5  # the four garbage lines and the cut-off last one
    assert [s["line"] for s in rep["skipped"]] == [101, 202, 303, 404, n]
    assert all(s["reason"] for s in rep["skipped"])
    assert any("truncated" in x for x in rep["problems"])
    d = rep["decoder"]
    assert d["unknown_ids"] == 1 and d["samples_out"] == run.t.size  # every real frame was still used
    assert any(r["reason"] == "unknown_ids" for r in rep["rejected_frames"])
    np.testing.assert_array_equal(g, direct(run).gyro)


def test_a_truncated_blf_is_reported_not_raised(run60, log60, tmp_path):
    p = tmp_path / "run.blf"
    with can.Logger(str(p)) as w:
        for m in can.LogReader(str(log60)):
            w.on_message_received(m)
    data = p.read_bytes()
    cut = tmp_path / "cut.blf"
    cut.write_bytes(data[: len(data) // 2 + 37])
    t, g, rep = read_all(cut)
    assert rep["problems"] and 0 < len(t) < run60[1].t.size
    junk = tmp_path / "junk.blf"
    junk.write_bytes(b"LOGG" + bytes(range(200)))
    t, g, rep = read_all(junk)
    assert len(t) == 0 and rep["problems"]


def test_missing_file_unknown_type_and_empty_file(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        canlog.read_imu_batches(tmp_path / "none.log")
    (tmp_path / "x.csv").write_text("1,2\n")
    with pytest.raises(ValueError, match="unknown CAN log type"):
        canlog.read_imu_batches(tmp_path / "x.csv")
    (tmp_path / "empty.log").write_text("")
    t, g, rep = read_all(tmp_path / "empty.log")
    assert len(t) == 0 and rep["messages"] == 0


def test_replay_to_a_bus_keeps_order_content_and_timing(run60, log60):
    sc, run = run60
    rx = can.Bus(interface="virtual", channel="replay-test")
    try:
        res = canreplay.replay_frames(log60, "can:virtual:replay-test", speed=20.0)
        got = []
        while (m := rx.recv(0)) is not None:
            got.append((m.arbitration_id, bytes(m.data)))
    finally:
        rx.shutdown()
    frames = [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(log60))]
    assert got == frames and res["sent"] == len(frames) and res["send_errors"] == 0
    span = sc.duration_s / 20.0
    assert span * 0.95 < res["duration_s"] < span + 2.0  # original timing, 20x faster
    assert set(res["lateness_ms"]) == {"p50", "p99", "max"}


def test_rocketalign_replay_of_a_candump_log_prints_and_writes_the_alignment(run60, log60, tmp_path):
    out = tmp_path / "res.json"
    p = subprocess.run([sys.executable, "-m", "rocketalign", "replay", str(log60), "--duration", "20",
                        "--json", str(out), "--no-progress"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    res = json.loads(out.read_text())
    assert res["phase"] == "aligned" and res["log"]["decoder"]["samples_out"] == run60[1].t.size
