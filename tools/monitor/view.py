"""The monitor's screen: rich tables, plots and panels built from a
:class:`~rocketalign.gateway.mavlink.monitor.AlignmentMonitor` state and the client's counters
(``rocketalign monitor`` draws it; tests build it without a terminal)."""

from __future__ import annotations

import math
import time

SEVERITY_STYLE = {0: "bold red", 1: "bold red", 2: "bold red", 3: "red", 4: "yellow", 5: "cyan", 6: "", 7: "dim"}
PHASE_STYLE = {"waiting": "dim", "warmup": "yellow", "coarse": "yellow", "fine": "cyan", "aligned": "bold green"}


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
