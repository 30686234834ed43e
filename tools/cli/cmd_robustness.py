"""``rocketalign robustness``: the core against a world that is not its model (issue table)."""

from __future__ import annotations

import json
import time

from ..paper import robustness as rb


def register(sub):
    p = sub.add_parser("robustness", help="mismatch cases, durations, consistency of sigma (Monte Carlo)")
    p.add_argument("--seeds", type=int, default=8, help="seeds per yaw (default 8)")
    p.add_argument("--yaws", default="30,0", help="nominal yaws [deg] (default 30,0)")
    p.add_argument("--durations", default=",".join(f"{d:g}" for d in rb.DURATIONS), help="alignment durations [s]")
    p.add_argument("--cases", default="all", help="semicolon-separated case names, or 'all' (see --list)")
    p.add_argument("--list", action="store_true", help="list the cases and exit")
    p.add_argument("--json", metavar="OUT.json", help="write the table as JSON")
    p.add_argument("--markdown", metavar="OUT.md", help="write the summary table (200 s, 900 s, coarse) as markdown")
    p.set_defaults(func=cmd_robustness)


def cmd_robustness(args):
    if args.list:
        for k, (base, sc, told) in rb.CASES.items():
            print(f"{k:32s} preset {base}, world {sc}, told {told}")
        return 0
    names = list(rb.CASES) if args.cases == "all" else [c.strip() for c in args.cases.split(";")]
    for n in names:
        if n not in rb.CASES:
            raise ValueError(f"unknown case {n!r}; known: {list(rb.CASES)}")
    yaws = tuple(float(x) for x in args.yaws.split(","))
    durs = tuple(float(x) for x in args.durations.split(","))
    seeds = range(1, args.seeds + 1)
    t0 = time.perf_counter()
    out = {}
    print(f"{len(seeds)} seeds x yaws {yaws}; errors RMS (worst); bound excess > 0 fails. Bounds per run: from "
          "120 s tilt 3\" (or its floor + 1\" where a tilted body's z bias raises it), heading 4' at 120 s, "
          "floor + 1.5' from 200 s, floor + 0.5' at 900 s (a heading declared not observable: its sigma only); "
          "below 120 s only 'never worse than the i_b0 fit'. 2σ: share of attitude errors inside the reported "
          "2σ (≥ 90 % wanted); NEES = mean (φ/σ)² per axis, 1 if σ is exact, < 1 conservative")
    print(f"{'case':32s} {'T[s]':>5s} {'pitch″':>13s} {'roll″':>13s} {'heading′':>13s} {'excess″/″/′':>17s} "
          f"{'2σ':>5s} {'NEES':>5s} {'i_b0 / recomp. heading′':>24s}")
    ok = True
    for n in names:
        res = rb.run_case(n, seeds, yaws, durs)
        out[n] = {f"{d:g}": v for d, v in res.items()}
        for d, v in res.items():
            r, w, x = v["rms"], v["worst"], v["excess_worst"]
            h = v["held_rms"]
            flag = "" if max(x) <= 0 and v["within_2sigma"] >= 0.9 else "  <-- FAIL"
            ok &= not flag
            print(f"{n:32s} {d:5.0f} {r[0]:5.2f} ({w[0]:5.2f}) {r[1]:5.2f} ({w[1]:5.2f}) {r[2]:5.2f} ({w[2]:5.2f}) "
                  f"{x[0]:+5.2f}/{x[1]:+5.2f}/{x[2]:+5.2f} {100 * v['within_2sigma']:4.0f}% {v['nees']:5.2f} "
                  f"{h.get('ib0', [0, 0, float('nan')])[2]:10.2f} / {h.get('recomputed', [0, 0, float('nan')])[2]:5.2f}{flag}")
        c = res[min(res, key=lambda d: abs(d - 120.0))]["coarse_worst"]
        print(f"{'':32s} coarse worst {c[0]:.2f}″ {c[1]:.2f}″ {c[2]:.2f}′ (bound 5″ / 4′)")
    print(f"done in {time.perf_counter() - t0:.0f} s; {'all bounds met' if ok else 'some bounds NOT met (marked)'}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1, default=float)
    if args.markdown:
        with open(args.markdown, "w") as f:
            f.write(markdown(out, len(seeds) * len(yaws)) + "\n")
    return 0


def markdown(out: dict, n_runs: int) -> str:
    """The summary: per case, tilt and heading RMS (worst) at 200 s and 900 s, the bound
    excess, the share inside 2 sigma over every duration, the coarse solution at 120 s."""
    lines = [
        f"| case ({n_runs} runs) | 200 s pitch / roll [″] | 200 s heading [′] | 900 s pitch / roll [″] | 900 s heading [′] "
        "| worst excess over bound 200 / 900 s [″, ″, ′] | inside 2σ (all T) | NEES | coarse 120 s worst [″, ″, ′] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    def cell(v, i, fmt):
        return f"{v['rms'][i]:{fmt}} ({v['worst'][i]:{fmt}})"

    for name, res in out.items():
        a, b = res.get("200"), res.get("900")
        if a is None or b is None:
            continue
        within = min(v["within_2sigma"] for v in res.values())
        nees = max(v["nees"] for v in res.values())
        c = res.get("120", a)["coarse_worst"]
        ex = [max(a["excess_worst"][i], b["excess_worst"][i]) for i in range(3)]
        ex_s = " / ".join("—" if x == float("-inf") else f"{x:+.2f}" for x in ex)
        lines.append(
            f"| {name} | {cell(a, 0, '.2f')} / {cell(a, 1, '.2f')} | {cell(a, 2, '.2f')} | {cell(b, 0, '.2f')} / "
            f"{cell(b, 1, '.2f')} | {cell(b, 2, '.2f')} | {ex_s} | {100 * within:.0f} % | {nees:.2f} | "
            f"{c[0]:.2f}, {c[1]:.2f}, {c[2]:.2f} |"
        )
    return "\n".join(lines)
