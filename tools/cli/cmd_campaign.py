"""``rocketalign campaign FILE.toml --out DIR``: Monte Carlo sweeps on Dask distributed, one
Parquet row per run, a summary with plots; ``campaign-summary DIR`` re-makes the summary;
``bench-campaign`` measures the engine (throughput, scaling, overhead, driver memory)."""

from __future__ import annotations

import sys
from pathlib import Path

SHIPPED = Path(__file__).resolve().parent.parent / "campaign" / "campaigns"


def add_cluster_args(p, progress_flag=True):
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, metavar="N", help="embedded cluster of N worker processes (default: one per core)")
    g.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="use an existing Dask cluster (dask scheduler + dask worker)")
    p.add_argument("--resume", action="store_true", help="continue DIR: skip every run whose row is already there")
    p.add_argument("--batch", type=int, metavar="RUNS", help="runs per Dask task (default: about 2 s of work per task)")
    if progress_flag:
        p.add_argument("--no-progress", action="store_true", help="no progress bar")


def register(sub):
    p = sub.add_parser("campaign", help="Monte Carlo sweep on Dask: seeds x [sweep] grid x [draw] samples -> Parquet, "
                                        "summary.md/json, plots")
    p.add_argument("file", metavar="FILE.toml", help=f"campaign file, or the name of a shipped one "
                                                     f"({', '.join(sorted(x.stem for x in SHIPPED.glob('*.toml')))})")
    p.add_argument("--out", required=True, metavar="DIR", help="results folder (Parquet dataset under DIR/runs)")
    add_cluster_args(p)
    p.set_defaults(func=cmd_campaign)

    p = sub.add_parser("campaign-summary", help="re-make summary.md/json and the plots of a campaign or replay folder")
    p.add_argument("dir", metavar="DIR")
    p.add_argument("--baseline", metavar="DIR", help="replay folders: compare with this earlier replay")
    p.set_defaults(func=cmd_summary)

    p = sub.add_parser("bench-campaign", help="campaign engine benchmark: 1 vs 2 workers, engine overhead, run cost "
                                              "breakdown, driver memory on a many-run campaign")
    p.add_argument("--runs", type=int, default=1000, help="paper-scenario runs for the throughput figure (default 1000)")
    p.add_argument("--scaling-runs", type=int, default=40, help="runs for the 1- vs 2-worker comparison (default 40)")
    p.add_argument("--memory-runs", type=int, default=100_000, help="short runs for the driver-memory figure (default 100000)")
    p.add_argument("--memory-duration", type=float, default=10.0, help="scenario length of the short runs [s]")
    p.add_argument("--skip", default="", help="comma-separated parts to skip: cost,scaling,throughput,memory")
    p.add_argument("--work", metavar="DIR", help="scratch folder (default: a temporary one, removed)")
    p.add_argument("--json", metavar="OUT.json")
    p.set_defaults(func=cmd_bench)


def campaign_path(name: str) -> Path:
    p = Path(name)
    if p.exists():
        return p
    for cand in (SHIPPED / name, SHIPPED / f"{name}.toml"):
        if cand.exists():
            return cand
    raise ValueError(f"no campaign file {name!r} (and no shipped campaign of that name)")


def cmd_campaign(args):
    from ..campaign import engine, jobs

    try:
        st = jobs.run_campaign(campaign_path(args.file), args.out, workers=args.workers, scheduler=args.scheduler,
                               resume=args.resume, batch_size=args.batch, progress=not args.no_progress)
    except engine.Interrupted as e:
        c = e.args[0]
        print(f"interrupted: {c.get('rows', 0)} runs written, {c.get('in_flight_lost', 0)} in flight dropped; "
              f"continue with: rocketalign campaign {args.file} --out {args.out} --resume", file=sys.stderr)
        return 130
    # exit 1: the results hold failed runs, or runs were lost with an external cluster
    return 1 if st.get("failed_rows", st.get("failed")) or st.get("lost") else 0


def cmd_replay_many(args):
    """``replay --many GLOB --out DIR``: the campaign engine over recorded logs."""
    from ..campaign import engine, jobs

    if not args.many or not args.out:
        raise ValueError("replay needs a LOG, or --many GLOB with --out DIR")
    if args.to:
        raise ValueError("--to replays one log onto a bus; it does not combine with --many")
    try:
        st = jobs.replay_many(args)
    except engine.Interrupted as e:
        c = e.args[0]
        print(f"interrupted: {c.get('rows', 0)} logs written, {c.get('in_flight_lost', 0)} in flight dropped; "
              f"continue with --resume", file=sys.stderr)
        return 130
    return 1 if st.get("failed_rows") or st.get("lost") else 0  # exit 1: some logs could not be replayed


def cmd_summary(args):
    from ..campaign import results, summary

    m = results.read_manifest(args.dir)
    if not m:
        raise ValueError(f"{args.dir}: no {results.MANIFEST}; not a results folder")
    if m["kind"] == "campaign":
        summary.write_campaign_summary(args.dir)
    else:
        summary.write_replay_summary(args.dir, baseline=args.baseline)
    return 0


def cmd_bench(args):
    from ..campaign import bench
    from .common import write_json

    res = bench.run(args)
    write_json(res, args.json)
    return 0
