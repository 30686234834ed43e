"""Command-line options shared by several commands (scenario, alignment settings, output)."""

from __future__ import annotations

import argparse
import json
import math
import sys

from ...config import load_config
from ...durable import atomic_write, json_safe
from ...sim.scenario import PRESETS, preset


#: command-line option (argparse dest) -> field it sets, for the options several commands share
SCENARIO_OPTIONS = {"yaw": "yaw0_deg", "duration": "duration_s", "rate": "rate_hz"}
SITE_OPTIONS = {"lat": "lat_deg", "lon": "lon_deg", "height": "height_m"}


def options_given(args, options: dict) -> dict:
    """{field: value} for each option of ``options`` (dest -> field) given on the command line:
    explicit options override the preset and the configuration file."""
    return {f: getattr(args, d) for d, f in options.items() if getattr(args, d, None) is not None}


def number(lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False):
    """An argparse type: a finite number in [lo, hi] (``lo_open``: lo itself excluded)."""
    left = "(" if lo_open else "["

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(v) or v < lo or v > hi or (lo_open and v == lo):
            if lo == -math.inf and hi == math.inf:
                raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
            raise argparse.ArgumentTypeError(f"expected a number in {left}{lo:g}, {hi:g}], got {text!r}")
        return v

    parse.__name__ = "number"
    return parse


FINITE = number()
NON_NEGATIVE = number(0.0)
POSITIVE = number(0.0, lo_open=True)
PROBABILITY = number(0.0, 1.0)


def add_config_arg(p):
    p.add_argument("--config", metavar="FILE.toml", help="configuration file ([align], [scenario], [gateway], [can])")


def add_scenario_args(p):
    p.add_argument("--scenario", default="paper", choices=sorted(PRESETS), help="scenario preset (default: paper)")
    p.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    p.add_argument("--yaw", type=FINITE, metavar="DEG", help="nominal yaw, counter-clockwise from north")
    p.add_argument("--duration", type=POSITIVE, metavar="S", help="run length [s]")
    p.add_argument("--rate", type=POSITIVE, metavar="HZ", help="IMU rate [Hz]")


def scenario_from_args(args):
    """Preset, then the [scenario] table of --config, then explicit options."""
    cfg = load_config(getattr(args, "config", None))
    sc = preset(args.scenario)
    if getattr(args, "config", None):
        with open(args.config, "rb") as f:
            import tomllib

            if "scenario" in tomllib.load(f):
                sc = cfg.scenario
    sc = sc.replace(**options_given(args, SCENARIO_OPTIONS))
    sc.validate()
    return sc


def align_config_for(sc, base=None):
    """Alignment settings that match a simulated scenario's site and lever arm."""
    from ...align.config import AlignConfig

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
