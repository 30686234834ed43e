"""``rocketalign demo``: the paper scenario end to end on embedded defaults, against truth."""

from __future__ import annotations

import time

from ..align.aligner import Aligner
from ..sim.imu import SimulatedImu
from ..sim.scenario import preset
from . import report
from .common import align_config_for


def register(sub):
    p = sub.add_parser("demo", help="run the paper scenario end to end and print the result against truth")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--yaw", type=float, default=None, help="nominal yaw [deg] (default 30)")
    p.set_defaults(func=cmd_demo)


def cmd_demo(args):
    sc = preset("paper") if args.yaw is None else preset("paper", yaw0_deg=args.yaw)
    imu = SimulatedImu(sc, args.seed)
    al = Aligner(align_config_for(sc))
    t0 = time.perf_counter()
    last_phase = None
    for chunk in imu.chunks(1000):  # 10 s of samples at a time, as a gateway would see them
        al.push(chunk.t, chunk.gyro, chunk.accel)
        for ev in al.drain_events():
            if ev.kind == "phase" and ev.message != last_phase:
                last_phase = ev.message
                print(f"  t = {ev.time_s:7.1f} s  {ev.message}")
    sol = al.solution()
    errors = report.solution_errors(sol, lambda t: imu.truth_at(t)[0][0], sc)
    print(f"paper scenario, seed {args.seed}, {sc.duration_s:.0f} s at {sc.rate_hz:.0f} Hz "
          f"processed in {time.perf_counter() - t0:.2f} s")
    print(report.format_solution(sol, errors))
    return 0
