"""Where the closed loop's time goes, per Python callback, with the compiled kernels' share inside (issue #16).

    python benchmarks/loop_breakdown.py [--n 3] [--duration 2]

cProfile (``ava bench --profile``) charges every Python call and so inflates small scalar code several times;
this script instead wraps each Drake callback of the loop (and each compiled kernel they call) in a
``perf_counter`` pair and prints its *exclusive* wall time (what it spends itself, not in the upstream callbacks
its port reads trigger), calls and time per call, then the kernels' own time and what remains: Drake's C++
(integrator, caches, events, the C++ muxes and log sinks) plus the wrappers' own cost (about 0.3 us per call,
so the remainder is an upper bound). One warm-up run first, so no kernel is loaded inside the timed run.
"""

from __future__ import annotations

import argparse
import collections
import time

from ava_drake.scenarios import load_scenario
from ava_drake.systems import allocator, joint_stops, motors, plant, px4, reference, tlc
from diagrams import run as run_module
from diagrams.bench import callback_floor, ring_assembly
from diagrams.run import run_simulation

CALLBACKS = [
    (plant.PayloadDynamics, ["DoCalcTimeDerivatives"]),
    (plant.SubAircraftAttitudeDynamics, ["DoCalcTimeDerivatives"]),
    (px4.Px4AttitudeController, ["_update"]),
    (motors.MotorDynamics, ["_update"]),
    (joint_stops.JointStops, ["_calc_subs", "_calc_platform"]),
    (allocator.PseudoInverseAllocator, ["_calc_thrust", "_calc_attitude", "_calc_Y", "_calc_saturated"]),
    (tlc.TlcController, ["_update", "_calc_wrench", "_calc_w0d"]),
    (reference.ReferenceSource, ["_calc"]),
    (run_module._Monitor, ["__call__"]),
]
KERNELS = [
    (plant, "payload_derivatives"),
    (plant, "sub_attitude_derivatives"),
    (px4, "px4_rate_tick"),
    (motors, "motor_tick"),
    (joint_stops, "every_axis_inside"),
    (allocator, "allocation_setpoints"),
    (tlc, "tlc_step"),
    (run_module, "envelope_check"),
]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=3, help="sub-aircraft on the ring (default 3)")
    ap.add_argument("--duration", type=float, default=2.0, help="simulated s of hover (default 2)")
    args = ap.parse_args(argv)
    asm, sc = ring_assembly(args.n), load_scenario("hover")
    run_simulation(asm, sc, "tlc", duration=0.1)  # warm-up: every kernel loaded

    own: collections.Counter[str] = collections.Counter()
    calls: collections.Counter[str] = collections.Counter()
    kernel_s: collections.Counter[str] = collections.Counter()
    stack = [0.0]

    def wrap(cls: type, name: str) -> None:
        f = getattr(cls, name)
        key = f"{cls.__name__}.{name}"

        def timed(*a, **k):
            stack.append(0.0)
            t0 = time.perf_counter()
            r = f(*a, **k)
            dt = time.perf_counter() - t0
            own[key] += dt - stack.pop()
            calls[key] += 1
            stack[-1] += dt
            return r

        setattr(cls, name, timed)

    def wrap_kernel(module, name: str) -> None:
        f = getattr(module, name)

        def timed(*a):
            t0 = time.perf_counter()
            r = f(*a)
            kernel_s[name] += time.perf_counter() - t0
            return r

        setattr(module, name, timed)

    for cls, names in CALLBACKS:
        for name in names:
            if hasattr(cls, name):
                wrap(cls, name)
    for module, name in KERNELS:
        wrap_kernel(module, name)
    r = run_simulation(asm, sc, "tlc", duration=args.duration)
    wall = r.wall_time
    inside = sum(own.values())
    kernels = sum(kernel_s.values())
    print(f"n = {args.n}, {args.duration:g} s of hover: wall {wall:.3f} s, RTF {args.duration / wall:.2f}")
    print(f"{'callback (exclusive time)':52s} {'ms':>8s} {'share':>6s} {'calls':>7s} {'us/call':>8s}")
    for key, v in own.most_common():
        print(f"  {key:50s} {v * 1e3:8.1f} {v / wall:6.1%} {calls[key]:7d} {v / calls[key] * 1e6:8.2f}")
    print(f"  {'all Python callbacks':50s} {inside * 1e3:8.1f} {inside / wall:6.1%}")
    print(f"  {'  of which inside the compiled kernels':50s} {kernels * 1e3:8.1f} {kernels / wall:6.1%}")
    for name, v in kernel_s.most_common():
        print(f"      {name:46s} {v * 1e3:8.1f} {v / wall:6.1%}")
    rest = wall - inside
    print(f"  {'Drake C++ and the wrappers (the rest)':50s} {rest * 1e3:8.1f} {rest / wall:6.1%}")
    floor = callback_floor(args.n)  # measured right after, the machine's speed drifts
    floor_s = floor["cost_ms_per_sim_s"] * 1e-3 * args.duration
    print(
        f"the callback floor (diagrams.bench.callback_floor, measured next): RTF {floor['rtf']:.1f}, "
        f"{floor_s * 1e3:.1f} ms for the same {args.duration:g} s; the rest is {rest / floor_s:.2f}x it, "
        f"the whole loop {wall / floor_s:.2f}x"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
