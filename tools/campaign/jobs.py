"""The two jobs on the engine: a campaign of simulated runs and a fleet replay of recorded
logs. Each plans its runs lazily (skipping those whose row DIR already holds), runs them on
Dask, then writes the summary and plots."""

from __future__ import annotations

import glob
import os
import time
from pathlib import Path

import numpy as np
import pyarrow as pa

from . import engine, results, runs
from .spec import Campaign, short_hash

SIM_COLUMNS_HEAD = ["run_id", "run_index", "point", "sample", "seed"]
SIM_COLUMNS_TAIL = ["phase", "error", *runs.SIM_FLOAT_COLUMNS, *runs.SIM_INT_COLUMNS, "worker", "code_version"]
LOG_COLUMNS = ["run_id", "run_index", "log", "format", "log_sha256", "phase", "error", *runs.LOG_FLOAT_COLUMNS,
               *runs.LOG_INT_COLUMNS, "log_report", "worker", "code_version"]


def campaign_schema(c: Campaign) -> pa.Schema:
    fields = [("run_id", pa.string())] + [(k, pa.int64()) for k in SIM_COLUMNS_HEAD[1:]]
    fields += [(k, results.arrow_type(c.param_example(k))) for k in c.param_keys]
    fields += [("phase", pa.string()), ("error", pa.string())]
    fields += [(k, pa.float64()) for k in runs.SIM_FLOAT_COLUMNS] + [(k, pa.int64()) for k in runs.SIM_INT_COLUMNS]
    fields += [("worker", pa.string()), ("code_version", pa.string())]
    return pa.schema(fields)


def log_schema() -> pa.Schema:
    strings = {"run_id", "log", "format", "log_sha256", "phase", "error", "log_report", "worker", "code_version"}
    ints = {"run_index", *runs.LOG_INT_COLUMNS}
    return pa.schema([(k, pa.string() if k in strings else pa.int64() if k in ints else pa.float64())
                      for k in LOG_COLUMNS])


