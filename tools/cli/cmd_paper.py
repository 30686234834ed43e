"""``rocketalign paper``: the paper's experiment (Figs 5-9 and a results table)."""

from __future__ import annotations

import math
import time
from pathlib import Path


from ...sim.scenario import preset
from ..paper import experiments, figures
from .common import POSITIVE, align_config_for, write_json


def register(sub):
    p = sub.add_parser("paper", help="reproduce the paper's experiment: Figs 5-9 and a results table")
    p.add_argument("--seeds", type=int, default=8, help="number of seeds (default 8, as the paper)")
    p.add_argument("--yaws", default="30,0", help="nominal yaws [deg], comma-separated (default 30,0)")
    p.add_argument("--out", default="paper-out", help="output folder for PNG, markdown and JSON")
    p.add_argument("--step", type=POSITIVE, default=1.0, help="time step of the error curves [s]")
    p.add_argument("--duration", type=POSITIVE, default=900.0, help="run length [s] (default 900, as DESIGN.md)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_paper)


def _progress(total, disable, desc):
    from tqdm import tqdm

    return tqdm(total=total, disable=disable, desc=desc, unit="run", leave=False)


def _yaws(text):
    return [float(x) for x in text.split(",") if x.strip()]


def _fmt_row(name, d, keys=("pitch_arcsec", "roll_arcsec", "heading_arcmin"), suffix="rms"):
    return f"| {name} | " + " | ".join(f"{d[f'{k}_{suffix}']:.2f}" for k in keys) + " |"


def paper_markdown(summaries: dict) -> str:
    lines = ["# rocketalign: reproduction of Zhu & Cheng (2013), Figs 5-9", ""]
    for yaw, s in summaries.items():
        f = s["floors"]
        lines += [
            f"## Nominal yaw {yaw:g}° ({len(s['seeds'])} seeds)",
            "",
            f"Theoretical floors: pitch {f['pitch_arcsec']:.2f}″, roll {f['roll_arcsec']:.2f}″, heading "
            f"{f['heading_arcmin']:.2f}′ (true east drift {f['east_drift_dph']:.5f} °/h).",
            "",
            "| level | t | pitch RMS [″] | roll RMS [″] | heading RMS [′] | pitch max [″] | roll max [″] | heading max [′] |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for key, entry in s["levels"].items():
            for t, d in entry.items():
                if not math.isfinite(d["pitch_arcsec_rms"]):
                    continue
                lines.append(
                    f"| {experiments.LEVEL_LABELS[key]} | {t} | {d['pitch_arcsec_rms']:.2f} | {d['roll_arcsec_rms']:.2f} | "
                    f"{d['heading_arcmin_rms']:.3f} | {d['pitch_arcsec_max']:.2f} | {d['roll_arcsec_max']:.2f} | "
                    f"{d['heading_arcmin_max']:.3f} |"
                )
        if "recomputed_ib0_drift_compensated" in s:
            r = s["recomputed_ib0_drift_compensated"]
            lines.append(
                f"| paper's final step: i_b0 recomputed with the drift removed | 900s | {r['pitch_arcsec']:.2f} | "
                f"{r['roll_arcsec']:.2f} | {r['heading_arcmin']:.3f} | | | |"
            )
        lines += ["", "Improvement ratios (RMS of the earlier level / RMS of the later level, at the end):", ""]
        lines += ["| step | pitch | roll | heading |", "|---|---|---|---|"]
        for k, v in s["improvement_ratios"].items():
            lines.append(f"| {k} | {v['pitch_arcsec']:.2f}× | {v['roll_arcsec']:.2f}× | {v['heading_arcmin']:.2f}× |")
        d = s["drift"]
        lines += [
            "",
            f"Gyro drift at 900 s (body x, y, z): truth {d['truth_dph']}, mean estimate "
            f"{[round(x, 5) for x in d['estimate_mean_dph']]}, mean 1σ {[round(x, 5) for x in d['sigma_mean_dph']]}; "
            f"worst |error|/σ {d['max_abs_error_over_sigma']:.2f}. North component at 720 s: worst error "
            f"{d['north_error_720s_dph_max']:.5f} °/h. East component (unobservable): truth {d['east_truth_dph']:.5f}, "
            f"mean estimate {d['east_estimate_mean_dph']:.5f} °/h.",
            "",
        ]
    return "\n".join(lines)


def cmd_paper(args):
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    yaws = _yaws(args.yaws)
    seeds = list(range(1, args.seeds + 1))
    bar = _progress(len(yaws) * len(seeds), args.no_progress, "paper")
    summaries, t0 = {}, time.perf_counter()
    for yaw in yaws:
        sc = preset("paper", yaw0_deg=yaw, duration_s=args.duration)
        runs = {}
        for seed in seeds:
            runs[seed] = experiments.level_runs(sc, seed, args.step)
            bar.update(1)
        summaries[yaw] = experiments.summarise(runs, sc, times=(min(120.0, args.duration), args.duration))
        tag = f"yaw{yaw:g}"
        figures.fig_drift(runs, sc, out / f"fig5_drift_{tag}.png")
        figures.fig_drift_enu(runs, sc, out / f"fig5b_drift_enu_{tag}.png")
        figures.fig_errors(runs, 2, out / f"fig7_heading_{tag}.png", f"Heading error, yaw {yaw:g}° (cf. Fig. 7)", "arcmin")
        figures.fig_errors(runs, 0, out / f"fig8_pitch_{tag}.png", f"Pitch error, yaw {yaw:g}° (cf. Fig. 8)", "arcsec")
        figures.fig_errors(runs, 1, out / f"fig9_roll_{tag}.png", f"Roll error, yaw {yaw:g}° (cf. Fig. 9)", "arcsec")
        if yaw == yaws[0]:
            figures.fig_fir(sc, seeds[0], align_config_for(sc), out / "fig6_fir.png")
    bar.close()
    md = paper_markdown(summaries)
    (out / "summary.md").write_text(md)
    write_json({f"yaw{k:g}": v for k, v in summaries.items()}, str(out / "summary.json"))
    print(md)
    print(f"wrote figures and tables to {out}/ in {time.perf_counter() - t0:.1f} s")
    return 0
