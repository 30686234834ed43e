"""``rocketalign bench-can``: the CAN side's speed benchmarks (tools/bench/can.py)."""

from __future__ import annotations

from .common import POSITIVE


def register(sub):
    p = sub.add_parser("bench-can", help="CAN benchmarks: decode rate, log replay, 1 kHz on vcan, timed replay")
    p.add_argument("--quick", action="store_true", help="a 120 s run, one repeat (a smoke test, not the figures)")
    p.add_argument("--vcan", metavar="IFACE", help="also run the bus benchmarks on this SocketCAN interface (vcan0)")
    p.add_argument("--bus-only", action="store_true", help="only the bus benchmarks (with --vcan)")
    p.add_argument("--seconds", type=POSITIVE, default=10.0, help="length of the bus benchmarks [s]")
    p.add_argument("--json", metavar="OUT.json", help="write the figures as JSON")
    p.set_defaults(func=_run)


def _run(args):
    from ..bench.can import main

    return main(args)
