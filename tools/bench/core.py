"""Speed and memory benchmarks of the core (figures go in the notes, not in timed tests).

* offline: the 900 s, 100 Hz paper run in one push (target <= 1.0 s wall, >= 900x real time)
* streaming: the same pushed one sample at a time (target <= 50 µs per sample)
* memory: a 1-hour 200 Hz stream, chunks from the simulator (target <= 400 MB peak RSS)
* gateway pattern: 1 kHz samples pushed 20 at a time, each push followed by solution_now()
  (the gateway's 50 Hz output), per phase: core µs per sample and the median cost of an
  output that only carries the last edge's estimate and of one that processes an edge
  (targets <= 12 µs/sample, <= 0.08 ms and <= 0.8 ms; CPU time of the calling thread, so
  that other load on the machine counts less)
"""

from __future__ import annotations

import resource
import time

import numpy as np

from ...align.aligner import Aligner
from ...sim.imu import SimulatedImu, simulate
from ...sim.scenario import preset
from ..cli.common import align_config_for


def _rss_mb():
    """Peak resident set of this process [MB]: VmHWM (ru_maxrss survives exec on Linux, so a
    child started by a big parent would report the parent's peak)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bench_offline(repeats=5):
    sc = preset("paper")
    run = simulate(sc, 1)
    cfg = align_config_for(sc)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        al = Aligner(cfg)
        al.push(run.t, run.gyro, run.accel)
        al.solution()
        times.append(time.perf_counter() - t0)
    best, med = min(times), float(np.median(times))
    return {"samples": int(run.t.size), "best_s": best, "median_s": med, "realtime_factor_median": sc.duration_s / med}


def bench_streaming(duration_s=300.0):
    sc = preset("paper", duration_s=duration_s)
    run = simulate(sc, 1)
    al = Aligner(align_config_for(preset("paper")))
    n = run.t.size
    t, g, a = run.t, run.gyro, run.accel
    t0 = time.perf_counter()
    for i in range(n):
        al.push(t[i : i + 1], g[i : i + 1], a[i : i + 1])
    dt = time.perf_counter() - t0
    return {"samples": n, "us_per_sample": dt / n * 1e6, "phase_at_end": al.phase,
            "core_share_at_1kHz_percent": dt / n * 1e3 * 100}


def bench_gateway_pattern(duration_s=330.0, aligned_at_s=300.0, rate_hz=1000.0, per_push=20):
    """The gateway's use of the core: ``per_push`` samples pushed, then ``solution_now()``,
    on the paper run at ``rate_hz`` aligned after ``aligned_at_s`` (so that every phase,
    after alignment too, is timed). Per phase (the solution's): µs of core CPU per sample,
    and the median ms of an output with no epoch edge to process and of one with an edge."""
    sc = preset("paper", rate_hz=rate_hz, duration_s=duration_s)
    run = simulate(sc, 1)
    al = Aligner(align_config_for(sc.replace(duration_s=aligned_at_s)))
    t, g, a = run.t, run.gyro, run.accel
    clock = time.thread_time
    rows = {}
    for i in range(0, t.size, per_push):
        j = i + per_push
        epochs = al._counters["epochs"]
        c0 = clock()
        al.push(t[i:j], g[i:j], a[i:j])
        c1 = clock()
        sol = al.solution_now()
        c2 = clock()
        r = rows.setdefault(sol.phase, ([], [], [0.0, 0]))
        (r[1] if al._counters["epochs"] != epochs else r[0]).append(c2 - c1)
        r[2][0] += c2 - c0
        r[2][1] += j - i if j <= t.size else t.size - i
    out = {"rate_hz": rate_hz, "samples_per_push": per_push}
    for phase, (no_edge, edge, (cpu, n)) in rows.items():
        out[phase] = {
            "samples": n,
            "us_per_sample": cpu / n * 1e6,
            "output_no_edge_median_ms": float(np.median(no_edge)) * 1e3 if no_edge else None,
            "output_with_edge_median_ms": float(np.median(edge)) * 1e3 if edge else None,
        }
    return out


def bench_memory(duration_s=3600.0, rate_hz=200.0):
    sc = preset("paper", duration_s=duration_s, rate_hz=rate_hz)
    imu = SimulatedImu(sc, 1)
    al = Aligner(align_config_for(sc).replace(after_alignment="continue"))
    rss0 = _rss_mb()
    t0 = time.perf_counter()
    for chunk in imu.chunks(int(rate_hz * 10)):
        al.push(chunk.t, chunk.gyro, chunk.accel)
    s = al.solution()
    return {"duration_s": duration_s, "rate_hz": rate_hz, "samples": imu.n_total, "wall_s": time.perf_counter() - t0,
            "peak_rss_mb": _rss_mb(), "rss_before_mb": rss0, "phase": s.phase}


def bench_memory_isolated(duration_s=3600.0, rate_hz=200.0):
    """bench_memory in a fresh interpreter, so its peak RSS is its own."""
    import json
    import subprocess
    import sys

    code = (
        "import json; from rocketalign.tools.bench.core import bench_memory; "
        f"print(json.dumps(bench_memory({duration_s!r}, {rate_hz!r})))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=1800)
    base = subprocess.run(
        [sys.executable, "-c", "from rocketalign.tools.bench.core import _rss_mb; print(_rss_mb())"],
        capture_output=True, text=True, check=True, timeout=300,
    )
    res = json.loads(out.stdout.strip().splitlines()[-1])
    res["interpreter_and_imports_rss_mb"] = float(base.stdout.strip())
    return res


def run_all(quick=False):
    return {
        "offline_900s_100Hz": bench_offline(),
        "streaming_one_sample_pushes": bench_streaming(),
        "gateway_pattern_1kHz_20_per_push": bench_gateway_pattern(),
        "memory": bench_memory_isolated(600.0 if quick else 3600.0),
    }
