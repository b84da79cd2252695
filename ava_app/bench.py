"""``ava bench``: the report — speed and scale figures, each with its ratio to its target.

Each figure is measured next to its owner: the closed loop in :mod:`diagrams.bench`, the MPC step in
:mod:`mpc.bench`, the CAN codec in :mod:`hardware_interface.bench`. This module holds the targets, the
ratios, the table and the JSON, and runs them all (:func:`run_bench`):

- closed-loop real-time factor (simulated s per wall s, build time excluded) of the TLC on the
  simulated plant at the default loop rates, for ring assemblies of n sub-aircraft
  (:func:`diagrams.bench.ring_assembly`), and the cost per simulated second per sub-aircraft, with the scaling
  exponent of the cost per simulated second in n (a log-log least-squares slope; 1 = linear);
- each RTF as a share of the callback floor measured in the same run (:func:`diagrams.bench.callback_floor`:
  the same loop's callbacks with no work in them), so a figure does not move with the machine's speed;
- the CAN SIL's real-time factor at n = 3 (:func:`diagrams.bench.sil_loop`: bridge, codec and emulated nodes on
  python-can's virtual bus);
- the TLC's step time in that loop (its periodic update, port evaluations included);
- the MPC's step time (median, p99), driven with the states of a closed-loop run;
- the CAN codec's encode + decode throughput per message type and the bridge's latencies on
  python-can's virtual bus;
- optionally (``--profile``) a cProfile of the n = 3 closed loop: where the time goes, per file.

Targets (:data:`TARGETS`): issue #6's (RTF >= 50 at n = 3, >= 5 at n = 24, cost growing no
faster than linearly in n), issue #16's (RTF >= 0.5 x the floor at n = 3 and >= 0.4 x at n = 24, the SIL
>= 3x real time at n = 3), the MPC's (median 1 ms, p99 3 ms, from ``benchmarks/mpc_step.py``), and
ours where the issue gives none (stated with their reason in :data:`TARGETS`).
"""

from __future__ import annotations

import json
import math
import os
import platform
from pathlib import Path
from typing import Any

import numpy as np

from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from diagrams.bench import callback_floor, closed_loop, closed_loop_states, profile_closed_loop, sil_loop
from hardware_interface.bench import can_throughput, setpoint_latency, telemetry_latency
from mpc import load_mpc_config
from mpc.bench import step_times

# name: (target, "min" | "max", unit, why)
TARGETS: dict[str, tuple[float, str, str, str]] = {
    "rtf_n3": (50.0, "min", "sim s / wall s", "issue #6"),
    "rtf_n24": (5.0, "min", "sim s / wall s", "issue #6"),
    # the RTF as a share of the callback floor measured in the same run (the loop's work against its structure)
    "floor_ratio_n3": (0.5, "min", "", "issue #16"),
    "floor_ratio_n24": (0.4, "min", "", "issue #16"),
    "sil_rtf_n3": (3.0, "min", "sim s / wall s", "issue #16: the hardware loop keeps margin on a slower computer"),
    "cost_exponent": (1.0, "max", "", "issue #6: cost per simulated second no faster than linear in n"),
    "tlc_step_median_ms": (0.1, "max", "ms", "ours: 1.3 % of its 1/128 s period, headroom on a Jetson Nano"),
    "mpc_step_median_ms": (1.0, "max", "ms", "issue #3"),
    "mpc_step_p99_ms": (3.0, "max", "ms", "issue #3"),
    "can_codec_frames_per_s": (6250.0, "min", "frames/s", "ours: a full 1 Mbit/s classic CAN bus, worst case"),
    "can_setpoint_latency_p99_us": (1000.0, "max", "us", "ours: a quarter of the bridge's 1/256 s period"),
    "can_telemetry_latency_p99_us": (1000.0, "max", "us", "ours: a quarter of the bridge's 1/256 s period"),
}


