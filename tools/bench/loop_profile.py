"""Where the gateway's CPU goes, wake-up by wake-up (``rocketalign bench-mavlink --profile-loop``).

The end-to-end benchmark (:mod:`.mavlink`) gives one figure per run, and on a shared machine
the same code gives figures 20-30 % apart an hour apart: it cannot tell where the time goes nor
separate two versions of one piece. This runs the gateway's loop in this process against the
benchmark's own sender (the paper run as HIGHRES_IMU, one datagram per sample), lets the
alignment reach its coarse phase, then records every wake-up's thread CPU, classed by what it
did:

* ``read``: IMU datagrams read and decoded;
* ``push``: samples handed to the core (with the carry's checks when a listen window opens);
* ``out``: an output sent (the attitude at 50 Hz, the other streams riding along);
* ``edge``: an epoch edge's work (the core's filters, the edge's estimates);
* ``svc``: housekeeping; ``gcs``: a ground station's datagram.

and, across all wake-ups, the thread CPU spent inside each piece of the work (:data:`PARTS`:
the core's blocks of epoch edges, its carry to the newest sample and its push; the output's
building, packing and sending; the reads, the batch take, the waits, the schedule and the
housekeeping). Each figure is divided by
the samples sent in the window: µs per message, comparable with the benchmark's. And the
gateway's own latency: from a sample leaving the sender to the attitude carried to it leaving
the gateway (the end-to-end figure adds the listener's wake-up and parse). The wrappers
that record this cost ~1-2 µs per wrapped call, so the totals read a few per cent above the
end-to-end figure's. No I/O but the loopback sockets of the run.

``skeleton=True`` (``--profile-loop --skeleton``) measures what the loop costs without the work
it exists for: after the warm-up, each attitude output sends one datagram built once (the
attitude messages as the real path made them at the window's start; the other streams not at
all), the samples read are taken and dropped, and the solution is frozen at the window's start
(the vehicle's 1 Hz heartbeat reads it), so neither the carry nor the blocks of epoch edges run. The wake-ups, the select, the reads and decodes, the take and the schedule stay as
they are. The difference from a normal run is what the alignment and its outputs cost on this
machine, cold caches included: a bound on what making them faster can save. There is no
alignment in that window, so no latency is timed.
"""

from __future__ import annotations

import collections
import socket
import time
from typing import Optional

import numpy as np

CLASSES = ("edge", "out", "push", "read", "gcs", "svc")
# the pieces of the loop's CPU, each exclusive of the others inside it
PARTS = ("edges", "carry", "push", "build", "pack", "send", "read", "take", "wait", "schedule", "service")


def _flagging(obj, name: str, flags: set, key: str) -> None:
    f = getattr(obj, name)

    def wrapped(*a, **k):
        flags.add(key)
        return f(*a, **k)

    setattr(obj, name, wrapped)


def _timing(obj, name: str, key: str, acc: dict, stack: list) -> None:
    """Add the thread CPU of calls to ``obj.name`` into ``acc[key]``, exclusive of the wrapped
    calls they make (those count under their own keys; a call nested in one of its own key
    counts once)."""
    f = getattr(obj, name)
    clock = time.thread_time_ns

    def wrapped(*a, **k):
        if stack and stack[-1][0] == key:
            return f(*a, **k)
        frame = [key, 0]  # (key, time of the wrapped calls inside)
        stack.append(frame)
        c0 = clock()
        try:
            return f(*a, **k)
        finally:
            dt = clock() - c0
            stack.pop()
            acc[key] += dt - frame[1]
            if stack:
                stack[-1][1] += dt

    setattr(obj, name, wrapped)


