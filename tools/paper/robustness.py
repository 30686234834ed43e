"""The robustness campaign: the world differing from what the aligner is told, one thing at a
time and all together, at several alignment durations, against truth, with the consistency of
the reported sigma. Pure functions returning data; ``rocketalign robustness`` prints them."""

from __future__ import annotations

import math

import numpy as np

from ...align.aligner import Aligner
from ...align.rotations import attitude_error
from ...sim.imu import SimulatedImu
from ...sim.scenario import PRESETS, preset
from . import report
from ..cli.common import align_config_for

ARCSEC = math.pi / 180 / 3600
DURATIONS = (60.0, 120.0, 200.0, 300.0, 600.0, 900.0)

def _rot10(r):
    """The lever arm turned by 10° about the body x axis (a direction error)."""
    a = math.radians(10.0)
    c, s = math.cos(a), math.sin(a)
    return (r[0], c * r[1] - s * r[2], s * r[1] + c * r[2])


#: the true lever arm of every preset (sim/scenario.py), which the lever-arm cases get wrong
_ARM = PRESETS["paper"].lever_arm_m
assert all(sc.lever_arm_m == _ARM for name, sc in PRESETS.items() if name != "still")

#: name -> (preset, scenario overrides, what the aligner is told instead of the truth; "grade"
#: is AlignConfig.for_grade). The one definition of the cases: ``rocketalign robustness`` runs
#: them, and the campaign file robustness.toml reads them (``case = "robustness"``, through
#: :func:`campaign_cases`). Plain values only, so that both resolve a case alike.
CASES = {
    "nominal": ("paper", {}, {}),
    "z accel bias 2 mg": ("paper", {"accel_bias_ug": (10.0, 10.0, 2000.0)}, {}),
    "gravity anomaly +200 µg": ("paper", {"gravity_anomaly_ug": 200.0}, {}),
    "gravity anomaly -200 µg": ("paper", {"gravity_anomaly_ug": -200.0}, {}),
    "height 2 km told 0": ("paper", {"height_m": 2000.0}, {"height_m": 0.0}),
    "height 0 told 2 km": ("paper", {}, {"height_m": 2000.0}),
    "lever arm told +15 %": ("paper", {}, {"lever_arm_m": (0.805, 0.805, 46.0)}),
    "lever arm told -15 %": ("paper", {}, {"lever_arm_m": (0.595, 0.595, 34.0)}),
    "lever arm told 10° off": ("paper", {}, {"lever_arm_m": _rot10(_ARM)}),
    "lever arm not given": ("paper", {}, {"lever_arm_m": (0.0, 0.0, 0.0)}),
    "latitude 0°": ("paper", {"lat_deg": 0.0}, {}),
    "latitude 70°": ("paper", {"lat_deg": 70.0}, {}),
    "tilted 5° (pitch 3° roll 4°)": ("paper", {"pitch0_deg": 3.0, "roll0_deg": 4.0}, {}),
    "pad vibration": ("vibration", {}, {}),
    "tactical IMU": ("tactical", {}, {"grade": "tactical"}),
    "MEMS IMU": ("mems", {}, {"grade": "mems"}),
    "all together": (
        "vibration",
        {"accel_bias_ug": (10.0, 10.0, 2000.0), "gravity_anomaly_ug": 200.0, "lat_deg": 60.0,
         "pitch0_deg": 3.0, "roll0_deg": 4.0},
        {"lever_arm_m": tuple(1.15 * x for x in _rot10(_ARM))},  # 15 % long and 10° off
    ),
}


def campaign_cases() -> list:
    """CASES as the values of a campaign's linked sweep axis: each a table of its label and
    dotted keys (``scenario.preset``, ``scenario.*``, ``align.*``, ``align.grade``), every
    value with the same keys, None where a case leaves a key to the base or the truth."""
    rows = []
    for name, (base, sc_over, told) in CASES.items():
        row = {"label": name, "scenario.preset": base}
        row.update((f"scenario.{k}", _plain(v)) for k, v in sc_over.items())
        row.update((f"align.{k}", _plain(v)) for k, v in told.items())
        rows.append(row)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    return [{k: r.get(k) for k in keys} for r in rows]


def _plain(v):
    return list(v) if isinstance(v, tuple) else v


def told_config(sc, told: dict, duration_s: float):
    cfg = align_config_for(sc)
    over = dict(told)
    if "grade" in over:
        cfg = cfg.for_grade(over.pop("grade"))
    over["alignment_duration_s"] = duration_s
    over["coarse_duration_s"] = min(cfg.coarse_duration_s, duration_s)
    return cfg.replace(**over)


