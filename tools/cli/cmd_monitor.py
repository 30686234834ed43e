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

from .common import NON_NEGATIVE, POSITIVE

SEVERITY_STYLE = {0: "bold red", 1: "bold red", 2: "bold red", 3: "red", 4: "yellow", 5: "cyan", 6: "", 7: "dim"}
PHASE_STYLE = {"waiting": "dim", "warmup": "yellow", "coarse": "yellow", "fine": "cyan", "aligned": "bold green"}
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


# ====================================================================== the view
def _fmt(v, spec: str, none: str = "—") -> str:
    return none if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def _header(mon, endpoint, now, view_hz):
    from rich.table import Table
    from rich.text import Text

    t = Table.grid(expand=True, padding=(0, 2))
    for _ in range(4):
        t.add_column()
    phase = mon.phase
    link = Text("link ok", style="green") if mon.link_ok(now) else Text(
        "NO VEHICLE" if mon.last_heard is None else f"LINK LOST {now - mon.last_heard:.0f} s", style="bold red reverse")
    prog = mon.align.progress if mon.align is not None else float("nan")
    bar_w = 24
    filled = 0 if not math.isfinite(prog) else int(round(min(max(prog, 0.0), 1.0) * bar_w))
    bar = Text("█" * filled, style=PHASE_STYLE.get(phase, "")) + Text("░" * (bar_w - filled), style="dim")
    elapsed = mon.align.elapsed if mon.align is not None else float("nan")
    t.add_row(Text("rocketalign monitor", style="bold"), Text(f"{endpoint}"),
              Text(f"vehicle {mon.target[0]}/{mon.target[1]}  state {mon.state_name()}"), link)
    t.add_row(Text.assemble("phase ", (phase.upper(), PHASE_STYLE.get(phase, "bold"))),
              Text.assemble(bar, f" {_fmt(prog * 100 if math.isfinite(prog) else None, '5.1f')} %"),
              Text(f"elapsed {_fmt(elapsed, '.1f')} s  IMU t {_fmt(mon.t_sensor, '.2f')} s  alignments {mon.runs}"),
              Text(f"{mon.rate_hz(now):.0f} msg/s  view {view_hz:.1f} Hz", style="dim"))
    return t


def _attitude_table(mon):
    from rich.table import Table

    t = Table(title="attitude (FRD/NED)", title_justify="left", expand=True, box=None, padding=(0, 1))
    t.add_column("")
    t.add_column("deg", justify="right")
    t.add_column("1σ", justify="right")
    a = mon.attitude_deg()
    if a is None:
        t.add_row("no attitude yet", "", "")
        return t
    t.add_row("roll", f"{a['roll']:+.4f}", _fmt(a["sigma_n_asec"], ".1f") + "″")
    t.add_row("pitch", f"{a['pitch']:+.4f}", _fmt(a["sigma_e_asec"], ".1f") + "″")
    hs = a["sigma_heading_asec"]
    t.add_row("heading", f"{a['heading']:.4f}", _fmt(None if hs is None else hs / 60.0, ".2f") + "′")
    return t


def _drift_table(mon):
    from rich.table import Table

    t = Table(title="sensor errors (IMU FRD)", title_justify="left", expand=True, box=None, padding=(0, 1))
    t.add_column("")
    for c in ("x", "y", "z"):
        t.add_column(c, justify="right")
    d = mon.drift
    if d is None:
        t.add_row("no estimate yet", "", "", "")
        return t
    t.add_row("gyro °/h", *(_fmt(v, "+.4f") for v in d.gyro_drift))
    t.add_row("  1σ", *(_fmt(v, ".4f") for v in d.gyro_drift_sigma))
    t.add_row("accel µg", *(_fmt(v, "+.1f") for v in d.accel_bias))
    t.add_row("  1σ", *(_fmt(v, ".1f") for v in d.accel_bias_sigma))
    return t


