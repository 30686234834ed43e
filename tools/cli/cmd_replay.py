"""``rocketalign replay LOG``: align offline from a recorded log (MAVLink tlog, CAN logs), or
put a CAN log back on a bus with its original timing (``--to``)."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

from ...align.aligner import Aligner
from ...config import load_config
from ...gateway.can.formats import CAN_FORMATS
from .cmd_align import align_settings, run_and_report
from .cmd_campaign import add_cluster_args, cmd_replay_many
from .common import FINITE, NON_NEGATIVE, POSITIVE, add_config_arg

TLOG_SUFFIXES = {".tlog"}
CAN_LOG_SUFFIXES = {".log", ".asc", ".blf", ".trc"}


def register(sub):
    p = sub.add_parser("replay", help="align offline from a tlog or CAN log, or replay a CAN log onto a bus")
    p.add_argument("file", metavar="LOG", nargs="?")
    p.add_argument("--to", metavar="can:IFACE:CHANNEL", help="put the CAN log back on this bus instead")
    p.add_argument("--speed", type=NON_NEGATIVE, default=1.0, help="with --to: multiple of real time")
    p.add_argument("--can-format", choices=CAN_FORMATS,
                   help="frame set of a CAN log (default: [can] format of --config, else detected from the log)")
    p.add_argument("--lat", type=FINITE)
    p.add_argument("--lon", type=FINITE)
    p.add_argument("--height", type=FINITE)
    p.add_argument("--lever-arm", metavar="X,Y,Z")
    p.add_argument("--duration", type=POSITIVE, metavar="S")
    p.add_argument("--json", metavar="OUT.json")
    p.add_argument("--no-progress", action="store_true")
    add_config_arg(p)
    # fleet replay: every matching log, one Dask task each, a Parquet row each (tools/campaign)
    p.add_argument("--many", metavar="GLOB", help="replay every log matching GLOB ('**' recurses) on Dask")
    p.add_argument("--out", metavar="DIR", help="with --many: results folder")
    p.add_argument("--baseline", metavar="DIR", help="with --many: compare with an earlier --many results folder")
    add_cluster_args(p, progress_flag=False)
    p.set_defaults(func=cmd_replay)


def log_batches(path: Path, args, cfg):
    """The IMU batches of a log, read with the same settings the gateway uses ([gateway] for
    tlogs: IMU lock-on, MAVLink 1; [can] for CAN logs: format, node, reorder window)."""
    suffix = path.suffix.lower()
    if suffix in TLOG_SUFFIXES:
        from ...gateway.logs.tlog import read_imu_batches

        return read_imu_batches(path, cfg.gateway)
    if suffix in CAN_LOG_SUFFIXES:
        from ...gateway.logs.canlog import read_imu_batches

        fmt = args.can_format or (cfg.can.format if ("can", "format") in cfg.explicit else None)
        return read_imu_batches(path, fmt, cfg.can.node_id, reorder_window_frames=cfg.can.reorder_window_frames)
    raise ValueError(f"{path}: unknown log type {suffix!r}; known: {sorted(TLOG_SUFFIXES | CAN_LOG_SUFFIXES)}")


def align_stream(batches, args) -> Aligner:
    """Push a log's batches through an Aligner configured exactly as ``align`` would configure
    it for the same samples: without ``--duration``, an alignment longer than the log is cut to
    the log's span (to 0.1 s), so a replay ends "aligned" where ``align`` does. Samples are held
    back only until they span the configured alignment (memory bounded by that)."""
    base = align_settings(args)
    if args.duration is not None:
        al = Aligner(base)
        for b in batches:
            al.push(b)
        return al
    held, lo, hi, al = [], math.inf, -math.inf, None
    for b in batches:
        if al is not None:
            al.push(b)
            continue
        held.append(b)
        t = b.t[np.isfinite(b.t)]
        if t.size:
            lo, hi = min(lo, float(t.min())), max(hi, float(t.max()))
        if hi - lo >= base.alignment_duration_s:
            al = Aligner(base)
            for h in held:
                al.push(h)
            held = []
    if al is None:
        span = math.floor((hi - lo) * 10) / 10 if hi > lo else 0.0
        al = Aligner(align_settings(args, n_duration=span) if span > 0 else base)
        for h in held:
            al.push(h)
    return al


def cmd_replay(args):
    if args.many or not args.file:
        return cmd_replay_many(args)
    path = Path(args.file)
    if args.to:
        from ...gateway.logs.canreplay import replay_to_bus

        return replay_to_bus(path, args.to, args.speed)
    cfg = load_config(args.config)
    t0 = time.perf_counter()
    reader = log_batches(path, args, cfg)
    al = align_stream(reader, args)
    print(f"replayed {path} in {time.perf_counter() - t0:.2f} s")
    damage = reader.damage()
    if damage:
        print(f"rocketalign replay: {path}: {damage}", file=sys.stderr)
    return run_and_report(al, args, extra={"log": reader.status()})
