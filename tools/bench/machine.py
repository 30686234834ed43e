"""What this machine charges for the gateway's kind of work, so that benchmark figures from
different machines (and days) can be compared.

The gateway works in short episodes 50-200 times a second: read the datagrams waiting,
decode, push, carry the attitude, send. Between them it sleeps. On a shared virtual machine
the caches do not survive a sleep of milliseconds (other tenants run on the same cores), so
the same episode costs several times what it costs back to back; a benchmark that loops over
the work hot (``rocketalign bench``) does not see that, and a process with a small footprint
(a C router) has less to fetch again. :func:`cold_episode_probe` measures it with our own code: one episode (20 HIGHRES_IMU
frames decoded into the source's block and taken as one batch) run back to back, and run after
an idle pause.
"""

from __future__ import annotations

import time

import numpy as np


def cold_episode_probe(pauses_s=(0.001, 0.02), reps: int = 200) -> dict:
    """CPU time [µs] of one decode-and-take episode, hot and after each pause (median of
    ``reps``), with the ratios cold/hot."""
    from ...gateway.mavlink.source import HighresImuDecoder
    from .mavlink import make_frames

    _, _, frames, _ = make_frames(1000.0, 1.0)
    frames = frames[:20]
    dec = HighresImuDecoder()
    clock = time.thread_time

    def episode() -> float:
        c0 = clock()
        for f in frames:
            dec.fast.scan(f, 0, None, None)
        dec.take_batch()
        return clock() - c0

    for _ in range(50):  # (first calls: imports, allocations)
        episode()
    hot = float(np.median([episode() for _ in range(reps)])) * 1e6
    out = {"episode": "20 HIGHRES_IMU frames decoded and taken as one batch", "hot_us": hot}
    for pause in pauses_s:
        cold = []
        for _ in range(max(20, reps // 4)):
            time.sleep(pause)
            cold.append(episode())
        us = float(np.median(cold)) * 1e6
        out[f"after_{pause * 1e3:g}ms_us"] = us
        out[f"after_{pause * 1e3:g}ms_ratio"] = us / hot if hot > 0 else None
    return out


def format_probe(p: dict) -> str:
    cold = [(k[len("after_"):-len("_us")], v, p[k[:-3] + "_ratio"]) for k, v in p.items()
            if k.startswith("after_") and k.endswith("_us")]
    return (f"{p['episode']}: {p['hot_us']:.0f} µs back to back; "
            + "; ".join(f"after {name} idle {us:.0f} µs ({ratio:.1f}x)" for name, us, ratio in cold))