def run_one(sc, told, seed, durations=DURATIONS, data=None, imu=None):
    """Errors of the output and of the other solutions the aligner holds, per duration."""
    imu = imu or SimulatedImu(sc, seed)
    d = data if data is not None else imu.next_chunk(imu.n_total)
    truth = lambda t: imu.truth_at(t)[0][0]  # noqa: E731
    out = {}
    for dur in durations:
        n = int(round(dur * sc.rate_hz)) + 1
        al = Aligner(told_config(sc, told, dur))
        al.push(d.t[:n], d.gyro[:n], d.accel[:n])
        s = al.solution()
        ct = truth(s.time_s)
        phi, _ = attitude_error(s.c_b_n, ct)
        e = report.attitude_errors(s.c_b_n, ct)
        rec = al.recompute_ib0_drift_compensated()
        held = {
            "ib0": report.attitude_errors(s.ib0_c_b_n, ct) if s.ib0_c_b_n is not None else None,
            "recomputed": report.attitude_errors(rec, ct) if rec is not None else None,
            "coarse": report.attitude_errors(s.coarse_c_b_n, truth(s.coarse_time_s)),
        }
        out[dur] = {
            "final": e, "phi_rad": phi, "sigma_rad": np.asarray(s.attitude_sigma_rad), "held": held,
            "heading_observable": s.to_dict().get("heading_observable", True),
        }
    return out


def case_floors(sc):
    """Floors for the scenario's true errors at its (possibly tilted) nominal attitude."""
    return report.scenario_floors(sc)


def run_case(name, seeds=range(1, 9), yaws=(30.0, 0.0), durations=DURATIONS, progress=None):
    base, sc_over, told = CASES[name]
    rows = []
    for yaw in yaws:
        sc = preset(base, yaw0_deg=yaw, **sc_over)
        fl = case_floors(sc)
        for seed in seeds:
            rows.append((yaw, seed, fl, run_one(sc, told, seed, durations)))
            if progress:
                progress()
    return summarise(rows, durations)


def summarise(rows, durations):
    res = {}
    for dur in durations:
        e = np.array([[r[3][dur]["final"][k] for k in ("pitch_arcsec", "roll_arcsec", "heading_arcmin")] for r in rows])
        fl = np.array([[r[2]["pitch_arcsec"], r[2]["roll_arcsec"], r[2]["heading_arcmin"]] for r in rows])
        phi = np.array([r[3][dur]["phi_rad"] for r in rows])
        sig = np.array([r[3][dur]["sigma_rad"] for r in rows])
        within = np.abs(phi) <= 2 * sig
        held = {}
        for k in ("ib0", "recomputed", "coarse"):
            h = [r[3][dur]["held"][k] for r in rows]
            if all(x is not None for x in h):
                hh = np.array([[x["pitch_arcsec"], x["roll_arcsec"], x["heading_arcmin"]] for x in h])
                held[k] = _rms(hh)
        coarse = np.array([[r[3][dur]["held"]["coarse"][k] for k in ("pitch_arcsec", "roll_arcsec", "heading_arcmin")] for r in rows])
        res[dur] = {
            "rms": _rms(e), "worst": np.abs(e).max(0).tolist(),
            "floor_max": fl.max(0).tolist(),
            "excess_worst": _excess(e, fl, dur, rows),
            "within_2sigma": float(within.mean()),
            "within_2sigma_axes": within.mean(0).tolist(),
            "nees": float(np.mean(np.sum((phi / sig) ** 2, axis=1)) / 3.0),
            "held_rms": held,
            "coarse_worst": np.abs(coarse).max(0).tolist(),
            "heading_not_observable": int(sum(not r[3][dur]["heading_observable"] for r in rows)),
            "n": len(rows),
        }
    return res


def _excess(e, fl, dur, rows):
    """Worst error beyond its bound per axis; a heading declared not observable on every run is
    held only to its sigma (the 2-sigma share), not to a bound."""
    x = (np.abs(e) - _bound(fl, dur)).max(0)
    if all(not r[3][dur]["heading_observable"] for r in rows):
        x[2] = -np.inf
    return x.tolist()


def _rms(a):
    return np.sqrt(np.mean(np.asarray(a) ** 2, axis=0)).tolist()


def _bound(fl, dur):
    """Per run, from 120 s: tilt 3" (or its floor + 1" where a tilted body or a z bias raises the floor);
    heading: none below 120 s (only "never worse than the best held"), the coarse bound 4' at
    120 s, floor + 1.5' from 200 s, floor + 0.5' at 900 s."""
    tilt = np.maximum(3.0, fl[:, :2] + 1.0)
    if dur < 120:
        tilt = np.full_like(tilt, np.inf)
        head = np.full((fl.shape[0], 1), np.inf)
    elif dur < 200:
        head = np.full((fl.shape[0], 1), 4.0)
    else:
        head = fl[:, 2:3] + (0.5 if dur >= 900 else 1.5)
    return np.hstack([tilt, head])
