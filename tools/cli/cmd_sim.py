"""``rocketalign sim``: simulate a swaying-base IMU run and write it as CSV (and truth)."""

from __future__ import annotations

import time

from ...align.rotations import dcm_to_quat
from ...gateway.logs.csvlog import truth_paths, write_imu_csv, write_truth
from ...sim.imu import SimulatedImu
from .common import add_config_arg, add_scenario_args, scenario_from_args


def register(sub):
    p = sub.add_parser("sim", help="simulate a swaying-base IMU run and write it as CSV (and truth)")
    add_scenario_args(p)
    add_config_arg(p)
    p.add_argument("--out", required=True, metavar="RUN.csv", help="IMU samples t,gx,gy,gz,ax,ay,az")
    p.add_argument("--can-log", metavar="OUT.log", help="also write the run as a candump log (DBC frames)")
    p.set_defaults(func=cmd_sim)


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
        from ...gateway.logs.canlog import write_sim_candump

        write_sim_candump(args.can_log, chunk)
    tc, tj = truth_paths(args.out)
    print(f"wrote {imu.n_total} samples to {args.out} (truth: {tc}, {tj}) in {time.perf_counter() - t0:.2f} s")
    return 0
