"""The ``ava`` command.

``ava sim`` flies an assembly through a scenario and prints a summary; ``--log``,
``--plot``, ``--meshcat`` and ``--html`` add a log file, a figure, a live view and a
self-contained recording. ``ava compare`` flies the TLC and the MPC through the same
scenarios and seeds and writes a report. ``ava bench`` prints the speed and scale figures against
their targets; ``ava campaign`` runs seeded Monte Carlo campaigns on Dask. Bad input and diverging
runs end with one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from .errors import AvaError, AvaInputError

EXIT_OK = 0
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a Ctrl-C


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2
        self.exit(EXIT_USAGE, f"ava: error: {message} (see '{self.prog} --help')\n")


def positive_float(s: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{s}' is not a number") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"'{s}' must be a finite number > 0")
    return v


def _add_sim(sub: argparse._SubParsersAction) -> None:
    from diagrams import CONTROLLERS

    p = sub.add_parser(
        "sim", help="simulate the assembly in closed loop", description="Simulate the AVA in closed loop."
    )
    p.add_argument("--assembly", default="prototype", help="built-in name or YAML file (default: prototype)")
    p.add_argument("--scenario", default="hover", help="built-in name or YAML file (default: hover)")
    p.add_argument("--controller", default="tlc", choices=sorted(CONTROLLERS), help="payload controller")
    p.add_argument("--allocator", default="pinv", choices=["pinv", "bounded"], help="wrench allocation (default pinv)")
    p.add_argument("--duration", type=positive_float, help="simulated time, s (default: the scenario's)")
    p.add_argument("--log", type=Path, metavar="OUT.npz", help="write the log (.npz)")
    p.add_argument("--plot", type=Path, metavar="OUT.png", help="write tracking plots (.png)")
    p.add_argument("--meshcat", action="store_true", help="show it live in Meshcat (runs at real time)")
    p.add_argument("--html", type=Path, metavar="OUT.html", help="record a self-contained Meshcat HTML file")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _add_compare(sub: argparse._SubParsersAction) -> None:
    from .compare import DEFAULT_SCENARIOS

    p = sub.add_parser(
        "compare",
        help="TLC vs MPC on the same scenarios, seeds and uncertainty (Section 4.5)",
        description="Fly each controller through the same scenarios and seeds; write a Markdown report.",
    )
    p.add_argument("--assembly", default="prototype", help="built-in name or YAML file (default: prototype)")
    p.add_argument(
        "--scenarios", nargs="+", default=list(DEFAULT_SCENARIOS), help=f"default: {' '.join(DEFAULT_SCENARIOS)}"
    )
    p.add_argument("--seeds", type=int, default=1, help="seeds per scenario with disturbances or noise (default 1)")
    p.add_argument("--controllers", nargs="+", default=["tlc", "mpc"], help="default: tlc mpc")
    p.add_argument("--duration", type=positive_float, help="simulated time per run, s (default: each scenario's)")
    p.add_argument("--out", type=Path, default=Path("out/compare"), help="output directory (default out/compare)")
    p.add_argument("--no-logs", action="store_true", help="do not keep each run's .npz log")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _check_controllers_and_out(args: argparse.Namespace) -> None:
    """``--controllers`` all registered, ``--out`` a directory or absent (ava compare, ava campaign)."""
    from diagrams import CONTROLLERS

    unknown = [c for c in args.controllers if c not in CONTROLLERS]
    if unknown:
        raise AvaInputError(f"--controllers: unknown '{unknown[0]}'; choose from {', '.join(sorted(CONTROLLERS))}")
    if args.out.exists() and not args.out.is_dir():
        raise AvaInputError(f"--out '{args.out}' exists and is not a directory")


def cmd_compare(args: argparse.Namespace) -> int:

    from .compare import compare
    from .params import load_assembly
    from .scenarios import load_scenario

    _check_controllers_and_out(args)
    if args.seeds < 1:
        raise AvaInputError(f"--seeds {args.seeds}: give at least 1")
    assembly = load_assembly(args.assembly)
    for s in args.scenarios:
        load_scenario(s)  # validate every scenario before the first run
    total = 0
    for s in args.scenarios:
        sc = load_scenario(s)
        total += (args.seeds if (sc.disturbance.active or sc.noise.active) else 1) * len(args.controllers)
    from tqdm import tqdm

    bar = tqdm(total=total, unit="run", disable=True if args.quiet else None)

    def progress(label: str) -> None:
        bar.set_description(label)
        bar.update(1)

    try:
        rows = compare(
            assembly,
            args.scenarios,
            args.seeds,
            args.out,
            tuple(args.controllers),
            args.duration,
            progress=progress,
            write_logs=not args.no_logs,
        )
    finally:
        bar.close()
    failed = [r for r in rows if r["status"] != "COMPLETE"]
    print(f"report: {args.out / 'report.md'} ({len(rows)} runs, {len(failed)} stopped early)")
    for r in rows:
        print(
            f"  {r['scenario']:<24} seed {r['seed']} {r['controller']:<4} pos RMS {r['pos_rms_m']:.4f} m, "
            f"att RMS {r['att_rms_deg']:.3f} deg, step {r['compute_median_ms']:.2f} ms, {r['status']}"
        )
    return EXIT_OK


def _positive_int(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{s}' is not a whole number") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"'{s}' must be at least 1")
    return v


def _add_campaign(sub: argparse._SubParsersAction) -> None:
    from .campaign import UNCERTAINTY_KEYS

    p = sub.add_parser(
        "campaign",
        help="Monte Carlo campaign: many seeded runs in parallel on Dask",
        description="Fly every (scenario, seed, controller) on a Dask cluster (a LocalCluster on all cores by "
        "default); write runs.csv (one row per run), summary.md and errors.png (error distributions). "
        "Uncertainty keys: " + "; ".join(f"{k}: {v}" for k, v in UNCERTAINTY_KEYS.items()),
    )
    p.add_argument("--assembly", default="prototype", help="built-in name or YAML file (default: prototype)")
    p.add_argument("--scenario", nargs="+", default=["hover"], help="built-in names or YAML files (default: hover)")
    p.add_argument("--controllers", nargs="+", default=["tlc"], help="default: tlc")
    p.add_argument("--seeds", type=_positive_int, default=10, help="seeds 0..N-1 per scenario (default 10)")
    p.add_argument("--uncertainty", nargs="*", default=[], metavar="KEY=RANGE", help="e.g. mass=0.8:1.2 com=0.03")
    p.add_argument("--duration", type=positive_float, help="simulated time per run, s (default: each scenario's)")
    p.add_argument("--out", type=Path, default=Path("out/campaign"), help="output directory (default out/campaign)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler (default: a LocalCluster)")
    p.add_argument("--workers", type=_positive_int, help="LocalCluster worker processes (default: one per core)")
    p.add_argument("--serial", action="store_true", help="run in this process, without Dask (debugging)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def cmd_campaign(args: argparse.Namespace) -> int:

    from .campaign import default_cluster, format_summary, parse_uncertainty, plan, run_campaign, summarize, write_csv
    from .params import load_assembly
    from .scenarios import load_scenario

    _check_controllers_and_out(args)
    if args.scheduler and (args.workers or args.serial):
        raise AvaInputError("--scheduler: the cluster's own workers run the campaign; drop --workers / --serial")
    unc = parse_uncertainty(args.uncertainty)
    load_assembly(args.assembly)  # validate everything before the first run
    for s in args.scenario:
        load_scenario(s)
    specs = plan(args.assembly, args.scenario, args.controllers, args.seeds, unc, args.duration)
    from tqdm import tqdm

    bar = tqdm(total=len(specs), unit="run", disable=True if args.quiet else None)

    def progress(done: int, total: int) -> None:
        bar.update(done - bar.n)

    import time

    cluster = client = None
    workers = 1
    try:
        if not args.serial:
            from distributed import Client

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
    from .plotting import plot_campaign

    args.out.mkdir(parents=True, exist_ok=True)
    csv_path = write_csv(args.out / "runs.csv", rows)
    table = format_summary(summarize(rows))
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


def _add_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench",
        help="speed and scale figures with their ratios to the targets",
        description="Closed-loop real-time factor and cost per sub-aircraft at several n (ring assemblies), "
        "TLC and MPC step times, CAN codec throughput and latency; each figure with its ratio to its target.",
    )
    p.add_argument("--n", type=int, nargs="+", default=[3, 6, 12, 24], help="assembly sizes (default 3 6 12 24)")
    p.add_argument("--duration", type=positive_float, default=4.0, help="simulated s per closed-loop run (default 4)")
    p.add_argument("--mpc-steps", type=_positive_int, default=200, help="MPC steps timed (default 200)")
    p.add_argument(
        "--can-frames", type=_positive_int, default=20000, help="frames per CAN message type (default 20000)"
    )
    p.add_argument("--skip", nargs="+", default=[], choices=["loop", "mpc", "can"], help="parts to leave out")
    p.add_argument("--profile", action="store_true", help="also profile the n = 3 closed loop (cProfile)")
    p.add_argument("--json", type=Path, metavar="OUT.json", help="write the figures as JSON")
    p.add_argument("--quiet", action="store_true", help="do not say what is running")


def cmd_bench(args: argparse.Namespace) -> int:
    from .bench import format_table, run_bench, write_json

    bad = [n for n in args.n if not 3 <= n <= 127]
    if bad:
        raise AvaInputError(f"--n {bad[0]}: an assembly needs 3 to 127 sub-aircraft (one CAN node ID each)")
    _check_out(args.json, ".json", "json")

    def say(s: str) -> None:
        if not args.quiet:
            print(f"... {s}", file=sys.stderr, flush=True)

    result = run_bench(args.n, args.duration, args.mpc_steps, args.can_frames, tuple(args.skip), args.profile, say)
    print(format_table(result))
    if args.json:
        write_json(args.json, result)
        print(f"json: {args.json}")
    return EXIT_OK


def _check_out(path: Path | None, suffix: str, what: str) -> None:
    if path is None:
        return
    if path.suffix.lower() != suffix:
        raise AvaInputError(f"--{what} '{path}' must end in {suffix}")
    # Checked before the run, so that a long simulation is never lost to an unwritable output path.
    if path.is_dir():
        raise AvaInputError(f"cannot write '{path}': Is a directory (--{what} needs a file name)")
    ancestor = path.parent if str(path.parent) else Path(".")
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise AvaInputError(f"cannot write '{path}': Not a directory ('{ancestor}' is a file)")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise AvaInputError(f"cannot write '{path}': Permission denied (in '{ancestor}')")


def _fmt_summary(s: dict) -> str:
    rows = [
        ("position error, RMS / max (m)", f"{s['pos_rms_m']:.4f} / {s['pos_max_m']:.4f}"),
        ("  last 20 %, RMS / max (m)", f"{s['pos_rms_last20_m']:.4f} / {s['pos_max_last20_m']:.4f}"),
        ("attitude error, RMS / max (deg)", f"{s['att_rms_deg']:.3f} / {s['att_max_deg']:.3f}"),
        ("  last 20 %, RMS / max (deg)", f"{s['att_rms_last20_deg']:.3f} / {s['att_max_last20_deg']:.3f}"),
        ("final error (m, deg)", f"{s['pos_final_m']:.4f}, {s['att_final_deg']:.3f}"),
        ("max tilt from platform normal (deg)", f"{s['max_tilt_deg']:.1f}"),
        ("joint-cone violations (samples)", f"{s.get('cone_violation_samples', 0)}"),
        ("thrust commands out of limits (samples)", f"{s.get('thrust_saturation_samples', 0)}"),
        ("simulated / wall time (s)", f"{s['sim_time_s']:.2f} / {s['wall_time_s']:.2f}"),
        ("real-time factor", f"{s['realtime_factor']:.2f}"),
    ]
    w = max(len(r[0]) for r in rows)
    return "\n".join(f"  {k:<{w}}  {v}" for k, v in rows)


def cmd_sim(args: argparse.Namespace) -> int:
    from .params import load_assembly
    from .scenarios import load_scenario
    from .simulation import run_simulation, save_log

    _check_out(args.log, ".npz", "log")
    _check_out(args.plot, ".png", "plot")
    _check_out(args.html, ".html", "html")
    assembly = load_assembly(args.assembly)
    scenario = load_scenario(args.scenario)
    if args.duration is not None:
        scenario = scenario.with_duration(args.duration)
    min_duration = 2 * assembly.px4.rate_period
    if scenario.duration < min_duration:
        raise AvaInputError(f"--duration {scenario.duration:g} s is too short: simulate at least {min_duration:g} s")

    meshcat = None
    if args.meshcat or args.html:
        from pydrake.geometry import Meshcat

        from .visualization import start_recording

        meshcat = Meshcat()
        if args.meshcat:
            print(f"Meshcat: {meshcat.web_url()}", flush=True)
        if args.html:
            start_recording(meshcat)

    bar = None
    progress = None
    if not args.quiet and scenario.duration >= 5.0:
        from tqdm import tqdm

        bar = tqdm(total=round(scenario.duration, 2), unit="sim-s", desc=f"{scenario.name}", leave=False, disable=None)

        def progress(t: float, T: float) -> None:
            bar.n = round(t, 2)
            bar.refresh()

    try:
        result = run_simulation(
            assembly,
            scenario,
            args.controller,
            meshcat=meshcat,
            realtime_rate=1.0 if args.meshcat else 0.0,
            progress=progress,
            allocator=args.allocator,
        )
    finally:
        if bar is not None:
            bar.close()

    print(f"{assembly.name} / {scenario.name} / {args.controller}: {result.message}")
    if result.log:
        print(_fmt_summary(result.summary))
    if args.log:
        save_log(args.log, result)
        print(f"log: {args.log}")
    if args.plot and result.log:
        from .plotting import plot_tracking

        plot_tracking(result.log, args.plot, title=f"{assembly.name} / {scenario.name} / {args.controller}")
        print(f"plot: {args.plot}")
    if args.html and meshcat is not None:
        from .visualization import record_to_html

        record_to_html(meshcat, args.html)
        print(f"html: {args.html}")
    if args.meshcat and sys.stdin.isatty():
        input("Press Enter to close Meshcat. ")
    if not result.ok:
        print(f"ava: error: {result.message}", file=sys.stderr)
        return EXIT_USAGE
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="ava", description="ava-drake: expandable aerial vehicle assembly on Drake")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")
    _add_sim(sub)
    _add_compare(sub)
    _add_campaign(sub)
    _add_bench(sub)
    from .reliability import add_faults_parser

    add_faults_parser(sub)
    from hardware_interface.busload import add_can_parser
    from hardware_interface.sil import add_dbc_parser, add_sil_parser

    can_parser = add_can_parser(sub)
    add_sil_parser(can_parser.can_subparsers)
    add_dbc_parser(can_parser.can_subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the ``ava`` command. Ctrl-C at any point, also while the imports run, ends with ``ava: interrupted``
    on stderr and exit code 130, no traceback (pydrake itself logs a message when interrupted in its import)."""
    try:
        return _main(argv)
    except KeyboardInterrupt:
        pass
    except ImportError as e:  # pydrake turns a Ctrl-C during its own import into an ImportError
        if not isinstance(e.__cause__, KeyboardInterrupt):
            raise
    print("ava: interrupted", file=sys.stderr)
    return EXIT_INTERRUPTED


def _main(argv: list[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return EXIT_USAGE
    try:
        if args.command == "sim":
            return cmd_sim(args)
        if args.command == "compare":
            return cmd_compare(args)
        if args.command == "campaign":
            return cmd_campaign(args)
        if args.command == "bench":
            return cmd_bench(args)
        if args.command == "faults":
            from .reliability import cmd_faults

            return cmd_faults(args)
        if args.command == "can":
            from hardware_interface.busload import cmd_can

            return cmd_can(args)
    except AvaError as e:
        print(f"ava: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as e:
        print(f"ava: error: cannot write '{e.filename}': {e.strerror}", file=sys.stderr)
        return EXIT_USAGE
    return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
