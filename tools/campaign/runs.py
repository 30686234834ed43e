"""What a worker does with one task: a batch of run descriptions (parameters or log paths,
never arrays) in, one result row per run out. Each worker simulates its own seeded run or
reads its own log; a run that raises becomes a row with ``error`` and the batch goes on.

The single-run pieces are the ones every other command uses: ``SimulatedImu`` and
``Aligner`` for simulated runs, ``report`` for errors and floors, and the ``replay``
command's own log readers and alignment settings for recorded logs.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import socket
import time
import traceback
from pathlib import Path

import numpy as np

from ...align.aligner import Aligner
from ...align.rotations import attitude_error
from ...align.units import DPH
from ...sim.imu import SimulatedImu
from ..paper import report
from .spec import Campaign

ARCSEC = math.pi / 180.0 / 3600.0
NAN = float("nan")

#: result columns of a simulated run (besides run_id, indices, parameters), all float64
SIM_FLOAT_COLUMNS = (
    [f"{w}_{q}" for w in ("final", "coarse", "recomputed")
     for q in ("pitch_err_arcsec", "roll_err_arcsec", "heading_err_arcmin")]
    + ["coarse_time_s"]
    # misalignment in ENU (C_est = (I - [phi x]) C_true) beside the reported 1σ of the same angles
    + ["final_tilt_east_err_arcsec", "final_tilt_north_err_arcsec", "final_azimuth_err_arcmin",
       "sigma_tilt_east_arcsec", "sigma_tilt_north_arcsec", "sigma_azimuth_arcmin"]
    + [f"gyro_drift_{a}_dph" for a in "xyz"] + [f"gyro_drift_sigma_{a}_dph" for a in "xyz"]
    + [f"gyro_drift_err_{a}_dph" for a in "xyz"]
    + [f"gyro_drift_{a}_dph" for a in ("east", "north")] + [f"gyro_drift_sigma_{a}_dph" for a in ("east", "north")]
    + [f"gyro_drift_err_{a}_dph" for a in ("east", "north")]
    + [f"accel_bias_{a}_ug" for a in "xy"] + [f"accel_bias_sigma_{a}_ug" for a in "xy"]
    + ["floor_pitch_arcsec", "floor_roll_arcsec", "floor_heading_arcmin", "floor_east_drift_dph"]
    + ["duration_s", "time_s", "wall_s"]
)
# heading_observable: 1 unless the heading's sigma exceeded heading_sigma_limit_deg and the
# aligner declared it not observable (a tactical or MEMS gyro's east drift floor is degrees)
SIM_INT_COLUMNS = ("samples", "restarts", "samples_rejected", "heading_observable")

#: result columns of a replayed log
LOG_FLOAT_COLUMNS = (
    ["pitch_deg", "roll_deg", "heading_deg", "coarse_pitch_deg", "coarse_roll_deg", "coarse_heading_deg",
     "sigma_tilt_east_arcsec", "sigma_tilt_north_arcsec", "sigma_azimuth_arcmin"]
    + [f"gyro_drift_{a}_dph" for a in "xyz"] + [f"gyro_drift_sigma_{a}_dph" for a in "xyz"]
    + [f"accel_bias_{a}_ug" for a in "xy"]
    + ["duration_s", "time_s", "wall_s"]
)
LOG_INT_COLUMNS = ("samples", "samples_accepted", "restarts", "size_bytes")


#: what a result depends on: the core, the simulator, the log readers, and the modules that
#: turn a solution into a row (a change in any of them changes every run_id)
_RESULT_PACKAGES = ("align", "sim", "gateway")
_RESULT_MODULES = ("paper.report", "cli.common", "cli.cmd_align", "cli.cmd_replay", "campaign.spec", "campaign.runs")


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """Package version + a hash of the source the results depend on."""
    import importlib

    from ... import __version__

    h = hashlib.sha256()
    files = []
    for pkg in _RESULT_PACKAGES:
        root = Path(importlib.import_module(f"rocketalign.{pkg}").__path__[0])
        files += sorted(p for p in root.rglob("*") if p.suffix in (".py", ".xml", ".dbc") and "__pycache__" not in p.parts)
    files += [Path(importlib.import_module(f"rocketalign.tools.{m}").__file__) for m in _RESULT_MODULES]
    for p in files:
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return f"{__version__}+{h.hexdigest()[:12]}"


def check_code_version(expected: str):
    if expected and code_version() != expected:
        raise RuntimeError(f"this worker runs rocketalign {code_version()}, the driver {expected}: "
                           "install the same version on every worker")


def failed_sim_columns(error: str) -> dict:
    """The result columns of a simulated run that did not finish."""
    return {**dict.fromkeys(SIM_FLOAT_COLUMNS, NAN), **dict.fromkeys(SIM_INT_COLUMNS, 0), "phase": "error",
            "error": error}


def failed_log_columns(error: str) -> dict:
    """The result columns of a log that could not be replayed."""
    return {**dict.fromkeys(LOG_FLOAT_COLUMNS, NAN), **dict.fromkeys(("samples", "samples_accepted", "restarts"), 0),
            "phase": "error", "log_report": "", "error": error}


def worker_name() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return f"{socket.gethostname()}:{os.getpid()}"


def _error_text(e: BaseException) -> str:
    tb = traceback.extract_tb(e.__traceback__)
    where = f" ({os.path.basename(tb[-1].filename)}:{tb[-1].lineno})" if tb else ""
    return f"{type(e).__name__}: {e}{where}"


# ------------------------------------------------------------------ simulated runs
def simulate_and_align(sc, al_cfg, seed: int) -> dict:
    """One seeded run: simulate, align in one push (batch is one big push), errors against
    the simulator's truth. Returns the result columns (nothing that depends on the machine:
    the same run gives the same values on any worker)."""
    imu = SimulatedImu(sc, seed)
    data = imu.next_chunk(imu.n_total)
    al = Aligner(al_cfg)
    al.push(data.t, data.gyro, data.accel)
    sol = al.solution()

    def truth_at(t):
        return imu.truth_at(t)[0][0]

    out = dict.fromkeys(SIM_FLOAT_COLUMNS, NAN)
    err = report.solution_errors(sol, truth_at, sc)
    for w in ("final", "coarse"):
        if w in err:
            e = err[w]
            out[f"{w}_pitch_err_arcsec"] = e["pitch_arcsec"]
            out[f"{w}_roll_err_arcsec"] = e["roll_arcsec"]
            out[f"{w}_heading_err_arcmin"] = e["heading_arcmin"]
    if sol.coarse_c_b_n is not None:
        out["coarse_time_s"] = sol.coarse_time_s
    c_rec = al.recompute_ib0_drift_compensated()
    if c_rec is not None:
        e = report.attitude_errors(c_rec, truth_at(sol.time_s))
        out.update(recomputed_pitch_err_arcsec=e["pitch_arcsec"], recomputed_roll_err_arcsec=e["roll_arcsec"],
                   recomputed_heading_err_arcmin=e["heading_arcmin"])
    c_true = truth_at(sol.time_s)
    if sol.c_b_n is not None:
        phi, _ = attitude_error(sol.c_b_n, c_true)
        sig = np.asarray(sol.attitude_sigma_rad, dtype=float)
        out.update(
            final_tilt_east_err_arcsec=phi[0] / ARCSEC, final_tilt_north_err_arcsec=phi[1] / ARCSEC,
            final_azimuth_err_arcmin=phi[2] / ARCSEC / 60.0, sigma_tilt_east_arcsec=sig[0] / ARCSEC,
            sigma_tilt_north_arcsec=sig[1] / ARCSEC, sigma_azimuth_arcmin=sig[2] / ARCSEC / 60.0,
        )
    truth = np.asarray(sc.gyro_drift_dph, dtype=float)
    d, ds = np.asarray(sol.gyro_drift_dph, float), np.asarray(sol.gyro_drift_sigma_dph, float)
    for j, a in enumerate("xyz"):
        out[f"gyro_drift_{a}_dph"] = d[j]
        out[f"gyro_drift_sigma_{a}_dph"] = ds[j]
        out[f"gyro_drift_err_{a}_dph"] = d[j] - truth[j]
    enu, enu_s = sol.gyro_drift_enu()
    truth_enu = c_true @ truth
    for j, a in enumerate(("east", "north")):
        out[f"gyro_drift_{a}_dph"] = enu[j]
        out[f"gyro_drift_sigma_{a}_dph"] = enu_s[j]
        out[f"gyro_drift_err_{a}_dph"] = enu[j] - truth_enu[j]
    ab, abs_ = np.asarray(sol.accel_bias_ug, float), np.asarray(sol.accel_bias_sigma_ug, float)
    for j, a in enumerate("xy"):
        out[f"accel_bias_{a}_ug"] = ab[j]
        out[f"accel_bias_sigma_{a}_ug"] = abs_[j]
    f = err["floors"]
    out.update(floor_pitch_arcsec=f["pitch_arcsec"], floor_roll_arcsec=f["roll_arcsec"],
               floor_heading_arcmin=f["heading_arcmin"], floor_east_drift_dph=f["east_drift_dph"])
    c = sol.counters
    out.update(duration_s=float(sc.duration_s), time_s=float(sol.time_s),
               samples=int(c["samples_in"]), restarts=int(sol.restarts),
               samples_rejected=int(c["samples_in"] - c["samples_accepted"]),
               heading_observable=int(bool(sol.heading_observable)), phase=sol.phase)
    return {k: (float(v) if k in SIM_FLOAT_COLUMNS else v) for k, v in out.items()}


def run_sim_batch(static: dict, runs: list) -> list:
    """A task: simulated runs. ``static`` holds the campaign (as a dict) and the driver's code
    version; ``runs`` hold index, seed and parameters (see Campaign.run)."""
    campaign = Campaign.from_dict(static["campaign"], check=False)  # the driver checked it
    worker = worker_name()
    rows = []
    for r in runs:
        t0 = time.perf_counter()
        row = {"run_id": r["run_id"], "run_index": r["run_index"], "point": r["point"], "sample": r["sample"],
               "seed": r["seed"], **r["params"], "code_version": code_version()}
        try:
            check_code_version(static.get("code_version"))
            sc, al = campaign.resolve(r["params"])
            row.update(simulate_and_align(sc, al, r["seed"]), error="")
        except Exception as e:  # a failed run is a row with its reason; the campaign goes on
            row.update(failed_sim_columns(_error_text(e)))
        row["wall_s"] = time.perf_counter() - t0
        row["worker"] = worker
        rows.append(row)
    return rows


# ------------------------------------------------------------------ recorded logs
def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def replay_and_align(path, args) -> dict:
    """One recorded log through the replay command's own reader and alignment settings."""
    from ...config import load_config
    from ..cli.cmd_replay import align_stream, log_batches

    path = Path(path)
    reader = log_batches(path, args, load_config(args.config))
    first = []

    def batches():
        for batch in reader:
            if not first and len(batch):
                first.append(float(batch.t[0]))
            yield batch

    al = align_stream(batches(), args)  # exactly what `replay LOG` does with the same log
    t_first = first[0] if first else None
    sol = al.solution()
    d = sol.to_dict()
    out = dict.fromkeys(LOG_FLOAT_COLUMNS, NAN)
    for key, att in (("", d["attitude"]), ("coarse_", (d["coarse"] or {}).get("attitude"))):
        if att:
            out[f"{key}pitch_deg"], out[f"{key}roll_deg"] = att["pitch_deg"], att["roll_deg"]
            out[f"{key}heading_deg"] = att["heading_deg"]
    sig = np.asarray(sol.attitude_sigma_rad, float)
    out.update(sigma_tilt_east_arcsec=sig[0] / ARCSEC, sigma_tilt_north_arcsec=sig[1] / ARCSEC,
               sigma_azimuth_arcmin=sig[2] / ARCSEC / 60.0)
    for j, a in enumerate("xyz"):
        out[f"gyro_drift_{a}_dph"] = float(sol.gyro_drift_dph[j])
        out[f"gyro_drift_sigma_{a}_dph"] = float(sol.gyro_drift_sigma_dph[j])
    for j, a in enumerate("xy"):
        out[f"accel_bias_{a}_ug"] = float(sol.accel_bias_ug[j])
    rep = reader.status()
    c = sol.counters
    out.update(
        duration_s=(float(sol.time_s) - t_first) if t_first is not None else NAN, time_s=float(sol.time_s),
        samples=int(c["samples_in"]), samples_accepted=int(c["samples_accepted"]), restarts=int(sol.restarts),
        phase=sol.phase, log_report=json.dumps(rep, default=str, sort_keys=True),
    )
    if not c["samples_in"]:
        brief = {k: v for k, v in rep.items() if isinstance(v, (int, float, str)) and k not in ("file", "path")}
        raise ValueError(f"no IMU samples in the log (reader: {json.dumps(brief, default=str)[:300]})")
    return out


def run_log_batch(static: dict, logs: list) -> list:
    """A task: recorded logs (paths and their ids), one row each; unreadable logs are rows.
    ``static`` holds the replay command's options (``args``) and the driver's code version."""
    worker = worker_name()
    rows = []
    for r in logs:
        t0 = time.perf_counter()
        row = {"run_id": r["run_id"], "run_index": r["run_index"], "log": r["log"], "format": r["format"],
               "size_bytes": r["size_bytes"], "log_sha256": "", "code_version": code_version()}
        try:
            check_code_version(static.get("code_version"))
            row["log_sha256"] = file_sha256(r["log"])
            row.update(replay_and_align(r["log"], static["args"]), error="")
        except Exception as e:
            row.update(failed_log_columns(_error_text(e)))
        row["wall_s"] = time.perf_counter() - t0
        row["worker"] = worker
        rows.append(row)
    return rows
