"""``rocketalign bench-campaign``: the figures behind the campaign engine's targets.

* cost: where one 900 s paper run's time goes (simulation, filter set-up, alignment, the
  row's extras), in this process;
* scaling: the same runs on an embedded cluster of 1 and of 2 workers (throughput ratio), and
  the engine's overhead = 1 - (time inside runs) / (workers x wall time);
* throughput: N paper runs (default 1000) on the embedded cluster, wall time;
* memory: a campaign of many short runs (default 100 000 of 10 s) run by the real command in
  a child process; the driver's peak RSS is sampled every 0.2 s.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _paper_toml(seeds: int, duration: float = 900.0, extra_align: str = "") -> str:
    return (f"name = \"bench\"\nseeds = {seeds}\n[scenario]\nduration_s = {duration}\n"
            f"[align]\nalignment_duration_s = {duration}\n{extra_align}")


def cost(n: int = 3) -> dict:
    """Median seconds of each part of a paper run (900 s at 100 Hz)."""
    from ...align.aligner import Aligner
    from ...align.fir import design_kaiser_lowpass
    from ...sim.imu import SimulatedImu
    from ...sim.motion import kinematics
    from ...sim.scenario import preset
    from ..cli.common import align_config_for
    from .runs import simulate_and_align

    sc = preset("paper")
    cfg = align_config_for(sc)
    parts = {k: [] for k in ("simulate", "simulate_kinematics", "aligner_setup", "fir_design", "align_push",
                             "row_total")}
    for seed in range(1, n + 1):
        t0 = time.perf_counter()
        imu = SimulatedImu(sc, seed)
        data = imu.next_chunk(imu.n_total)
        t1 = time.perf_counter()
        al = Aligner(cfg)
        t2 = time.perf_counter()
        al.push(data.t, data.gyro, data.accel)
        al.solution()
        t3 = time.perf_counter()
        kinematics(data.t, sc, imu.phases)
        t4 = time.perf_counter()
        design_kaiser_lowpass.cache_clear()  # the design itself (a run gets it from the cache)
        design_kaiser_lowpass(cfg.epoch_hz, cfg.fir_pass_hz, cfg.fir_stop_hz, cfg.fir_atten_db)
        t5 = time.perf_counter()
        simulate_and_align(sc, cfg, seed)
        t6 = time.perf_counter()
        parts["simulate"].append(t1 - t0)
        parts["aligner_setup"].append(t2 - t1)
        parts["align_push"].append(t3 - t2)
        parts["simulate_kinematics"].append(t4 - t3)
        parts["fir_design"].append(t5 - t4)
        parts["row_total"].append(t6 - t5)
    out = {k: float(np.median(v)) for k, v in parts.items()}
    # the row also recomputes the paper's drift-compensated i_b0 solution (its FIR design comes from the cache)
    out["row_extras"] = out["row_total"] - out["simulate"] - out["aligner_setup"] - out["align_push"]
    return out


def _campaign(path, out, workers):
    from . import jobs

    t0 = time.perf_counter()
    st = jobs.run_campaign(path, out, workers=workers, progress=False, summary=False, log=lambda *a: None)
    st["total_s"] = time.perf_counter() - t0  # cluster start and stop included
    st["overhead"] = 1.0 - st["busy_s"] / (st["workers"] * st["elapsed_s"])
    return st


def scaling(work: Path, runs: int) -> dict:
    f = work / "scaling.toml"
    f.write_text(_paper_toml(runs))
    res = {}
    for w in (1, 2):
        st = _campaign(f, work / f"scaling-w{w}", w)
        res[f"workers_{w}"] = {"runs": st["rows"], "elapsed_s": st["elapsed_s"], "total_s": st["total_s"],
                               "runs_per_s": st["rows"] / st["elapsed_s"], "cpu_s_per_run": st["busy_s"] / st["rows"],
                               "engine_overhead": st["overhead"], "tasks": st["tasks"]}
    res["speedup_2_over_1"] = res["workers_2"]["runs_per_s"] / res["workers_1"]["runs_per_s"]
    return res


def throughput(work: Path, runs: int) -> dict:
    f = work / "throughput.toml"
    f.write_text(_paper_toml(runs))
    st = _campaign(f, work / "throughput", None)
    return {"runs": st["rows"], "failed": st["failed"], "workers": st["workers"], "elapsed_s": st["elapsed_s"],
            "total_s": st["total_s"], "runs_per_s": st["rows"] / st["elapsed_s"],
            "cpu_s_per_run": st["busy_s"] / st["rows"], "engine_overhead": st["overhead"], "tasks": st["tasks"],
            "runs_per_task_max": st["runs_per_task_max"], "target_s_for_1000": 600.0,
            "projected_s_for_1000": 1000.0 * st["total_s"] / st["rows"]}


def memory(work: Path, runs: int, duration: float) -> dict:
    """Driver peak RSS of ``rocketalign campaign`` on many short runs (a child process)."""
    import psutil

    f = work / "memory.toml"
    # what is measured is the driver, which does not depend on the runs' cost; the FIR prefilter
    # stays off as when the README's figure was taken (with the design cached it adds ~2 ms to
    # a 10 s run, before the cache it was 5x the run's work)
    f.write_text(_paper_toml(runs, duration, 'fir_frame = "off"\n'))
    exe = Path(sys.executable).parent / "rocketalign"
    cmd = [str(exe), "campaign", str(f), "--out", str(work / "memory"), "--no-progress"]
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    proc = psutil.Process(p.pid)
    peak, samples, cpu = 0, [], 0.0
    while p.poll() is None:
        try:
            rss = proc.memory_info().rss
            ct = proc.cpu_times()
            cpu = ct.user + ct.system
        except psutil.NoSuchProcess:
            break
        peak = max(peak, rss)
        samples.append((time.perf_counter() - t0, rss))
        time.sleep(0.2)
    text = p.communicate()[0]
    elapsed = time.perf_counter() - t0
    if p.returncode not in (0, 1):
        raise RuntimeError(f"memory campaign failed ({p.returncode}): {text[-2000:]}")
    mid = [r for t, r in samples if elapsed * 0.25 < t < elapsed * 0.75]
    return {"runs": runs, "scenario_s": duration, "driver_peak_rss_mb": peak / 2**20,
            "driver_rss_mid_mb": (float(np.median(mid)) / 2**20) if mid else None,
            "elapsed_s": elapsed, "driver_cpu_s": cpu, "driver_rows_per_cpu_s": runs / max(cpu, 1e-9),
            "limit_mb": 300.0, "last_lines": text.strip().splitlines()[-3:]}


def run(args) -> dict:
    skip = {s.strip() for s in (args.skip or "").split(",") if s.strip()}
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="rocketalign-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    res = {"cpu_count": os.cpu_count(), "load_avg_start": os.getloadavg()}
    try:
        for name, fn in (("cost", lambda: cost()), ("scaling", lambda: scaling(work, args.scaling_runs)),
                         ("throughput", lambda: throughput(work, args.runs)),
                         ("memory", lambda: memory(work, args.memory_runs, args.memory_duration))):
            if name in skip:
                continue
            print(f"bench-campaign: {name} ...", file=sys.stderr, flush=True)
            res[name] = fn()
            print(_lines(name, res[name]), flush=True)
    finally:
        if not args.work:
            shutil.rmtree(work, ignore_errors=True)
    res["load_avg_end"] = os.getloadavg()
    return res


def _lines(name, r) -> str:
    if name == "cost":
        return ("run cost (900 s paper run, median of 3): simulate {simulate:.3f} s (kinematics {simulate_kinematics:.3f}), "
                "aligner set-up {aligner_setup:.3f} s (one FIR design, uncached {fir_design:.3f} s), alignment {align_push:.3f} s, "
                "row extras {row_extras:.3f} s; whole row {row_total:.3f} s").format(**r)
    if name == "scaling":
        a, b = r["workers_1"], r["workers_2"]
        return (f"scaling: 1 worker {a['runs_per_s']:.2f} runs/s, 2 workers {b['runs_per_s']:.2f} runs/s -> "
                f"{r['speedup_2_over_1']:.2f}x; engine overhead {100 * a['engine_overhead']:.1f} % / "
                f"{100 * b['engine_overhead']:.1f} %")
    if name == "throughput":
        return (f"throughput: {r['runs']} paper runs in {r['elapsed_s']:.1f} s ({r['total_s']:.1f} s with cluster start "
                f"and stop) on {r['workers']} workers = {r['runs_per_s']:.2f} runs/s; {r['cpu_s_per_run']:.3f} s per run; "
                f"engine overhead {100 * r['engine_overhead']:.1f} %; {r['tasks']} tasks")
    if name == "memory":
        return (f"memory: {r['runs']} runs of {r['scenario_s']:g} s in {r['elapsed_s']:.0f} s; driver peak RSS "
                f"{r['driver_peak_rss_mb']:.0f} MB (limit {r['limit_mb']:.0f}); driver CPU {r['driver_cpu_s']:.0f} s "
                f"({r['driver_rows_per_cpu_s']:.0f} rows per driver CPU second, scheduler included)")
    return str(r)
