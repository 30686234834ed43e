"""``rocketalign gateway``: the MAVLink gateway process; ``rocketalign bench-mavlink``: its benchmark."""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

from ...config import Config
from ...gateway.can.formats import CAN_FORMATS
from .common import NON_NEGATIVE, write_json


def register(sub):
    p = sub.add_parser("gateway", help="align an IMU (MAVLink HIGHRES_IMU or CAN) and serve ground stations over MAVLink")
    p.add_argument("--imu", action="append", metavar="ENDPOINT",
                   help="IMU source, repeatable (udpin:HOST:PORT, udpout:, tcpin:, tcp:, serial:DEV:BAUD, can:...); "
                        "default from [gateway] imu, else udpin:127.0.0.1:14560")
    p.add_argument("--gcs", action="append", metavar="ENDPOINT",
                   help="ground-station endpoint, repeatable; default from [gateway] gcs, else udpout:127.0.0.1:14550")
    p.add_argument("--config", metavar="FILE.toml",
                   help="configuration file; parameter changes are written back to it (created if missing)")
    p.add_argument("--tlog", metavar="FILE.tlog", help="log every MAVLink frame in and out")
    p.add_argument("--can-format", choices=CAN_FORMATS,
                   help="frame set of can: IMU endpoints (default from [can] format: dbc)")
    sg = p.add_argument_group("MAVLink 2 signing")
    sg.add_argument("--signing-passphrase-file", metavar="FILE", help="key = SHA-256 of the file's first line")
    sg.add_argument("--signing-key-file", metavar="FILE", help="32-byte key (raw or 64 hex digits)")
    sg.add_argument("--signing-policy", choices=("required", "permissive"),
                    help="incoming frames on ground-station links (default from config: required)")
    p.add_argument("--duration", type=NON_NEGATIVE, metavar="S", help="exit after this many seconds")
    p.add_argument("--json", metavar="OUT.json", help="write the final solution and all counters at exit")
    p.add_argument("--ready-file", metavar="FILE", help="write the bound endpoints (JSON) once listening")
    p.add_argument("--quiet", action="store_true", help="do not print status texts and status lines")
    p.add_argument("--status-every", type=NON_NEGATIVE, default=10.0, metavar="S", help="print a status line every S s (0: never)")
    p.set_defaults(func=cmd_gateway)


def load_or_new_config(path):
    if path is None:
        return Config()
    folder = Path(path).parent
    if not folder.is_dir():
        # else the gateway would start and only fail at the first PARAM_SET it tries to save
        raise ValueError(f"--config {path}: folder {folder} does not exist")
    if not Path(path).exists():
        return Config()
    return Config.load(path)


def weaker_signing(cfg, signing, gcs_specs, args) -> str:
    """A warning if a ground-station link accepts unsigned frames although signing is on (the
    default is to require signatures there); "" if not."""
    if signing is None:
        return ""
    s = cfg.gateway
    weak = [spec for spec in (gcs_specs if gcs_specs is not None else s.gcs)
            if s.policy_for(spec, imu=False) != "required"]
    if not weak:
        return ""
    origin = "--signing-policy" if args.signing_policy else ("config [gateway]" + (f" in {args.config}" if args.config else ""))
    return (f"signing policy permissive ({origin}): unsigned commands and parameter writes accepted on {', '.join(weak)}")


def status_line(gw) -> str:
    sol = gw.solution()
    c = gw.aligner.counters
    st = gw.inputs.states[gw.inputs.active]
    att = ""
    if sol.valid:
        d = sol.to_dict()["attitude"]
        att = f" pitch {d['pitch_deg']:+.4f} roll {d['roll_deg']:+.4f} heading {d['heading_deg']:.4f}"
    return (f"{sol.phase:8s} t={sol.time_s:8.2f}s progress {sol.progress * 100:5.1f}%{att}  "
            f"in {c['samples_accepted']}/{c['samples_in']} @ {st.rate_hz:.0f} Hz restarts {c['restarts']}")


def single_threaded_blas() -> None:
    """BLAS on one thread in this process: the core's matrices are 10 x 10 and 20 x 20, where
    OpenBLAS's pool only adds wake-ups (the filter's once-a-second expm stalled the loop for
    ~15 ms at load 1.5 on 2 cores, measured; with one thread it takes ~0.1 ms)."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)


def cmd_gateway(args):
    from ...gateway.loop import Gateway
    from ...gateway.mavlink.signing import signing_from_settings

    single_threaded_blas()

    cfg = load_or_new_config(args.config)
    # one-run overrides: they change what runs, never the config file (a parameter write saves
    # only its own key)
    if args.signing_policy:
        cfg.gateway.signing_policy = args.signing_policy
    if args.can_format:
        cfg.can.format = args.can_format
    signing = signing_from_settings(cfg.gateway, args.signing_passphrase_file, args.signing_key_file)
    log = None if args.quiet else (lambda text: print(text, flush=True))
    gw = Gateway(cfg, args.imu, args.gcs, config_path=args.config, tlog_path=args.tlog, signing=signing, log=log)
    for w in (signing.warnings if signing is not None else []):
        print(f"rocketalign gateway: warning: {w}", file=sys.stderr, flush=True)
        gw.report("WARNING", w, limit=False)
    weak = weaker_signing(cfg, signing, args.gcs, args)
    if weak:
        print(f"rocketalign gateway: warning: {weak}", file=sys.stderr, flush=True)
        gw.report("WARNING", weak, limit=False)
    gcs_heard = 0

    def stop(signum, frame):
        gw.stop_requested = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    addr = gw.addresses()
    if log:
        log(f"gateway: IMU {', '.join(addr['imu'])} -> GCS {', '.join(addr['gcs'])}"
            f" (system {cfg.gateway.system_id}, signing "
            f"{'off' if signing is None else ('on, NOT required from ground stations' if weak else 'on, required from ground stations')})")
    if args.ready_file:
        gw.write_ready(args.ready_file)
    t_end = None if args.duration is None else time.monotonic() + args.duration
    next_status = time.monotonic() + args.status_every if args.status_every > 0 else float("inf")
    try:
        while not gw.stop_requested:
            now = time.monotonic()
            if t_end is not None and now >= t_end:
                break
            if log and now >= next_status:
                next_status = now + args.status_every
                log(status_line(gw))
            gw.step()
            if weak and len(gw.vehicle.gcs_seen) > gcs_heard:
                gcs_heard = len(gw.vehicle.gcs_seen)  # a ground station that came later hears it too
                gw.report("WARNING", weak, limit=False)
    finally:
        summary = gw.summary()
        gw.close()
        if args.json:
            write_json(summary, args.json)
        if log:
            log(status_line_final(summary))
    return 0


def status_line_final(summary) -> str:
    s = summary["solution"]
    return f"gateway stopped: phase {s['phase']}, {s['counters']['samples_accepted']} samples, restarts {s['restarts']}"
