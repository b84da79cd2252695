"""The ``ava`` command: one module per subcommand, dispatched with ``set_defaults(func=...)``.

``ava sim`` flies an assembly through a scenario and prints a summary; ``--log``, ``--plot``, ``--meshcat``
and ``--html`` add a log file, a figure, a live view and a self-contained recording. ``ava compare`` flies
the controllers through the same scenarios and seeds and writes a report. ``ava campaign`` runs seeded
Monte Carlo campaigns on Dask; ``ava bench`` prints the speed and scale figures against their targets;
``ava faults`` the control margins and reliability; ``ava can`` the bus load, the SIL and the DBC; ``ava fly``
the hardware entry point (pre-arm checks over the bus so far).

Exit codes: 0 done; 2 bad input (one line ``ava: error: ...`` on stderr, never a traceback); 3 a run that
diverged or left its envelope; 130 interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import sys

from ava_drake.errors import AvaError

from . import bench, campaign, can, compare, faults, fly, sim
from ._args import EXIT_CODES_HELP, EXIT_INTERRUPTED, EXIT_USAGE, Parser

SUBCOMMANDS = (sim, compare, campaign, bench, faults, can, fly)


def build_parser() -> argparse.ArgumentParser:
    """The ``ava`` parser with every subcommand (each module's ``add``)."""
    parser = Parser(
        prog="ava", description="ava-drake: expandable aerial vehicle assembly on Drake", epilog=EXIT_CODES_HELP
    )
    sub = parser.add_subparsers(dest="command", parser_class=Parser, metavar="COMMAND")
    for module in SUBCOMMANDS:
        module.add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the ``ava`` command. Ctrl-C at any point ends with ``ava: interrupted`` on stderr and exit code 130,
    no traceback (pydrake itself logs a message when interrupted in its import)."""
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
        return int(args.func(args))
    except AvaError as e:
        print(f"ava: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as e:
        print(f"ava: error: cannot write '{e.filename}': {e.strerror}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
