"""``ava fly``: the hardware entry point — the controller over a real CAN bus to the quadrotors' PX4s.

What it does today (issue #14, in progress): opens the bus (python-can: ``--interface/--channel/--bitrate``,
SocketCAN ``can0`` on the Jetson), listens without sending a frame for ``--wait`` seconds, and runs the pre-arm
checks (``hardware_interface.preflight``): every node of the assembly file heard with a fresh, healthy heartbeat
and fresh telemetry, no unknown node on the bus, and the FMU link given. ``--check`` reports them and exits 0 if
every check passes, 2 otherwise. Without ``--check`` a failed check refuses to arm with one line and exit 2,
having sent nothing; arming itself (ARM_MODE all-or-none, acknowledged in the heartbeats) and the flight loop
are not built yet, and ``ava fly`` says so rather than fly.
"""

from __future__ import annotations

import argparse

from ava_drake.errors import AvaInputError
from ava_drake.params import load_assembly
from hardware_interface.bus import open_bus
from hardware_interface.preflight import listen

from ._args import EXIT_CODES_HELP, EXIT_OK, EXIT_USAGE, positive_float


def add(sub: argparse._SubParsersAction) -> None:
    """``ava fly``: pre-arm checks over the bus (and, later, the flight)."""
    p = sub.add_parser(
        "fly",
        help="fly the real assembly over CAN (pre-arm checks; arming not built yet)",
        description="The hardware entry point: the central stack over a CAN bus to each quadrotor's PX4.",
        epilog=EXIT_CODES_HELP,
    )
    p.add_argument("--assembly", default="prototype", help="built-in name or YAML file (default: prototype)")
    p.add_argument("--scenario", default="hover", help="the reference to fly (default: hover)")
    p.add_argument("--controller", default="tlc", choices=("tlc", "mpc"), help="payload controller (default tlc)")
    p.add_argument("--interface", help="python-can interface (socketcan on the Jetson; virtual for tests)")
    p.add_argument("--channel", help="python-can channel (can0 on the Jetson)")
    p.add_argument("--bitrate", type=int, help="bit/s (1000000 for Swarmlink)")
    p.add_argument("--fmu", help="the FMU's MAVLink link: a serial device or a pymavlink connection string")
    p.add_argument("--wait", type=positive_float, default=2.5, help="s to listen before the checks (default 2.5)")
    p.add_argument("--check", action="store_true", help="run the pre-arm checks, report them, do not arm")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """``ava fly``: exit 0 when ``--check`` passes; 2 when a check fails (nothing sent)."""
    asm = load_assembly(args.assembly)
    bus = open_bus(args.interface, args.channel, args.bitrate)
    try:
        report = listen(bus, asm, args.wait)
    finally:
        bus.shutdown()
    failures = report.failures()
    if not args.fmu:
        failures.append("no FMU link (give --fmu)")
    where = f"{args.interface or 'configured'}:{args.channel or 'default'}"
    if args.check:
        for s in asm.subs:
            seen = report.nodes[s.node_id]
            hb = "none" if seen.mode is None else f"mode {seen.mode}, health {seen.health}"
            print(f"  node {s.node_id} ({s.name}): heartbeat {hb}; telemetry {seen.att_frames} att / "
                  f"{seen.rate_frames} rate frames")  # fmt: skip
        print(f"  frames read {report.frames}, rejected {report.rejects.total}")
        print("pre-arm: OK" if not failures else "pre-arm: FAILED: " + "; ".join(failures))
        return EXIT_OK if not failures else EXIT_USAGE
    if failures:
        raise AvaInputError(f"pre-arm failed on {where}: {'; '.join(failures)}; not armed, no setpoint sent")
    raise AvaInputError(
        "pre-arm passed, but arming over the bus is not built yet (issue #14): not armed, no setpoint sent"
    )
