"""One output period's work on a warm cache, piece by piece (``rocketalign bench-mavlink --hot-period``).

End to end (:mod:`.mavlink`) and in the loop (:mod:`.loop_profile`) the same code varies by
20-40 % from run to run on a shared VM, because what a wake-up costs there is mostly fetching
its code and data again after a pause. A change that trims a piece by a few microseconds is
lost in that. This measures the pieces themselves, back to back: the gateway (a real
:class:`~rocketalign.gateway.loop.Gateway`, udpin IMU and udpout ground station on loopback) is
given one output period of HIGHRES_IMU datagrams at a time by this process, and each piece of
what the loop does for them is timed on its own (``time.perf_counter``), median over the
periods:

* ``read``: the IMU socket read and decoded (every datagram of the period);
* ``push``: the samples handed to the core;
* ``solution``: the solution carried to the newest sample (the carry's row checks and rotation);
* ``attitude``: ATTITUDE_QUATERNION and ATTITUDE built (``Vehicle.attitudes``, from the
  fields the loop hands it: no ``VehicleState`` for an output of attitudes alone);
* ``send``: both packed and sent;
* ``flush``: a block of epoch edges processed (per block: 2 a second at the default
  ``alignment_update_s``).

The periods start after the paper run's 12 s of warm-up (the coarse phase), as in the
end-to-end benchmark. Hot figures are lower bounds of what the loop pays; they tell whether a
change removed work, not what a cold wake-up costs. Loopback only; every loop bounded.
"""

from __future__ import annotations

import select
import socket
import statistics
import time

PIECES = ("read", "push", "solution", "attitude", "send")


def hot_period(rate_hz: float, periods: int = 300, attitude_hz: float = 50.0) -> dict:
    """Median µs of each piece over ``periods`` output periods at ``rate_hz`` (coarse phase)."""
    from ...config import Config
    from ...gateway.loop import Gateway
    from ..cli.common import align_config_for
    from .mavlink import WARMUP_S, make_frames

    per = int(round(rate_hz / attitude_hz))
    warm = int(round(WARMUP_S * attitude_hz))
    sc, _, frames, _ = make_frames(rate_hz, (warm + periods + 2) / attitude_hz)
    cfg = Config()
    cfg.align = align_config_for(sc.replace(duration_s=900.0))
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.setblocking(False)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gw = Gateway(cfg, imu_specs=["udpin:127.0.0.1:0"], gcs_specs=[f"udpout:127.0.0.1:{gcs.getsockname()[1]}"])
    try:
        imu = ("127.0.0.1", int(gw.addresses()["imu"][0].rsplit(":", 1)[1]))
        ml, inp, src = gw.ml, gw.inputs, gw.inputs.sources[0]
        att_ids = (ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, ml.MAVLINK_MSG_ID_ATTITUDE)
        times = {k: [] for k in PIECES + ("flush",)}
        pc = time.perf_counter
        sent = 0

        def drain():
            for _ in range(10_000):
                try:
                    gcs.recv(65536)
                except BlockingIOError:
                    return

        for k in range(warm + periods):
            for fr in frames[sent:sent + per]:
                tx.sendto(fr, imu)
            sent += per
            # every datagram of the period in the socket before the read (bounded wait)
            select.select([src.fileno()], [], [], 0.1)
            time.sleep(0.0003)
            marks = [pc()]
            inp.read_source(0)
            gw._fed(True)
            marks.append(pc())
            gw._push_input()
            marks.append(pc())
            gw.solution()
            marks.append(pc())
            msgs = gw.vehicle.attitudes(att_ids, gw.solution(), inp.fresh(), gw.mounting, inp.last_gyro)
            marks.append(pc())
            gw.broadcast(msgs)
            marks.append(pc())
            measured = k >= warm
            if measured:
                for name, a, b in zip(PIECES, marks, marks[1:]):
                    times[name].append(b - a)
            if gw._core_due():
                a = pc()
                gw.flush_input()
                if measured:
                    times["flush"].append(pc() - a)
            drain()
        counters = src.counters()
        med = {k: 1e6 * statistics.median(v) for k, v in times.items() if v}
        per_period = sum(med[k] for k in PIECES)
        flushes_per_period = len(times["flush"]) / periods
        return {
            "rate_hz": rate_hz, "samples_per_period": per, "periods": periods, "phase": gw.aligner.phase_processed,
            "samples_taken": counters.get("samples"), "samples_sent": sent,
            "hot_us": med, "period_us": per_period,
            "flushes_per_period": flushes_per_period,
            "us_per_message": (per_period + flushes_per_period * med.get("flush", 0.0)) / per,
        }
    finally:
        gw.close()
        gcs.close()
        tx.close()


def format_hot_period(r: dict) -> str:
    h = r["hot_us"]
    parts = ", ".join(f"{k} {h[k]:.1f}" for k in PIECES)
    fl = f"; a block of edges {h['flush']:.0f} µs, {r['flushes_per_period']:.2f} per period" if "flush" in h else ""
    return (f"hot output period at {r['rate_hz']:g} Hz ({r['samples_per_period']} samples, {r['phase']} phase, "
            f"median of {r['periods']}): {parts} = {r['period_us']:.1f} µs{fl}; "
            f"{r['us_per_message']:.1f} µs per message with the edges")
