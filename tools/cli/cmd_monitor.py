"""``rocketalign monitor ENDPOINT``: a terminal ground station for the alignment;
``rocketalign plot FILE.tlog``: the same plots from a log, with matplotlib.

The monitor connects like any ground station (any endpoint of the gateway's link layer, MAVLink 2
signing with a passphrase or key file), sends its HEARTBEAT at 1 Hz so that a gateway listening on
udpin/tcpin knows where to send, and draws the vehicle's state with rich in the terminal's
alternate screen at ``--refresh`` Hz (10 by default): phase and progress, attitude with 1-sigma,
heading and tilt sigma and the drift estimates converging as plots over the sensor time of the
current alignment, SYS_STATUS health, input counters per IMU source, the link's own counters,
and STATUSTEXT. Keys: q (or Ctrl-C) quits and restores the terminal; r twice restarts the alignment
(MAV_CMD_PREFLIGHT_CALIBRATION, retransmitted until ACKed).
"""

from __future__ import annotations

import math
import os
import select
import signal
import sys
import time

from ..monitor.view import build_view
from .common import NON_NEGATIVE, POSITIVE

HEARTBEAT_S = 1.0


def register(sub):
    p = sub.add_parser("monitor", help="terminal ground station for the alignment (live plots, health, STATUSTEXT)",
                       description="Connect to a gateway like a ground station and show the alignment live.")
    p.add_argument("endpoint", nargs="?", default="udpin:127.0.0.1:14550", metavar="ENDPOINT",
                   help="udpin:HOST:PORT (default udpin:127.0.0.1:14550, where the gateway sends by default), "
                        "udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, serial:DEV:BAUD")
    p.add_argument("--target-system", type=int, default=1, metavar="ID", help="system id of the gateway (default 1)")
    p.add_argument("--target-component", type=int, default=1, metavar="ID", help="its component id (default 1)")
    p.add_argument("--system-id", type=int, default=255, metavar="ID", help="our own system id (default 255)")
    p.add_argument("--component-id", type=int, default=191, metavar="ID", help="our own component id (default 191)")
    sg = p.add_argument_group("MAVLink 2 signing (incoming frames must then be signed)")
    sg.add_argument("--signing-passphrase-file", metavar="FILE", help="key = SHA-256 of the file's first line")
    sg.add_argument("--signing-key-file", metavar="FILE", help="32-byte key (raw or 64 hex digits)")
    p.add_argument("--refresh", type=POSITIVE, default=10.0, metavar="HZ", help="screen refresh rate (default 10)")
    p.add_argument("--duration", type=NON_NEGATIVE, metavar="S", help="quit after this many seconds")
    p.add_argument("--png", metavar="OUT.png", help="at the end, write the plots of the session as a PNG")
    p.set_defaults(func=cmd_monitor)

    q = sub.add_parser("plot", help="the monitor's plots of an alignment from a tlog, as PNG (matplotlib)")
    q.add_argument("log", metavar="FILE.tlog")
    q.add_argument("--out", "-o", metavar="OUT.png", help="output file (default: FILE.png beside the log)")
    q.add_argument("--target-system", type=int, default=1, metavar="ID")
    q.add_argument("--target-component", type=int, default=1, metavar="ID")
    q.set_defaults(func=cmd_plot)


# ====================================================================== the restart command
class RestartCommand:
    """The one command the monitor sends: MAV_CMD_PREFLIGHT_CALIBRATION (the gateway restarts the
    alignment, e.g. after the rocket was moved). ``r`` arms it, a second ``r`` within CONFIRM_S sends
    it; it is retransmitted with a rising ``confirmation`` until its COMMAND_ACK (at most TRIES)."""

    CONFIRM_S = 3.0
    RETRY_S = 1.0
    TRIES = 3

    def __init__(self, client, mon):
        self.client, self.mon = client, mon
        self.command = client.ml.MAV_CMD_PREFLIGHT_CALIBRATION
        self.armed_until = -math.inf
        self.sent_at = None  # monotonic, of the first transmission
        self.sent_wall = None
        self.tries = 0
        self._next_try = math.inf

    def key(self, now: float) -> None:
        if now <= self.armed_until:
            self.armed_until = -math.inf
            self.sent_at, self.sent_wall, self.tries = now, time.time(), 0
            self._send(now)
        else:
            self.armed_until = now + self.CONFIRM_S

    def _send(self, now: float) -> None:
        t = self.client.target
        self.client.send(self.client.mav.command_long_encode(t[0], t[1], self.command, self.tries, 0, 0, 0, 0, 0, 0, 0))
        self.tries += 1
        self._next_try = now + self.RETRY_S

    def answer(self):
        """(MAV_RESULT, time) of the ACK to the latest request, or None."""
        ack = self.mon.acks.get(self.command)
        return ack if ack is not None and self.sent_wall is not None and ack[1] >= self.sent_wall else None

    def service(self, now: float) -> None:
        if self.sent_at is not None and self.answer() is None and now >= self._next_try and self.tries < self.TRIES:
            self._send(now)

    def status(self, now: float) -> str:
        if now <= self.armed_until:
            return "[bold yellow]press r again to restart the alignment[/bold yellow]"
        if self.sent_at is None:
            return ""
        ack = self.answer()
        if ack is not None:
            name = {0: "ACCEPTED", 1: "TEMPORARILY REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED"}.get(ack[0], str(ack[0]))
            return f"restart: {name}"
        if self.tries >= self.TRIES and now >= self._next_try:
            return "[bold red]restart: no answer[/bold red]"
        return f"restart: sent ({self.tries})"


