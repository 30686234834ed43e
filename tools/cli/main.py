"""``rocketalign``: the command line. Each command lives in its own ``cmd_<command>.py`` module
that registers itself here, so a new command is a new file plus one line below."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# The core multiplies 3x3 and 10x10 matrices: a multi-threaded BLAS only adds thread hand-offs,
# and on a busy machine they made a 0.3 s run take 5 s. Set before numpy is first imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

COMMAND_MODULES = [
    "rocketalign.tools.cli.cmd_sim",
    "rocketalign.tools.cli.cmd_align",
    "rocketalign.tools.cli.cmd_paper",
    "rocketalign.tools.cli.cmd_experiment",
    "rocketalign.tools.cli.cmd_observability",
    "rocketalign.tools.cli.cmd_bench",
    "rocketalign.tools.cli.cmd_demo",
    "rocketalign.tools.cli.cmd_sim_imu",
    "rocketalign.tools.cli.cmd_replay",
    "rocketalign.tools.cli.cmd_gateway",
    "rocketalign.tools.cli.cmd_bench_mavlink",
    "rocketalign.tools.cli.cmd_bench_can",
    "rocketalign.tools.cli.cmd_logdump",
    "rocketalign.tools.cli.cmd_monitor",
    "rocketalign.tools.cli.cmd_dialect",
    "rocketalign.tools.cli.cmd_campaign",
    "rocketalign.tools.cli.cmd_robustness",
    "rocketalign.tools.cli.cmd_bench_tlog",
]


def build_parser() -> argparse.ArgumentParser:
    from rocketalign import __version__

    p = argparse.ArgumentParser(
        prog="rocketalign",
        description="Swaying-base initial alignment of a rocket's strapdown IMU (Zhu & Cheng 2013).",
    )
    p.add_argument("--version", action="version", version=f"rocketalign {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except (ValueError, OSError) as e:
        print(f"rocketalign {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
