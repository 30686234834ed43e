"""``rocketalign replay LOG``: align offline from a recorded log (MAVLink tlog, CAN logs), or
put a CAN log back on a bus with its original timing (``--to``)."""

from __future__ import annotations

import time
from pathlib import Path

from ...align.aligner import Aligner
from ...config import load_config
from ...gateway.can.formats import CAN_FORMATS
from .cmd_align import align_settings, run_and_report
from .cmd_campaign import add_cluster_args, cmd_replay_many
from .common import add_config_arg

TLOG_SUFFIXES = {".tlog"}
CAN_LOG_SUFFIXES = {".log", ".asc", ".blf", ".trc"}


def register(sub):
    p = sub.add_parser("replay", help="align offline from a tlog or CAN log, or replay a CAN log onto a bus")
    p.add_argument("file", metavar="LOG", nargs="?")
    p.add_argument("--to", metavar="can:IFACE:CHANNEL", help="put the CAN log back on this bus instead")
    p.add_argument("--speed", type=float, default=1.0, help="with --to: multiple of real time")
    p.add_argument("--can-format", choices=CAN_FORMATS, default="dbc")
    p.add_argument("--lat", type=float)
    p.add_argument("--lon", type=float)
    p.add_argument("--height", type=float)
    p.add_argument("--lever-arm", metavar="X,Y,Z")
    p.add_argument("--duration", type=float, metavar="S")
    p.add_argument("--json", metavar="OUT.json")
    p.add_argument("--no-progress", action="store_true")
    add_config_arg(p)
    # fleet replay: every matching log, one Dask task each, a Parquet row each (tools/campaign)
    p.add_argument("--many", metavar="GLOB", help="replay every log matching GLOB ('**' recurses) on Dask")
    p.add_argument("--out", metavar="DIR", help="with --many: results folder")
    p.add_argument("--baseline", metavar="DIR", help="with --many: compare with an earlier --many results folder")
    add_cluster_args(p, progress_flag=False)
    p.set_defaults(func=cmd_replay)


def log_batches(path: Path, args):
    suffix = path.suffix.lower()
    if suffix in TLOG_SUFFIXES:
        from ...gateway.logs.tlog import read_imu_batches

        # the gateway's own settings (IMU lock-on, MAVLink 1 policy) apply to its logs too
        return read_imu_batches(path, load_config(args.config).gateway)
    if suffix in CAN_LOG_SUFFIXES:
        from ...gateway.logs.canlog import read_imu_batches

        return read_imu_batches(path, args.can_format)
    raise ValueError(f"{path}: unknown log type {suffix!r}; known: {sorted(TLOG_SUFFIXES | CAN_LOG_SUFFIXES)}")


def cmd_replay(args):
    if args.many or not args.file:
        return cmd_replay_many(args)
    path = Path(args.file)
    if args.to:
        from ...gateway.logs.canlog import replay_to_bus

        return replay_to_bus(path, args.to, args.speed)
    al = Aligner(align_settings(args))
    t0 = time.perf_counter()
    reader = log_batches(path, args)
    for batch in reader:
        al.push(batch)
    print(f"replayed {path} in {time.perf_counter() - t0:.2f} s")
    extra = getattr(reader, "status", None)
    return run_and_report(al, args, extra={"log": extra() if callable(extra) else extra} if extra else None)
