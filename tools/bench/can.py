"""Speed benchmarks of the CAN side (figures go in the notes, not in timed tests).

Offline (any machine):
* decode: decoding and pairing the frames of the 900 s, 100 Hz paper run, in frames/s
  (target >= 100k frames/s), for our classic and FD frames and for DroneCAN RawIMU;
* replay: ``rocketalign replay`` of that run from a candump log, all its frames, through
  python-can's LogReader, the decoder and the alignment (target <= 5 s).

On a SocketCAN interface (``--vcan vcan0``; the UML lane runs this):
* live: the simulated IMU at 1 kHz on the bus (real time) into the CAN source, in another
  process: samples and frames lost (target: none);
* gateway under canplayer: the gateway process listening while canplayer plays the paper run
  at 10x: the gateway's CPU per frame and share of a CPU, and the kernel's drops (target: none);
* timed replay: a 1 kHz log put back on the bus with MessageSync: lateness p50/p99 (target
  p99 <= 1 ms), with a receiver checking that every frame arrived.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np


def _paper_chunk(duration_s=900.0, rate_hz=100.0):
    from ...sim.imu import SimulatedImu
    from ...sim.scenario import preset

    sc = preset("paper", duration_s=duration_s, rate_hz=rate_hz)
    imu = SimulatedImu(sc, 1)
    return sc, imu.next_chunk(imu.n_total)


def _frames(chunk, fmt):
    from ...gateway.can.formats import FormatEncoder

    dt = float(np.median(np.diff(chunk.t)))
    enc = FormatEncoder(fmt)
    return [(fid, d, enc.extended) for p in enc.encode(chunk.t, chunk.gyro, chunk.accel, dt) for fid, d in p]


def bench_decode(chunk, fmt, repeats=3):
    from ...gateway.can.formats import make_decoder

    frames = _frames(chunk, fmt)
    best = float("inf")
    for _ in range(repeats):
        dec = make_decoder(fmt)
        feed = dec.feed
        t0 = time.perf_counter()
        for fid, d, ext in frames:
            feed(fid, d, ext)
        dec.flush(end_of_stream=True)
        b = dec.take()
        best = min(best, time.perf_counter() - t0)
    return {"format": fmt, "frames": len(frames), "samples": len(b), "best_s": best, "frames_per_s": len(frames) / best,
            "samples_per_s": len(b) / best}


def bench_replay(chunk, sc, workdir, repeats=3):
    from ...align.aligner import Aligner
    from ...gateway.logs.canlog import read_imu_batches, write_sim_candump
    from ..cli.common import align_config_for

    path = Path(workdir) / "paper.log"
    n = write_sim_candump(path, chunk)
    cfg = align_config_for(sc)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        reader = read_imu_batches(path, "dbc", progress=False)
        al = Aligner(cfg)
        for b in reader:
            al.push(b)
        sol = al.solution()
        times.append(time.perf_counter() - t0)
    rep = reader.status()
    return {"frames": n, "bytes": path.stat().st_size, "samples": rep["samples"], "phase": sol.phase,
            "best_s": min(times), "median_s": float(np.median(times)), "log_read_s": rep["read_s"]}


# ----------------------------------------------------------------------------- on a real bus
def _receiver(spec, fmt, stop, out, expect_frames=None):
    """Count what a CAN source receives until ``stop`` is set (runs in a thread)."""
    from ...config import Config
    from ...gateway.imu_source import open_source

    src = open_source(f"{spec}?format={fmt}" if "?" not in spec else spec, Config())
    n = 0
    cpu0 = time.thread_time()  # (this thread's CPU: the source's read and decode alone)
    try:
        while not stop.is_set() or src.decoder.holding():
            for b in src.read(0.05):
                n += len(b)
            if stop.is_set() and not src.decoder.holding():
                for b in src.read(0.2):
                    n += len(b)
                break
        out.update(samples=n, counters=src.counters(), cpu_s=time.thread_time() - cpu0)
    finally:
        src.close()


def bench_live(iface, fmt="dbc-fd", rate_hz=1000.0, seconds=10.0):
    """The simulated IMU (another process) at ``rate_hz`` on ``iface`` into the CAN source."""
    stop = threading.Event()
    out: dict = {}
    rx = threading.Thread(target=_receiver, args=(f"can:socketcan:{iface}", fmt, stop, out), daemon=True)
    rx.start()
    time.sleep(0.5)
    cmd = [sys.executable, "-m", "rocketalign", "sim-imu", "--can", f"socketcan:{iface}", "--can-format", fmt,
           "--scenario", "paper", "--rate", str(rate_hz), "--duration", str(seconds), "--speed", "1"]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds * 3 + 60)
    wall = time.perf_counter() - t0
    time.sleep(0.5)
    stop.set()
    rx.join(timeout=30)
    summary = _summary(p.stdout)
    c = out.get("counters", {})
    sent = summary.get("samples", 0)
    return {"format": fmt, "rate_hz": rate_hz, "seconds": seconds, "wall_s": wall, "samples_sent": sent,
            "samples_received": out.get("samples", 0), "samples_lost": sent - out.get("samples", 0),
            "frames_sent": summary.get("frames_sent", 0), "frames_received": c.get("frames_in", 0),
            "frames_missing": c.get("frames_missing", 0), "kernel_dropped_frames": c.get("kernel_dropped_frames"),
            "source_cpu_us_per_frame": (1e6 * out["cpu_s"] / c["frames_in"]) if c.get("frames_in") and "cpu_s" in out else None,
            "sender_lateness_ms": summary.get("lateness_ms"),
            "sim_rc": p.returncode, "sim_stderr": p.stderr[-400:]}


def bench_timed_replay(iface, workdir, rate_hz=1000.0, seconds=10.0, fmt="dbc-fd"):
    """Replay a log with its timing while candump (can-utils) records the bus in another
    process, so the replay's lateness is its own, not that of a decoder sharing its CPU."""
    import shutil
    import signal

    from ...gateway.logs.canlog import LogMessages, write_sim_candump
    from ...gateway.logs.canreplay import replay_frames

    sc, chunk = _paper_chunk(seconds, rate_hz)
    path = Path(workdir) / f"replay_{int(rate_hz)}hz.log"
    n = write_sim_candump(path, chunk, can_format=fmt, channel=iface)
    rec = Path(workdir) / "replay_recorded.log"
    dump = None
    if shutil.which("candump"):
        dump = subprocess.Popen(["candump", "-L", "-r", "8388608", iface], stdout=open(rec, "w"), stderr=subprocess.DEVNULL)
        time.sleep(0.3)
    res = replay_frames(path, f"can:socketcan:{iface}", 1.0)
    received = None
    if dump is not None:
        time.sleep(0.3)
        dump.send_signal(signal.SIGINT)
        try:
            dump.wait(5)
        except subprocess.TimeoutExpired:
            dump.kill()
            dump.wait(5)
        received = sum(1 for _ in LogMessages(rec))
    return {"format": fmt, "rate_hz": rate_hz, "frames_in_log": n, "sent": res["sent"], "send_errors": res["send_errors"],
            "lateness_ms": res["lateness_ms"], "duration_s": res["duration_s"], "frames_received": received}


