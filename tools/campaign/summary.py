"""``summary.md``, ``summary.json`` and PNG plots from a results folder (campaign or replay).
Reads only the columns it needs from the Parquet dataset."""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path

import numpy as np

from . import results

#: (column, label, unit) of the errors summarised per sweep point
ERRORS = [
    ("final_pitch_err_arcsec", "final pitch", "″"),
    ("final_roll_err_arcsec", "final roll", "″"),
    ("final_heading_err_arcmin", "final heading", "′"),
    ("coarse_pitch_err_arcsec", "coarse pitch", "″"),
    ("coarse_roll_err_arcsec", "coarse roll", "″"),
    ("coarse_heading_err_arcmin", "coarse heading", "′"),
    ("recomputed_heading_err_arcmin", "recomputed heading", "′"),
]
#: (error column, reported 1σ column, label): is the error inside the reported 2σ?
CONSISTENCY = [
    ("final_tilt_east_err_arcsec", "sigma_tilt_east_arcsec", "tilt E"),
    ("final_tilt_north_err_arcsec", "sigma_tilt_north_arcsec", "tilt N"),
    ("final_azimuth_err_arcmin", "sigma_azimuth_arcmin", "azimuth"),
    ("gyro_drift_err_north_dph", "gyro_drift_sigma_north_dph", "drift N"),
    ("gyro_drift_err_east_dph", "gyro_drift_sigma_east_dph", "drift E"),
]
FLOORS = [("floor_pitch_arcsec", "pitch", "″"), ("floor_roll_arcsec", "roll", "″"),
          ("floor_heading_arcmin", "heading", "′")]
#: share of a normal variable within ±2σ
TWO_SIGMA_SHARE = math.erf(2.0 / math.sqrt(2.0))


def fmt_value(v) -> str:
    if isinstance(v, (list, tuple)):
        return "(" + ", ".join(f"{x:g}" for x in v) + ")"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def stats(x) -> dict:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"n": 0, "rms": None, "p95": None, "worst": None, "mean": None}
    a = np.abs(x)
    return {"n": int(x.size), "rms": float(np.sqrt(np.mean(x * x))), "p95": float(np.percentile(a, 95)),
            "worst": float(a.max()), "mean": float(x.mean())}


def within_2sigma(err, sig) -> dict:
    err, sig = np.asarray(err, float), np.asarray(sig, float)
    ok = np.isfinite(err) & np.isfinite(sig) & (sig > 0)
    if not ok.any():
        return {"n": 0, "share": None}
    return {"n": int(ok.sum()), "share": float(np.mean(np.abs(err[ok]) <= 2.0 * sig[ok]))}


def _num(v):
    return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else v


def _f(v, nd=2):
    return "–" if v is None else f"{v:.{nd}f}"


