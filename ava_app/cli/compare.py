"""``ava compare``: the controllers through the same scenarios, seeds and uncertainty (Section 4.5)."""

from __future__ import annotations

import argparse
from pathlib import Path

from tqdm import tqdm

from ava_drake.errors import AvaInputError
from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario

from ..compare import DEFAULT_SCENARIOS, compare
from ._args import EXIT_CODES_HELP, EXIT_OK, check_controllers_and_out, positive_float


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "compare",
        help="TLC vs MPC on the same scenarios, seeds and uncertainty (Section 4.5)",
        description="Fly each controller through the same scenarios and seeds; write a Markdown report.",
        epilog=EXIT_CODES_HELP,
    )
    p.add_argument("--assembly", default="prototype", help="built-in name or YAML file (default: prototype)")
    p.add_argument(
        "--scenarios", nargs="+", default=list(DEFAULT_SCENARIOS), help=f"default: {' '.join(DEFAULT_SCENARIOS)}"
    )
    p.add_argument("--seeds", type=int, default=1, help="seeds per scenario with disturbances or noise (default 1)")
    p.add_argument("--controllers", nargs="+", default=["tlc", "mpc", "mpc-of"], help="default: tlc mpc mpc-of")
    p.add_argument("--duration", type=positive_float, help="simulated time per run, s (default: each scenario's)")
    p.add_argument("--out", type=Path, default=Path("out/compare"), help="output directory (default out/compare)")
    p.add_argument("--no-logs", action="store_true", help="do not keep each run's .npz log")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """``ava compare``: the report; exit 0 (a run that stopped early is a row of the report, not an error)."""
    check_controllers_and_out(args)
    if args.seeds < 1:
        raise AvaInputError(f"--seeds {args.seeds}: give at least 1")
    assembly = load_assembly(args.assembly)
    for s in args.scenarios:
        load_scenario(s)  # validate every scenario before the first run
    total = 0
    for s in args.scenarios:
        sc = load_scenario(s)
        total += (args.seeds if (sc.disturbance.active or sc.noise.active) else 1) * len(args.controllers)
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