def bench_gateway_canplayer(iface, workdir, speed=10.0, duration_s=120.0, fmt="dbc-fd"):
    """The gateway process listening on ``iface`` while canplayer (can-utils, another process)
    plays the paper run ``speed`` times faster than real time: the gateway's CPU per frame and
    share of a CPU, and what reached the core (the kernel's drops, gaps, restarts). Where the
    gateway's share nears 100 % it falls behind, its receive buffer fills and the kernel drops
    frames (the lane's 10x canplayer runs did: 88 % of the guest's one CPU)."""
    import shutil

    from ...gateway.logs.canlog import write_sim_candump
    from ...sim.imu import simulate
    from ...sim.scenario import preset
    from ..harness import GatewayProcess
    from .mavlink import cpu_seconds

    if shutil.which("canplayer") is None:
        return {"skipped": "canplayer (can-utils) is not installed"}
    log = Path(workdir) / "gateway_canplayer.log"
    frames = write_sim_candump(log, simulate(preset("paper", duration_s=duration_s), 1), can_format=fmt, channel=iface,
                               speed=speed)
    with GatewayProcess(["--imu", f"can:socketcan:{iface}?format={fmt}", "--quiet"], timeout_s=180.0) as gw:
        cpu0, w0 = cpu_seconds(gw.pid), time.monotonic()
        p = subprocess.run(["canplayer", "-I", str(log)], capture_output=True, text=True,
                           timeout=duration_s / speed + 120)
        time.sleep(1.0)  # (what is still queued gets read)
        cpu1, w1 = cpu_seconds(gw.pid), time.monotonic()
        gw.stop()
        summary = gw.summary()
    src = (summary.get("sources") or [{}])[0]
    core = summary.get("solution", {}).get("counters", {})
    cpu = cpu1 - cpu0
    return {"format": fmt, "speed": speed, "frames": frames, "canplayer_rc": p.returncode, "wall_s": w1 - w0,
            "gateway_cpu_s": cpu, "gateway_cpu_share": cpu / max(w1 - w0, 1e-9),
            "gateway_cpu_us_per_frame": 1e6 * cpu / max(src.get("frames_in", 0), 1),
            "frames_in": src.get("frames_in"), "kernel_dropped_frames": src.get("kernel_dropped_frames"),
            "samples_missing": src.get("samples_missing"), "gap_restarts": core.get("gap_restarts"),
            "phase": summary.get("solution", {}).get("phase")}


