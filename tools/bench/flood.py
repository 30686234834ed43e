"""The double flood (issue: two floods must not starve the one loop): random datagrams at the
gateway's IMU port and at a ground-station udpin port at once, while a real IMU streams and a
real ground station listens. Used by ``rocketalign bench-mavlink --flood HZ`` and by the
end-to-end test (shorter). Loopback only; every process started here is ended by its pid.

Measured: the attitude rate at the ground station during the flood (per second, the worst
second too), IMU frames lost, alignment restarts and input gaps (the core's counters), the
gateway's CPU, and what the gateway dropped of the flood.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import random
import socket
import time
from pathlib import Path

import numpy as np

from .mavlink import cpu_seconds, make_frames, udp_drops


def _flooder(targets, rate_hz, duration_s, seed, start_evt, size_max=280):
    """Child process: ``rate_hz`` random datagrams per second at each target, in 1 ms bursts."""
    rng = random.Random(seed)
    pool = [os.urandom(rng.randrange(1, size_max)) for _ in range(4096)]
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    start_evt.wait(60)
    per_ms = rate_hz / 1000.0
    t0 = time.perf_counter()
    k, owed = 0, 0.0
    while True:
        now = time.perf_counter()
        if now - t0 >= duration_s:
            break
        owed = per_ms * (now - t0) * 1000.0 - k
        for _ in range(int(owed)):
            d = pool[k & 4095]
            for a in targets:
                try:
                    s.sendto(d, a)
                except OSError:
                    pass
            k += 1
        time.sleep(0.001)
    s.close()


def _imu_sender(addr, frames, heartbeat, rate_hz, warm_n, speed_warm, start_evt):
    """Child process: the first ``warm_n`` frames ``speed_warm`` times faster (the core's warm-up,
    in sensor time), the rest at ``rate_hz``."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    start_evt.wait(60)
    pc = time.perf_counter
    t, dt = pc(), 1.0 / rate_hz
    for k, fr in enumerate(frames):
        t += dt / speed_warm if k < warm_n else dt
        delay = t - pc()
        if delay > 0:
            time.sleep(delay)
        try:
            s.sendto(fr, addr)
            if k % int(rate_hz) == 0:
                s.sendto(heartbeat, addr)
        except OSError:
            pass
    s.close()


def run_flood(flood_hz: float = 20000.0, flood_s: float = 10.0, imu_hz: float = 1000.0, warmup_s: float = 11.0,
              speed_warm: float = 4.0, workdir=None, extra_args=()) -> dict:
    """One run: warm-up (no flood), then ``flood_s`` of the double flood, then 1 s calm."""
    from ...config import Config
    from ...gateway.mavlink.client import MavlinkClient
    from ..cli.common import align_config_for
    from ..harness import GatewayProcess

    import tempfile

    tmp = None
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="rocketalign-flood-")
        workdir = tmp.name
    workdir = Path(workdir)
    total_s = warmup_s + flood_s + 1.0
    sc, _, frames, hb = make_frames(imu_hz, total_s)
    cfg = Config()
    cfg.align = align_config_for(sc.replace(duration_s=900.0))
    cfg.save(workdir / "flood.toml")
    gw = GatewayProcess(["--imu", "udpin:127.0.0.1:0", "--gcs", "udpin:127.0.0.1:0", "--config", workdir / "flood.toml",
                         "--quiet", *extra_args], workdir)
    procs = []
    gcs = None
    try:
        imu_port, gcs_port = gw.port("imu"), gw.port("gcs")
        gcs = MavlinkClient(f"udpout:127.0.0.1:{gcs_port}")
        att, att_tms = [], []
        aq = gcs.ml.MAVLink_attitude_quaternion_message

        def on_msg(m, _now):
            if type(m) is aq:
                att.append(time.monotonic())
                att_tms.append(m.time_boot_ms)

        gcs.on_message = on_msg
        ctx = mp.get_context("fork")
        go_imu, go_flood = ctx.Event(), ctx.Event()
        warm_n = int(warmup_s * imu_hz)
        procs.append(ctx.Process(target=_imu_sender, args=(("127.0.0.1", imu_port), frames, hb, imu_hz, warm_n,
                                                          speed_warm, go_imu), daemon=True))
        procs.append(ctx.Process(target=_flooder, args=([("127.0.0.1", imu_port), ("127.0.0.1", gcs_port)], flood_hz,
                                                        flood_s, 7, go_flood), daemon=True))
        for p in procs:
            p.start()
        gcs.heartbeat()
        go_imu.set()
        t_warm = time.monotonic() + warmup_s / speed_warm
        next_hb = time.monotonic()
        while time.monotonic() < t_warm + 1.0:
            gcs.poll(0.05)
            if time.monotonic() >= next_hb:
                gcs.heartbeat()
                next_hb += 1.0
        cpu0, w0 = cpu_seconds(gw.pid), time.monotonic()
        go_flood.set()
        while time.monotonic() < w0 + flood_s:
            gcs.poll(0.02)
            if time.monotonic() >= next_hb:
                gcs.heartbeat()
                next_hb += 1.0
        cpu1, w1 = cpu_seconds(gw.pid), time.monotonic()
        drops = udp_drops(imu_port), udp_drops(gcs_port)
        for p in procs:
            p.join(total_s + 10)
        gcs.run_for(0.5)
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
                p.join(2)
        gw.stop()
        if gcs is not None:
            gcs.close()
    summary = gw.summary()
    if tmp is not None:
        tmp.cleanup()
    a, tms = np.asarray(att), np.asarray(att_tms, dtype=float)
    sel = (a >= w0 + 0.5) & (a < w1)  # (the first half second: the flood's own start-up)
    a, tms = a[sel], tms[sel]
    # attitudes the gateway did not send (a gap in sensor time) vs late at the listener
    gaps_ms = np.diff(tms)
    per_s = np.histogram(a, bins=np.arange(w0 + 0.5, w1, 1.0))[0] if w1 - w0 > 1.5 else np.array([a.size])
    src = (summary.get("sources") or [{}])[0]
    core = summary.get("solution", {}).get("counters", {})
    return {
        "flood_hz_per_port": flood_hz, "flood_s": flood_s, "imu_hz": imu_hz,
        "attitude_hz_mean": float(a.size / max(w1 - w0 - 0.5, 1e-9)), "attitude_hz_worst_second": int(per_s.min()),
        "imu_sent": len(frames), "imu_taken": int(src.get("samples", 0)), "imu_lost": len(frames) - int(src.get("samples", 0)),
        "kernel_drops_imu": drops[0], "kernel_drops_gcs": drops[1],
        "restarts": core.get("restarts"), "gap_restarts": core.get("gap_restarts"),
        "gateway_cpu_percent": 100.0 * (cpu1 - cpu0) / (w1 - w0),
        "gcs_link": (summary.get("gcs") or [{}])[0].get("link", {}),
        "phase": summary.get("solution", {}).get("phase"),
        "attitude_sensor_gap_ms_max": float(gaps_ms.max()) if gaps_ms.size else None,
        "attitude_missing_slots": int(np.maximum(np.round(gaps_ms / 20.0) - 1, 0).sum()) if gaps_ms.size else None,
    }
