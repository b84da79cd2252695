"""``ava campaign``: seeded Monte Carlo campaigns on Dask."""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from distributed import Client
from tqdm import tqdm

from ava_drake.errors import AvaInputError
from ava_drake.params import load_assembly
from ava_drake.plotting import plot_campaign
from ava_drake.scenarios import load_scenario

from ..campaign import (
    UNCERTAINTY_KEYS,
    default_cluster,
    format_summary,
    parse_uncertainty,
    plan,
    run_campaign,
    summarize_campaign,
    write_csv,
)
from ._args import EXIT_CODES_HELP, EXIT_OK, check_controllers_and_out, positive_float, positive_int


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "campaign",
        help="Monte Carlo campaign: many seeded runs in parallel on Dask",
        description="Fly every (scenario, seed, controller) on a Dask cluster (a LocalCluster on all cores by "
        "default); write runs.csv (one row per run), summary.md and errors.png (error distributions). "
        "Uncertainty keys: " + "; ".join(f"{k}: {v}" for k, v in UNCERTAINTY_KEYS.items()),
        epilog=EXIT_CODES_HELP,
    )
    p.add_argument("--assembly", default="prototype", help="built-in name or YAML file (default: prototype)")
    p.add_argument("--scenario", nargs="+", default=["hover"], help="built-in names or YAML files (default: hover)")
    p.add_argument("--controllers", nargs="+", default=["tlc"], help="default: tlc")
    p.add_argument("--seeds", type=positive_int, default=10, help="seeds 0..N-1 per scenario (default 10)")
    p.add_argument("--uncertainty", nargs="*", default=[], metavar="KEY=RANGE", help="e.g. mass=0.8:1.2 com=0.03")
    p.add_argument("--duration", type=positive_float, help="simulated time per run, s (default: each scenario's)")
    p.add_argument("--out", type=Path, default=Path("out/campaign"), help="output directory (default out/campaign)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler (default: a LocalCluster)")
    p.add_argument("--workers", type=positive_int, help="LocalCluster worker processes (default: one per core)")
    p.add_argument("--serial", action="store_true", help="run in this process, without Dask (debugging)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """``ava campaign``: every run on Dask; the table, the summary and the plot; exit 0 (failures are rows)."""
    check_controllers_and_out(args)
    if args.scheduler and (args.workers or args.serial):
        raise AvaInputError("--scheduler: the cluster's own workers run the campaign; drop --workers / --serial")
    unc = parse_uncertainty(args.uncertainty)
    load_assembly(args.assembly)  # validate everything before the first run
    for s in args.scenario:
        load_scenario(s)
    specs = plan(args.assembly, args.scenario, args.controllers, args.seeds, unc, args.duration)
    bar = tqdm(total=len(specs), unit="run", disable=True if args.quiet else None)

    def progress(done: int, total: int) -> None:
        bar.update(done - bar.n)

    cluster = client = None
    workers = 1
    try:
        if not args.serial:
            if args.scheduler:
                try:
                    client = Client(args.scheduler, timeout="10s")
                except (OSError, TimeoutError) as e:
                    raise AvaInputError(f"--scheduler {args.scheduler}: cannot connect ({e})") from None
            else:
                cluster = default_cluster(args.workers)
                client = Client(cluster)
            workers = max(1, len(client.scheduler_info()["workers"]))
        wall0 = time.perf_counter()
        rows = run_campaign(specs, client, progress)
        wall = time.perf_counter() - wall0
    finally:
        bar.close()
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    args.out.mkdir(parents=True, exist_ok=True)
    csv_path = write_csv(args.out / "runs.csv", rows)
    table = format_summary(summarize_campaign(rows))
    title = f"{len(rows)} runs, {' '.join(args.scenario)}, uncertainty: {unc.describe()}"
    (args.out / "summary.md").write_text(f"# Campaign\n\n{title}\n\n{table}\n")
    png = plot_campaign(rows, args.out / "errors.png", title)
    failed = [r for r in rows if r["status"] != "COMPLETE"]
    cpu = sum(r["cpu_time_s"] for r in rows if math.isfinite(r.get("cpu_time_s", math.nan)))
    busy = sum(r["wall_time_s"] for r in rows if math.isfinite(r.get("wall_time_s", math.nan)))
    print(table)
    print(
        f"{len(rows)} runs ({len(failed)} failed) on {workers} worker(s) in {wall:.1f} s wall; runs in flight on "
        f"average {busy / wall:.2f}; the runs used {cpu:.1f} s of CPU: {cpu / wall:.2f} cores busy on average "
        f"({100 * cpu / wall / workers:.0f} % of {workers}; less when other processes share the cores)"
    )
    for r in failed[:10]:
        print(f"  {r['scenario']} {r['controller']} seed {r['seed']}: {r['status']}: {r['reason']}")
    print(f"runs: {csv_path}\nsummary: {args.out / 'summary.md'}\nplot: {png}")
    return EXIT_OK
