"""``rocketalign bench-tlog``: what the tlog's durability costs at a kHz IMU rate
(tools/bench/tlog.py)."""

from __future__ import annotations

from .common import POSITIVE


def register(sub):
    p = sub.add_parser("bench-tlog", help="CPU cost of the tlog's flushing at a kHz IMU rate, and of an fsync")
    p.add_argument("--rate", type=POSITIVE, default=1000.0, metavar="HZ")
    p.add_argument("--duration", type=POSITIVE, default=10.0, metavar="S", help="per run (three runs)")
    p.set_defaults(func=cmd_bench_tlog)


def cmd_bench_tlog(args):
    from ..bench.tlog import run_bench

    r = run_bench(args.rate, args.duration)
    print(f"tlog at {r['rate_hz']:.0f} Hz IMU, {r['seconds']:.0f} s per run (CPU share of one core):")
    for row in r["runs"]:
        label = (f"64 KiB buffer, flushed every {row['flush_s'] * 1e3:.0f} ms" if row["buffer_bytes"]
                 else "unbuffered (default)")
        print(f"  {label:36s} {row['cpu_core_percent']:6.3f} %  {row['records']} records, fsync {row['fsync_ms']:.1f} ms")
    return 0