def _prepare_dir(out: Path, manifest: dict, resume: bool, same_keys) -> np.ndarray:
    """Check DIR against the manifest (a resume must be the same job with the same code);
    returns the keys of the rows already there."""
    old = results.read_manifest(out)
    have = results.part_files(out)
    if (old or have) and not resume:
        raise ValueError(f"{out} already holds results; pass --resume to continue them, or choose another --out")
    if old:
        for k in same_keys:
            if old.get(k) != manifest.get(k):
                raise ValueError(f"{out} holds a different job ({k} differs: {old.get(k)!r} there, "
                                 f"{manifest.get(k)!r} now); resume needs the same inputs and code, "
                                 "or choose another --out")
        manifest["sessions"] = old.get("sessions", [])
    elif have:
        raise ValueError(f"{out} has results but no {results.MANIFEST}: not a rocketalign results folder")
    out.mkdir(parents=True, exist_ok=True)
    results.clean_temporaries(out)
    manifest.setdefault("sessions", []).append({"started": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
    results.write_manifest(out, manifest)
    return results.existing_run_keys(out)


def run_campaign(path, out, workers=None, scheduler=None, resume=False, batch_size=None, progress=True,
                 log=print, summary=True) -> dict:
    c = path if isinstance(path, Campaign) else Campaign.load(path)
    out = Path(out)
    code = runs.code_version()
    base = c.base_hash()
    manifest = {"kind": "campaign", "campaign": c.to_dict(), "campaign_hash": short_hash([c.to_dict(), c.param_keys]),
                "code_version": code, "param_keys": c.param_keys, "sweep_keys": list(c.sweep),
                "draw_keys": [d.key for d in c.draws], "n_runs": c.n_runs}
    have = _prepare_dir(out, manifest, resume, ("kind", "campaign_hash", "code_version"))

    def todo():
        for i in range(c.n_runs):
            r = c.run(i)
            r["run_id"] = c.run_id(r, base, code)
            if not results.contains(have, results.run_id_key(r["run_id"])):
                yield r

    n_todo = c.n_runs if have.size == 0 else sum(1 for _ in todo())
    log(f"campaign {c.name}: {c.n_runs} runs ({c.n_points} points x {c.samples} samples x {len(c.seeds)} seeds), "
        f"{c.n_runs - n_todo} already in {out}, {n_todo} to run")
    schema = campaign_schema(c)
    writer = results.ResultsWriter(out, schema)

    def failure_row(item, reason):
        return {"run_id": item["run_id"], "run_index": item["run_index"], "point": item["point"],
                "sample": item["sample"], "seed": item["seed"], **item["params"], **runs.failed_sim_columns(reason),
                "worker": "", "code_version": code}

    stats = {"n_runs": c.n_runs, "skipped": c.n_runs - n_todo}
    if n_todo:
        with engine.dask_client(workers, scheduler) as client:
            threads = engine.n_threads(client)
            per_task = f"{batch_size} runs" if batch_size else "about 2 s of runs (measured as they finish)"
            log(f"dask: {threads} worker threads, {per_task} per task; dashboard {engine.dashboard_link(client)}")
            try:
                engine.execute(client, runs.run_sim_batch, {"campaign": c.to_dict(), "code_version": code}, todo(),
                               n_todo, c.n_runs, writer, failure_row, batch_size=batch_size, progress=progress,
                               desc=c.name, stats=stats)
            finally:
                _end_session(out, stats)
            stats.update(workers=threads)
    _release_memory()
    log(_done_line(stats, out))
    if summary:
        from . import summary as summ

        stats["summary"] = summ.write_campaign_summary(out, log=log)
        stats["failed_rows"] = stats["summary"]["failed"]
    return stats


def _release_memory():
    """Give the memory the closed cluster's scheduler used back to the system before the
    summary reads the results (glibc keeps freed small blocks otherwise)."""
    import ctypes
    import gc

    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def _end_session(out, stats):
    m = results.read_manifest(out) or {}
    if m.get("sessions"):
        m["sessions"][-1].update(ended=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                                 **{k: v for k, v in stats.items() if isinstance(v, (int, float))})
        results.write_manifest(out, m)


def _done_line(stats, out):
    if "rows" not in stats:
        return f"nothing to run: every run already has its row in {out}"
    el = stats.get("elapsed_s", float("nan"))
    lost = f", {stats['lost']} lost with the cluster (run again with --resume)" if stats.get("lost") else ""
    return (f"{stats['rows']} runs in {el:.1f} s ({stats['rows'] / max(el, 1e-9):.2f} runs/s), "
            f"{stats['failed']} failed, {stats.get('duplicates', 0)} duplicate results dropped{lost}; results in {out}")


# ------------------------------------------------------------------ fleet replay
def find_logs(pattern: str) -> list:
    """Files matching a glob (``**`` recurses), sorted, with their format from the suffix."""
    from ..cli.cmd_replay import CAN_LOG_SUFFIXES, TLOG_SUFFIXES

    paths = sorted({os.path.abspath(p) for p in glob.glob(os.path.expanduser(pattern), recursive=True)
                    if os.path.isfile(p)})
    out = []
    for p in paths:
        suf = Path(p).suffix.lower()
        fmt = "tlog" if suf in TLOG_SUFFIXES else "can" if suf in CAN_LOG_SUFFIXES else suf.lstrip(".") or "unknown"
        out.append((p, fmt))
    return out


def replay_settings(args) -> dict:
    """What the alignment of every log depends on besides the log itself (part of run_id)."""
    from ...config import load_config
    from ..cli.cmd_align import align_settings

    d = {"align": align_settings(args).to_dict(), "can_format": args.can_format}
    if getattr(args, "config", None):
        cfg = load_config(args.config).to_dict()
        d["gateway"], d["can"] = cfg["gateway"], cfg["can"]  # tlogs read with [gateway], CAN logs with [can]
    return d


def replay_many(args, log=print) -> dict:
    out = Path(args.out)
    code = runs.code_version()
    logs = find_logs(args.many)
    if not logs:
        raise ValueError(f"no files match {args.many!r}")
    settings = replay_settings(args)
    manifest = {"kind": "replay", "pattern": args.many, "settings": settings,
                "settings_hash": short_hash(settings), "code_version": code}
    have = _prepare_dir(out, manifest, args.resume, ("kind", "settings_hash", "code_version"))
    items = []
    for i, (p, fmt) in enumerate(logs):
        st = os.stat(p)
        rid = short_hash([manifest["settings_hash"], code, p, st.st_size, st.st_mtime_ns])
        if not results.contains(have, results.run_id_key(rid)):
            items.append({"run_id": rid, "run_index": i, "log": p, "format": fmt, "size_bytes": st.st_size})
    log(f"replay: {len(logs)} logs match {args.many!r}, {len(logs) - len(items)} already in {out}, {len(items)} to run")
    writer = results.ResultsWriter(out, log_schema())

    def failure_row(item, reason):
        return {**item, "log_sha256": "", **runs.failed_log_columns(reason), "worker": "", "code_version": code}

    stats = {"n_runs": len(logs), "skipped": len(logs) - len(items)}
    if items:
        static_args = _picklable_args(args)
        with engine.dask_client(args.workers, args.scheduler) as client:
            threads = engine.n_threads(client)
            log(f"dask: {threads} worker threads, one task per log; dashboard {engine.dashboard_link(client)}")
            try:
                engine.execute(client, runs.run_log_batch, {"args": static_args, "code_version": code}, items,
                               len(items), len(logs), writer, failure_row, batch_size=args.batch or 1,
                               progress=not args.no_progress, desc="replay", stats=stats)
            finally:
                _end_session(out, stats)
            stats["workers"] = threads
    log(_done_line(stats, out))
    from . import summary as summ

    stats["summary"] = summ.write_replay_summary(out, baseline=getattr(args, "baseline", None), log=log)
    stats["failed_rows"] = stats["summary"]["failed"]
    return stats


def _picklable_args(args):
    """The replay options a worker needs (not the command's function objects)."""
    import argparse

    keep = {k: v for k, v in vars(args).items() if not callable(v)}
    keep["no_progress"] = True
    return argparse.Namespace(**keep)

