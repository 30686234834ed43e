"""Command-line options shared by several commands (scenario, alignment settings, output)."""

from __future__ import annotations

import json
import sys

from ..config import load_config
from ..durable import atomic_write, json_safe
from ..sim.scenario import PRESETS, preset


def add_config_arg(p):
    p.add_argument("--config", metavar="FILE.toml", help="configuration file ([align], [scenario], [gateway], [can])")


def add_scenario_args(p):
    p.add_argument("--scenario", default="paper", choices=sorted(PRESETS), help="scenario preset (default: paper)")
    p.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    p.add_argument("--yaw", type=float, metavar="DEG", help="nominal yaw, counter-clockwise from north")
    p.add_argument("--duration", type=float, metavar="S", help="run length [s]")
    p.add_argument("--rate", type=float, metavar="HZ", help="IMU rate [Hz]")


def scenario_from_args(args):
    """Preset, then the [scenario] table of --config, then explicit options."""
    cfg = load_config(getattr(args, "config", None))
    sc = preset(args.scenario)
    if getattr(args, "config", None):
        with open(args.config, "rb") as f:
            import tomllib

            if "scenario" in tomllib.load(f):
                sc = cfg.scenario
    over = {}
    if args.yaw is not None:
        over["yaw0_deg"] = args.yaw
    if args.duration is not None:
        over["duration_s"] = args.duration
    if args.rate is not None:
        over["rate_hz"] = args.rate
    sc = sc.replace(**over)
    sc.validate()
    return sc


def align_config_for(sc, base=None):
    """Alignment settings that match a simulated scenario's site and lever arm."""
    from ..align.config import AlignConfig

    base = base or AlignConfig()
    return base.replace(
        lat_deg=sc.lat_deg,
        lon_deg=sc.lon_deg,
        height_m=sc.height_m,
        lever_arm_m=tuple(sc.lever_arm_m),
        alignment_duration_s=min(base.alignment_duration_s, sc.duration_s),
        coarse_duration_s=min(base.coarse_duration_s, sc.duration_s),
    )


def parse_vec3(text: str):
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"expected X,Y,Z numbers, got {text!r}") from None
    if len(v) != 3:
        raise ValueError(f"expected three comma-separated numbers, got {text!r}")
    return v


def write_json(obj, path):
    """Write a result as JSON; what is unknown (NaN, inf) is written as null, so a result is
    always written. Atomically: a reader never sees half a file."""
    if path in (None, ""):
        return
    text = json.dumps(json_safe(obj), indent=2, allow_nan=False, default=float)
    if path == "-":
        sys.stdout.write(text + "\n")
    else:
        atomic_write(path, (text + "\n").encode())
