"""The runs the README's conclusions about the limits rest on, with the figures they quote.

    python benchmarks/conclusions.py            # prints one row per run (markdown)

Issue 13 asks for them old/new: run this in a tree from before a plant change and after it (with
``PYTHONPATH`` pointing at that tree). A field the older tree does not report prints as "-".
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from diagrams.run import run_simulation

REPO = Path(__file__).resolve().parents[1]
TETRA = str(REPO / "configs/assemblies/tetra4.yaml")
QUAD_FT = str(REPO / "configs/assemblies/quad4-ft.yaml")
# (assembly, scenario, allocator)
RUNS = [
    ("prototype", "aggressive-6d", "pinv"),
    ("prototype", "aggressive-6d", "bounded"),
    (TETRA, "sub-failure", "pinv"),
    (TETRA, "sub-failure", "bounded"),
    ("prototype", "sub-failure", "pinv"),
    ("prototype", "sub-failure", "bounded"),
    (QUAD_FT, "sub-failure", "pinv"),
    (QUAD_FT, "sub-failure", "bounded"),
    ("prototype", "large-attitude-error-roll", "pinv"),
]


def _f(s: dict, key: str, fmt: str) -> str:
    return format(s[key], fmt) if key in s else "-"


def main() -> int:
    print(
        "| assembly | scenario | allocator | end | pos RMS / max (m) | att RMS / max (deg) | max tilt (deg) "
        "| on stops (s) | peak stop couple (N·m) | past cone (deg) | motors clipped (s) | wall (s) |"
    )
    print("|---" * 12 + "|")
    for asm, sc, alloc in RUNS:
        tic = time.perf_counter()
        r = run_simulation(load_assembly(asm), load_scenario(sc), allocator=alloc)
        s = r.summary
        end = r.status.name if r.status.name == "COMPLETE" else f"{r.status.name} at {r.sim_time:.2f} s"
        print(
            f"| {Path(asm).stem} | {sc} | {alloc} | {end} | {_f(s, 'pos_rms_m', '.3f')} / {_f(s, 'pos_max_m', '.3f')} "
            f"| {_f(s, 'att_rms_deg', '.2f')} / {_f(s, 'att_max_deg', '.1f')} | {_f(s, 'max_tilt_deg', '.1f')} "
            f"| {_f(s, 'stop_contact_s', '.2f')} | {_f(s, 'stop_torque_peak_Nm', '.2f')} "
            f"| {_f(s, 'cone_overrun_max_deg', '.2f')} | {_f(s, 'motor_clip_s', '.2f')} "
            f"| {time.perf_counter() - tic:.1f} |",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
