"""``ava fly``: the hardware entry point — the controller over a real CAN bus to the quadrotors' PX4s.

It opens the bus (python-can: ``--interface/--channel/--bitrate``, SocketCAN ``can0`` on the Jetson) and the FMU's
MAVLink link (``--fmu``: a serial device such as ``/dev/ttyACM0``, a pty's path, or a pymavlink connection string),
listens without sending a frame for ``--wait`` seconds, and runs the pre-arm checks (``hardware_interface.preflight``:
every node of the assembly file heard with a fresh, healthy heartbeat, reporting DISARMED, speaking this protocol
version, with the identity the assembly file gives; fresh telemetry; no unknown node; a fresh FMU estimate).
``--check`` reports them and exits 0 if every check passes, 2 otherwise. Otherwise a failed check refuses to arm
with one line and exit 2, having sent nothing; a passed one flies (``ava_app.flight.fly``): the supervisor arms
every node or none, flies the scenario's flight plan (take off, track, land) on absolute deadlines, disarms after
landing, and prints the supervisor's events, the bus statistics and the loop's timing (lateness p50 / p99 / max,
a histogram, the share of each period the loop used). Exit 0 after a flight that ended DISARMED on the plan,
2 when arming was refused, 3 when a central failsafe or limit ended it (the reason on stderr).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pydrake.geometry import Meshcat

from ava_drake.errors import AvaInputError
from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from diagrams import CONTROLLERS
from hardware_interface.bus import check_can_log_path, open_bus
from hardware_interface.supervisor import FlightLimits, FlightPhase

from ..flight import fly, open_fmu, preflight
from ._args import EXIT_CODES_HELP, EXIT_DIVERGED, EXIT_OK, EXIT_USAGE, positive_float, realtime_rate
from .can import add_can_log_argument

DEFAULT_SCENARIO = "flight-independent-6d"


def add(sub: argparse._SubParsersAction) -> None:
    """``ava fly``: pre-arm checks over the bus, then the flight."""
    p = sub.add_parser(
        "fly",
        help="fly the real assembly over CAN: pre-arm checks, arm, the flight plan, land, disarm",
        description="The hardware entry point: the central stack over a CAN bus to each quadrotor's PX4, the "
        "payload state from the FMU over MAVLink. Without hardware: 'ava can vehicle' emulates the aircraft in "
        "another process (--interface unixdgram).",
        epilog=EXIT_CODES_HELP + "; ava fly: 2 also when a pre-arm check fails or arming is refused",
    )
    p.add_argument("--assembly", default="prototype", help="built-in name or YAML file (default: prototype)")
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help=f"the flight plan (default: {DEFAULT_SCENARIO})")
    p.add_argument("--controller", default="tlc", choices=sorted(CONTROLLERS), help="payload controller (default tlc)")
    p.add_argument("--interface", help="python-can interface (socketcan on the Jetson; unixdgram or virtual here)")
    p.add_argument("--channel", help="python-can channel (can0 on the Jetson)")
    p.add_argument("--bitrate", type=int, help="bit/s (1000000 for Swarmlink)")
    p.add_argument("--fmu", help="the FMU's MAVLink link: a serial device or a pymavlink connection string")
    p.add_argument("--wait", type=positive_float, default=2.5, help="s to listen before the checks (default 2.5)")
    p.add_argument("--check", action="store_true", help="run the pre-arm checks, report them, do not arm")
    d = FlightLimits()
    p.add_argument(
        "--geofence",
        type=positive_float,
        default=d.radius,
        metavar="M",
        help=f"horizontal distance from home that makes the central land (default {d.radius:g} m)",
    )
    p.add_argument(
        "--ceiling",
        type=positive_float,
        default=d.ceiling,
        metavar="M",
        help=f"height (world z of the COM) that makes the central land (default {d.ceiling:g} m)",
    )
    p.add_argument("--log", type=Path, metavar="OUT.npz", help="the flight's log")  # fmt: skip
    p.add_argument("--realtime-rate", type=realtime_rate, default=1.0, metavar="R",
                   help="1 (default) on the aircraft; below 1 only against 'ava can vehicle' run at the same rate, "
                   "on a machine where the emulated vehicle cannot keep real time")  # fmt: skip
    p.add_argument("--meshcat", action="store_true", help="the ground station's view in Meshcat")
    add_can_log_argument(p)
    p.set_defaults(func=run)


def _print_check(asm, report, failures: list[str]) -> None:
    for s in asm.subs:
        seen = report.nodes[s.node_id]
        hb = (
            "none"
            if seen.mode is None
            else (
                f"mode {seen.mode}, health {seen.health}, "
                f"unique ID 0x{seen.unique_id:08X}, version {seen.protocol_version}"
            )
        )
        print(f"  node {s.node_id} ({s.name}): heartbeat {hb}; telemetry {seen.att_frames} att / "
              f"{seen.rate_frames} rate frames")  # fmt: skip
    print(f"  frames read {report.frames}, rejected {report.rejects.total}")
    print("pre-arm: OK" if not failures else "pre-arm: FAILED: " + "; ".join(failures))


def _print_flight(r) -> None:
    print("flight:")
    for t, phase, why in r.events:
        print(f"  t = {t:7.3f} s  {phase:<9}  {why}")
    b = r.bridge
    print(f"  bridge: sent {b['sent']}, send errors {b['send_errors']}, received {b['received']}, rejected "
          f"{sum(b['rejected'].values())}, link losses {b['link_losses']}, ARM_MODE frames "
          f"{b['arming']['arm_frames_sent']}, bus errors {b['bus_errors']['frames']}")  # fmt: skip
    if r.tracking:
        tr = r.tracking
        print(f"  tracking ({tr['t0']:.1f}-{tr['t1']:.1f} s, FMU estimate): position RMS {tr['pos_rms_m']:.4f} m, "
              f"attitude RMS {tr['att_rms_deg']:.3f} deg")  # fmt: skip
    s = r.timing.summary()
    print(f"  timing at {1 / r.timing.period:g} Hz of wall time: periods {s['periods_run']} run, "
          f"{s['periods_skipped']} skipped "
          f"({s['skips']} stalls); lateness p50/p99/max {s['lateness_p50_ms']:.3f}/{s['lateness_p99_ms']:.3f}/"
          f"{s['lateness_max_ms']:.3f} ms; work p50/p99 {s['work_p50_ms']:.3f}/{s['work_p99_ms']:.3f} ms = "
          f"{s['work_share_p50']:.1%}/{s['work_share_p99']:.1%} of the period")  # fmt: skip
    print("  lateness histogram: " + ", ".join(f"{k}: {v}" for k, v in r.timing.histogram()))
    if r.can_log:
        print(f"  CAN log: {r.can_log['path']} ({r.can_log['frames']} frames, {r.can_log['sent']} sent by the central)")


def run(args: argparse.Namespace) -> int:
    """``ava fly``; exit codes in the module docstring."""
    asm = load_assembly(args.assembly)
    sc = load_scenario(args.scenario)
    limits = FlightLimits(radius=args.geofence, ceiling=args.ceiling).validate()
    if args.can_log is not None:
        check_can_log_path(args.can_log)
    if args.log is not None and args.log.suffix != ".npz":
        raise AvaInputError(f"--log {args.log}: the flight log is an .npz file")
    bus = open_bus(args.interface, args.channel, args.bitrate)
    fmu = None
    try:
        fmu_error = None
        try:
            fmu = open_fmu(args.fmu) if args.fmu else None
        except AvaInputError as e:  # a pre-arm failure like the others: listed with them, after listening
            fmu_error = str(e)
        report, fmu_fresh = preflight(bus, asm, fmu, args.wait, args.realtime_rate)
        failures = report.failures(fmu_fresh=fmu_fresh if fmu is not None else None)
        if fmu_error is not None:
            failures.append(fmu_error)
        elif fmu is None:
            failures.append("no FMU link (give --fmu)")
        where = f"{args.interface or 'configured'}:{args.channel or 'default'}"
        if args.check:
            _print_check(asm, report, failures)
            return EXIT_OK if not failures else EXIT_USAGE
        if failures:
            raise AvaInputError(f"pre-arm failed on {where}: {'; '.join(failures)}; not armed, no setpoint sent")
        meshcat = None
        if args.meshcat:
            meshcat = Meshcat()
            print(f"Meshcat: {meshcat.web_url()}", flush=True)
        can_log = (args.can_log, args.interface or "virtual", args.channel) if args.can_log is not None else None
        print(f"pre-arm: OK ({asm.n} nodes, FMU fresh); flying {sc.name} with {args.controller}", flush=True)
        r = fly(asm, sc, args.controller, bus, fmu, limits=limits, meshcat=meshcat, can_log=can_log,
                realtime_rate=args.realtime_rate)  # fmt: skip
    finally:
        if fmu is not None:
            fmu.close()
        bus.shutdown()
    _print_flight(r)
    if args.log is not None:
        r.save(args.log)
        print(f"log: {args.log}")
    if r.phase == FlightPhase.ABORTED:
        print(f"ava: error: {r.bridge['arming']['reason'] or 'arming refused'}", file=sys.stderr)
        return EXIT_USAGE
    if r.failsafe or r.phase != FlightPhase.DONE:
        last = r.events[-1] if r.events else (0.0, r.phase.name, "")
        cut = next((e for e in r.events if e[1] in ("CUT", "LANDING")), last)
        print(f"ava: flight ended by a failsafe: t = {cut[0]:.3f} s {cut[1]}: {cut[2]} (ended {r.phase.name})",
              file=sys.stderr)  # fmt: skip
        return EXIT_DIVERGED
    return EXIT_OK