def _make_skeleton(gw) -> dict:
    """Replace the gateway's output and core hand-off by their bare minimum (see the module):
    returns the counts of what the replacements did. The datagram is built here, by the real
    path, before the measured window, and what the core had waiting is processed now, so the
    core does nothing in the window."""
    done = {"attitude_datagrams": 0, "samples_dropped": 0}
    gw.flush_input()
    sol = gw.solution()
    gw.solution = lambda: sol  # (the 1 Hz heartbeat and status read it: frozen, no carry)
    state = gw.vehicle_state()
    fixed = b"".join(gw.packer.pack(m) for st in gw.schedule.streams.values() if st.sync and st.interval is not None
                     for m in gw.vehicle.stream(st.msg_id, state))

    def emit_due(now, fresh_sample):
        if any(st.sync for st in gw.schedule.due(now, fresh_sample)):
            gw._send_all(fixed)
            done["attitude_datagrams"] += 1

    def push_input():
        b = gw.inputs.take()
        if b is not None:
            done["samples_dropped"] += len(b)

    gw._emit_due, gw._push_input = emit_due, push_input
    return done


def profile_loop(rate_hz: float, duration_s: float, warmup_s: Optional[float] = None,
                 alignment_update_s: Optional[float] = None, skeleton: bool = False) -> dict:
    """Profile the gateway's loop for ``duration_s`` at ``rate_hz`` after ``warmup_s`` (default:
    the end-to-end benchmark's, by when the attitude goes out), with the gateway's
    ``alignment_update_s`` (default: the setting's); ``skeleton``: without the alignment and
    its outputs (see the module)."""
    from ...config import Config
    from ...gateway.loop import Gateway
    from ..cli.common import align_config_for
    from .mavlink import WARMUP_S, _stream, make_frames

    warmup_s = WARMUP_S if warmup_s is None else warmup_s

    sc, t_sample, frames, hb = make_frames(rate_hz, duration_s + warmup_s + 1.0)
    cfg = Config()
    cfg.align = align_config_for(sc.replace(duration_s=900.0))
    if alignment_update_s is not None:
        cfg.gateway.alignment_update_s = alignment_update_s
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gw = Gateway(cfg, imu_specs=["udpin:127.0.0.1:0"], gcs_specs=[f"udpout:127.0.0.1:{gcs.getsockname()[1]}"])
    sender = None
    try:
        port = int(gw.addresses()["imu"][0].rsplit(":", 1)[1])
        flags: set = set()
        al, vehicle = gw.aligner, gw.vehicle
        for obj, name, key in ((gw.inputs, "read_source", "read"), (al, "push", "push"), (al, "peek", "push"),
                               (gw, "broadcast", "out"), (al, "flush", "edge"), (gw, "_service", "svc"),
                               (gw, "_read_gcs", "gcs")):
            _flagging(obj, name, flags, key)
        # thread CPU inside the pieces, each exclusive of the others inside it
        parts, stack = dict.fromkeys(PARTS, 0), []
        for obj, names, key in ((al, ("flush",), "edges"), (al, ("solution_now", "peek"), "carry"),
                                (al, ("push",), "push"), (vehicle, ("stream", "attitudes"), "build"),
                                (gw, ("broadcast",), "pack"), (gw, ("_send_all",), "send"),
                                (gw.inputs, ("read_source",), "read"), (gw.inputs, ("take",), "take"),
                                (gw, ("_wait",), "wait"), (gw, ("_next_poll", "_timeout", "_core_due"), "schedule"),
                                (gw, ("_service",), "service")):
            for name in names:
                _timing(obj, name, key, parts, stack)
        # the gateway's own latency: from the sample leaving the sender to the first datagram of
        # the output carried to it leaving the gateway (one clock: the sender is forked)
        sent_at, last_out, latency = [], [None], []
        send_all, pc = gw._send_all, time.perf_counter

        def timed_send_all(data):
            if not sent_at:
                sent_at.append((pc(), gw._sol))
            return send_all(data)

        gw._send_all = timed_send_all
        cost = collections.defaultdict(list)
        step, clock = gw.step, time.thread_time_ns

        def recorded_step(*a, **k):
            flags.clear()
            sent_at.clear()
            c0 = clock()
            step(*a, **k)
            cost["+".join(c for c in CLASSES if c in flags) or "idle"].append(clock() - c0)
            if "out" in flags and sent_at and sent_at[0][1] is not None and sent_at[0][1].time_s != last_out[0]:
                at, sol = sent_at[0]
                last_out[0] = sol.time_s
                j = int(np.searchsorted(t_sample, sol.time_s - 1e-6))
                if j < t_sample.size and abs(t_sample[j] - sol.time_s) < 1e-6 and np.isfinite(send_times[j]):
                    latency.append(at - send_times[j])

        sender, send_times, _ = _stream(("127.0.0.1", port), frames, hb, rate_hz)
        gw.run(warmup_s)
        skeleton_done = _make_skeleton(gw) if skeleton else None
        parts.update(dict.fromkeys(parts, 0))
        latency.clear()
        gw.step = recorded_step
        c0, w0 = time.process_time(), time.monotonic()
        gw.run(duration_s)
        cpu, wall = time.process_time() - c0, time.monotonic() - w0
        phase = gw.aligner.solution().phase
    finally:
        if sender is not None:
            sender.join(duration_s + warmup_s + 5.0)
            if sender.is_alive():
                sender.terminate()
        gw.close()
        gcs.close()
    n = max(int(round(wall * rate_hz)), 1)
    us = lambda ns: ns / n / 1e3  # noqa: E731  (ns over the window -> µs per message)
    wakes = {}
    for key, v in sorted(cost.items(), key=lambda kv: -sum(kv[1])):
        a = np.asarray(v, dtype=float)
        wakes[key] = {"per_s": a.size / wall, "median_us": float(np.median(a)) / 1e3, "mean_us": float(a.mean()) / 1e3,
                      "us_per_message": us(a.sum())}
    return {
        "rate_hz": rate_hz, "window_s": wall, "phase": phase, "skeleton": skeleton_done,
        "process_cpu_us_per_message": cpu / n * 1e6,
        "wakes_per_s": sum(len(v) for v in cost.values()) / wall,
        "loop_us_per_message": us(sum(sum(v) for v in cost.values())),
        # (edges: Aligner.flush; carry: solution_now and peek; push: Aligner.push; build: the
        # output's messages; pack: their framing (broadcast); send: the datagrams' system calls;
        # read: IMU sockets read and frames decoded; take: decoded rows into arrays; wait: the
        # select() calls, their return from sleep included; schedule: when to wake, read, flush;
        # service: the 20 Hz housekeeping)
        "parts_us_per_message": {k: us(v) for k, v in parts.items()},
        "wakes": wakes,
        "outputs_timed": len(latency),
        "latency_in_gateway_ms": {f"p{q:g}": float(np.percentile(latency, q)) * 1e3 if latency else None
                                  for q in (50, 90, 99)},
    }


