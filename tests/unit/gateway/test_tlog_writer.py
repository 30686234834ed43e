"""The tlog writer: nothing on disk until the first record (a failed start leaves no empty log
nor folders), every record handed to the kernel as it is written, fsync on sync and close."""

import socket

import pytest

from rocketalign.gateway.tlog import TlogWriter, iter_frames
from rocketalign.tools.cli import main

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


def test_gateway_fsyncs_its_tlog_at_a_phase_change(tmp_path):
    import time

    from rocketalign.config import Config
    from rocketalign.gateway.process import Gateway
    from rocketalign.sim.mavlink_imu import MavlinkImuStreamer

    class Null:
        def send(self, data):
            pass

    gw = Gateway(Config(), ["udpin:127.0.0.1:0"], [], tlog_path=tmp_path / "run.tlog")
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        port = int(gw.addresses()["imu"][0].rsplit(":", 1)[1])
        enc = MavlinkImuStreamer(Null())
        for k in range(50):  # the first samples: waiting -> warmup is a phase change
            s.sendto(enc.encode(k * 0.01, [0.0, 0.0, 0.0], [0.0, 0.0, -9.8]), ("127.0.0.1", port))
        end = time.monotonic() + 3
        while time.monotonic() < end and gw.aligner.phase == "waiting":
            gw.step(0.02)
        assert gw.aligner.phase != "waiting"
        t = gw.tlog._sync_thread
        assert t is not None
        t.join(2)
        assert gw.tlog.status()["syncs"] >= 1
    finally:
        s.close()
        gw.close()