def _summary(stdout: str) -> dict:
    for line in reversed(stdout.splitlines()):
        if line.startswith("sim-imu: "):
            return json.loads(line[len("sim-imu: "):])
    return {}


def socketcan_available(iface: str) -> bool:
    import socket

    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (OSError, AttributeError):
        return False
    try:
        s.bind((iface,))
        return True
    except OSError:
        return False
    finally:
        s.close()


def run(quick=False, vcan=None, seconds=10.0, json_path=None, offline=True, echo=print) -> dict:
    from ...gateway.can.formats import CAN_FORMATS

    results: dict = {"machine": {"cpus": os.cpu_count()}}
    with tempfile.TemporaryDirectory() as tmp:
        if offline:
            sc, chunk = _paper_chunk(120.0 if quick else 900.0)
            for fmt in CAN_FORMATS:
                r = results.setdefault("decode", {})[fmt] = bench_decode(chunk, fmt, repeats=1 if quick else 3)
                echo(f"decode+pair {fmt:8s}: {r['frames']:7d} frames in {r['best_s']:.3f} s = "
                     f"{r['frames_per_s'] / 1e3:7.1f}k frames/s ({r['samples_per_s'] / 1e3:.1f}k samples/s)   "
                     "target >= 100k frames/s")
            r = results["replay"] = bench_replay(chunk, sc, tmp, repeats=1 if quick else 3)
            echo(f"offline replay of the {sc.duration_s:.0f} s paper run from candump ({r['frames']} frames, "
                 f"{r['bytes'] / 1e6:.1f} MB) incl. alignment: best {r['best_s']:.2f} s, median {r['median_s']:.2f} s   "
                 "target <= 5 s (900 s run)")
        if vcan:
            if not socketcan_available(vcan):
                echo(f"no SocketCAN interface {vcan}: bus benchmarks skipped")
                results["vcan"] = {"skipped": f"no SocketCAN interface {vcan}"}
            else:
                for fmt in ("dbc-fd", "dbc"):
                    r = results.setdefault("live", {})[fmt] = bench_live(vcan, fmt, 1000.0, seconds)
                    lat = r["sender_lateness_ms"] or {}
                    echo(f"live 1 kHz {fmt:7s} on {vcan}: {r['samples_sent']} samples / {r['frames_sent']} frames sent, "
                         f"{r['samples_received']} samples received, lost {r['samples_lost']} samples / "
                         f"{r['frames_missing']} frames ({r['kernel_dropped_frames']} dropped by the kernel); source "
                         f"{r['source_cpu_us_per_frame'] or float('nan'):.0f} us CPU per frame; sender late p50 "
                         f"{lat.get('p50', float('nan')):.3f} ms p99 {lat.get('p99', float('nan')):.3f} ms   target: none lost")
                r = results["gateway_canplayer"] = bench_gateway_canplayer(vcan, tmp)
                if "skipped" in r:
                    echo(f"gateway under canplayer on {vcan}: skipped: {r['skipped']}")
                else:
                    echo(f"gateway under canplayer on {vcan} ({r['format']}, the paper run's first 120 s at "
                         f"{r['speed']:g}x, {r['frames']} frames): gateway {r['gateway_cpu_us_per_frame']:.0f} us CPU per "
                         f"frame, {100 * r['gateway_cpu_share']:.0f} % of a CPU; {r['frames_in']} frames in, "
                         f"{r['kernel_dropped_frames']} dropped by the kernel, {r['gap_restarts']} gap restarts, "
                         f"phase {r['phase']}   target: none dropped")
                r = results["timed_replay"] = bench_timed_replay(vcan, tmp, 1000.0, seconds)
                lat = r["lateness_ms"]
                echo(f"timed replay 1 kHz on {vcan}: {r['sent']} frames in {r['duration_s']:.2f} s, lateness p50 "
                     f"{lat['p50']:.3f} ms p99 {lat['p99']:.3f} ms max {lat['max']:.3f} ms, candump recorded "
                     f"{r['frames_received']} frames   target p99 <= 1 ms")
    if json_path:
        Path(json_path).write_text(json.dumps(results, indent=2, default=float) + "\n")
    return results


def main(args) -> int:
    run(quick=args.quick, vcan=args.vcan, seconds=args.seconds, json_path=args.json, offline=not args.bus_only)
    return 0