def format_profile(p: dict) -> str:
    parts = p["parts_us_per_message"]
    rest = p["loop_us_per_message"] - sum(parts.values())
    sk = p.get("skeleton")
    what = (f"the skeleton only: {sk['attitude_datagrams']} prebuilt attitude datagrams sent, "
            f"{sk['samples_dropped']} samples dropped" if sk is not None else f"{p['phase']} phase")
    lines = [f"loop profile at {p['rate_hz']:g} Hz over {p['window_s']:.0f} s ({what}): "
             f"{p['process_cpu_us_per_message']:.1f} µs/message of process CPU, {p['wakes_per_s']:.0f} wake-ups/s",
             f"  of the loop's {p['loop_us_per_message']:.1f} µs/message: "
             + ", ".join(f"{k} {v:.1f}" for k, v in parts.items()) + f", the rest (scheduling, bookkeeping) {rest:.1f}"]
    lat = p["latency_in_gateway_ms"]
    if lat["p50"] is not None:
        lines.append(f"  sample leaving the sender to its attitude leaving the gateway ({p['outputs_timed']} outputs): "
                     + ", ".join(f"{k} {v:.2f} ms" for k, v in lat.items()))
    for key, w in p["wakes"].items():
        lines.append(f"  {key:24s} {w['per_s']:7.1f}/s  median {w['median_us']:7.1f} µs  mean {w['mean_us']:7.1f} µs"
                     f"  -> {w['us_per_message']:5.1f} µs/message")
    return "\n".join(lines)
