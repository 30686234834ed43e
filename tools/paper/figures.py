"""Figures of the paper reproduction (matplotlib, written as PNG; never committed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...align.stages import Ib0Stage
from ...align.config import AlignConfig
from ...align.strapdown import epoch_increments
from ...sim.imu import SimulatedImu
from ...sim.scenario import Scenario

COLORS = {"none/ib0": "tab:red", "paper/ib0": "tab:orange", "paper/final": "tab:brown",
          "ours/ib0": "tab:blue", "ours/final": "tab:green"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _fig_drift_axes(runs_by_seed, truth, field, names, color, title, path):
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for si, seed in enumerate(sorted(runs_by_seed)):
        r = runs_by_seed[seed]["ours"]
        est, sig = getattr(r, field), getattr(r, field + "_sigma")
        ok = np.isfinite(est[:, 0])
        for i, ax in enumerate(axes):
            ax.plot(r.t[ok] / 60, est[ok, i], lw=0.8, color=color, alpha=1.0 if si == 0 else 0.35,
                    label="estimate" if si == 0 else None)
            if si == 0:
                ax.fill_between(r.t[ok] / 60, est[ok, i] - sig[ok, i], est[ok, i] + sig[ok, i], color=color,
                                alpha=0.15, label="±1σ (seed %d)" % seed)
    for i, ax in enumerate(axes):
        ax.axhline(truth[i], color="k", ls="--", lw=1, label="truth")
        ax.set_ylabel(names[i], fontsize=8)
        ax.set_ylim(truth[i] - 0.04, truth[i] + 0.04)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [min]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def fig_drift(runs_by_seed, sc: Scenario, path: Path):
    """Fig. 5: gyro drift estimates (body axes) against time, truth and +-1 sigma."""
    _fig_drift_axes(runs_by_seed, np.asarray(sc.gyro_drift_dph), "drift", [f"ε_{a} [°/h]" for a in "xyz"],
                    "tab:blue", f"Gyro drift estimates, {len(runs_by_seed)} seeds (cf. paper Fig. 5)", path)


def fig_drift_enu(runs_by_seed, sc: Scenario, path: Path):
    """Drift estimates resolved in ENU: the north component converges, the east one cannot
    (it is indistinguishable from a heading error), the up one only weakly."""
    from ...align.rotations import dcm_from_euler

    c = dcm_from_euler(np.radians([sc.pitch0_deg, sc.roll0_deg, sc.yaw0_deg]))
    names = [f"ε {n} [°/h]" for n in ("east (unobservable)", "north (observable)", "up (weakly observable)")]
    _fig_drift_axes(runs_by_seed, c @ np.asarray(sc.gyro_drift_dph), "drift_enu", names, "tab:green",
                    "Gyro drift estimates resolved in east-north-up", path)


def fig_fir(sc: Scenario, seed: int, cfg: AlignConfig, path: Path, span_s=(60.0, 90.0)):
    """Fig. 6: 30 s of specific force (i_b0 axes, centrifugal term removed) before and after the
    FIR, the output shifted back by its group delay."""
    plt = _plt()
    cfg = cfg.replace(lever_arm_mode="centrifugal")
    imu = SimulatedImu(sc.replace(duration_s=span_s[1] + 60.0), seed)
    d = imu.next_chunk(imu.n_total)
    edges = d.t[0] + np.arange(0.0, d.t[-1] - d.t[0], 1.0 / cfg.epoch_hz)
    dth, dv = epoch_increments(d.t, d.gyro, d.accel, edges, cfg.lever_arm_m, "centrifugal")
    st = Ib0Stage(cfg, 1.0 / cfg.epoch_hz)
    from ...align.rotations import quat_from_rotvec, quat_propagate, quat_to_dcm

    q = quat_propagate(np.array([1.0, 0, 0, 0]), quat_from_rotvec(dth))[:-1]
    raw = np.einsum("kij,kj->ki", quat_to_dcm(q), dv) * cfg.epoch_hz
    filt = st.fir(raw)
    dly = st.delay
    tt = edges[:-1] + 0.5 / cfg.epoch_hz
    sel = (tt >= span_s[0]) & (tt < span_s[1])
    idx = np.flatnonzero(sel)
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for i, ax in enumerate(axes):
        base = np.mean(filt[idx + dly, i])
        ax.plot(tt[sel], raw[sel, i] - base, "r--", lw=0.8, label="before FIR")
        ax.plot(tt[sel], filt[idx + dly, i] - base, "b", lw=1.2, label="after FIR (delay removed)")
        ax.set_ylabel(f"f_{'xyz'[i]} - mean [m/s²]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"Specific force in i_b0 axes before/after the Kaiser FIR "
                 f"({st.design.numtaps} taps, delay {st.design.delay_s:.1f} s) (cf. paper Fig. 6)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def fig_errors(runs_by_seed, which: int, path: Path, title: str, unit: str, levels=None):
    """Figs. 7-9: |error| against time over the seeds for each compensation level."""
    from .experiments import LEVEL_LABELS

    plt = _plt()
    levels = levels or ["none/ib0", "paper/ib0", "ours/ib0", "ours/final"]
    fig, ax = plt.subplots(figsize=(8, 5))
    for key in levels:
        lv, kind = key.split("/")
        for si, seed in enumerate(sorted(runs_by_seed)):
            if lv not in runs_by_seed[seed]:
                continue
            r = runs_by_seed[seed][lv]
            e = np.abs(getattr(r, kind)[:, which])
            ax.semilogy(r.t / 60, e, color=COLORS[key], lw=0.7, alpha=0.8, label=LEVEL_LABELS[key] if si == 0 else None)
    ax.set_xlabel("time [min]")
    ax.set_ylabel(f"|error| [{unit}]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