def read_columns(out, cols) -> dict:
    """Numeric columns as numpy arrays, the others as Python lists, read file by file and
    column by column (10^5 rows of ~25 float columns cost ~20 MB, not a table plus copies)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = results.part_files(out)
    if not files:
        raise ValueError(f"{out}: no results")
    parts = {c: [] for c in cols}
    for f in files:
        pf = pq.ParquetFile(f)
        for c in cols:
            col = pf.read(columns=[c], use_threads=False).column(0)
            if pa.types.is_floating(col.type):
                parts[c].append(col.to_numpy(zero_copy_only=False).astype(float))
            elif pa.types.is_integer(col.type):
                parts[c].append(col.to_numpy(zero_copy_only=False).astype(np.int64))
            else:
                parts[c].append(col.to_pylist())
    return {c: (np.concatenate(v) if v and isinstance(v[0], np.ndarray) else [x for part in v for x in part])
            for c, v in parts.items()}


def _campaign_of(m):
    from .spec import Campaign

    return Campaign.from_dict(m["campaign"], check=False)


# ------------------------------------------------------------------ campaign
def campaign_summary(out) -> dict:
    m = results.read_manifest(out)
    if not m or m.get("kind") != "campaign":
        raise ValueError(f"{out}: not a campaign results folder")
    camp = _campaign_of(m)
    sweep, draws = m["sweep_keys"], m["draw_keys"]
    cols = ["point", "error", *(c for c, _, _ in ERRORS),
            *(c for pair in CONSISTENCY for c in pair[:2]), *(c for c, _, _ in FLOORS), "wall_s",
            "heading_observable"]
    arr = read_columns(out, cols)
    point = arr["point"]
    err = np.asarray([bool(e) for e in arr["error"]])
    reasons = Counter(e.split(" (")[0] for e in arr["error"] if e)
    points = []
    for p in np.unique(point).tolist():
        sel = point == p
        ok = sel & ~err
        params = camp.point_params(p)
        entry = {
            "point": p,
            "params": {k: params[k] for k in sweep},
            "runs": int(sel.sum()),
            "failed": int((sel & err).sum()),
            "errors": {c: stats(arr[c][ok]) for c, _, _ in ERRORS},
            "consistency_2sigma": {lab: within_2sigma(arr[e][ok], arr[s][ok]) for e, s, lab in CONSISTENCY},
            "floors": {lab: _num(float(np.nanmean(arr[c][ok]))) if ok.any() else None for c, lab, _ in FLOORS},
            "heading_not_observable": int((arr["heading_observable"][ok] == 0).sum()),
        }
        points.append(entry)
    ok = ~err
    return {
        "campaign": m["campaign"]["name"], "description": m["campaign"].get("description", ""),
        "code_version": m["code_version"], "runs_planned": m["n_runs"], "rows": int(point.size),
        "failed": int(err.sum()), "failure_reasons": dict(reasons.most_common(10)),
        "sweep_keys": sweep, "draw_keys": draws, "two_sigma_share_expected": TWO_SIGMA_SHARE,
        "overall": {"errors": {c: stats(arr[c][ok]) for c, _, _ in ERRORS},
                    "consistency_2sigma": {lab: within_2sigma(arr[e][ok], arr[s][ok]) for e, s, lab in CONSISTENCY},
                    "cpu_s_per_run": _num(float(np.nanmean(arr["wall_s"]))) if point.size else None},
        "points": points,
    }


def campaign_markdown(s: dict) -> str:
    lines = [f"# Campaign {s['campaign']}", ""]
    if s["description"]:
        lines += [s["description"], ""]
    lines += [
        f"{s['rows']} of {s['runs_planned']} runs have a row; {s['failed']} failed. Code {s['code_version']}.",
        "",
        "Errors per sweep point: RMS / 95th percentile of |error| / worst |error|, successful runs only. "
        "Consistency: share of runs whose error lies within the reported 2σ "
        f"(a consistent filter gives {100 * s['two_sigma_share_expected']:.1f} %). Floors: the stationary-base "
        "limits for the scenario's sensor errors (DESIGN.md), mean over the point's runs. Heading not obs.: "
        "runs whose heading sigma exceeded the limit (heading_sigma_limit_deg), declared not observable.",
        "",
    ]
    keys = s["sweep_keys"]
    head = [*(k for k in keys), "runs", "failed", "pitch [″]", "roll [″]", "heading [′]", "coarse heading [′]",
            "2σ tilt E/N", "2σ azimuth", "2σ drift N", "heading not obs.", "floors p/r/h"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for p in s["points"]:
        e, c, f = p["errors"], p["consistency_2sigma"], p["floors"]

        def trio(col, nd=2):
            d = e[col]
            return f"{_f(d['rms'], nd)} / {_f(d['p95'], nd)} / {_f(d['worst'], nd)}"

        def share(lab):
            v = c[lab]["share"]
            return "–" if v is None else f"{100 * v:.0f} %"

        row = [*(fmt_value(p["params"][k]) for k in keys), str(p["runs"]), str(p["failed"]),
               trio("final_pitch_err_arcsec"), trio("final_roll_err_arcsec"), trio("final_heading_err_arcmin", 3),
               trio("coarse_heading_err_arcmin"), f"{share('tilt E')} / {share('tilt N')}", share("azimuth"),
               share("drift N"), str(p["heading_not_observable"]), f"{_f(f['pitch'])} / {_f(f['roll'])} / {_f(f['heading'], 3)}"]
        lines.append("| " + " | ".join(row) + " |")
    if s["failure_reasons"]:
        lines += ["", "Failures by reason:", ""]
        lines += [f"- {n} × {r}" for r, n in s["failure_reasons"].items()]
    lines += ["", "Plots: `error_vs_<parameter>.png` (RMS and 95 % band per value), `error_cdf.png`, "
              "`consistency.png`.", ""]
    return "\n".join(lines)


def campaign_plots(out, s: dict) -> list:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    keys = s["sweep_keys"] + s["draw_keys"]
    scalar_draws = [d.key for d in _campaign_of(results.read_manifest(out)).draws
                    if d.dist != "choice" and np.ndim(d.args.get("low", d.args.get("mean"))) == 0]
    panels = [("final_pitch_err_arcsec", "pitch error [″]"), ("final_roll_err_arcsec", "roll error [″]"),
              ("final_heading_err_arcmin", "heading error [′]")]
    t = read_columns(out, ["point", "error", *scalar_draws, *(c for c, _ in panels)])
    ok = np.asarray([not e for e in t["error"]])
    by_point = {p["point"]: p["params"] for p in s["points"]}
    pts_ok = t["point"][ok]
    # a scatter of more than 20 000 dots says nothing more; the bands use every run
    thin = np.arange(pts_ok.size) if pts_ok.size <= 20000 else np.linspace(0, pts_ok.size - 1, 20000).astype(int)
    written = []
    for k in keys:
        drawn = k in s["draw_keys"]
        if drawn and k not in scalar_draws:
            continue  # vector or choice draws: in the table, not on an axis
        if drawn:
            vals = t[k][ok]
            numeric, labels = True, None
        else:
            pv = {p: v[k] for p, v in by_point.items()}
            numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pv.values())
            labels = None if numeric else sorted({fmt_value(v) for v in pv.values()}, key=lambda x: (len(x), x))
            xmap = {p: (float(v) if numeric else float(labels.index(fmt_value(v)))) for p, v in pv.items()}
            vals = np.asarray([xmap[p] for p in pts_ok.tolist()], float)
        if vals.size == 0:
            continue
        fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), constrained_layout=True)
        for ax, (col, ylab) in zip(axes, panels):
            y = t[col][ok]
            x = np.asarray(vals, float)
            ax.plot(x[thin], y[thin], ".", alpha=0.35, ms=3, color="0.4", label="runs")
            if not drawn:
                xs = np.unique(x)
                rms = [np.sqrt(np.nanmean(y[x == u] ** 2)) for u in xs]
                lo = [np.nanpercentile(y[x == u], 2.5) for u in xs]
                hi = [np.nanpercentile(y[x == u], 97.5) for u in xs]
                ax.fill_between(xs, lo, hi, alpha=0.25, color="C0", label="95 % band")
                ax.plot(xs, rms, "o-", color="C3", label="±RMS")
                ax.plot(xs, -np.asarray(rms), "o--", color="C3", alpha=0.6)
            if labels:
                ax.set_xticks(range(len(labels)), labels, rotation=20, fontsize=8)
            ax.set_xlabel(k)
            ax.set_ylabel(ylab)
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        fig.suptitle(f"{s['campaign']}: final errors against {k}" + (" (drawn)" if drawn else ""))
        p = out / f"error_vs_{k.replace('.', '_')}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p.name)
    # CDFs of |error| per sweep point
    point = t["point"]
    pts = s["points"]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), constrained_layout=True)
    for ax, (col, ylab) in zip(axes, panels):
        y = np.abs(t[col])
        for j, p in enumerate(pts[:12]):
            v = np.sort(y[(point == p["point"]) & ok])
            v = v[np.isfinite(v)]
            if v.size:
                lab = ", ".join(f"{k.split('.')[-1]}={fmt_value(p['params'][k])}" for k in s["sweep_keys"]) or "all"
                q = np.arange(1, v.size + 1) / v.size
                if v.size > 2000:  # 2000 quantiles draw the same curve
                    i = np.linspace(0, v.size - 1, 2000).astype(int)
                    v, q = v[i], q[i]
                ax.step(v, q, where="post", label=lab, color=f"C{j % 10}")
        fl = {"final_pitch_err_arcsec": "pitch", "final_roll_err_arcsec": "roll", "final_heading_err_arcmin": "heading"}
        floors = [p["floors"][fl[col]] for p in pts if p["floors"][fl[col]] is not None]
        if floors:
            ax.axvline(float(np.mean(floors)), color="k", ls=":", label="floor (mean)")
        ax.set_xlabel("|" + ylab.replace(" error", "") + " error|")
        ax.set_ylabel("share of runs")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{s['campaign']}: error CDFs" + (" (first 12 points)" if len(pts) > 12 else ""))
    fig.savefig(out / "error_cdf.png", dpi=110)
    plt.close(fig)
    written.append("error_cdf.png")
    # consistency
    labs = [lab for _, _, lab in CONSISTENCY]
    fig, ax = plt.subplots(figsize=(max(6, 1.2 * len(pts[:24]) + 3), 3.8), constrained_layout=True)
    w = 0.8 / len(labs)
    for j, lab in enumerate(labs):
        v = [p["consistency_2sigma"][lab]["share"] for p in pts[:24]]
        ax.bar(np.arange(len(v)) + j * w, [np.nan if x is None else x for x in v], w, label=lab)
    ax.axhline(TWO_SIGMA_SHARE, color="k", ls="--", lw=1, label="95.4 % (consistent)")
    ax.set_xticks(np.arange(len(pts[:24])) + 0.4 - w / 2,
                  [", ".join(fmt_value(p["params"][k]) for k in s["sweep_keys"]) or "all" for p in pts[:24]],
                  rotation=20, fontsize=7)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("share within reported 2σ")
    ax.legend(fontsize=7, ncol=3)
    ax.set_title(f"{s['campaign']}: consistency of the reported uncertainty")
    fig.savefig(out / "consistency.png", dpi=110)
    plt.close(fig)
    written.append("consistency.png")
    return written


def write_json(obj, path):
    Path(path).write_text(json.dumps(obj, indent=2, allow_nan=False, default=str) + "\n")


def write_campaign_summary(out, log=print) -> dict:
    s = campaign_summary(out)
    md = campaign_markdown(s)
    Path(out, "summary.md").write_text(md)
    write_json(s, Path(out, "summary.json"))
    s["plots"] = campaign_plots(out, s)
    log(md)
    return s


# ------------------------------------------------------------------ fleet replay
REPLAY_COMPARED = [("heading_deg", "heading", 60.0, "′"), ("pitch_deg", "pitch", 3600.0, "″"),
                   ("roll_deg", "roll", 3600.0, "″"), ("gyro_drift_x_dph", "drift x", 1.0, "°/h"),
                   ("gyro_drift_y_dph", "drift y", 1.0, "°/h"), ("gyro_drift_z_dph", "drift z", 1.0, "°/h")]


def replay_summary(out, baseline=None) -> dict:
    cols = ["log", "format", "log_sha256", "phase", "error", "samples", "wall_s", *(c for c, *_ in REPLAY_COMPARED)]
    t = results.read_table(out, columns=cols).to_pydict()
    n = len(t["log"])
    failed = [(t["log"][i], t["error"][i]) for i in range(n) if t["error"][i]]
    s = {"logs": n, "failed": len(failed), "failures": [{"log": p, "error": e} for p, e in sorted(failed)],
         "phases": dict(Counter(t["phase"])), "formats": dict(Counter(t["format"])),
         "samples": int(np.sum(t["samples"])), "cpu_s": float(np.nansum(np.asarray(t["wall_s"], float)))}
    if baseline:
        b = results.read_table(baseline, columns=cols).to_pydict()
        base = {b["log"][i]: i for i in range(len(b["log"])) if not b["error"][i]}
        deltas = {lab: [] for _, lab, _, _ in REPLAY_COMPARED}
        changed, rows = 0, []
        for i in range(n):
            j = base.get(t["log"][i])
            if j is None or t["error"][i]:
                continue
            row = {"log": t["log"][i], "same_file": t["log_sha256"][i] == b["log_sha256"][j]}
            for c, lab, scale, _ in REPLAY_COMPARED:
                d = (t[c][i] - b[c][j]) * scale
                if c == "heading_deg":
                    d = ((t[c][i] - b[c][j] + 180.0) % 360.0 - 180.0) * scale
                deltas[lab].append(d)
                row[lab] = d
            if any(row[lab] != 0.0 for _, lab, _, _ in REPLAY_COMPARED if math.isfinite(row[lab])):
                changed += 1
            rows.append(row)
        rows.sort(key=lambda r: -abs(r["heading"]) if math.isfinite(r["heading"]) else 0.0)
        s["baseline"] = {"dir": str(baseline), "compared": len(rows), "changed": changed,
                         "delta": {lab: stats(v) for lab, v in deltas.items()}, "largest": rows[:10],
                         "missing_in_baseline": sum(1 for p in t["log"] if p not in base)}
    return s


def replay_markdown(s: dict) -> str:
    lines = ["# Fleet replay", "",
             f"{s['logs']} logs ({', '.join(f'{k} {v}' for k, v in s['formats'].items())}), {s['failed']} failed, "
             f"{s['samples']} IMU samples, {s['cpu_s']:.1f} CPU s. Phases at the end of the logs: "
             + ", ".join(f"{k} {v}" for k, v in s["phases"].items()) + ".", ""]
    if s["failures"]:
        lines += ["| failed log | reason |", "|---|---|"]
        lines += [f"| {f['log']} | {f['error']} |" for f in s["failures"][:50]]
        lines.append("")
    if "baseline" in s:
        b = s["baseline"]
        lines += [f"Compared with {b['dir']}: {b['compared']} logs, {b['changed']} changed, "
                  f"{b['missing_in_baseline']} not in the baseline.", "",
                  "| quantity | RMS Δ | 95th pct |Δ| | worst |Δ| |", "|---|---|---|---|"]
        for _, lab, _, unit in REPLAY_COMPARED:
            d = b["delta"][lab]
            lines.append(f"| {lab} [{unit}] | {_f(d['rms'], 4)} | {_f(d['p95'], 4)} | {_f(d['worst'], 4)} |")
        lines.append("")
    return "\n".join(lines)


def write_replay_summary(out, baseline=None, log=print) -> dict:
    s = replay_summary(out, baseline)
    md = replay_markdown(s)
    Path(out, "summary.md").write_text(md)
    write_json(s, Path(out, "summary.json"))
    log(md)
    return s
