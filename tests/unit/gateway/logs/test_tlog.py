"""tlog: the format MAVProxy writes and mavlogdump.py reads; HIGHRES_IMU back out for replay.

The tlog writer: nothing on disk until the first record (a failed start leaves no empty log
nor folders), every record handed to the kernel as it is written, fsync on sync and close."""

import os
import socket
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rocketalign.align.frames import rfu_to_frd
from rocketalign.gateway.logs.tlog import TlogWriter, iter_frames, read_imu_batches
from rocketalign.gateway.mavlink import dialect
from rocketalign.sim.imu import SimulatedImu
from rocketalign.sim.scenario import preset
from rocketalign.tools.cli.main import main
from rocketalign.tools.sim_imu.mavlink import MavlinkImuStreamer

ml = dialect.load()


class _Null:
    def send(self, data):
        pass


def write_sim_tlog(path, seconds=30.0, rate=100.0, extra=None):
    sc = preset("paper", duration_s=seconds, rate_hz=rate)
    ch = SimulatedImu(sc, 3).next_chunk(10 ** 7)
    enc = MavlinkImuStreamer(_Null())
    w = TlogWriter(path)
    g, a = rfu_to_frd(ch.gyro), rfu_to_frd(ch.accel)
    t_wall = 1.7e9
    for k in range(ch.t.size):
        w.write(enc.encode(float(ch.t[k]), g[k], a[k]), t_wall + ch.t[k])
        if extra is not None and k % 100 == 0:
            w.write(extra, t_wall + ch.t[k])
    w.close()
    return sc, ch


def test_record_layout_big_endian_microseconds(tmp_path):
    p = tmp_path / "x.tlog"
    w = TlogWriter(p)
    pk_frame = MavlinkImuStreamer(_Null()).heartbeat()
    w.write(pk_frame, 1700000000.123456)
    w.close()
    data = p.read_bytes()
    assert struct.unpack(">Q", data[:8])[0] == 1700000000123456 and data[8:] == pk_frame
    assert list(iter_frames(p)) == [(pytest.approx(1700000000.123456), pk_frame)]


def test_mavlogdump_reads_our_tlog(tmp_path):
    p = tmp_path / "run.tlog"
    write_sim_tlog(p, seconds=5.0, extra=MavlinkImuStreamer(_Null()).heartbeat())
    import pymavlink

    tool = Path(pymavlink.__file__).parent / "tools" / "mavlogdump.py"
    out = subprocess.run([sys.executable, str(tool), "--types", "HIGHRES_IMU,HEARTBEAT", str(p)],
                         capture_output=True, text=True, timeout=120, env=dict(os.environ, MAVLINK20="1"))
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert sum("HIGHRES_IMU" in ln for ln in lines) == 501 and sum("HEARTBEAT" in ln for ln in lines) == 6
    # and pymavlink's own tlog reader sees our time stamps
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(p))
    m = mlog.recv_match(type="HIGHRES_IMU")
    assert m.time_usec == 0 and abs(m._timestamp - 1.7e9) < 1e-3


def test_read_imu_batches_gives_the_samples_back(tmp_path):
    p = tmp_path / "run.tlog"
    sc, ch = write_sim_tlog(p, seconds=20.0)
    r = read_imu_batches(p)
    batches = list(r)
    t = np.concatenate([b.t for b in batches])
    g = np.concatenate([b.gyro for b in batches])
    a = np.concatenate([b.accel for b in batches])
    assert np.allclose(t, ch.t, atol=1e-9)
    assert np.allclose(g, ch.gyro.astype(np.float32), rtol=1e-6, atol=1e-12)  # HIGHRES_IMU carries float32
    assert np.allclose(a, ch.accel.astype(np.float32), rtol=1e-6)
    rep = r.status()
    assert rep["locked_imu"] == [1, 200, 0] and rep["imu"]["samples"] == ch.t.size


def test_damaged_tlog_is_read_around_the_damage(tmp_path):
    p = tmp_path / "run.tlog"
    write_sim_tlog(p, seconds=5.0)
    data = bytearray(p.read_bytes())
    rec = 8 + len(MavlinkImuStreamer(_Null()).encode(0.0, [0, 0, 0], [0, 0, -9.8]))
    data[rec * 100:rec * 100] = os.urandom(333)  # garbage between two records
    data = data[:-17]  # and a cut-off last record
    q = tmp_path / "damaged.tlog"
    q.write_bytes(bytes(data))
    r = read_imu_batches(q)
    n = sum(len(b) for b in r)
    rep = r.status()
    assert n == 500  # (all but the cut-off last record: the garbage is between two)
    assert rep["records"]["resyncs"] >= 1 and rep["records"]["truncated_end"] == 1