def _health_table(mon, client):
    from rich.table import Table
    from rich.text import Text

    t = Table(title="health", title_justify="left", expand=True, box=None, padding=(0, 1), show_header=False)
    t.add_column()
    t.add_column()
    h = mon.health()
    t.add_row("SYS_STATUS", Text.assemble(*[(f"{k} {'ok' if v else 'BAD'}  ", "green" if v else "bold red")
                                            for k, v in h.items()]) if h else Text("—"))
    flags = mon.flags()
    warn = {"MOTION", "PARAMS_PENDING"}
    t.add_row("flags", Text.assemble(*[(f + " ", "yellow" if f in warn else "") for f in flags]) if flags else Text("—"))
    a = mon.align
    if a is not None:
        bad = a.nonfinite + a.implausible + a.time_faults
        t.add_row("core input", Text(f"{a.samples_accepted}/{a.samples_in} accepted, {bad} rejected, "
                                     f"{a.gaps_bridged} gaps bridged, {a.restarts} restarts",
                                     style="yellow" if bad or a.restarts else ""))
    c = client.counters
    rej = c.get("crc_errors", 0) + c.get("signing_rejected", 0) + c.get("unknown_ids", 0) + c.get("mavlink1", 0)
    t.add_row("our link", Text(f"{c.get('frames', 0)} frames, {c.get('crc_errors', 0)} CRC, "
                               f"{c.get('signing_rejected', 0)} unsigned/bad sig, {c.get('unknown_ids', 0)} unknown",
                               style="yellow" if rej else ""))
    return t


def _inputs_table(mon, now):
    from rich.table import Table

    t = Table(title="IMU sources", title_justify="left", expand=True, box=None, padding=(0, 1))
    for c, j in (("#", "left"), ("imu", "left"), ("rate Hz", "right"), ("age", "right"), ("samples", "right"),
                 ("lost", "right"), ("bad", "right"), ("other", "right")):
        t.add_column(c, justify=j)
    if not mon.inputs:
        t.add_row("—", "", "", "", "", "", "", "")
    for i in sorted(mon.inputs):
        m, _ = mon.inputs[i]
        age = "—" if m.age_ms == 0xFFFFFFFF else f"{m.age_ms / 1000:.1f}s"
        bad = m.crc_errors + m.bad_bytes + m.incomplete
        other = m.mavlink1 + m.unknown_ids + m.signing_rejected + m.foreign_imu
        style = "bold" if m.active else "dim"
        if m.age_ms != 0xFFFFFFFF and m.age_ms > 500:
            style = "bold red"
        t.add_row(f"{'▶' if m.active else ' '}{i}", f"{m.imu_sysid}/{m.imu_compid}#{m.imu_instance}", f"{m.rate:.0f}", age,
                  str(m.samples), str(m.seq_lost), str(bad), str(other), style=style)
    return t


def _texts_panel(mon, rows: int):
    from rich.text import Text

    out = Text()
    for when, sev, text in list(mon.texts)[-rows:]:
        name = ("EMERG", "ALERT", "CRIT", "ERROR", "WARN", "NOTICE", "INFO", "DEBUG")[sev] if 0 <= sev < 8 else str(sev)
        out.append(time.strftime("%H:%M:%S ", time.localtime(when)), style="dim")
        out.append(f"{name:6s} {text}\n", style=SEVERITY_STYLE.get(sev, ""))
    return out if out.plain else Text("(no STATUSTEXT yet)", style="dim")


def _plots(mon):
    from ..monitor.textplot import TextPlot

    d = mon.series_since_start()
    ts, s = d["sigma"]
    tg, g = d["gyro_drift"]
    return (
        TextPlot("attitude 1σ (log): heading [′], tilt N/E [″]",
                 [("heading ′", ts, s["heading_amin"], "magenta"), ("tilt N ″", ts, s["tilt_n_asec"], "cyan"),
                  ("tilt E ″", ts, s["tilt_e_asec"], "blue")], log=True),
        TextPlot("gyro drift estimate [°/h]",
                 [("x", tg, g["x"], "red"), ("y", tg, g["y"], "green"), ("z", tg, g["z"], "yellow")]),
        TextPlot("gyro drift 1σ [°/h] (log)",
                 [("x", tg, g["sx"], "red"), ("y", tg, g["sy"], "green"), ("z", tg, g["sz"], "yellow")], log=True),
    )


