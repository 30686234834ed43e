"""``rocketalign bench``: speed and memory of the core."""

from __future__ import annotations

import json

from .common import write_json


def register(sub):
    p = sub.add_parser("bench", help="speed and memory of the core: offline run, 1-sample streaming, the gateway pattern, 1 h at 200 Hz")
    p.add_argument("--json", metavar="OUT.json")
    p.add_argument("--quick", action="store_true", help="shorter memory run (10 min instead of 1 h)")
    p.set_defaults(func=cmd_bench)


def cmd_bench(args):
    from ..bench import core as bench

    res = bench.run_all(quick=args.quick)
    print(json.dumps(res, indent=2))
    write_json(res, args.json)
    return 0
