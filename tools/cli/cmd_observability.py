"""``rocketalign observability``: observability of the 10-state model, fixed and swaying base."""

from __future__ import annotations

from ...sim.scenario import preset
from ..paper import experiments
from .common import FINITE, write_json


def register(sub):
    p = sub.add_parser("observability", help="observability of the 10-state model, fixed and swaying base")
    p.add_argument("--yaw", type=FINITE, default=30.0)
    p.add_argument("--json", metavar="OUT.json")
    p.set_defaults(func=cmd_observability)


def cmd_observability(args):
    sc = preset("paper", yaw0_deg=args.yaw)
    rep = experiments.observability_for(sc)
    for key in ("fixed_base", "swaying_base"):
        r = rep[key]
        sv = ", ".join(f"{x:.1e}" for x in r["singular_values_rel"])
        print(f"{key.replace('_', ' ')}: rank {r['rank']} of 10; relative singular values {sv}")
        print("  state    degree  1σ after " + f"{rep['duration_s']:.0f} s")
        for st in r["states"]:
            print(f"  {st['state']:7s}  {st['degree']:.3f}   {st['sigma_final']:.3e}")
        nav = ", ".join(f"{k} {v:.3f}" for k, v in r["nav_frame_degree"].items())
        print(f"  sensor errors in ENU, degree: {nav}")
    write_json(rep, args.json)
    return 0