def ratio(name: str, value: float) -> tuple[float, bool]:
    """(value / target, whether the target is met)."""
    target, kind, _, _ = TARGETS[name]
    rho = value / target
    return rho, (value >= target if kind == "min" else value <= target)


def scaling_exponent(ns: list[int], costs: list[float]) -> float:
    """Least-squares slope of log(cost) against log(n): 1 is linear growth, below 1 sub-linear."""
    if len(ns) < 2:
        return math.nan
    return float(np.polyfit(np.log(ns), np.log(costs), 1)[0])


# --------------------------------------------------------------------------- MPC

MPC_FIGURES = ("steps", "horizon", "variables", "constraints", "step_median_ms", "step_p99_ms", "phase_median_ms",
               "fallbacks")  # fmt: skip


def mpc_steps(steps: int = 200) -> dict[str, Any]:
    """MPC step times driven by the payload states of a closed-loop TLC run on independent-6d."""
    cfg = load_mpc_config()
    asm = load_assembly("prototype")
    sc = load_scenario("independent-6d")
    ts, x = closed_loop_states(asm, sc, cfg.period, steps)
    result = step_times(asm, sc.trajectory, cfg, ts, x)
    return {k: result[k] for k in MPC_FIGURES}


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
        out["floor"] = []
        for n in ns:  # each floor right after its loop: the machine's speed drifts (by up to 2x here within minutes)
            say(f"closed loop, n = {n}, {duration:g} s of hover")
            out["closed_loop"].append(closed_loop(n, duration))
            out["floor"].append(callback_floor(n))
        for c in out["closed_loop"]:
            n = c["n"]
            if f"rtf_n{n}" in TARGETS:
                fig(f"rtf_n{n}", f"real-time factor, n = {n}", c["rtf"])
            else:
                info(f"rtf_n{n}", f"real-time factor, n = {n}", c["rtf"], "sim s / wall s")
        for f in out["floor"]:
            info(f"floor_rtf_n{f['n']}", f"RTF of the callbacks alone (no work in them), n = {f['n']}", f["rtf"],
                 "sim s / wall s")  # fmt: skip
        floors = {f["n"]: f["rtf"] for f in out["floor"]}
        for c in out["closed_loop"]:
            n = c["n"]
            c["floor_ratio"] = c["rtf"] / floors[n]
            label = f"RTF / the floor's RTF, n = {n}"
            if f"floor_ratio_n{n}" in TARGETS:
                fig(f"floor_ratio_n{n}", label, c["floor_ratio"])
            else:
                info(f"floor_ratio_n{n}", label, c["floor_ratio"], "")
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
    if "sil" not in skip:
        say(f"CAN SIL, n = 3, {duration:g} s of hover")
        out["sil"] = sil_loop(3, duration)
        fig("sil_rtf_n3", "CAN SIL real-time factor, n = 3 (virtual bus)", out["sil"]["rtf"])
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
                  "with no work in them (diagrams.bench.callback_floor):"]  # fmt: skip
        lines.append(
            "     n  sim s  wall s  build s     RTF  ms / sim s  ms / sim s / sub  TLC step med / p99 (ms)  floor RTF"
            "  RTF / floor"
        )
        floors = {f["n"]: f["rtf"] for f in result.get("floor", [])}
        for c in loop:
            lines.append(
                f"  {c['n']:>4}  {c['sim_s']:>5.2f}  {c['wall_s']:>6.2f}  {c['build_s']:>7.2f}  {c['rtf']:>6.2f}"
                f"  {c['cost_ms_per_sim_s']:>10.1f}  {c['cost_ms_per_sim_s_per_sub']:>16.2f}"
                f"  {c['tlc_step_median_ms']:>11.3f} / {c['tlc_step_p99_ms']:.3f}  {floors.get(c['n'], math.nan):>9.1f}"
                f"  {c.get('floor_ratio', math.nan):>11.3f}"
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
