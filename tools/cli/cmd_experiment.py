"""``rocketalign experiment``: the measurements behind the design choices."""

from __future__ import annotations

from ..paper import experiments
from .cmd_paper import _progress, _yaws
from .common import write_json


def register(sub):
    p = sub.add_parser("experiment", help="the measurements behind the design choices (FIR frame/rate, KF rate, "
                                          "lever-arm and coarse methods)")
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--yaws", default="30,0")
    p.add_argument("--json", metavar="OUT.json")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_experiment)


def cmd_experiment(args):
    yaws = _yaws(args.yaws)
    seeds = tuple(range(1, args.seeds + 1))
    n = len(experiments.DESIGN_VARIANTS) * len(yaws) * len(seeds)
    bar = _progress(n, args.no_progress, "experiment")
    res = experiments.design_measurements(seeds, yaws, progress=lambda: bar.update(1))
    bar.close()
    print(f"Design measurements: paper scenario, seeds {list(seeds)}, yaws {yaws}; RMS (max) over runs")
    print("| variant | 900 s pitch [″] | 900 s roll [″] | 900 s heading [′] | 120 s pitch [″] | 120 s roll [″] | "
          "120 s heading [′] | s/run |")
    print("|---|---|---|---|---|---|---|---|")
    for name, r in res.items():
        f, fm, c, cm = r["final_rms"], r["final_max"], r["coarse_rms"], r["coarse_max"]
        print(
            f"| {name} | {f['pitch_arcsec']:.2f} ({fm['pitch_arcsec']:.2f}) | {f['roll_arcsec']:.2f} ({fm['roll_arcsec']:.2f}) | "
            f"{f['heading_arcmin']:.3f} ({fm['heading_arcmin']:.3f}) | {c['pitch_arcsec']:.2f} ({cm['pitch_arcsec']:.2f}) | "
            f"{c['roll_arcsec']:.2f} ({cm['roll_arcsec']:.2f}) | {c['heading_arcmin']:.2f} ({cm['heading_arcmin']:.2f}) | "
            f"{r['seconds_per_run']:.2f} |"
        )
    write_json(res, args.json)
    return 0
