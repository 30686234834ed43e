"""Commands of the numerical core: ``sim`` and ``align``."""

from __future__ import annotations

import math
import time

import numpy as np

from ..align.aligner import Aligner
from ..align.rotations import dcm_to_quat, quat_to_dcm
from ..config import load_config
from ..gateway.csvlog import read_imu_csv, read_truth, truth_paths, write_imu_csv, write_truth
from ..sim.imu import SimulatedImu
from ..sim.scenario import Scenario
from . import report
from .common import FINITE, POSITIVE, add_config_arg, add_scenario_args, parse_vec3, scenario_from_args, write_json


def register(sub):
    p = sub.add_parser("sim", help="simulate a swaying-base IMU run and write it as CSV (and truth)")
    add_scenario_args(p)
    add_config_arg(p)
    p.add_argument("--out", required=True, metavar="RUN.csv", help="IMU samples t,gx,gy,gz,ax,ay,az")
    p.add_argument("--can-log", metavar="OUT.log", help="also write the run as a candump log (DBC frames)")
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("align", help="align an IMU CSV file (t,gx,gy,gz,ax,ay,az; body x right y fwd z up)")
    p.add_argument("file", metavar="FILE.csv")
    p.add_argument("--lat", type=FINITE, metavar="DEG", help="latitude [deg]")
    p.add_argument("--lon", type=FINITE, metavar="DEG", help="longitude [deg]")
    p.add_argument("--height", type=FINITE, metavar="M", help="height [m]")
    p.add_argument("--lever-arm", metavar="X,Y,Z", help="sway centre to IMU, body axes [m]")
    p.add_argument("--duration", type=POSITIVE, metavar="S", help="alignment duration [s] (default: 900 or the file)")
    p.add_argument("--json", metavar="OUT.json", help="write the result as JSON ('-' for stdout)")
    p.add_argument("--truth", choices=("auto", "off"), default="auto", help="compare with FILE.truth.* if present")
    add_config_arg(p)
    p.set_defaults(func=cmd_align)


def cmd_sim(args):
    sc = scenario_from_args(args)
    t0 = time.perf_counter()
    imu = SimulatedImu(sc, args.seed)
    chunk = imu.next_chunk(imu.n_total)
    write_imu_csv(args.out, chunk.t, chunk.gyro, chunk.accel)
    meta = {
        "scenario": sc.to_dict(),
        "seed": args.seed,
        "sway_phase_rad": [float(x) for x in imu.phases],
        "gyro_drift_dph": list(sc.gyro_drift_dph),
        "accel_bias_ug": list(sc.accel_bias_ug),
        "frames": "body x right, y forward, z up; navigation ENU; quaternion q_nb (C_b^n), w first",
    }
    write_truth(args.out, chunk.t, chunk.euler, dcm_to_quat(chunk.c_b_n), meta)
    if args.can_log:
        from ..gateway.canlog import write_sim_candump

        write_sim_candump(args.can_log, chunk)
    tc, tj = truth_paths(args.out)
    print(f"wrote {imu.n_total} samples to {args.out} (truth: {tc}, {tj}) in {time.perf_counter() - t0:.2f} s")
    return 0


def align_settings(args, n_duration=None):
    """AlignConfig from --config, then the explicit site/lever-arm options."""
    cfg = load_config(args.config).align
    over = {}
    if args.lat is not None:
        over["lat_deg"] = args.lat
    if args.lon is not None:
        over["lon_deg"] = args.lon
    if args.height is not None:
        over["height_m"] = args.height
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
    sol = aligner.solution()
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
