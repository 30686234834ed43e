"""``rocketalign bench-mavlink``: the gateway's loss, latency and CPU at 1-2 kHz, MAVProxy beside
it, and the decoder fuzz (tools/bench/mavlink.py, tools/bench/fuzz.py)."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def register(sub):
    b = sub.add_parser("bench-mavlink", help="benchmark the gateway: loss, latency, CPU at 1-2 kHz; MAVProxy; decoder fuzz")
    from ..bench.mavlink import add_arguments

    add_arguments(b)
    b.set_defaults(func=cmd_bench_mavlink)


def cmd_bench_mavlink(args):
    from ..bench.mavlink import run_bench

    if args.skeleton and not args.profile_loop:  # (else it would silently run the whole benchmark)
        print("rocketalign bench-mavlink: error: --skeleton goes with --profile-loop", file=sys.stderr)
        return 2
    result = run_bench(args)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2, default=float) + "\n")
    return 0 if result.get("ok", True) else 1
