"""What the ``ava`` subcommands share: the parser class, exit codes, argparse types and output checks."""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from ava_drake.errors import AvaInputError
from diagrams import CONTROLLERS

EXIT_OK = 0  # done
EXIT_USAGE = 2  # bad input: one line on stderr, nothing run (argparse's own code for usage errors)
EXIT_DIVERGED = 3  # a run that diverged or left its envelope (its ExitStatus on stderr)
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a Ctrl-C

EXIT_CODES_HELP = (
    "exit codes: 0 done; 2 bad input (one line 'ava: error: ...' on stderr); 3 a run diverged, left its "
    "envelope or reached the floor, LANDED or CRASHED (the reason on stderr); 130 interrupted (Ctrl-C)"
)


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line and exit 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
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


def compute_delay_arg(s: str) -> float | str:
    """argparse type: ``measured`` (each MPC step's own wall time) or a delay in seconds >= 0."""
    if s == "measured":
        return s
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{s}': give 'measured' or a delay in seconds >= 0") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"'{s}': give 'measured' or a delay in seconds >= 0")
    return v


def positive_int(s: str) -> int:
    """argparse type: a whole number >= 1."""
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{s}' is not a whole number") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"'{s}' must be at least 1")
    return v


def fraction(s: str) -> float:
    """argparse type: a fraction in (0, 1]."""
    v = positive_float(s)
    if v > 1:
        raise argparse.ArgumentTypeError(f"'{s}' must be a bus fraction in (0, 1]")
    return v


def realtime_rate(s: str) -> float:
    """argparse type: a real-time rate in (0, 1] (simulated seconds per wall second)."""
    v = positive_float(s)
    if v > 1:
        raise argparse.ArgumentTypeError(f"'{s}' must be a real-time rate in (0, 1] (1: real time)")
    return v


def check_out(path: Path | None, suffix: str, what: str) -> None:
    """An output file ``--what`` ends in ``suffix`` and can be written; checked before any run, so that a long
    simulation is never lost to an unwritable output path."""
    if path is None:
        return
    if path.suffix.lower() != suffix:
        raise AvaInputError(f"--{what} '{path}' must end in {suffix}")
    if path.is_dir():
        raise AvaInputError(f"cannot write '{path}': Is a directory (--{what} needs a file name)")
    ancestor = path.parent if str(path.parent) else Path(".")
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise AvaInputError(f"cannot write '{path}': Not a directory ('{ancestor}' is a file)")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise AvaInputError(f"cannot write '{path}': Permission denied (in '{ancestor}')")


def check_controllers_and_out(args: argparse.Namespace) -> None:
    """``--controllers`` all registered, ``--out`` a directory or absent (ava compare, ava campaign)."""
    unknown = [c for c in args.controllers if c not in CONTROLLERS]
    if unknown:
        raise AvaInputError(f"--controllers: unknown '{unknown[0]}'; choose from {', '.join(sorted(CONTROLLERS))}")
    if args.out.exists() and not args.out.is_dir():
        raise AvaInputError(f"--out '{args.out}' exists and is not a directory")
