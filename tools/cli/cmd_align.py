"""``rocketalign align``: align an IMU CSV file offline (the numerical core alone)."""

from __future__ import annotations

import math
import time

import numpy as np

from ...align.aligner import Aligner
from ...align.rotations import quat_to_dcm
from ...config import load_config
from ...gateway.logs.csvlog import read_imu_csv, read_truth, truth_paths
from ...sim.scenario import Scenario
from ..paper import report
from .common import FINITE, POSITIVE, SITE_OPTIONS, add_config_arg, options_given, parse_vec3, write_json


def register(sub):
    p = sub.add_parser("align", help="align an IMU CSV file (t,gx,gy,gz,ax,ay,az; body x right y fwd z up)")
    p.add_argument("file", metavar="FILE.csv")
    p.add_argument("--lat", type=FINITE, metavar="DEG", help="latitude [deg]")
    p.add_argument("--lon", type=FINITE, metavar="DEG", help="longitude [deg]")
    p.add_argument("--height", type=FINITE, metavar="M", help="height [m]")
    p.add_argument("--lever-arm", metavar="X,Y,Z", help="sway centre to IMU, body axes [m]")
    p.add_argument("--duration", type=POSITIVE, metavar="S", help="alignment duration [s] (default: 900 or the file)")
    p.add_argument("--grade", choices=("navigation", "tactical", "mems"),
                   help="the IMU's grade: the filter's sensor-error model (default: the config's)")
    p.add_argument("--json", metavar="OUT.json", help="write the result as JSON ('-' for stdout)")
    p.add_argument("--truth", choices=("auto", "off"), default="auto", help="compare with FILE.truth.* if present")
    add_config_arg(p)
    p.set_defaults(func=cmd_align)


def align_settings(args, n_duration=None):
    """AlignConfig from --config, then the explicit site/lever-arm options."""
    cfg = load_config(args.config).align
    if getattr(args, "grade", None):
        cfg = cfg.for_grade(args.grade)
    over = options_given(args, SITE_OPTIONS)
    if args.lever_arm:
        over["lever_arm_m"] = parse_vec3(args.lever_arm)
    dur = args.duration if args.duration is not None else None
    if dur is None and n_duration is not None:
        dur = min(cfg.alignment_duration_s, n_duration)
    if dur is not None:
        over["alignment_duration_s"] = dur
        over["coarse_duration_s"] = min(cfg.coarse_duration_s, dur)
    return cfg.replace(**over)


def truth_function(t_truth, quat):
    """t -> C_b^n from a truth table (nearest row; epoch edges fall on samples)."""

    def at(t):
        i = int(np.clip(np.searchsorted(t_truth, t), 0, t_truth.size - 1))
        if i > 0 and abs(t_truth[i - 1] - t) < abs(t_truth[i] - t):
            i -= 1
        return quat_to_dcm(quat[i])

    return at


def run_and_report(aligner, args, truth_at=None, scenario=None, extra=None):
    sol = aligner.solution(latest=True)  # carried on to the last sample, as the gateway does
    errors = report.solution_errors(sol, truth_at, scenario) if truth_at is not None else None
    print(report.format_solution(sol, errors))
    out = sol.to_dict()
    out["config"] = aligner.config.to_dict()
    if errors:
        out["errors"] = errors
    if extra:
        out.update(extra)
    write_json(out, getattr(args, "json", None))
    return 0 if sol.valid else 1


def cmd_align(args):
    t, g, a = read_imu_csv(args.file)
    span = float(np.nanmax(t) - np.nanmin(t)) if np.isfinite(t).any() else 0.0
    cfg = align_settings(args, n_duration=math.floor(span * 10) / 10)
    al = Aligner(cfg)
    t0 = time.perf_counter()
    al.push(t, g, a)
    dt = time.perf_counter() - t0
    truth_at = sc = None
    if args.truth == "auto" and truth_paths(args.file)[0].exists():
        tt, _, q, meta = read_truth(args.file)
        truth_at = truth_function(tt, q)
        if "scenario" in meta:
            sc = Scenario.from_dict(meta["scenario"])
    print(f"aligned {t.size} samples in {dt:.3f} s")
    return run_and_report(al, args, truth_at, sc)