# ====================================================================== running it
class _Keys:
    """Single keys from the terminal (cbreak mode: no echo, Ctrl-C still interrupts)."""

    def __init__(self):
        self.fd = None
        self._saved = None
        try:
            if sys.stdin.isatty():
                import termios
                import tty

                self.fd = sys.stdin.fileno()
                self._saved = termios.tcgetattr(self.fd)
                tty.setcbreak(self.fd)
        except (OSError, ValueError, AttributeError):
            self.fd = None

    def read(self) -> str:
        if self.fd is None:
            return ""
        try:
            return os.read(self.fd, 64).decode("utf-8", "replace")
        except OSError:
            return ""

    def restore(self) -> None:
        if self._saved is not None:
            import termios

            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            self._saved = None


def monitor_signing(args):
    """Signing for the monitor, with its own timestamp state file (not the gateway's, which may
    run on the same machine with the same key)."""
    from ...gateway.mavlink.signing import Signing, default_state_path, key_id, read_key_file, read_passphrase_file

    if args.signing_passphrase_file and args.signing_key_file:
        raise ValueError("give a signing passphrase file or a key file, not both")
    if not (args.signing_passphrase_file or args.signing_key_file):
        return None
    key = read_passphrase_file(args.signing_passphrase_file) if args.signing_passphrase_file else read_key_file(args.signing_key_file)
    return Signing(key, default_state_path(key).with_name(f"signing-{key_id(key)}-monitor.json"))


def cmd_monitor(args):
    from rich.console import Console
    from rich.live import Live

    from ...gateway.mavlink.client import MavlinkClient
    from ...gateway.mavlink.monitor import AlignmentMonitor

    if not args.refresh > 0:
        raise ValueError("--refresh must be > 0")
    signing = monitor_signing(args)
    target = (args.target_system, args.target_component)
    client = MavlinkClient(args.endpoint, args.system_id, args.component_id, signing=signing,
                           policy="required" if signing is not None else "permissive", target=target)
    mon = AlignmentMonitor(target)
    client.on_message = lambda m, now: mon.feed(m, time.time())
    stop = {"now": False}

    def on_term(signum, frame):
        stop["now"] = True

    old_term = signal.signal(signal.SIGTERM, on_term)
    console = Console()
    keys = _Keys()
    period = 1.0 / args.refresh
    t_end = None if args.duration is None else time.monotonic() + args.duration
    frames: list = []
    cache: dict = {}
    restart = RestartCommand(client, mon)
    next_hb = 0.0
    try:
        with Live(console=console, screen=True, auto_refresh=False, transient=False) as live:
            next_frame = time.monotonic()
            while not stop["now"]:
                now = time.monotonic()
                if t_end is not None and now >= t_end:
                    break
                if now >= next_hb:
                    next_hb = now + HEARTBEAT_S
                    client.heartbeat()
                if now >= next_frame:
                    frames = [f for f in frames if now - f < 2.0] + [now]
                    view_hz = (len(frames) - 1) / (frames[-1] - frames[0]) if len(frames) > 2 else 0.0
                    live.update(build_view(mon, client, client.address, time.time(), view_hz, console.size.height,
                                           cache, restart.status(now)), refresh=True)
                    next_frame += period
                    if next_frame < now:  # a slow frame: do not try to catch up
                        next_frame = now + period
                wait = max(0.0, min(next_frame, next_hb) - time.monotonic())
                fds = [client.link.fileno()] + ([keys.fd] if keys.fd is not None else [])
                try:
                    ready, _, _ = select.select(fds, [], [], wait)
                except InterruptedError:
                    ready = []
                if keys.fd is not None and keys.fd in ready:
                    typed = keys.read().lower()
                    if "q" in typed:
                        break
                    for _ in range(typed.count("r")):
                        restart.key(time.monotonic())
                client.poll(0.0)
                restart.service(time.monotonic())
    except KeyboardInterrupt:
        pass
    finally:
        keys.restore()
        signal.signal(signal.SIGTERM, old_term)
        client.close()
        if signing is not None:
            signing.save(force=True)
    if args.png:
        from ..monitor.png import write_png

        write_png(mon, args.png, title=f"rocketalign monitor {args.endpoint}")
        print(f"monitor: plots written to {args.png}")
    return 0


def cmd_plot(args):
    from pathlib import Path

    from ...gateway.mavlink.monitor import monitor_from_tlog
    from ..monitor.png import write_png

    mon = monitor_from_tlog(args.log, (args.target_system, args.target_component))
    if mon.align is None and mon.attitude is None:
        raise ValueError(f"{args.log}: no alignment messages of vehicle {args.target_system}/{args.target_component}")
    out = args.out or str(Path(args.log).with_suffix(".png"))
    write_png(mon, out, title=Path(args.log).name)
    print(f"plot: {out} (phase {mon.phase}, alignments {mon.runs})")
    return 0
