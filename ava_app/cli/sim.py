"""``ava sim``: fly an assembly through a scenario; print the summary; write a log, a plot, a recording."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pydrake.geometry import Meshcat
from tqdm import tqdm

from ava_drake.errors import AvaInputError
from ava_drake.params import load_assembly
from ava_drake.plotting import plot_tracking
from ava_drake.scenarios import load_scenario
from ava_drake.visualization import record_to_html, start_recording
from diagrams import CONTROLLERS, MPC_CONTROLLERS, run_simulation, save_log

from ._args import EXIT_CODES_HELP, EXIT_DIVERGED, EXIT_OK, check_out, compute_delay_arg, positive_float


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sim",
        help="simulate the assembly in closed loop",
        description="Simulate the AVA in closed loop.",
        epilog=EXIT_CODES_HELP,
    )
    p.add_argument("--assembly", default="prototype", help="built-in name or YAML file (default: prototype)")
    p.add_argument("--scenario", default="hover", help="built-in name or YAML file (default: hover)")
    p.add_argument("--controller", default="tlc", choices=sorted(CONTROLLERS), help="payload controller")
    p.add_argument(
        "--plant",
        default="sim",
        choices=["sim", "multibody"],
        help="the reduced plant, eqs. 1-5 (sim, default), or the assembly as a Drake MultibodyPlant (multibody:"
        " the assembly's joint_offset and joint_damping apply)",
    )
    p.add_argument("--allocator", default="pinv", choices=["pinv", "bounded"], help="wrench allocation (default pinv)")
    p.add_argument("--duration", type=positive_float, help="simulated time, s (default: the scenario's)")
    p.add_argument(
        "--compute-delay",
        type=compute_delay_arg,
        metavar="S|measured",
        help="the MPCs only: apply each step's wrench this many seconds late, or after its own measured wall time, "
        "as on the aircraft (a step past its period is an overrun: the previous plan's input, counted)",
    )
    p.add_argument("--log", type=Path, metavar="OUT.npz", help="write the log (.npz)")
    p.add_argument("--plot", type=Path, metavar="OUT.png", help="write tracking plots (.png)")
    p.add_argument("--meshcat", action="store_true", help="show it live in Meshcat (runs at real time)")
    p.add_argument("--html", type=Path, metavar="OUT.html", help="record a self-contained Meshcat HTML file")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _fmt_summary(s: dict, mpc: dict | None = None) -> str:
    """The summary's lines; ``mpc``: the MPC's statistics (``ControllerStatistics.summary()``), for an MPC run."""
    rows = [
        ("position error, RMS / max (m)", f"{s['pos_rms_m']:.4f} / {s['pos_max_m']:.4f}"),
        ("  last 20 %, RMS / max (m)", f"{s['pos_rms_last20_m']:.4f} / {s['pos_max_last20_m']:.4f}"),
        ("attitude error, RMS / max (deg)", f"{s['att_rms_deg']:.3f} / {s['att_max_deg']:.3f}"),
        ("  last 20 %, RMS / max (deg)", f"{s['att_rms_last20_deg']:.3f} / {s['att_max_last20_deg']:.3f}"),
        ("final error (m, deg)", f"{s['pos_final_m']:.4f}, {s['att_final_deg']:.3f}"),
        ("max tilt from platform normal (deg)", f"{s['max_tilt_deg']:.1f}"),
        ("joint-cone violations (samples)", f"{s.get('cone_violation_samples', 0)}"),
        (
            "on the joint stops (s), peak couple (N m)",
            f"{s.get('stop_contact_s', 0.0):.2f}, {s.get('stop_torque_peak_Nm', 0.0):.2f}",
        ),
        (
            "past the cone at most (deg)",
            f"{s.get('cone_overrun_max_deg', 0.0):.3f}"
            + ("" if s.get("physical", True) else "  NOT PHYSICAL: more than 1 deg past a joint's cone"),
        ),
        ("thrust commands out of limits (samples)", f"{s.get('thrust_saturation_samples', 0)}"),
        (
            "motors clipped (s), largest motor thrust (N)",
            f"{s.get('motor_clip_s', 0.0):.2f}, {s.get('motor_thrust_max_N', 0.0):.2f}",
        ),
        ("simulated / wall time (s)", f"{s['sim_time_s']:.2f} / {s['wall_time_s']:.2f}"),
        ("real-time factor", f"{s['realtime_factor']:.2f}"),
    ]
    if mpc is not None:
        rows += [
            ("MPC steps / QP fallbacks / overruns", f"{mpc['steps']} / {mpc['fallbacks']} / {mpc['overruns']}"),
            (
                "MPC step median / p99 (ms)",
                f"{1e3 * mpc['step_time_median_s']:.3f} / {1e3 * mpc['step_time_p99_s']:.3f}",
            ),
        ]
    w = max(len(r[0]) for r in rows)
    return "\n".join(f"  {k:<{w}}  {v}" for k, v in rows)


def run(args: argparse.Namespace) -> int:
    """``ava sim``: fly, print the summary, write what was asked; exit 0, or 3 if the run diverged."""
    check_out(args.log, ".npz", "log")
    check_out(args.plot, ".png", "plot")
    check_out(args.html, ".html", "html")
    assembly = load_assembly(args.assembly)
    scenario = load_scenario(args.scenario)
    if args.duration is not None:
        scenario = scenario.with_duration(args.duration)
    if args.compute_delay is not None and args.controller not in MPC_CONTROLLERS:
        raise AvaInputError(
            f"--compute-delay is for the MPCs ({', '.join(MPC_CONTROLLERS)}), not the controller '{args.controller}'"
        )
    min_duration = 2 * assembly.px4.rate_period
    if scenario.duration < min_duration:
        raise AvaInputError(f"--duration {scenario.duration:g} s is too short: simulate at least {min_duration:g} s")

    meshcat = None
    if args.meshcat or args.html:
        meshcat = Meshcat()
        if args.meshcat:
            print(f"Meshcat: {meshcat.web_url()}", flush=True)
        if args.html:
            start_recording(meshcat)

    bar = None
    progress = None
    if not args.quiet and scenario.duration >= 5.0:
        bar = tqdm(total=round(scenario.duration, 2), unit="sim-s", desc=f"{scenario.name}", leave=False, disable=None)

        def progress(t: float, T: float) -> None:
            bar.n = round(t, 2)
            bar.refresh()

    try:
        result = run_simulation(
            assembly,
            scenario,
            args.controller,
            args.plant,
            meshcat=meshcat,
            realtime_rate=1.0 if args.meshcat else 0.0,
            progress=progress,
            allocator=args.allocator,
            controller_options=None if args.compute_delay is None else {"compute_delay": args.compute_delay},
        )
    finally:
        if bar is not None:
            bar.close()

    plant = "" if args.plant == "sim" else f" / plant {args.plant}"
    print(f"{assembly.name} / {scenario.name} / {args.controller}{plant}: {result.message}")
    if result.log:
        mpc = result.controller_statistics.summary() if args.controller in MPC_CONTROLLERS else None
        print(_fmt_summary(result.summary, mpc))
    if args.log:
        save_log(args.log, result)
        print(f"log: {args.log}")
    if args.plot and result.log:
        plot_tracking(result.log, args.plot, title=f"{assembly.name} / {scenario.name} / {args.controller}")
        print(f"plot: {args.plot}")
    if args.html and meshcat is not None:
        record_to_html(meshcat, args.html)
        print(f"html: {args.html}")
    if args.meshcat and sys.stdin.isatty():
        input("Press Enter to close Meshcat. ")
    if not result.ok:
        print(f"ava: error: {result.message}", file=sys.stderr)
        return EXIT_DIVERGED
    return EXIT_OK