def test_garbage_anywhere_costs_at_most_the_record_it_lands_in(tmp_path):
    """Garbage inserted at every offset of three records, once with a false frame start and
    length in it and once random (seeded): every record but the one it lands in (none when it
    lands between two, or in a timestamp) comes back whole. A false start byte, in the garbage or in a payload,
    once took up to four real records with it (its length running over them); the CRC tells."""
    import random

    p = tmp_path / "run.tlog"
    write_sim_tlog(p, seconds=2.0)
    data = p.read_bytes()
    orig = [f for _, f in iter_frames(p)]
    rec = 8 + len(orig[0])
    assert len(data) == rec * len(orig)
    rng = random.Random(7)
    q = tmp_path / "bad.tlog"
    for junk_kind in ("false frame start", "random"):
        for off in range(rec * 50, rec * 53):
            junk = (b"\x00garbage\xfd\x09" if junk_kind != "random"
                    else bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
            q.write_bytes(data[:off] + junk + data[off:])
            c = {}
            got = {f for _, f in iter_frames(q, c)}
            lost = [k for k, f in enumerate(orig) if f not in got]
            # the record it lands in (in its timestamp its frame survives); none on a boundary
            allowed = ([],) if off % rec == 0 else ([], [off // rec])
            assert lost in allowed, (junk_kind, off, lost)
            assert c["resyncs"] >= 1, (junk_kind, off, c)


def test_frame_crc_ok_knows_the_dialect_ids():
    from rocketalign.gateway.mavlink.codec import frame_crc_ok

    f = MavlinkImuStreamer(_Null()).encode(1.0, [0.1, 0.2, 0.3], [0, 0, -9.8])
    assert frame_crc_ok(f) is True
    bad = bytearray(f)
    bad[15] ^= 0x01
    assert frame_crc_ok(bytes(bad)) is False
    assert frame_crc_ok(f[:-1]) is False
    unknown = bytearray(f)
    unknown[7:10] = (0xFFFFFF).to_bytes(3, "little")  # (no dialect has message id 16777215)
    assert frame_crc_ok(bytes(unknown)) is None


def test_replay_command_aligns_from_a_tlog(tmp_path, capsys):
    p = tmp_path / "run.tlog"
    write_sim_tlog(p, seconds=150.0)
    assert main(["replay", str(p), "--json", str(tmp_path / "r.json"), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "phase aligned" in out and "15001/15001 samples accepted" in out  # as `align` ends


# ------------------------------------------------------------------ the writer's durability
FRAME = bytes([0xFD, 0, 0, 0, 0, 1, 1, 0, 0, 0, 0, 0])  # a HEARTBEAT-sized header, empty payload


def test_nothing_created_until_the_first_record(tmp_path):
    w = TlogWriter(tmp_path / "a" / "b" / "run.tlog")
    w.close()
    assert list(tmp_path.iterdir()) == []
    w = TlogWriter(tmp_path / "a" / "run.tlog")
    w.write(FRAME, 1.0)
    w.close()
    assert [t for t, _ in iter_frames(tmp_path / "a" / "run.tlog")] == [1.0]
    assert w.status()["syncs"] == 1  # close fsyncs


def test_each_record_is_with_the_kernel_at_once(tmp_path):
    path = tmp_path / "run.tlog"
    w = TlogWriter(path)
    w.write(FRAME, 1.0)
    assert path.stat().st_size == 8 + len(FRAME)  # not in the process: survives a kill -9
    w.close()


def test_buffered_writer_is_flushed_by_the_service_pass(tmp_path):
    path = tmp_path / "run.tlog"
    w = TlogWriter(path, buffer_bytes=1 << 16)
    w.write(FRAME, 1.0)
    assert path.stat().st_size == 0  # still in the process
    w.service(w._last_flush + 0.06)
    assert path.stat().st_size == 8 + len(FRAME)
    w.sync()
    w.close()


def test_unwritable_path_is_refused_at_once(tmp_path):
    (tmp_path / "file").write_text("")
    with pytest.raises(OSError):
        TlogWriter(tmp_path / "file" / "run.tlog")
    with pytest.raises(OSError):
        TlogWriter(tmp_path)


def test_failed_start_names_the_endpoint_and_leaves_no_log(tmp_path, capsys):
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    try:
        spec = f"udpin:127.0.0.1:{busy.getsockname()[1]}"
        rc = main(["gateway", "--imu", "udpin:127.0.0.1:0", "--gcs", spec, "--tlog", str(tmp_path / "logs" / "run.tlog"),
                   "--quiet", "--duration", "0"])
    finally:
        busy.close()
    err = capsys.readouterr().err
    assert rc == 2 and spec in err and "in use" in err and err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []

