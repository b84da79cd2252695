"""The closed loop's speed figures, next to the run loop: real-time factor and cost on ring assemblies of n
sub-aircraft, the TLC's step time in that loop, the cost of the loop's structure alone (the callback floor),
a cProfile of the loop, and the payload states of a closed-loop run that drive the MPC's step timing.

``ava bench`` (:mod:`ava_app.bench`) reports them against their targets.
"""

from __future__ import annotations

import cProfile
import io
import math
import pstats
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem

from ava_drake.errors import AvaInputError
from ava_drake.params import Assembly, AssemblyError, load_assembly
from ava_drake.scenarios import Scenario, load_scenario

from .builder import build_diagram
from .run import DEFAULT_SIMULATOR_CONFIG, run_diagram, run_simulation

__all__ = [
    "RING_SPACING",
    "ring_assembly",
    "closed_loop",
    "callback_floor",
    "sil_loop",
    "profile_closed_loop",
    "closed_loop_states",
]

RING_SPACING = 0.78  # m, between neighbouring joints: the prototype's (0.45 m radius, 120 deg apart)


def ring_assembly(n: int, base: Assembly | None = None, spacing: float = RING_SPACING) -> Assembly:
    """n copies of ``base``'s first sub-aircraft on a planar ring, through the Assembly API.

    Joint radius ``max(r_base, spacing / (2 sin(pi/n)))`` so neighbours stay ``spacing`` apart (rotor
    clearance as on the prototype); the platform grows with the ring: its mass scales with n / n_base
    and its inertia with (n / n_base)(r / r_base)² (a thin disc whose areal density stays the same
    per sub-aircraft). Node IDs 1..n, names ``sub1``..``subn``; every other value is the base's.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or not 3 <= n <= 127:
        raise AssemblyError(f"ring_assembly: n = {n!r}: give a whole number of sub-aircraft from 3 to 127 (node IDs)")
    base = base or load_assembly("prototype")
    r0 = float(np.mean(np.linalg.norm(base.h_P[:, 0:2], axis=1)))
    r = max(r0, spacing / (2.0 * math.sin(math.pi / n)))
    proto = base.subs[0]
    subs = tuple(
        replace(
            proto,
            name=f"sub{i + 1}",
            node_id=i + 1,
            h_P=np.array([r * math.cos(2 * math.pi * i / n), r * math.sin(2 * math.pi * i / n), 0.0]),
        )
        for i in range(n)
    )
    k = n / base.n
    return replace(
        base,
        name=f"ring{n}",
        subs=subs,
        payload_mass=base.payload_mass * k,
        payload_inertia=base.payload_inertia * k * (r / r0) ** 2,
        source=f"ring_assembly({n})",
    )


# --------------------------------------------------------------------------- closed loop


def closed_loop(n: int, duration: float, scenario: str = "hover") -> dict[str, Any]:
    """One TLC run of ``scenario`` on :func:`ring_assembly` ``(n)``: RTF, cost, TLC step times."""

    asm = ring_assembly(n)
    t0 = time.perf_counter()
    r = run_simulation(asm, load_scenario(scenario), "tlc", duration=duration)
    total = time.perf_counter() - t0
    if not r.ok:
        raise AvaInputError(f"bench: the n = {n} closed loop stopped early: {r.message}")
    steps = r.controller_statistics.step_times * 1e3  # ms, from the run's Context
    return {
        "n": n,
        "sim_s": r.sim_time,
        "wall_s": r.wall_time,
        "build_s": total - r.wall_time,
        "rtf": r.sim_time / r.wall_time,
        "cost_ms_per_sim_s": 1e3 * r.wall_time / r.sim_time,
        "cost_ms_per_sim_s_per_sub": 1e3 * r.wall_time / r.sim_time / n,
        "pos_rms_m": r.summary["pos_rms_m"],
        "tlc_step_median_ms": float(np.median(steps)),
        "tlc_step_p99_ms": float(np.percentile(steps, 99)),
    }


def sil_loop(n: int, duration: float, scenario: str = "hover") -> dict[str, Any]:
    """One TLC run of ``scenario`` on :func:`ring_assembly` ``(n)`` in the CAN SIL (the bridge, the codec and one
    emulated PX4 node per quadrotor over python-can's ``virtual`` bus), as fast as it goes: its RTF."""
    r = run_simulation(ring_assembly(n), load_scenario(scenario), "tlc", "can", duration=duration)
    if not r.ok:
        raise AvaInputError(f"bench: the n = {n} SIL loop stopped early: {r.message}")
    return {"n": n, "sim_s": r.sim_time, "wall_s": r.wall_time, "rtf": r.sim_time / r.wall_time,
            "pos_rms_m": r.summary["pos_rms_m"]}  # fmt: skip


def callback_floor(n: int, duration: float = 2.0) -> dict[str, Any]:
    """The cost of the loop's structure alone: RTF of a diagram with the closed loop's Python callbacks
    per 1/512 s step and no work in them.

    n + 1 Python LeafSystems with continuous state (13 and n x 7, like the payload and the sub-aircraft)
    whose derivatives only write zeros, and n systems with a 1/512 s periodic discrete update that does
    nothing (like the PX4 controllers), integrated with the project's integrator (RK3, 1/512 s). No
    controller, allocator, recorder or monitor: the real loop can only be slower.
    """

    class Continuous(LeafSystem):
        def __init__(self, size: int):
            super().__init__()
            self.DeclareContinuousState(BasicVector(np.zeros(size)))
            self._zero = np.zeros(size)

        def DoCalcTimeDerivatives(self, context, derivatives):
            derivatives.SetFromVector(self._zero)

    class Periodic(LeafSystem):
        def __init__(self):
            super().__init__()
            self.DeclareDiscreteState(3)
            self.DeclarePeriodicDiscreteUpdateEvent(1.0 / 512.0, 0.0, lambda context, state: None)

    b = DiagramBuilder()
    b.AddSystem(Continuous(13))
    for _ in range(n):
        b.AddSystem(Continuous(7))
        b.AddSystem(Periodic())
    sim = Simulator(b.Build())
    ApplySimulatorConfig(DEFAULT_SIMULATOR_CONFIG, sim)
    sim.Initialize()
    t0 = time.perf_counter()
    sim.AdvanceTo(duration)
    wall = time.perf_counter() - t0
    return {"n": n, "rtf": duration / wall, "cost_ms_per_sim_s": 1e3 * wall / duration}


def profile_closed_loop(n: int = 3, duration: float = 1.0, top: int = 15) -> dict[str, Any]:
    """cProfile of the closed loop (build excluded): time per file and the top functions by own time."""

    sc = load_scenario("hover").with_duration(duration)
    ava = build_diagram(ring_assembly(n), sc)
    prof = cProfile.Profile()
    prof.enable()
    run_diagram(ava)
    prof.disable()
    st = pstats.Stats(prof, stream=io.StringIO())
    total = sum(v[2] for v in st.stats.values())  # type: ignore[attr-defined]
    per_file: dict[str, float] = {}
    funcs = []
    for (fname, line, func), (_, ncalls, tt, _ct, _) in st.stats.items():  # type: ignore[attr-defined]
        key = Path(fname).name if fname != "~" else "builtins (" + func.split(" ")[-1].strip("<>'") + ")"
        if "pydrake" in func or "AdvanceTo" in func:
            key = "Drake (C++ simulator, integrator, caches)"
        per_file[key] = per_file.get(key, 0.0) + tt
        funcs.append((tt, ncalls, f"{Path(fname).name}:{line}({func})"))
    funcs.sort(reverse=True)
    files = sorted(per_file.items(), key=lambda kv: -kv[1])
    return {
        "n": n,
        "sim_s": duration,
        "profiled_s": total,
        "per_file": [{"where": k, "s": v, "share": v / total} for k, v in files[:top]],
        "top_functions": [{"function": f, "calls": c, "own_s": t} for t, c, f in funcs[:top]],
    }


def closed_loop_states(
    assembly: Assembly, scenario: Scenario, period: float, steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """(times (steps,), payload states (steps, 13): p, q, v, w) of a closed-loop TLC run of ``scenario``,
    sampled every ``period`` s (a whole number of PX4 rate periods): realistic, changing inputs for timing a
    controller step (:func:`mpc.bench.step_times`)."""
    ticks = int(round(period / assembly.px4.rate_period))
    log = run_simulation(assembly, scenario, "tlc", duration=steps * period + 0.1).log
    x = np.concatenate([log["p0"], log["q0"], log["v0"], log["w0"]], axis=1)[::ticks][:steps]
    return log["t"][::ticks][:steps], x
