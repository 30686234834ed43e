"""``rocketalign demo``: the whole loop on loopback, no setup.

    simulated IMU (process) --HIGHRES_IMU/UDP--> gateway (process) --MAVLink/UDP--> listener (here)

The listener prints the live attitude and drift estimate as a ground station receives them and,
at the end, the errors of the last received ATTITUDE_QUATERNION against the simulator's truth.
By default the paper scenario plays faster than real time (finishes in well under a minute);
``--realtime`` plays it at the sensor's pace; ``--offline`` aligns in-process without MAVLink.
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ...align.aligner import Aligner
from ...sim.imu import SimulatedImu
from ...sim.scenario import preset
from ..paper import report
from .common import FINITE, POSITIVE, SCENARIO_OPTIONS, align_config_for, options_given

DEFAULT_SPEED = 30.0


def register(sub):
    p = sub.add_parser("demo", help="simulated IMU -> gateway -> listener on loopback, result against truth")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--yaw", type=FINITE, default=None, help="nominal yaw [deg] (default 30)")
    p.add_argument("--duration", type=POSITIVE, default=None, metavar="S", help="run length [s] (default 900)")
    p.add_argument("--speed", type=POSITIVE, default=DEFAULT_SPEED, help=f"multiple of real time (default {DEFAULT_SPEED:g})")
    p.add_argument("--realtime", action="store_true", help="play at the sensor's pace (--speed 1)")
    p.add_argument("--offline", action="store_true", help="align in-process, no MAVLink (the core alone)")
    p.add_argument("--tlog", metavar="FILE.tlog", help="keep the gateway's telemetry log")
    p.add_argument("--json", metavar="OUT.json", help="write the final errors as JSON")
    p.set_defaults(func=cmd_demo)


def scenario(args):
    return preset("paper", **options_given(args, SCENARIO_OPTIONS))


def cmd_demo(args):
    return demo_offline(args) if args.offline else demo_loopback(args)


def demo_offline(args):
    sc = scenario(args)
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


def live_line(cl) -> str:
    att = cl.last.get("ATTITUDE")
    st = cl.last.get("ROCKETALIGN_ALIGN_STATUS")
    dr = cl.last.get("ROCKETALIGN_DRIFT_ESTIMATE")
    parts = []
    if st is not None:
        from ...gateway.mavlink.dialect import PHASES

        parts.append(f"t={st.time_usec * 1e-6:7.1f}s {PHASES[st.phase] if st.phase < len(PHASES) else st.phase:8s} "
                     f"{st.progress * 100:5.1f}%")
    if att is not None:
        parts.append(f"roll {math.degrees(att.roll):+.4f}° pitch {math.degrees(att.pitch):+.4f}° "
                     f"heading {math.degrees(att.yaw) % 360:8.4f}°")
    if dr is not None and all(math.isfinite(x) for x in dr.gyro_drift):
        parts.append("drift FRD [°/h] " + " ".join(f"{x:+.4f}" for x in dr.gyro_drift))
    return "  ".join(parts)


def final_errors(cl, sc, seed, mounting=(0.0, 0.0, 0.0)) -> dict:
    """Errors of the last received ATTITUDE_QUATERNION (and drift estimate) against truth."""
    from ...align.frames import frd_to_rfu, internal_attitude_from_mavlink

    aq = cl.last.get("ATTITUDE_QUATERNION")
    if aq is None:
        return {}
    t = aq.time_boot_ms / 1000.0
    c_est = internal_attitude_from_mavlink([aq.q1, aq.q2, aq.q3, aq.q4], mounting)
    c_true = SimulatedImu(sc, seed).truth_at(t)[0][0]
    out = {"time_s": t, "final": report.attitude_errors(c_est, c_true), "floors": report.scenario_floors(sc)}
    dr = cl.last.get("ROCKETALIGN_DRIFT_ESTIMATE")
    if dr is not None:
        drift = frd_to_rfu(np.asarray(dr.gyro_drift, dtype=float))
        out["gyro_drift_dph"] = [float(x) for x in drift]
        out["gyro_drift_error_dph"] = [float(x) for x in drift - np.asarray(sc.gyro_drift_dph)]
    return out


def demo_loopback(args):
    from ...config import Config
    from ...gateway.loop import CORE_IDLE_FLUSH_S
    from ...gateway.mavlink.client import MavlinkClient
    from ..harness import GatewayProcess, spawn_sim_imu, stop_process

    sc = scenario(args)
    speed = 1.0 if args.realtime else args.speed
    with tempfile.TemporaryDirectory(prefix="rocketalign-demo-") as tmp:
        tmp = Path(tmp)
        cfg = Config()
        cfg.align = align_config_for(sc)
        cfg.save(tmp / "gateway.toml")
        cl = MavlinkClient("udpin:127.0.0.1:0")
        gw_args = ["--imu", "udpin:127.0.0.1:0", "--gcs", f"udpout:{cl.address.split(':', 1)[1]}",
                   "--config", tmp / "gateway.toml", "--quiet"]
        if args.tlog:
            gw_args += ["--tlog", args.tlog]
        t_start = time.perf_counter()
        sim = None
        try:
            gw = GatewayProcess(gw_args, tmp)
        except RuntimeError as e:
            print(f"demo: {e}", file=sys.stderr)
            return 1
        try:
            imu_ep = gw.ready["imu"][0]
            print(f"demo: simulated IMU (paper scenario, seed {args.seed}, {sc.duration_s:g} s at {sc.rate_hz:g} Hz, "
                  f"{'real time' if speed == 1 else f'{speed:g}x'}) -> gateway {imu_ep} -> listener {cl.address}")
            sim = spawn_sim_imu(f"udpout:127.0.0.1:{gw.port()}", "--scenario", "paper", "--seed", args.seed,
                                "--speed", speed, "--duration", sc.duration_s, "--yaw", sc.yaw0_deg)
            hb = cl.wait_for("HEARTBEAT", 10.0)
            if hb is None:
                print("demo: no HEARTBEAT from the gateway", file=sys.stderr)
                return 1
            print(f"demo: vehicle {hb.get_srcSystem()}/{hb.get_srcComponent()} seen "
                  f"{time.perf_counter() - t_start:.1f} s after start (MAV_TYPE {hb.type})")
            cl.heartbeat()
            n_text = 0
            next_line = time.monotonic() + 1.0
            limit = time.monotonic() + sc.duration_s / max(speed, 1e-9) + 60.0
            while time.monotonic() < limit:
                cl.poll(0.05)
                while n_text < len(cl.statustexts):
                    sev, text = cl.statustexts[n_text]
                    n_text += 1
                    print(f"  STATUSTEXT [{sev}] {text}")
                if time.monotonic() >= next_line:
                    next_line += 1.0
                    cl.heartbeat()
                    print("  " + live_line(cl), flush=True)
                if sim.poll() is not None:
                    aq = cl.last.get("ATTITUDE_QUATERNION")
                    last_t = sc.t0_s + sc.duration_s
                    if aq is not None and abs(aq.time_boot_ms / 1000.0 - last_t) < 1e-3:
                        # the IMU quiet: the gateway processes the last block of epochs, and the
                        # attitudes it sends until the IMU counts as lost are of every sample
                        cl.run_for(3 * CORE_IDLE_FLUSH_S)
                        cl.request_message(cl.ml.MAVLINK_MSG_ID_ROCKETALIGN_ALIGN_STATUS)  # the final counters
                        break
            wall = time.perf_counter() - t_start
        finally:
            stop_process(sim)
            gw.stop()
        errors = final_errors(cl, sc, args.seed)
        st = cl.last.get("ROCKETALIGN_ALIGN_STATUS")
        cl.close()
        if not errors:
            print("demo: no attitude received", file=sys.stderr)
            return 1
        e, f = errors["final"], errors["floors"]
        print(f"demo: finished in {wall:.1f} s; listener received {sum(cl.counts.values())} messages "
              f"({cl.counts.get('ATTITUDE_QUATERNION', 0)} ATTITUDE_QUATERNION)")
        if st is not None:
            from ...gateway.mavlink.dialect import PHASES

            print(f"input  {st.samples_accepted}/{st.samples_in} samples accepted, restarts {st.restarts}, "
                  f"phase {PHASES[st.phase] if st.phase < len(PHASES) else st.phase}")
        print(f"error final   pitch {e['pitch_arcsec']:+7.2f}″  roll {e['roll_arcsec']:+7.2f}″  "
              f"heading {e['heading_arcmin']:+7.3f}′   (attitude received at t = {errors['time_s']:.2f} s)")
        print(f"floors        pitch {f['pitch_arcsec']:7.2f}″  roll {f['roll_arcsec']:7.2f}″  heading {f['heading_arcmin']:7.3f}′")
        if "gyro_drift_error_dph" in errors:
            print("drift error [°/h] " + "  ".join(f"{n} {v:+.5f}" for n, v in zip("xyz", errors["gyro_drift_error_dph"])))
        if args.json:
            Path(args.json).write_text(json.dumps(errors, indent=2) + "\n")
        return 0
