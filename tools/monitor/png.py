"""The monitor's plots as a PNG (matplotlib): the series the terminal view draws (attitude 1-sigma,
gyro drift estimates with their 1-sigma) over the sensor time of the current (last) alignment,
plus the accelerometer bias estimates and the attitude itself."""

from __future__ import annotations

import math

import numpy as np


def write_png(mon, path, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = mon.series_since_start()
    fig, axes = plt.subplots(3, 2, figsize=(12, 10), sharex=True)
    ts, s = d["sigma"]
    ax = axes[0, 0]
    ax.semilogy(ts, s["heading_amin"] * 60.0, label="heading")
    ax.semilogy(ts, s["tilt_n_asec"], label="tilt about N")
    ax.semilogy(ts, s["tilt_e_asec"], label="tilt about E")
    ax.set_ylabel("attitude 1σ [arcsec]")
    ax.legend(loc="upper right")

    tb, b = d["accel_bias"]
    ax = axes[0, 1]
    for k, axis in enumerate(("x", "y")):
        ax.plot(tb, b[axis], color=f"C{k + 3}", label=f"accel {axis} (FRD)")
        ax.fill_between(tb, b[axis] - b["s" + axis], b[axis] + b["s" + axis], color=f"C{k + 3}", alpha=0.15)
    ax.set_ylabel("accelerometer bias ±1σ [µg]")
    ax.legend(loc="upper right")

    tg, g = d["gyro_drift"]
    for k, (ax, axis) in enumerate(((axes[1, 0], "x"), (axes[1, 1], "y"), (axes[2, 0], "z"))):
        ax.plot(tg, g[axis], color=f"C{k}", label=f"gyro {axis} (FRD)")
        ax.fill_between(tg, g[axis] - g["s" + axis], g[axis] + g["s" + axis], color=f"C{k}", alpha=0.2, label="±1σ")
        ax.set_ylabel("drift estimate [°/h]")
        ax.legend(loc="upper right")

    te, e = d["euler"]
    ax = axes[2, 1]
    if te.size:
        h0 = float(np.median(e["heading_deg"]))
        ax.plot(te, e["roll_deg"], label="roll")
        ax.plot(te, e["pitch_deg"], label="pitch")
        ax.plot(te, (e["heading_deg"] - h0 + 180.0) % 360.0 - 180.0, label=f"heading − {h0:.3f}°")
        ax.legend(loc="upper right")
    ax.set_ylabel("attitude [deg]")
    for ax in axes[-1]:
        ax.set_xlabel("IMU time since the alignment started [s]")
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    a = mon.attitude_deg()
    sub = f"phase {mon.phase}, alignments {mon.runs}"
    if a is not None:
        hs = a["sigma_heading_asec"]
        sub += f"; heading {a['heading']:.4f}° ± {hs / 60.0:.2f}′" if hs is not None and math.isfinite(hs) else ""
    fig.suptitle(f"{title}\n{sub}" if title else sub)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
