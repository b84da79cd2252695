"""``ava bench``: speed and scale figures, each with its ratio to its target.

- closed-loop real-time factor (simulated s per wall s, build time excluded) of the TLC on the
  simulated plant at the default loop rates, for ring assemblies of n sub-aircraft
  (:func:`ring_assembly`), and the cost per simulated second per sub-aircraft, with the scaling
  exponent of the cost per simulated second in n (a log-log least-squares slope; 1 = linear);
- the TLC's step time in that loop (its periodic update, port evaluations included);
- the MPC's step time (median, p99), driven with the states of a closed-loop run;
- the CAN codec's encode + decode throughput per message type and the bridge's latencies on
  python-can's virtual bus;
- optionally (``--profile``) a cProfile of the n = 3 closed loop: where the time goes, per file.

Targets (:data:`TARGETS`): the issue's (RTF >= 50 at n = 3, >= 5 at n = 24, cost growing no
faster than linearly in n), the MPC's (median 1 ms, p99 3 ms, from ``benchmarks/mpc_step.py``), and
ours where the issue gives none (stated with their reason in :data:`TARGETS`).
"""

from __future__ import annotations

import cProfile
import io
import json
import math
import platform
import pstats
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem

from ava_drake.errors import AvaInputError
from ava_drake.params import Assembly, AssemblyError, load_assembly
from ava_drake.rotations import rpy_to_rotmat
from ava_drake.scenarios import load_scenario
from diagrams import DEFAULT_SIMULATOR_CONFIG, build_diagram, run_diagram, run_simulation
from hardware_interface.bridge import TelemetryStore
from hardware_interface.protocol import Codec
from mpc import MpcController, load_mpc_config

# name: (target, "min" | "max", unit, why)
TARGETS: dict[str, tuple[float, str, str, str]] = {
    "rtf_n3": (50.0, "min", "sim s / wall s", "issue #6"),
    "rtf_n24": (5.0, "min", "sim s / wall s", "issue #6"),
    "cost_exponent": (1.0, "max", "", "issue #6: cost per simulated second no faster than linear in n"),
    "tlc_step_median_ms": (0.1, "max", "ms", "ours: 1.3 % of its 1/128 s period, headroom on a Jetson Nano"),
    "mpc_step_median_ms": (1.0, "max", "ms", "issue #3"),
    "mpc_step_p99_ms": (3.0, "max", "ms", "issue #3"),
    "can_codec_frames_per_s": (6250.0, "min", "frames/s", "ours: a full 1 Mbit/s classic CAN bus, worst case"),
    "can_setpoint_latency_p99_us": (1000.0, "max", "us", "ours: a quarter of the bridge's 1/256 s period"),
    "can_telemetry_latency_p99_us": (1000.0, "max", "us", "ours: a quarter of the bridge's 1/256 s period"),
}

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


def ratio(name: str, value: float) -> tuple[float, bool]:
    """(value / target, whether the target is met)."""
    target, kind, _, _ = TARGETS[name]
    rho = value / target
    return rho, (value >= target if kind == "min" else value <= target)


# --------------------------------------------------------------------------- closed loop


def closed_loop(n: int, duration: float, scenario: str = "hover") -> dict[str, Any]:
    """One TLC run of ``scenario`` on :func:`ring_assembly` ``(n)``: RTF, cost, TLC step times."""

    asm = ring_assembly(n)
    t0 = time.perf_counter()
    r = run_simulation(asm, load_scenario(scenario), "tlc", duration=duration)
    total = time.perf_counter() - t0
    if not r.ok:
        raise AvaInputError(f"bench: the n = {n} closed loop stopped early: {r.message}")
    steps = np.array(r.ava.controller.step_times) * 1e3  # type: ignore[attr-defined]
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


def scaling_exponent(ns: list[int], costs: list[float]) -> float:
    """Least-squares slope of log(cost) against log(n): 1 is linear growth, below 1 sub-linear."""
    if len(ns) < 2:
        return math.nan
    return float(np.polyfit(np.log(ns), np.log(costs), 1)[0])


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


