"""``ava bench``: speed and scale figures, each against its target."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ava_drake.errors import AvaInputError

from ..bench import format_table, run_bench, write_json
from ._args import EXIT_CODES_HELP, EXIT_OK, check_out, positive_float, positive_int


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench",
        help="speed and scale figures with their ratios to the targets",
        description="Closed-loop real-time factor and cost per sub-aircraft at several n (ring assemblies), "
        "TLC and MPC step times, CAN codec throughput and latency; each figure with its ratio to its target.",
        epilog=EXIT_CODES_HELP,
    )
    p.add_argument("--n", type=int, nargs="+", default=[3, 6, 12, 24], help="assembly sizes (default 3 6 12 24)")
    p.add_argument("--duration", type=positive_float, default=4.0, help="simulated s per closed-loop run (default 4)")
    p.add_argument("--mpc-steps", type=positive_int, default=200, help="MPC steps timed (default 200)")
    p.add_argument("--can-frames", type=positive_int, default=20000, help="frames per CAN message type (default 20000)")
    p.add_argument("--skip", nargs="+", default=[], choices=["loop", "sil", "mpc", "can"], help="parts to leave out")
    p.add_argument("--profile", action="store_true", help="also profile the n = 3 closed loop (cProfile)")
    p.add_argument("--json", type=Path, metavar="OUT.json", help="write the figures as JSON")
    p.add_argument("--quiet", action="store_true", help="do not say what is running")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """``ava bench``: the figures and their ratios to the targets; exit 0."""
    bad = [n for n in args.n if not 3 <= n <= 127]
    if bad:
        raise AvaInputError(f"--n {bad[0]}: an assembly needs 3 to 127 sub-aircraft (one CAN node ID each)")
    check_out(args.json, ".json", "json")

    def say(s: str) -> None:
        if not args.quiet:
            print(f"... {s}", file=sys.stderr, flush=True)

    result = run_bench(args.n, args.duration, args.mpc_steps, args.can_frames, tuple(args.skip), args.profile, say)
    print(format_table(result))
    if args.json:
        write_json(args.json, result)
        print(f"json: {args.json}")
    return EXIT_OK
