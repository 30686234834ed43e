"""Results against truth, the theoretical floors, and their printed form (one place for all
commands: align, replay, demo, paper)."""

from __future__ import annotations

import math

import numpy as np

from ...align import earth, floors
from ...align.rotations import attitude_error, dcm_from_euler
from ...align.units import ARCSEC, DPH, UG
from ...sim.scenario import Scenario



def scenario_floors(sc: Scenario) -> dict:
    """Floors for a scenario's true sensor errors at its nominal attitude."""
    lat = math.radians(sc.lat_deg)
    g = float(earth.normal_gravity(lat, sc.height_m))
    c = dcm_from_euler(np.radians([sc.pitch0_deg, sc.roll0_deg, sc.yaw0_deg]))
    eps_n = c @ (np.asarray(sc.gyro_drift_dph) * DPH)
    nab_b = np.asarray(sc.accel_bias_ug) * UG
    nab_n = c @ nab_b
    # for the body as it stands (a z bias on a tilted body counts); = |nabla_y|/g, |nabla_x|/g level
    tilt = np.abs(floors.attitude_floor(c, nab_b, np.asarray(sc.gyro_drift_dph) * DPH, lat, g)[:2]) / ARCSEC
    head = floors.heading_floor(nab_n, eps_n, lat, g) / ARCSEC / 60.0
    return {
        "pitch_arcsec": float(tilt[0]),
        "roll_arcsec": float(tilt[1]),
        "heading_arcmin": float(head),
        "east_drift_dph": float(eps_n[0] / DPH),
        "north_drift_dph": float(eps_n[1] / DPH),
    }


def attitude_errors(c_est, c_true) -> dict:
    """Pitch/roll errors [arcsec] and heading error [arcmin] (est - true; heading clockwise)."""
    _, d = attitude_error(c_est, c_true)
    return {
        "pitch_arcsec": float(d[0] / ARCSEC),
        "roll_arcsec": float(d[1] / ARCSEC),
        "heading_arcmin": float(-d[2] / ARCSEC / 60.0),  # heading = -yaw
    }


def solution_errors(sol, truth_at, sc: Scenario = None) -> dict:
    """Errors of a solution (final, coarse, i_b0) against a truth function t -> C_b^n."""
    out = {}
    if sol.c_b_n is not None:
        out["final"] = attitude_errors(sol.c_b_n, truth_at(sol.time_s))
    if sol.coarse_c_b_n is not None:
        out["coarse"] = attitude_errors(sol.coarse_c_b_n, truth_at(sol.coarse_time_s))
        out["coarse"]["time_s"] = sol.coarse_time_s
    if sol.ib0_c_b_n is not None:
        out["ib0"] = attitude_errors(sol.ib0_c_b_n, truth_at(sol.time_s))
    if sc is not None:
        out["floors"] = scenario_floors(sc)
        truth_drift = np.asarray(sc.gyro_drift_dph, dtype=float)
        out["gyro_drift_error_dph"] = [float(x) for x in np.asarray(sol.gyro_drift_dph) - truth_drift]
    return out


def format_solution(sol, errors: dict = None) -> str:
    d = sol.to_dict()
    lines = [f"phase {d['phase']}  t = {d['time_s']:.2f} s  restarts {d['restarts']}"]
    a = d["attitude"]
    if a:
        s = d["attitude_sigma_arcsec"]
        sig = "" if s["east"] is None else f"   1σ tilt {s['east']:.2f}″/{s['north']:.2f}″ heading {s['up'] / 60:.2f}′"
        lines.append(
            f"attitude  pitch {a['pitch_deg']:+.6f}°  roll {a['roll_deg']:+.6f}°  heading {a['heading_deg']:.5f}°{sig}"
        )
    if d["gyro_drift_dph"][0] is not None:
        gd, gs = d["gyro_drift_dph"], d["gyro_drift_sigma_dph"]
        lines.append("gyro drift [°/h]  " + "  ".join(f"{n} {v:+.5f}±{s:.5f}" for n, v, s in zip("xyz", gd, gs)))
        ab, asg = d["accel_bias_ug"], d["accel_bias_sigma_ug"]
        lines.append("accel bias [µg]   " + "  ".join(f"{n} {v:+.2f}±{s:.2f}" for n, v, s in zip("xy", ab[:2], asg[:2])))
    if errors:
        for key in ("coarse", "ib0", "final"):
            if key in errors:
                e = errors[key]
                lines.append(
                    f"error {key:6s}  pitch {e['pitch_arcsec']:+7.2f}″  roll {e['roll_arcsec']:+7.2f}″  "
                    f"heading {e['heading_arcmin']:+7.3f}′"
                )
        if "floors" in errors:
            f = errors["floors"]
            lines.append(
                f"floors        pitch {f['pitch_arcsec']:7.2f}″  roll {f['roll_arcsec']:7.2f}″  "
                f"heading {f['heading_arcmin']:7.3f}′  (true east drift {f['east_drift_dph']:.5f} °/h)"
            )
    c = d["counters"]
    bad = {k: v for k, v in c.items() if v and k not in ("samples_in", "samples_accepted", "epochs")}
    lines.append(f"input  {c['samples_accepted']}/{c['samples_in']} samples accepted" + (f"  {bad}" if bad else ""))
    return "\n".join(lines)