# --------------------------------------------------------------------------- MPC


def mpc_steps(steps: int = 200) -> dict[str, Any]:
    """MPC step times driven by the payload states of a closed-loop TLC run on independent-6d."""

    cfg = load_mpc_config()
    asm = load_assembly("prototype")
    sc = load_scenario("independent-6d")
    ticks = int(round(cfg.period / asm.px4.rate_period))
    log = run_simulation(asm, sc, "tlc", duration=steps * cfg.period + 0.1).log
    x = np.concatenate([log["p0"], log["q0"], log["v0"], log["w0"]], axis=1)[::ticks][:steps]
    ts = log["t"][::ticks][:steps]
    ctrl = MpcController(asm, sc.trajectory, cfg)
    for t, xk in zip(ts, x, strict=True):
        ctrl.compute(float(t), xk)
    st = np.array(ctrl.step_times[5:]) * 1e3
    return {
        "steps": int(len(st)),
        "horizon": cfg.horizon,
        "variables": ctrl.qp.nz,
        "constraints": ctrl.qp.m,
        "step_median_ms": float(np.median(st)),
        "step_p99_ms": float(np.percentile(st, 99)),
        "phase_median_ms": {k: float(np.median(np.array(v[5:]) * 1e3)) for k, v in ctrl.phase_times.items()},
        "fallbacks": ctrl.fallbacks,
    }


# --------------------------------------------------------------------------- CAN


def can_throughput(frames: int = 20000) -> dict[str, float]:
    """Encode + decode round trips per second, per Swarmlink message type (prototype codec)."""

    codec = Codec(load_assembly("prototype"))
    R = rpy_to_rotmat(np.array([0.1, -0.2, 0.3]))
    cases = {
        "ATT_SETPOINT": lambda k: codec.encode_setpoint(1, R, 20.0, k % 16),
        "ATT_TELEM": lambda k: codec.encode_att_telem(1, R, 20.0, k % 16),
        "RATE_TELEM": lambda k: codec.encode_rate_telem(1, np.array([0.1, -0.2, 0.3]), 0, k % 256),
        "HEARTBEAT": lambda k: codec.encode_heartbeat(1, k, 0, 2),
    }
    out = {}
    for name, enc in cases.items():
        t0 = time.perf_counter()
        for k in range(frames):
            codec.decode(enc(k))
        out[name] = frames / (time.perf_counter() - t0)
    return out


def setpoint_latency(samples: int = 5000) -> np.ndarray:
    """Wall time (s) from a setpoint's encode + send until a node's non-blocking drain decoded it."""
    import can

    codec = Codec(load_assembly("prototype"))
    ch = f"bench-latency-{id(codec)}"
    tx = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    rx = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    R = rpy_to_rotmat(np.array([0.0, 0.0, 0.5]))
    lat = np.empty(samples)
    try:
        for k in range(samples):
            t0 = time.perf_counter()
            tx.send(codec.encode_setpoint(1, R, 20.0, k % 16), timeout=0.0)
            codec.decode(rx.recv(timeout=0.0))
            lat[k] = time.perf_counter() - t0
    finally:
        tx.shutdown()
        rx.shutdown()
    return lat


def telemetry_latency(samples: int = 2000) -> np.ndarray:
    """Wall time (s) from a node's telemetry send until the bridge's Notifier thread has stored it."""
    import can

    codec = Codec(load_assembly("prototype"))
    ch = f"bench-notifier-{id(codec)}"
    tx = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    rx = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    store = TelemetryStore(codec, [1, 2, 3])
    got = threading.Event()

    class Probe(can.Listener):
        def on_message_received(self, msg: can.Message) -> None:
            got.set()

    notifier = can.Notifier(rx, [store, Probe()], timeout=0.001)
    R = rpy_to_rotmat(np.array([0.0, 0.0, 0.5]))
    lat = np.empty(samples)
    try:
        for k in range(samples):
            got.clear()
            t0 = time.perf_counter()
            tx.send(codec.encode_att_telem(1, R, 20.0, k % 16), timeout=0.0)
            got.wait(0.1)
            lat[k] = time.perf_counter() - t0
    finally:
        notifier.stop()
        tx.shutdown()
        rx.shutdown()
    return lat


