"""Command-line options shared by several commands (scenario, alignment settings, output)."""

from __future__ import annotations

import json
import sys

from ...config import load_config
from ...sim.scenario import PRESETS, preset


#: command-line option (argparse dest) -> field it sets, for the options several commands share
SCENARIO_OPTIONS = {"yaw": "yaw0_deg", "duration": "duration_s", "rate": "rate_hz"}
SITE_OPTIONS = {"lat": "lat_deg", "lon": "lon_deg", "height": "height_m"}


def options_given(args, options: dict) -> dict:
    """{field: value} for each option of ``options`` (dest -> field) given on the command line:
    explicit options override the preset and the configuration file."""
    return {f: getattr(args, d) for d, f in options.items() if getattr(args, d, None) is not None}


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
    if path in (None, ""):
        return
    text = json.dumps(obj, indent=2, allow_nan=False, default=float)
    if path == "-":
        sys.stdout.write(text + "\n")
    else:
        with open(path, "w") as f:
            f.write(text + "\n")
