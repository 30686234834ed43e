"""What the tlog's durability costs at a kHz IMU rate.

Writes what a 1 kHz gateway logs (HIGHRES_IMU in, ATTITUDE_QUATERNION + ATTITUDE out at 50 Hz
each) in real time for a while, with the gateway's 50 ms service pass, and reports the CPU time
of the log as a share of one core for: a 64 KiB buffer flushed every 1 s (what the gateway did
before), the same flushed every 50 ms, and no buffer at all (the default: every record handed
to the kernel as it is written); and the time an fsync (phase change, stop) takes. Real files,
real clock.
"""

from __future__ import annotations

import os
import tempfile
import time

from ...gateway.logs.tlog import TlogWriter, iter_frames
from ...gateway.loop import SERVICE_S
from ...gateway.mavlink import dialect
from ...gateway.mavlink.codec import Packer


def _frames():
    p = Packer(1, 1)
    m = p.mav
    imu = p.pack(m.highres_imu_encode(123456789, 0.1, 0.2, 9.8, 1e-4, 2e-4, 3e-4, 0, 0, 0, 0, 0, 0, 0, 0x3F))
    att_q = p.pack(m.attitude_quaternion_encode(123456, 1, 0, 0, 0, 0, 0, 0, [1, 0, 0, 0]))
    att = p.pack(m.attitude_encode(123456, 0, 0, 0, 0, 0, 0))
    return imu, att_q, att


def run_one(path, rate_hz: float, seconds: float, buffer_bytes: int, flush_s: float) -> dict:
    imu, att_q, att = _frames()
    w = TlogWriter(path, buffer_bytes=buffer_bytes, flush_s=flush_s)
    n = int(rate_hz * seconds)
    out_every = max(1, int(rate_hz / 50))
    cpu = 0.0
    t0 = time.monotonic()
    next_service = t0 + SERVICE_S
    for k in range(n):
        due = t0 + k / rate_hz
        while True:
            now = time.monotonic()
            if now >= due:
                break
            time.sleep(min(due - now, 0.001))
        c0 = time.thread_time()
        w.write(imu)
        if k % out_every == 0:
            w.write(att_q)
            w.write(att)
        if now >= next_service:
            next_service = now + SERVICE_S
            w.service(now)
        cpu += time.thread_time() - c0
    wall = time.monotonic() - t0
    s0 = time.perf_counter()
    w.sync(wait=True)
    fsync_ms = (time.perf_counter() - s0) * 1e3
    w.close()
    records = sum(1 for _ in iter_frames(path))
    return {"buffer_bytes": buffer_bytes, "flush_s": flush_s, "records": records, "flushes": w.flushes,
            "cpu_core_percent": 100.0 * cpu / wall, "fsync_ms": fsync_ms}


def run_bench(rate_hz: float = 1000.0, seconds: float = 10.0) -> dict:
    dialect.load()
    with tempfile.TemporaryDirectory(prefix="rocketalign-tlog-") as d:
        cases = ((1 << 16, 1.0), (1 << 16, 0.05), (0, 0.0))
        rows = [run_one(os.path.join(d, f"{i}.tlog"), rate_hz, seconds, b, f) for i, (b, f) in enumerate(cases)]
    return {"rate_hz": rate_hz, "seconds": seconds, "runs": rows}

