"""``rocketalign sim-imu``: the simulated IMU endpoint on MAVLink/UDP or a CAN bus."""

from __future__ import annotations

from ..sim.faults import FaultSpec
from .common import NON_NEGATIVE, POSITIVE, PROBABILITY, add_config_arg, add_scenario_args, scenario_from_args


def register(sub):
    p = sub.add_parser("sim-imu", help="stream the simulator's samples as a MAVLink or CAN IMU")
    dest = p.add_mutually_exclusive_group(required=True)
    dest.add_argument("--mavlink", metavar="ENDPOINT", help="e.g. udpout:127.0.0.1:14560")
    dest.add_argument("--can", metavar="IFACE:CHANNEL", help="python-can bus, e.g. socketcan:vcan0")
    p.add_argument("--can-format", choices=("dbc", "dbc-fd", "dronecan"), default="dbc")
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
        from ..sim.mavlink_imu import run_mavlink_imu

        return run_mavlink_imu(args.mavlink, sc, args.seed, args.speed, faults, args)
    from ..sim.can_imu import run_can_imu

    return run_can_imu(args.can, args.can_format, sc, args.seed, args.speed, faults, args)
