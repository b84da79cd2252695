"""``ava faults``: control margins after each loss, tolerated failures, reliability (Remark 8)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ava_drake.errors import AvaInputError
from ava_drake.params import load_assembly
from ava_drake.plotting import plot_reliability
from ava_drake.reliability import fault_report, tolerated_failures

from ._args import EXIT_CODES_HELP, EXIT_OK, positive_float


def add(sub: argparse._SubParsersAction) -> None:
    """``ava faults``: what an assembly's geometry and limits tolerate (see :func:`fault_report`)."""
    p = sub.add_parser(
        "faults",
        help="control margins after each loss, tolerated failures, reliability",
        description="Control margin of an assembly with all vehicles and after each single loss; reliability.",
        epilog=EXIT_CODES_HELP,
    )
    p.add_argument("--assembly", default="prototype", help="built-in name or YAML file (default: prototype)")
    p.add_argument("--p", type=float, default=0.01, help="failure probability of one autopilot (default 0.01)")
    p.add_argument("--min-margin", type=positive_float, default=0.05, help="margin a loss must leave (default 0.05)")
    p.add_argument("--plot", type=Path, metavar="OUT.png", help="plot loss probability against p")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """``ava faults``: the margins and the reliability; exit 0."""
    if not 0.0 <= args.p <= 1.0:
        raise AvaInputError(f"--p {args.p}: a probability must be in [0, 1]")
    asm = load_assembly(args.assembly)
    print("\n".join(fault_report(asm, args.p, args.min_margin)))
    if args.plot:
        k = tolerated_failures(asm, min_margin=args.min_margin)
        curves = {f"{asm.name}, n = {asm.n}, none tolerated": (asm.n, 0)}
        if k:
            curves[f"{asm.name}, n = {asm.n}, {k} tolerated"] = (asm.n, k)
        curves.setdefault("prototype, n = 3, none tolerated (Remark 8)", (3, 0))
        print(f"wrote {plot_reliability(curves, args.plot)}")
    return EXIT_OK
