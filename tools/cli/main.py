"""``rocketalign``: the command line. Each command lives in its own ``cmd_<command>.py`` module
that registers itself here, so a new command is a new file plus one line below."""

from __future__ import annotations

import argparse
import faulthandler
import importlib
import os
import signal
import sys
from typing import Optional

# The core multiplies 3x3 and 10x10 matrices: a multi-threaded BLAS only adds thread hand-offs,
# and on a busy machine they made a 0.3 s run take 5 s. Set before numpy is first imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

# command -> the module that registers it. Only the chosen command's module is imported: the
# others pull in the simulator, scipy.signal, matplotlib, dask... (`rocketalign logdump --help`
# took 1.3 s with all of them, 0.06 s without; ~10x that on the User-Mode Linux lane's one CPU).
COMMANDS = {
    "sim": "cmd_sim", "align": "cmd_align", "paper": "cmd_paper", "experiment": "cmd_experiment",
    "observability": "cmd_observability", "bench": "cmd_bench", "demo": "cmd_demo",
    "sim-imu": "cmd_sim_imu", "replay": "cmd_replay", "gateway": "cmd_gateway",
    "bench-mavlink": "cmd_bench_mavlink", "bench-can": "cmd_bench_can", "logdump": "cmd_logdump",
    "monitor": "cmd_monitor", "plot": "cmd_monitor", "dialect": "cmd_dialect",
    "campaign": "cmd_campaign", "campaign-summary": "cmd_campaign", "bench-campaign": "cmd_campaign",
    "robustness": "cmd_robustness", "bench-tlog": "cmd_bench_tlog",
}


def _chosen_command(argv) -> Optional[str]:
    """The command named on the command line, if it is one of COMMANDS (the first word that is
    not an option: the top-level parser has no options that take a value)."""
    for word in argv:
        if not word.startswith("-"):
            return word if word in COMMANDS else None
    return None


def build_parser(command: Optional[str] = None) -> argparse.ArgumentParser:
    """The parser with every command (for help and errors), or with ``command``'s module only."""
    from rocketalign import __version__

    p = argparse.ArgumentParser(
        prog="rocketalign",
        description="Swaying-base initial alignment of a rocket's strapdown IMU (Zhu & Cheng 2013).",
    )
    p.add_argument("--version", action="version", version=f"rocketalign {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    modules = [COMMANDS[command]] if command else list(dict.fromkeys(COMMANDS.values()))
    for name in modules:
        importlib.import_module(f"rocketalign.tools.cli.{name}").register(sub)
    return p


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_chosen_command(argv))
    args = parser.parse_args(argv)
    # `kill -USR1 PID` prints every thread's stack to stderr and the process goes on: what a
    # hung gateway on a pad console (or a CI lane) is doing, without stopping it
    if hasattr(signal, "SIGUSR1") and sys.__stderr__ is not None:
        try:
            faulthandler.register(signal.SIGUSR1, file=sys.__stderr__, all_threads=True)
        except (OSError, ValueError):  # a stderr without a file descriptor: no dumps, nothing else lost
            pass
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