class Cached:
    """A region drawn again only when its ``key`` (what it shows) or its size changed: rich
    renders tables and plots at a few ms each, and most of the screen changes at 1 Hz while the
    view refreshes at 10 (so the monitor stays light on a pad console over ssh)."""

    def __init__(self, store: dict, name: str, key, make):
        self.store, self.name, self.key, self.make = store, name, key, make

    def __rich_console__(self, console, options):
        from rich.segment import Segment

        full = (self.key, options.max_width, options.height)
        hit = self.store.get(self.name)
        if hit is None or hit[0] != full:
            hit = (full, console.render_lines(self.make(), options, pad=True))
            self.store[self.name] = hit
        lines = hit[1]
        for i, line in enumerate(lines):
            yield from line
            if i < len(lines) - 1:
                yield Segment.line()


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


def build_view(mon, client, endpoint, now, view_hz, height, cache=None, footer=""):
    from rich.layout import Layout
    from rich.panel import Panel

    store = cache if cache is not None else {}
    # the tables on the left need ~20 rows; what is left goes to STATUSTEXT (2..8 lines), and on a
    # small terminal (80x24 over ssh) the IMU sources move under the plots
    texts_rows = max(2, min(8, height - 30))
    small = height < 32
    c = client.counters
    n = mon.counts  # messages of each type so far: what a region shows changes only with them
    status_key = (n["SYS_STATUS"], n["ROCKETALIGN_ALIGN_STATUS"], c.get("frames", 0) // 200, c.get("crc_errors", 0),
                  c.get("signing_rejected", 0), c.get("unknown_ids", 0))
    root = Layout()
    root.split_column(Layout(name="head", size=4), Layout(name="body"), Layout(name="texts", size=texts_rows + 2),
                      Layout(name="foot", size=1))
    root["head"].update(_header(mon, endpoint, now, view_hz))
    body = root["body"]
    body.split_row(Layout(name="left", ratio=5), Layout(name="right", ratio=6))
    left = body["left"]
    inputs = Cached(store, "inputs", n["ROCKETALIGN_INPUT_STATUS"], lambda: _inputs_table(mon, now))
    left.split_column(
        Layout(Cached(store, "att", (n["ATTITUDE"], n["ROCKETALIGN_ALIGN_STATUS"]), lambda: _attitude_table(mon)), size=5),
        Layout(Cached(store, "drift", n["ROCKETALIGN_DRIFT_ESTIMATE"], lambda: _drift_table(mon)), size=6),
        *([Layout(Cached(store, "health", status_key, lambda: _health_table(mon, client)))] if small else
          [Layout(Cached(store, "health", status_key, lambda: _health_table(mon, client)), size=6), Layout(inputs)]))
    right = body["right"]
    plots_key = (mon.runs, mon.sigma.last_t, mon.gyro_drift.last_t)
    plots = {}

    def plot(i):
        if "p" not in plots:
            plots["p"] = _plots(mon)
        return plots["p"][i]

    right.split_column(*[Layout(Cached(store, f"plot{i}", plots_key, lambda i=i: plot(i))) for i in range(3)],
                       *([Layout(inputs, size=3 + max(len(mon.inputs), 1))] if small else []))
    root["texts"].update(Cached(store, "texts", n["STATUSTEXT"],
                                lambda: Panel(_texts_panel(mon, texts_rows), title="STATUSTEXT", title_align="left")))
    root["foot"].update(f"{footer}  [dim]q quit[/dim]" if footer else
                        "[dim]q quit · r r restart the alignment · plots: sensor time since it started[/dim]")
    return root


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