# --------------------------------------------------------------------------- the whole benchmark


def run_bench(
    ns: list[int] | tuple[int, ...] = (3, 6, 12, 24),
    duration: float = 4.0,
    mpc_steps_n: int = 200,
    can_frames: int = 20000,
    skip: tuple[str, ...] = (),
    profile: bool = False,
    log: Any = None,
) -> dict[str, Any]:
    """All figures; ``log(str)`` is told what is running. Returns the JSON-able result."""
    say = log or (lambda s: None)
    out: dict[str, Any] = {
        "machine": {"python": platform.python_version(), "machine": platform.machine(), "cpus": _cpus()},
        "closed_loop": [],
    }
    figures: list[dict[str, Any]] = []

    def fig(name: str, label: str, value: float) -> None:
        rho, ok = ratio(name, value)
        t, kind, unit, why = TARGETS[name]
        figures.append({"name": name, "label": label, "value": value, "unit": unit, "target": t,
                        "kind": kind, "ratio": rho, "met": ok, "target_source": why})  # fmt: skip

    def info(name: str, label: str, value: float, unit: str) -> None:
        figures.append({"name": name, "label": label, "value": value, "unit": unit, "target": None, "ratio": None})

    if "loop" not in skip:
        for n in ns:
            say(f"closed loop, n = {n}, {duration:g} s of hover")
            out["closed_loop"].append(closed_loop(n, duration))
        for c in out["closed_loop"]:
            n = c["n"]
            if f"rtf_n{n}" in TARGETS:
                fig(f"rtf_n{n}", f"real-time factor, n = {n}", c["rtf"])
            else:
                info(f"rtf_n{n}", f"real-time factor, n = {n}", c["rtf"], "sim s / wall s")
        out["floor"] = [callback_floor(n) for n in ns]
        for f in out["floor"]:
            info(f"floor_rtf_n{f['n']}", f"RTF of the callbacks alone (no work in them), n = {f['n']}", f["rtf"],
                 "sim s / wall s")  # fmt: skip
        for c in out["closed_loop"]:
            info(f"cost_n{c['n']}", f"cost per sim s per sub-aircraft, n = {c['n']}",
                 c["cost_ms_per_sim_s_per_sub"], "ms")  # fmt: skip
        if len(out["closed_loop"]) >= 2:
            e = scaling_exponent(
                [c["n"] for c in out["closed_loop"]], [c["cost_ms_per_sim_s"] for c in out["closed_loop"]]
            )
            out["cost_exponent"] = e
            fig(
                "cost_exponent",
                f"cost per sim s ~ n^k, k over n = {', '.join(str(c['n']) for c in out['closed_loop'])}",
                e,
            )
        c3 = out["closed_loop"][0]
        fig("tlc_step_median_ms", f"TLC step, median (n = {c3['n']})", c3["tlc_step_median_ms"])
        info("tlc_step_p99_ms", f"TLC step, p99 (n = {c3['n']})", c3["tlc_step_p99_ms"], "ms")
    if "mpc" not in skip:
        say(f"MPC, {mpc_steps_n} steps")
        m = out["mpc"] = mpc_steps(mpc_steps_n)
        fig("mpc_step_median_ms", f"MPC step, median (horizon {m['horizon']})", m["step_median_ms"])
        fig("mpc_step_p99_ms", f"MPC step, p99 (horizon {m['horizon']})", m["step_p99_ms"])
    if "can" not in skip:
        say(f"CAN codec, {can_frames} frames per message type; latencies")
        thr = can_throughput(can_frames)
        sp = setpoint_latency(max(100, can_frames // 4)) * 1e6
        tl = telemetry_latency(max(100, can_frames // 10)) * 1e6
        out["can"] = {
            "codec_frames_per_s": thr,
            "setpoint_latency_us": {"median": float(np.median(sp)), "p99": float(np.percentile(sp, 99))},
            "telemetry_latency_us": {"median": float(np.median(tl)), "p99": float(np.percentile(tl, 99))},
        }
        slowest = min(thr, key=thr.get)
        fig("can_codec_frames_per_s", f"CAN encode + decode, slowest type ({slowest})", thr[slowest])
        info("can_setpoint_latency_median_us", "CAN setpoint send -> decoded, median",
             out["can"]["setpoint_latency_us"]["median"], "us")  # fmt: skip
        fig(
            "can_setpoint_latency_p99_us", "CAN setpoint send -> decoded, p99", out["can"]["setpoint_latency_us"]["p99"]
        )
        info("can_telemetry_latency_median_us", "CAN telemetry -> bridge store (Notifier), median",
             out["can"]["telemetry_latency_us"]["median"], "us")  # fmt: skip
        fig("can_telemetry_latency_p99_us", "CAN telemetry -> bridge store (Notifier), p99",
            out["can"]["telemetry_latency_us"]["p99"])  # fmt: skip
    if profile:
        say("profiling the n = 3 closed loop")
        out["profile"] = profile_closed_loop(3, min(duration, 2.0))
    out["figures"] = figures
    return out


def _cpus() -> int:
    import os

    return os.cpu_count() or 1


def format_table(result: dict[str, Any]) -> str:
    """The human table: figure, value, target, ratio, met."""
    rows = [("figure", "value", "target", "ratio", "")]
    for f in result["figures"]:
        unit = f" {f['unit']}" if f["unit"] else ""
        v = f"{f['value']:,.3g}{unit}" if abs(f["value"]) < 1000 else f"{f['value']:,.0f}{unit}"
        if f["target"] is None:
            rows.append((f["label"], v, "", "", ""))
            continue
        sign = ">=" if f["kind"] == "min" else "<="
        rows.append(
            (f["label"], v, f"{sign} {f['target']:g}{unit}", f"{f['ratio']:.3g}", "met" if f["met"] else "MISSED")
        )
    w = [max(len(r[j]) for r in rows) for j in range(5)]
    lines = ["  ".join(c.ljust(w[j]) if j in (0, 4) else c.rjust(w[j]) for j, c in enumerate(r)).rstrip() for r in rows]
    lines.insert(1, "-" * len(lines[0]))
    loop = result.get("closed_loop", [])
    if loop:
        lines += ["", "closed loop (TLC, hover, default loop rates; build time excluded); floor: the same callbacks "
                  "with no work in them (bench.callback_floor):"]  # fmt: skip
        lines.append(
            "     n  sim s  wall s  build s     RTF  ms / sim s  ms / sim s / sub  TLC step med / p99 (ms)  floor RTF"
        )
        floors = {f["n"]: f["rtf"] for f in result.get("floor", [])}
        for c in loop:
            lines.append(
                f"  {c['n']:>4}  {c['sim_s']:>5.2f}  {c['wall_s']:>6.2f}  {c['build_s']:>7.2f}  {c['rtf']:>6.2f}"
                f"  {c['cost_ms_per_sim_s']:>10.1f}  {c['cost_ms_per_sim_s_per_sub']:>16.2f}"
                f"  {c['tlc_step_median_ms']:>11.3f} / {c['tlc_step_p99_ms']:.3f}  {floors.get(c['n'], math.nan):>9.1f}"
            )
    prof = result.get("profile")
    if prof:
        lines += ["", f"where the time goes (cProfile, n = {prof['n']}, {prof['sim_s']:g} s, own time per file):"]
        for p in prof["per_file"]:
            lines.append(f"  {100 * p['share']:5.1f} %  {p['s']:7.3f} s  {p['where']}")
        lines += ["", "top functions by own time:"]
        for p in prof["top_functions"]:
            lines.append(f"  {p['own_s']:7.3f} s  {p['calls']:>8}  {p['function']}")
    return "\n".join(lines)


def write_json(path: str | Path, result: dict[str, Any]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2, default=float))
    return path
