"""``ava can``: the Swarmlink bus — ``busload`` (frame timing and load), ``sil`` (software in the loop), ``dbc``."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from ava_drake.errors import AvaInputError
from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from diagrams import save_log
from hardware_interface.bus import check_can_log_path
from hardware_interface.can_timing import (
    DEFAULT_BITRATE,
    DEFAULT_FD_DATA_BITRATE,
    DEFAULT_LIMIT,
    fd_frame_bits,
    frame_bits,
    frame_time,
)
from hardware_interface.dbc import dbc_for_assembly
from hardware_interface.ids import CONTROL_RATE_HZ, NODE_ID_MAX
from hardware_interface.node import NodeMode
from hardware_interface.schedule import swarmlink_load, swarmlink_max_nodes, swarmlink_messages

from ..sil import parse_faults, run_sil
from ..vehicle import run_vehicle
from ._args import EXIT_CODES_HELP, EXIT_DIVERGED, EXIT_OK, EXIT_USAGE, fraction, positive_float, realtime_rate


def add(subparsers: argparse._SubParsersAction) -> None:
    """``ava can`` and its subcommands ``busload``, ``sil``, ``dbc``; bare ``ava can`` prints its help."""
    p = subparsers.add_parser(
        "can",
        help="the Swarmlink CAN bus: bus load (and more)",
        description="The Swarmlink CAN bus between the central computer and the PX4 quadrotors.",
        epilog=EXIT_CODES_HELP,
    )
    can_sub = p.add_subparsers(dest="can_command", parser_class=type(p), metavar="CAN_COMMAND")
    b = can_sub.add_parser(
        "busload",
        help="frame sizes, bus load and the largest assembly the bus carries",
        description="Worst-case bits per Swarmlink frame, the bus load of the assembly at its control rate, "
        "and the largest number of quadrotors at <= the limit (50 %%).",
    )
    b.add_argument("--assembly", default="prototype", help="built-in name or YAML file (default: prototype)")
    b.add_argument(
        "--rate",
        type=positive_float,
        metavar="HZ",
        help=f"setpoint and telemetry rate per node (default {CONTROL_RATE_HZ:g}: what the CAN bridge sends at)",
    )
    b.add_argument("--bitrate", type=positive_float, default=DEFAULT_BITRATE, metavar="BPS", help="default 1000000")
    b.add_argument("--fd", action="store_true", help="CAN FD with bit-rate switching")
    b.add_argument(
        "--data-bitrate",
        type=positive_float,
        metavar="BPS",
        help=f"CAN FD data-phase bit rate (default {DEFAULT_FD_DATA_BITRATE:.0f}; needs --fd)",
    )
    b.add_argument("--limit", type=fraction, default=DEFAULT_LIMIT, help="bus-load limit, fraction (default 0.5)")
    b.set_defaults(func=run_busload)
    p.set_defaults(func=lambda args: _print_help(p))
    _add_sil(can_sub)
    _add_vehicle(can_sub)
    _add_dbc(can_sub)


def _print_help(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return EXIT_USAGE


def run_busload(args: argparse.Namespace) -> int:
    """``ava can busload``: frame sizes, bus load, the largest assembly; exit 0."""
    if args.data_bitrate is not None and not args.fd:
        raise AvaInputError("--data-bitrate applies to CAN FD only: add --fd")
    asm = load_assembly(args.assembly)
    rate = args.rate if args.rate is not None else CONTROL_RATE_HZ  # the bridge's rate, not the TLC's
    data_bitrate = (args.data_bitrate or DEFAULT_FD_DATA_BITRATE) if args.fd else None
    if args.fd and data_bitrate < args.bitrate:
        raise AvaInputError(f"--data-bitrate {data_bitrate:.0f} is below the nominal --bitrate {args.bitrate:.0f}")
    msgs = swarmlink_messages()
    kw = {"fd": args.fd, "data_bitrate": data_bitrate}

    bus = (
        f"CAN FD {args.bitrate / 1e6:g} / {data_bitrate / 1e6:g} Mbit/s"
        if args.fd
        else f"classic CAN {args.bitrate / 1e6:g} Mbit/s"
    )
    print(f"Swarmlink bus load: assembly '{asm.name}' (n = {asm.n}), control rate {rate:g} Hz, {bus}")
    head = ("message", "direction", "sent", "bytes", "bits (no stuffing)", "bits (worst case)", "time worst (us)")
    rows = []
    sent_names = {"ControlPeriod": "every period", "Heartbeat": "", "Event": "on change"}
    dir_names = {"CentralToNode": "central->node", "NodeToCentral": "node->central", "Both": "both"}
    for m in msgs:
        sent = sent_names.get(m.schedule, m.schedule)
        if m.schedule == "Heartbeat":
            sent = f"{1000.0 / (m.cycle_time_ms or 1000):g} Hz"
        if args.fd:
            n0, d0 = fd_frame_bits(m.length, m.extended, False)
            n1, d1 = fd_frame_bits(m.length, m.extended, True)
            nominal, worst = f"{n0} + {d0}", f"{n1} + {d1}"
        else:
            nominal = str(frame_bits(m.length, m.extended, False))
            worst = str(frame_bits(m.length, m.extended, True))
        t = frame_time(m.length, m.extended, args.bitrate, **kw)
        rows.append(
            (m.name, dir_names.get(m.direction, m.direction), sent, str(m.length), nominal, worst, f"{t * 1e6:.1f}")
        )
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    for r in [head, *rows]:
        print(
            "  "
            + "  ".join(c.ljust(w) if i < 3 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True)))
        )
    print("  (HEARTBEAT: one a second from each node and one from the central computer, node 0; ARM_MODE: on change,")
    print("  not in the steady load" + ("; CAN FD bits: at the nominal rate + at the data rate)" if args.fd else ")"))
    load = swarmlink_load(asm.n, rate, args.bitrate, messages=msgs, **kw)
    fps = sum(m.frames_per_s(asm.n, rate) for m in msgs)
    n_max = swarmlink_max_nodes(rate, args.limit, bitrate=args.bitrate, messages=msgs, **kw)
    cap = f" (node IDs allow {NODE_ID_MAX})" if n_max <= NODE_ID_MAX else f" (but node IDs allow only {NODE_ID_MAX})"
    summary = [
        ("frames per second", f"{fps:g}"),
        (f"bus load at n = {asm.n}", f"{100 * load:.2f} %"),
        (f"largest n at <= {100 * args.limit:g} %", f"{n_max}{cap}"),
        (f"bus load at n = {n_max}", f"{100 * swarmlink_load(n_max, rate, args.bitrate, messages=msgs, **kw):.2f} %"),
    ]
    w = max(len(k) for k, _ in summary)
    for k, v in summary:
        print(f"  {k:<{w}}  {v}")
    return EXIT_OK


def _add_sil(can_subparsers: argparse._SubParsersAction) -> None:
    p = can_subparsers.add_parser(
        "sil",
        help="fly the closed loop over a virtual CAN bus to emulated PX4 nodes, in real time",
        description="Software in the loop: controller, allocator and CAN bridge on one side, emulated PX4 "
        "nodes and the plant on the other, joined only by CAN frames (and the FMU's state).",
    )
    p.add_argument("--assembly", default="prototype")
    p.add_argument("--scenario", default="hover")
    p.add_argument("--controller", default="tlc")
    p.add_argument("--duration", type=float, default=None, help="s (default: the scenario's)")
    p.add_argument("--fault", action="append", metavar="SPEC", help="e.g. drop=0.1, outage=2:4:2, restart=1@3")
    p.add_argument("--realtime", type=float, default=1.0, help="target real-time rate (default 1.0)")
    p.add_argument("--log", type=Path, metavar="OUT.npz")
    add_can_log_argument(p)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=run_sil_command)


def _add_vehicle(can_subparsers: argparse._SubParsersAction) -> None:
    p = can_subparsers.add_parser(
        "vehicle",
        help="the emulated vehicle alone, in real time: PX4 nodes on a CAN bus and the FMU on a pty (for ava fly)",
        description="The plant side of the SIL in its own process: the simulated assembly, one emulated PX4 node "
        "per quadrotor on a python-can bus (unixdgram between processes), and the FMU writing MAVLink ODOMETRY to a "
        "pty. ava fly flies it as it would the aircraft. SIGTERM/SIGINT end it (the log is written); SIGUSR1 makes "
        "the FMU go silent, SIGUSR2 speak again.",
    )
    p.add_argument("--assembly", default="prototype")
    p.add_argument("--scenario", default="flight-independent-6d", help="its initial state and ground")
    p.add_argument("--interface", default="unixdgram", help="python-can interface (default unixdgram)")
    p.add_argument("--channel", required=True, help="the bus's channel (ava fly uses the same)")
    p.add_argument("--duration", type=positive_float, default=120.0, help="s of real time at most (default 120)")
    p.add_argument("--fmu-device-file", type=Path, required=True, metavar="FILE",
                   help="write the FMU pty's device path here once running (give it to ava fly --fmu)")  # fmt: skip
    p.add_argument("--armed", action="store_true", help="nodes start ARMED (default: DISARMED, on the ground)")
    p.add_argument("--realtime-rate", type=realtime_rate, default=1.0, metavar="R",
                   help="simulated s per wall s, (0, 1] (default 1: real time); give ava fly the same")  # fmt: skip
    p.add_argument("--until-disarmed", action="store_true",
                   help="stop once every node, having been armed, reports DISARMED again")  # fmt: skip
    p.add_argument("--log", type=Path, metavar="OUT.npz", help="the true state, node modes and thrust")
    p.set_defaults(func=run_vehicle_command)


def run_vehicle_command(args: argparse.Namespace) -> int:
    """``ava can vehicle``: run until --duration or a stop signal; exit 0."""
    if args.log is not None and args.log.suffix != ".npz":
        raise AvaInputError(f"--log {args.log}: the vehicle log is an .npz file")
    asm = load_assembly(args.assembly)
    sc = load_scenario(args.scenario)
    r = run_vehicle(
        asm, sc, interface=args.interface, channel=args.channel, duration=args.duration,
        fmu_device_file=args.fmu_device_file, log_path=args.log,
        initial_mode=NodeMode.ARMED if args.armed else NodeMode.DISARMED, realtime_rate=args.realtime_rate,
        until_disarmed=args.until_disarmed,
    )  # fmt: skip
    tm = r.timing
    print(f"vehicle {asm.name}: ran {r.t[-1] if len(r.t) else 0.0:.2f} s, stopped by {r.stopped_by}; "
          f"lateness p50/p99/max {tm['lateness_p50_ms']:.3f}/{tm['lateness_p99_ms']:.3f}/"
          f"{tm['lateness_max_ms']:.3f} ms, "
          f"periods late {tm['periods_late']}, work share p50/p99 {tm['work_share_p50']:.0%}/"
          f"{tm['work_share_p99']:.0%}")  # fmt: skip
    for i, changes in enumerate(r.mode_changes):
        print(f"  node {asm.subs[i].node_id}: {changes}")
    if args.log is not None:
        print(f"log: {args.log}")
    return EXIT_OK


def add_can_log_argument(parser: argparse.ArgumentParser) -> None:
    """``--can-log OUT``: every CAN frame, both ways, to a log CAN tools read (``ava can sil``; ``ava fly`` too)."""
    parser.add_argument(
        "--can-log",
        type=Path,
        metavar="OUT",
        help="write every CAN frame, both ways, with python-can's Logger: OUT.asc (Vector ASC), OUT.blf "
        "(Vector BLF) or OUT.log (candump -l; cantools decode reads it)",
    )


def run_sil_command(args: argparse.Namespace) -> int:
    """``ava can sil``: the closed loop over the virtual bus; exit 0, or 3 if the run diverged."""
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise AvaInputError(f"--duration {args.duration}: must be a finite number of seconds > 0")
    faults, restarts = parse_faults(args.fault)
    asm = load_assembly(args.assembly)
    sc = load_scenario(args.scenario)
    if args.can_log is not None:
        check_can_log_path(args.can_log)  # before the run, not after it
    r = run_sil(asm, sc, args.controller, duration=args.duration, faults=faults, restarts=restarts,
                realtime_rate=args.realtime, can_log=args.can_log)  # fmt: skip
    s = r.summary
    c = r.can or {}
    print(f"{asm.name} / {sc.name} / {args.controller} over CAN: {r.message}")
    print(f"  position error RMS / max (m): {s['pos_rms_m']:.4f} / {s['pos_max_m']:.4f}")
    print(f"  attitude error RMS / max (deg): {s['att_rms_deg']:.3f} / {s['att_max_deg']:.3f}")
    print(f"  real-time rate achieved: {c['realtime_rate']:.2f} (target {args.realtime:g})")
    b = c["bridge"]
    print(f"  bridge: sent {b['sent']}, send errors {b['send_errors']}, received {b['received']}, "
          f"rejected {sum(b['rejected'].values())} {b['rejected'] or ''}, stale/repeated counters "
          f"{b['stale_counters']}/{b['repeated_counters']}, link losses {b['link_losses']}, "
          f"restarts {b['restarts']}")  # fmt: skip
    for nd in c["nodes"]:
        print(f"  node {nd['node_id']}: received {nd['received']}, rejected {sum(nd['rejected'].values())}, "
              f"modes {nd['modes']}")  # fmt: skip
    if b["bus_errors"]["frames"]:
        print(f"  bus error frames: {b['bus_errors']}")
    if c["faults"]:
        print(f"  injected: {c['faults']}")
    if "can_log" in c:
        lg = c["can_log"]
        print(f"CAN log: {lg['path']} ({lg['frames']} frames: {lg['sent']} sent by the central, {lg['received']} "
              "received)")  # fmt: skip
    if args.log:
        save_log(args.log, r, {"can": c})
        print(f"log: {args.log}")
    if not r.ok:
        print(f"ava: error: {r.message}", file=sys.stderr)
        return EXIT_DIVERGED
    return EXIT_OK


def _add_dbc(can_subparsers: argparse._SubParsersAction) -> None:
    p = can_subparsers.add_parser(
        "dbc",
        help="write the Swarmlink DBC for an assembly (one copy of each message per node)",
        description="Write a DBC with every message for each node of the assembly, for standard CAN tools.",
    )
    p.add_argument("--assembly", default="prototype")
    p.add_argument("--out", type=Path, required=True, metavar="OUT.dbc")
    p.set_defaults(func=run_dbc)


def run_dbc(args: argparse.Namespace) -> int:
    """``ava can dbc``: the per-node DBC; exit 0."""
    if args.out.suffix.lower() != ".dbc":
        raise AvaInputError(f"--out '{args.out}' must end in .dbc")
    asm = load_assembly(args.assembly)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(dbc_for_assembly(asm))
    print(f"{args.out}: Swarmlink for '{asm.name}', nodes {[s.node_id for s in asm.subs]}")
    return EXIT_OK
