"""Print the closed-loop results table of the README (TLC, every built-in scenario, n = 3, 4, 6).

Usage: python benchmarks/results.py [--duration S]
Prints one row a run: RMS / max position and attitude error over the run and after t0, settling
times, largest tilt, real-time factor. Figures come from the same functions as `ava sim`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ava_drake.metrics import settling_time, tracking_errors
from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from diagrams import run_simulation

REPO = Path(__file__).resolve().parents[1]
RUNS = [
    ("prototype", "hover", 15.0),
    ("prototype", "large-attitude-error", 25.0),
    ("prototype", "large-attitude-error-roll", 25.0),
    ("prototype", "independent-6d", 30.0),
    ("prototype", "independent-6d-payload", 30.0),
    ("prototype", "hover-wind", 30.0),
    ("quad4", "independent-6d", 25.0),
    ("hex6", "independent-6d", 25.0),
]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--t0", type=float, default=5.0, help="errors 'after' are from this time, s")
    args = ap.parse_args()
    print(
        "| assembly | scenario | T (s) | pos RMS / max (m) | pos RMS / max after t0 (m) | att RMS / max after t0 (deg) "
        "| settle att<1° / pos<2 cm (s) | max tilt (deg) | RTF |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for asm_name, sc, T in RUNS:
        spec = asm_name if asm_name == "prototype" else str(REPO / "configs" / "assemblies" / f"{asm_name}.yaml")
        r = run_simulation(load_assembly(spec), load_scenario(sc), duration=T)
        t = r.log["t"]
        e_p, e_R = tracking_errors(r.log)
        t0 = 15.0 if sc == "independent-6d-payload" else (10.0 if sc == "hover-wind" else args.t0)
        m = t >= t0

        def rms(x):
            return float(np.sqrt(np.mean(x * x)))

        if not m.any():  # the run ended before t0 (it left its envelope or reached the floor)
            print(
                f"| {asm_name} | {sc} | {T:g} | ends `{r.status.name}` at {r.sim_time:.2f} s: {r.message} | | | | "
                f"{r.summary['max_tilt_deg']:.1f} | |",
                flush=True,
            )
            continue
        print(
            f"| {asm_name} | {sc} | {T:g} | {rms(e_p):.4f} / {e_p.max():.3f} | {rms(e_p[m]):.4f} / {e_p[m].max():.4f} "
            f"(t0={t0:g}) | {rms(e_R[m]):.3f} / {e_R[m].max():.3f} | {settling_time(t, e_R, 1.0):.2f} / "
            f"{settling_time(t, e_p, 0.02):.2f} | {r.summary['max_tilt_deg']:.1f} "
            f"| {r.summary['realtime_factor']:.2f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
