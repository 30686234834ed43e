"""The simulated CAN IMU: the simulator's samples as our DBC frames (classic or FD) or DroneCAN
RawIMU on a python-can bus, in real time (or ``speed`` times it; 0 = as fast as the bus takes
them), through the one fault model (:mod:`rocketalign.sim.faults`).

Sample-level faults act on the samples before they are integrated and encoded (NaN fields go
out as the frame set's "no data", repeated / stepped-back stamps as such, a pause as samples
not sent - the sensor's sample count runs on through it, as a real IMU's does); frame-level
faults act on the encoded frames (drop, duplicate, swap with the next, flip one bit).

At the end a JSON summary goes to stdout (``sim-imu: {...}``): samples, frames sent, send
errors, how late the frames left (wall clock against the schedule), and the injected faults,
so a test in another process can check a receiver's counters against them.
"""

from __future__ import annotations

import collections
import json
import time

import numpy as np

from ...sim.faults import FaultInjector
from ...sim.imu import SimulatedImu

CHUNK_S = 0.05  # samples generated and encoded per block
SEND_TIMEOUT_S = 0.5


class FrameFaults:
    """Applies the FaultInjector (which works on bytes) to (arbitration_id, data) frames.

    The injector hands back the very objects it was given, except a corrupted frame, which is a
    new object one bit away from the frame it came from; its identifier is recovered from that
    frame (the identifier itself is never corrupted: on a real bus the controller's CRC protects
    it, so a receiver sees payload corruption, which our end-to-end CRC must catch)."""

    def __init__(self, injector: FaultInjector):
        self.inj = injector
        self._recent = collections.OrderedDict()  # id(data) -> (arbitration_id, data)

    def apply(self, frames):
        for fid, d in frames:
            self._recent[id(d)] = (fid, d)
        while len(self._recent) > 256:
            self._recent.popitem(last=False)
        out = []
        for d in self.inj.frames([d for _, d in frames]):
            hit = self._recent.get(id(d))
            if hit is not None and hit[1] is d:
                out.append((hit[0], d))
            else:
                out.append((self._origin(d), d))
        return out

    def flush(self):
        """Frames still held back for reordering."""
        out = []
        for d in self.inj.flush():
            hit = self._recent.get(id(d))
            out.append((hit[0] if hit is not None and hit[1] is d else self._origin(d), d))
        return out

    def _origin(self, d) -> int:
        v = int.from_bytes(d, "little")
        for fid, orig in reversed(self._recent.values()):
            if len(orig) == len(d) and (int.from_bytes(orig, "little") ^ v).bit_count() == 1:
                return fid
        return next(reversed(self._recent.values()))[0]


def run_can_imu(spec, can_format, scenario, seed, speed, faults, settings=None) -> int:
    """``rocketalign sim-imu --can SPEC``: the run on a bus; ``settings``: the [can] table
    (CanSettings) for what the endpoint leaves open. Prints the JSON summary; 0 when every
    frame went out."""
    import can

    from ...gateway.can.formats import FormatEncoder, check_format
    from ...gateway.can.settings import CanSettings
    from ...gateway.can.source import bus_arguments, open_bus

    settings = settings if settings is not None else CanSettings()
    fmt = check_format(can_format)
    if not speed >= 0:
        raise ValueError(f"--speed must be >= 0, got {speed}")
    iface, channel, kw, ours = bus_arguments(spec, settings, fd=fmt == "dbc-fd")
    bus = open_bus(iface, channel, kw)
    where = f"{iface or '(python-can config)'}:{channel or '(python-can config)'}"
    imu = SimulatedImu(scenario, seed)
    dt = 1.0 / scenario.rate_hz
    inj = FaultInjector(faults)
    ff = FrameFaults(inj)
    enc = FormatEncoder(fmt, int(ours.get("node", ours.get("node_id", settings.node_id))), bus=bus)
    node, extended, is_fd = enc.node_id, enc.extended, enc.fd
    stats = {"samples": 0, "frames_sent": 0, "send_errors": 0}
    late = []
    last_error = ""

    def send(frames, due=None):
        nonlocal last_error
        for fid, data in frames:
            msg = can.Message(arbitration_id=fid, data=data, is_extended_id=extended, is_fd=is_fd and len(data) > 8,
                              bitrate_switch=False)
            for attempt in range(20):
                try:
                    bus.send(msg, timeout=SEND_TIMEOUT_S)
                    stats["frames_sent"] += 1
                    break
                except (can.CanError, OSError) as e:  # e.g. ENOBUFS on a full queue: wait, retry
                    last_error = f"{type(e).__name__}: {e}"
                    time.sleep(0.001)
            else:
                stats["send_errors"] += 1
        if due is not None:
            late.append(time.perf_counter() - due)

    k0 = 0
    t_first = scenario.t0_s
    per_chunk = max(1, int(round(CHUNK_S * scenario.rate_hz)))
    start = time.perf_counter() + 0.05
    next_service = 0.0
    try:
        while not imu.done:
            c = imu.next_chunk(per_chunk)
            n = c.t.size
            counts = np.arange(k0, k0 + n)
            k0 += n
            s = inj.spec
            keep = np.ones(n, bool)
            if s.pause_at_s is not None and s.pause_s > 0:  # the injector's pause rule, to keep the counts
                keep &= ~((c.t >= s.pause_at_s) & (c.t < s.pause_at_s + s.pause_s))
            t_sched = c.t[keep]
            t, g, a = inj.samples(c.t, c.gyro, c.accel)
            per = enc.encode(t, g, a, dt, counts=counts[keep])
            for i, frames in enumerate(per):
                due = None
                if speed > 0:
                    due = start + (t_sched[i] + 0.5 * dt - t_first) / speed
                    wait = due - time.perf_counter()
                    if wait > 0:
                        time.sleep(wait)
                send(ff.apply(frames), due)
                stats["samples"] += 1
            if enc.format == "dronecan" and time.perf_counter() >= next_service:
                next_service = time.perf_counter() + 0.1
                send(enc.service())  # NodeStatus, GetNodeInfo responses: not faulted
        send(ff.flush())
    except KeyboardInterrupt:
        pass
    finally:
        try:
            bus.shutdown()
        except Exception:
            pass
    lat = np.array(late) * 1e3 if late else np.zeros(1)
    summary = {
        "bus": where, "format": fmt, "node_id": node, "rate_hz": scenario.rate_hz, **stats,
        "lateness_ms": {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)), "max": float(lat.max())},
        "faults": inj.counters.as_dict(),
    }
    if last_error:
        summary["last_error"] = last_error
    print("sim-imu: " + json.dumps(summary), flush=True)
    return 0 if stats["send_errors"] == 0 else 1
