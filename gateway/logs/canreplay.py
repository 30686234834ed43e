"""A CAN log back onto a bus (``rocketalign replay LOG --to can:IFACE:CHANNEL``): the frames of
any log :class:`~.canlog.LogMessages` reads, sent with their recorded timing (python-can's
MessageSync; ``speed`` scales it) or as fast as possible, and how late each frame left."""

from __future__ import annotations

import gc
import math
import time

import numpy as np

from .canlog import LogMessages, _reason


def replay_to_bus(path, spec: str, speed: float = 1.0, settings=None, quiet: bool = False) -> int:
    """Send a log's frames on a bus with their recorded timing (``speed`` times real time; 0 =
    as fast as possible). Prints a summary with the lateness of the frames; returns 0 if every
    frame was sent, 1 otherwise."""
    res = replay_frames(path, spec, speed, settings)
    if not quiet:
        lat = res["lateness_ms"]
        print(f"replayed {res['sent']} frames of {path} onto {res['bus']} in {res['duration_s']:.2f} s "
              f"(speed {speed:g}); lateness p50 {lat['p50']:.3f} ms, p99 {lat['p99']:.3f} ms, "
              f"max {lat['max']:.3f} ms; send errors {res['send_errors']}; skipped lines {res['log']['skipped_lines']}")
        for p in res["log"].get("problems", []):
            print(f"  {path}: {p}")
    return 0 if res["send_errors"] == 0 and res["sent"] > 0 else 1


def replay_frames(path, spec: str, speed: float = 1.0, settings=None) -> dict:
    """The work of :func:`replay_to_bus`; returns its figures."""
    import can

    from ..can.source import bus_arguments, open_bus

    if not (speed >= 0 and math.isfinite(speed)):
        raise ValueError(f"speed must be >= 0, got {speed}")
    msgs = LogMessages(path)
    iface, channel, kw, _ = bus_arguments(spec, settings)
    if (iface or "") in ("socketcan", "virtual"):
        kw.setdefault("fd", True)  # so that FD frames in the log can be sent
    bus = open_bus(iface, channel, kw)
    late = []
    sent = errors = 0
    last_error = ""
    t_start = None

    def scaled():
        first = None
        for m in msgs:
            if m.is_error_frame:
                continue
            if first is None:
                first = m.timestamp
            if speed > 0:
                m.timestamp = first + (m.timestamp - first) / speed
            yield m

    stream = can.MessageSync(scaled(), timestamps=True) if speed > 0 else scaled()
    t_first = None
    gc_was = gc.isenabled()
    gc.disable()  # a collection in the middle of a timed replay is a late frame
    try:
        for m in stream:
            now = time.perf_counter()
            if t_first is None:
                t_first, ts0, t_start = now, m.timestamp, now
            m.channel = None
            try:
                bus.send(m, timeout=0.5)
                sent += 1
            except (can.CanError, OSError) as e:
                errors += 1
                last_error = _reason(e)
            if speed > 0:
                late.append(time.perf_counter() - (t_first + (m.timestamp - ts0)))
    finally:
        if gc_was:
            gc.enable()
        bus.shutdown()
    dur = time.perf_counter() - t_start if t_start is not None else 0.0
    lat = np.array(late) * 1e3 if late else np.zeros(1)
    out = {
        "bus": f"{iface}:{channel}",
        "sent": sent,
        "send_errors": errors,
        "duration_s": dur,
        "lateness_ms": {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
                        "max": float(lat.max())},
        "log": msgs.status(),
    }
    if last_error:
        out["last_error"] = last_error
    return out
