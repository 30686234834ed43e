"""Reproducible experiments: the paper's Figs 5-9 and its table, the design measurements
behind the defaults, the observability analysis. Pure functions returning data; figures and
files are written by the ``paper`` / ``experiment`` commands."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...align import earth
from ...align import observability as ob
from ...align.aligner import Aligner
from ...align.config import AlignConfig
from ...align.kalman import process_noise_psd, system_matrix
from ...align.rotations import dcm_from_euler
from ...align.units import ARCSEC, DPH, UG
from ...sim.imu import SimulatedImu
from ...sim.motion import kinematics
from ...sim.scenario import Scenario, preset
from . import report
from ..cli.common import align_config_for


#: the compensation levels of the paper's Figs 7-9, and the paper's own lever-arm variant
LEVELS = {
    "none": dict(lever_arm_mode="none", fir_frame="off"),
    "paper": dict(lever_arm_mode="centrifugal", fir_frame="ib0", coarse_prefilter=True),
    "ours": {},
}
LEVEL_LABELS = {
    "none/ib0": "no compensation (i_b0)",
    "paper/ib0": "lever arm, paper's split: centrifugal + FIR (i_b0)",
    "paper/final": "paper's split + Kalman drift compensation",
    "ours/ib0": "lever arm, exact eq. (9) integral + FIR (i_b0)",
    "ours/final": "exact lever arm + Kalman drift compensation (rocketalign)",
}


@dataclass
class RunRecord:
    """Error time series of one run of one configuration."""

    t: np.ndarray  # s
    final: np.ndarray  # (n, 3) pitch ", roll ", heading ' of the main solution (nan before coarse)
    ib0: np.ndarray  # (n, 3) the same for the i_b0 solution
    drift: np.ndarray  # (n, 3) °/h
    drift_sigma: np.ndarray  # (n, 3)
    drift_enu: np.ndarray  # (n, 3) °/h, east north up
    drift_enu_sigma: np.ndarray  # (n, 3)
    phase: list
    coarse: dict
    recomputed: dict  # the paper's final step: i_b0 recomputed with the drift removed
    solution: object = None


def _errs(c, c_true):
    if c is None:
        return np.full(3, np.nan)
    e = report.attitude_errors(c, c_true)
    return np.array([e["pitch_arcsec"], e["roll_arcsec"], e["heading_arcmin"]])


def run_record(sc: Scenario, seed: int, cfg: AlignConfig, step_s: float = 1.0, imu=None, data=None) -> RunRecord:
    """Stream a run through the aligner ``step_s`` at a time, recording errors against truth."""
    imu = imu or SimulatedImu(sc, seed)
    if data is None:
        data = imu.next_chunk(imu.n_total)
    al = Aligner(cfg)
    n_step = max(1, int(round(step_s * sc.rate_hz)))
    ts, fin, i0, dr, ds, de, des, ph = [], [], [], [], [], [], [], []
    for a in range(0, data.t.size, n_step):
        b = min(a + n_step, data.t.size)
        al.push(data.t[a:b], data.gyro[a:b], data.accel[a:b])
        s = al.solution()
        if s.c_b_n is None and s.ib0_c_b_n is None:
            continue
        ct = imu.truth_at(s.time_s)[0][0]
        ts.append(s.time_s)
        fin.append(_errs(s.c_b_n, ct))  # the pipeline's output: i_b0 until the fine phase starts
        i0.append(_errs(s.ib0_c_b_n, ct))
        dr.append(s.gyro_drift_dph)
        ds.append(s.gyro_drift_sigma_dph)
        enu, enu_s = s.gyro_drift_enu()
        de.append(enu)
        des.append(enu_s)
        ph.append(s.phase)
    s = al.solution()
    coarse = {}
    if s.coarse_c_b_n is not None:
        e = _errs(s.coarse_c_b_n, imu.truth_at(s.coarse_time_s)[0][0])
        coarse = {"time_s": s.coarse_time_s, "pitch_arcsec": e[0], "roll_arcsec": e[1], "heading_arcmin": e[2]}
    rec = {}
    c_rec = al.recompute_ib0_drift_compensated()
    if c_rec is not None:
        e = _errs(c_rec, imu.truth_at(s.time_s)[0][0])
        rec = {"pitch_arcsec": e[0], "roll_arcsec": e[1], "heading_arcmin": e[2]}
    return RunRecord(np.array(ts), np.array(fin), np.array(i0), np.array(dr), np.array(ds), np.array(de),
                     np.array(des), ph, coarse, rec, s)


def level_runs(sc: Scenario, seed: int, step_s: float = 1.0, levels=("none", "paper", "ours")) -> dict:
    """The compensation levels on one simulated run (the same samples for every level)."""
    imu = SimulatedImu(sc, seed)
    data = imu.next_chunk(imu.n_total)
    base = align_config_for(sc)
    return {lv: run_record(sc, seed, base.replace(**LEVELS[lv]), step_s, imu, data) for lv in levels}


def at_time(rec: RunRecord, t: float, which: str = "final"):
    arr = getattr(rec, which)
    i = int(np.argmin(np.abs(rec.t - t)))
    return arr[i]


def summarise(runs_by_seed: dict, sc: Scenario, times=(120.0, 900.0)) -> dict:
    """Table of the paper experiment: per level and time, mean |error| and max |error| over
    seeds, improvement ratios, drift against truth, floors."""
    out = {"floors": report.scenario_floors(sc), "seeds": sorted(runs_by_seed), "levels": {}}
    keys = [("none", "ib0"), ("paper", "ib0"), ("paper", "final"), ("ours", "ib0"), ("ours", "final")]
    for lv, which in keys:
        if lv not in next(iter(runs_by_seed.values())):
            continue
        entry = {}
        for t in times:
            e = np.array([at_time(runs_by_seed[s][lv], t, which) for s in runs_by_seed])
            entry[f"{t:g}s"] = {
                "pitch_arcsec_rms": float(np.sqrt(np.nanmean(e[:, 0] ** 2))),
                "roll_arcsec_rms": float(np.sqrt(np.nanmean(e[:, 1] ** 2))),
                "heading_arcmin_rms": float(np.sqrt(np.nanmean(e[:, 2] ** 2))),
                "pitch_arcsec_max": float(np.nanmax(np.abs(e[:, 0]))),
                "roll_arcsec_max": float(np.nanmax(np.abs(e[:, 1]))),
                "heading_arcmin_max": float(np.nanmax(np.abs(e[:, 2]))),
            }
        out["levels"][f"{lv}/{which}"] = entry
    # improvement ratios at the last time (RMS), relative to the previous level
    t_end = f"{times[-1]:g}s"
    lv = out["levels"]
    chain = [k for k in ("none/ib0", "ours/ib0", "ours/final") if k in lv]
    ratios = {}
    for a, b in zip(chain, chain[1:]):
        ratios[f"{a} -> {b}"] = {
            q: lv[a][t_end][f"{q}_rms"] / max(lv[b][t_end][f"{q}_rms"], 1e-12)
            for q in ("pitch_arcsec", "roll_arcsec", "heading_arcmin")
        }
    if "paper/ib0" in lv and "paper/final" in lv:
        ratios["paper/ib0 -> paper/final"] = {
            q: lv["paper/ib0"][t_end][f"{q}_rms"] / max(lv["paper/final"][t_end][f"{q}_rms"], 1e-12)
            for q in ("pitch_arcsec", "roll_arcsec", "heading_arcmin")
        }
    out["improvement_ratios"] = ratios
    # the paper's final step (recomputation), for our lever arm
    rec = [runs_by_seed[s]["ours"].recomputed for s in runs_by_seed if runs_by_seed[s]["ours"].recomputed]
    if rec:
        out["recomputed_ib0_drift_compensated"] = {
            q: float(np.sqrt(np.mean([r[q] ** 2 for r in rec]))) for q in ("pitch_arcsec", "roll_arcsec", "heading_arcmin")
        }
    # drift estimates against truth at the end (body axes), and the north component at 720 s
    truth = np.asarray(sc.gyro_drift_dph)
    c_nom = dcm_from_euler(np.radians([sc.pitch0_deg, sc.roll0_deg, sc.yaw0_deg]))
    d_end = np.array([runs_by_seed[s]["ours"].drift[-1] for s in runs_by_seed])
    s_end = np.array([runs_by_seed[s]["ours"].drift_sigma[-1] for s in runs_by_seed])
    d720 = np.array([at_time(runs_by_seed[s]["ours"], min(720.0, times[-1]), "drift") for s in runs_by_seed])
    out["drift"] = {
        "truth_dph": truth.tolist(),
        "estimate_mean_dph": d_end.mean(0).tolist(),
        "sigma_mean_dph": s_end.mean(0).tolist(),
        "max_abs_error_over_sigma": float(np.max(np.abs(d_end - truth) / s_end)),
        "north_error_720s_dph_max": float(np.max(np.abs((d720 - truth) @ c_nom.T[:, 1]))),
        "east_truth_dph": float((c_nom @ truth)[0]),
        "east_estimate_mean_dph": float(np.mean(d_end @ c_nom.T[:, 0])),
    }
    return out


# ------------------------------------------------------------------ observability
def observability_for(sc: Scenario, seed: int = 1, cfg: AlignConfig = None, duration_s: float = None) -> dict:
    """Rank and per-state degree of observability of the 10-state model on a scenario, with
    and without its sway (the aligner's own F, Q, R and priors)."""
    cfg = cfg or align_config_for(sc)
    lat = math.radians(sc.lat_deg)
    g = float(earth.normal_gravity(lat, sc.height_m))
    dur = duration_s or (sc.duration_s - cfg.coarse_duration_s)
    dt = 1.0 / cfg.kf_rate_hz
    t = np.arange(0.0, dur, dt)
    kin = kinematics(t, sc, sc.phases(seed))
    f_n = np.array([0.0, 0.0, g])
    sigma0 = np.array(
        [cfg.kf_velocity_sigma0_mps] * 2 + [cfg.kf_tilt_sigma0_arcsec * ARCSEC] * 2
        + [math.radians(cfg.kf_heading_sigma0_deg)] + [cfg.kf_accel_bias_sigma0_ug * UG] * 2
        + [cfg.kf_gyro_drift_sigma0_dph * DPH] * 3
    )
    q = process_noise_psd(math.radians(cfg.kf_gyro_arw_deg_rth) / 60.0, cfg.kf_accel_vrw_mps_rth / 60.0)
    c_nom = dcm_from_euler(np.radians([sc.pitch0_deg, sc.roll0_deg, sc.yaw0_deg]))
    f_fixed = system_matrix(lat, sc.height_m, c_nom, f_n)
    f_sway = [system_matrix(lat, sc.height_m, c, f_n) for c in kin.c_b_n]
    fixed = ob.analyse([f_fixed], [f_fixed] * t.size, q, cfg.kf_velocity_meas_sigma_mps, sigma0, dt, c_nom)
    sway = ob.analyse(f_sway[:: max(1, int(10 / dt))][:60], f_sway, q, cfg.kf_velocity_meas_sigma_mps, sigma0, dt, c_nom)

    def pack(r):
        return {
            "rank": r.rank,
            "singular_values_rel": (r.singular_values / r.singular_values[0]).tolist(),
            "states": r.table(),
            "nav_frame_degree": r.nav_degree,
        }

    return {"duration_s": dur, "fixed_base": pack(fixed), "swaying_base": pack(sway), "sigma0": sigma0.tolist()}


# ------------------------------------------------------------------ design measurements
# every row says what it changes from the default; the default prefilters the coarse loci
DESIGN_VARIANTS = {
    "default (exact lever arm, FIR in i_b0 at 10 Hz, coarse loci prefiltered, KF 1 Hz)": {},
    "coarse loci unfiltered (the default before the robustness work)": dict(coarse_prefilter=False),
    "lever arm: paper's centrifugal + FIR, FIR in i_b0 (loci prefiltered)": dict(lever_arm_mode="centrifugal"),
    "lever arm: paper's centrifugal + FIR, FIR in body axes (loci prefiltered)": dict(
        lever_arm_mode="centrifugal", fir_frame="body"
    ),
    "lever arm: none, coarse loci prefiltered": dict(lever_arm_mode="none"),
    "lever arm: none, coarse loci unfiltered": dict(lever_arm_mode="none", coarse_prefilter=False),
    "no FIR (exact lever arm)": dict(fir_frame="off"),
    "FIR at 100 Hz (no decimation)": dict(epoch_hz=100.0),
    "KF at 10 Hz": dict(kf_rate_hz=10.0),
    "vertical velocity integrated freely": dict(kf_vertical="free"),
    "fixed filter prior (1° heading, 20\" tilt)": dict(kf_prior="fixed", heading_from_fit_until_s=0.0),
    "coarse: Wahba on the velocity locus": dict(coarse_method="wahba_velocity"),
    "coarse: Wahba on the position locus": dict(coarse_method="wahba_position"),
    "coarse: paper eq. (7), orthonormalised (SVD)": dict(coarse_method="two_epoch"),
    "coarse: paper eq. (7), TRIAD on V(t_k2)": dict(coarse_method="two_epoch_triad"),
    "coarse: paper eq. (7) as printed": dict(coarse_method="two_epoch_raw"),
}


def design_measurements(seeds=(1, 2, 3, 4), yaws=(30.0, 0.0), variants=None, progress=None) -> dict:
    """Final (900 s) and coarse (120 s) errors of each design variant, RMS over seeds and yaws."""
    import time

    variants = variants or DESIGN_VARIANTS
    out = {}
    datasets = []
    for yaw in yaws:
        sc = preset("paper", yaw0_deg=yaw)
        for seed in seeds:
            imu = SimulatedImu(sc, seed)
            datasets.append((sc, imu, imu.next_chunk(imu.n_total)))
    for name, over in variants.items():
        fin, crs, secs = [], [], []
        for sc, imu, data in datasets:
            cfg = align_config_for(sc).replace(**over)
            t0 = time.perf_counter()
            al = Aligner(cfg)
            al.push(data.t, data.gyro, data.accel)
            s = al.solution()
            secs.append(time.perf_counter() - t0)
            fin.append(_errs(s.c_b_n, imu.truth_at(s.time_s)[0][0]))
            crs.append(_errs(s.coarse_c_b_n, imu.truth_at(s.coarse_time_s)[0][0]))
            if progress:
                progress()
        fin, crs = np.array(fin), np.array(crs)
        out[name] = {
            "final_rms": {"pitch_arcsec": _rms(fin[:, 0]), "roll_arcsec": _rms(fin[:, 1]), "heading_arcmin": _rms(fin[:, 2])},
            "final_max": {"pitch_arcsec": _amax(fin[:, 0]), "roll_arcsec": _amax(fin[:, 1]), "heading_arcmin": _amax(fin[:, 2])},
            "coarse_rms": {"pitch_arcsec": _rms(crs[:, 0]), "roll_arcsec": _rms(crs[:, 1]), "heading_arcmin": _rms(crs[:, 2])},
            "coarse_max": {"pitch_arcsec": _amax(crs[:, 0]), "roll_arcsec": _amax(crs[:, 1]), "heading_arcmin": _amax(crs[:, 2])},
            "seconds_per_run": float(np.median(secs)),
        }
    return out


def _rms(x):
    return float(np.sqrt(np.nanmean(np.asarray(x) ** 2)))


def _amax(x):
    return float(np.nanmax(np.abs(x)))
