"""``rocketalign sim-imu``: the simulated IMU endpoint on MAVLink/UDP or a CAN bus."""

from __future__ import annotations

import json
import signal

from ...gateway.can.formats import CAN_FORMATS
from ...gateway.mavlink.link import open_link
from ...sim.faults import FaultSpec
from ...sim.imu import SimulatedImu
from ..sim_imu.mavlink import MAX_FRAMES_PER_DATAGRAM, MavlinkImuStreamer
from .common import NON_NEGATIVE, POSITIVE, PROBABILITY, add_config_arg, add_scenario_args, scenario_from_args


def register(sub):
    p = sub.add_parser("sim-imu", help="stream the simulator's samples as a MAVLink or CAN IMU")
    dest = p.add_mutually_exclusive_group(required=True)
    dest.add_argument("--mavlink", metavar="ENDPOINT", help="e.g. udpout:127.0.0.1:14560")
    dest.add_argument("--can", metavar="IFACE:CHANNEL", help="python-can bus, e.g. socketcan:vcan0")
    p.add_argument("--can-format", choices=CAN_FORMATS, default="dbc")
    add_scenario_args(p)
    add_config_arg(p)
    p.add_argument("--speed", type=NON_NEGATIVE, default=1.0, help="multiple of real time (0: as fast as possible)")
    p.add_argument("--stop-after", type=POSITIVE, metavar="S", help="stop after this much sensor time")
    p.add_argument("--json", metavar="OUT.json", help="write a summary (frames sent, faults injected)")
    p.add_argument("--quiet", action="store_true")
    m = p.add_argument_group("MAVLink endpoint")
    m.add_argument("--imu-system-id", type=int, default=1, help="MAVLink system id of the IMU (default 1)")
    m.add_argument("--imu-component-id", type=int, default=200, help="component id (default 200, MAV_COMP_ID_IMU)")
    m.add_argument("--imu-instance", type=int, default=0, help="HIGHRES_IMU id field (default 0)")
    m.add_argument("--frames-per-datagram", type=int, metavar="N", help="pack up to N frames in one UDP datagram")
    m.add_argument("--wait-peer", dest="wait_peer_s", type=NON_NEGATIVE, default=60.0, metavar="S",
                   help="for udpin/tcpin: wait this long for the gateway to connect")
    f = p.add_argument_group("fault injection")
    f.add_argument("--drop", type=PROBABILITY, default=0.0, metavar="P", help="probability a frame is dropped")
    f.add_argument("--duplicate", type=PROBABILITY, default=0.0, metavar="P")
    f.add_argument("--reorder", type=PROBABILITY, default=0.0, metavar="P")
    f.add_argument("--corrupt", type=PROBABILITY, default=0.0, metavar="P", help="flip one bit of a frame")
    f.add_argument("--nan", type=PROBABILITY, default=0.0, metavar="P", help="probability a sample gets a NaN field")
    f.add_argument("--time-repeat", type=PROBABILITY, default=0.0, metavar="P")
    f.add_argument("--time-backward", type=PROBABILITY, default=0.0, metavar="P")
    f.add_argument("--pause-at", type=NON_NEGATIVE, metavar="S", help="sensor time at which the stream pauses")
    f.add_argument("--pause", type=NON_NEGATIVE, default=0.0, metavar="S", help="pause length")
    f.add_argument("--fault-seed", type=int, default=0)
    p.set_defaults(func=cmd_sim_imu)


def fault_spec_from_args(args) -> FaultSpec:
    return FaultSpec(
        drop=args.drop, duplicate=args.duplicate, reorder=args.reorder, corrupt=args.corrupt, nan=args.nan,
        time_repeat=args.time_repeat, time_backward=args.time_backward, pause_at_s=args.pause_at,
        pause_s=args.pause, seed=args.fault_seed,
    )


def cmd_sim_imu(args):
    sc = scenario_from_args(args)
    faults = fault_spec_from_args(args)
    if args.mavlink:
        return run_mavlink_imu(args.mavlink, sc, args.seed, args.speed, faults, args)
    from ...config import load_config
    from ..sim_imu.can import run_can_imu

    return run_can_imu(args.can, args.can_format, sc, args.seed, args.speed, faults, load_config(args.config).can)


def run_mavlink_imu(endpoint, scenario, seed, speed, faults, args=None) -> int:
    """``rocketalign sim-imu --mavlink ENDPOINT``."""
    link = open_link(endpoint)
    streamer = MavlinkImuStreamer(
        link,
        system_id=int(getattr(args, "imu_system_id", None) or 1),
        component_id=int(getattr(args, "imu_component_id", None) or 200),
        instance=int(getattr(args, "imu_instance", None) or 0),
        max_frames_per_datagram=int(getattr(args, "frames_per_datagram", None) or MAX_FRAMES_PER_DATAGRAM),
    )

    def stop(signum, frame):
        streamer.stop = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    quiet = bool(getattr(args, "quiet", False))
    if not streamer.wait_peer(float(getattr(args, "wait_peer_s", None) or 60.0)):
        print(f"sim-imu: nobody to send to on {link.address}", flush=True)
        link.close()
        return 1
    imu = SimulatedImu(scenario, seed)
    if not quiet:
        pace = "as fast as possible" if speed <= 0 else f"{speed:g}x real time"
        print(f"sim-imu: {imu.n_total} samples at {scenario.rate_hz:g} Hz to {link.address}, {pace}", flush=True)
    summary = streamer.stream(imu, faults, speed, stop_after_s=getattr(args, "stop_after", None))
    link.close()
    if not quiet:
        f = {k: v for k, v in summary["faults"].items() if v}
        print(f"sim-imu: sent {summary['frames']} frames in {summary['datagrams']} datagrams, "
              f"{summary['elapsed_s']:.1f} s; injected {f}", flush=True)
    out = getattr(args, "json", None)
    if out:
        with open(out, "w") as fh:
            json.dump(summary, fh, indent=2)
    return 0
