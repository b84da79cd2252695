"""Golden closed-loop logs: record nine runs, or compare a tree's runs with a recording.

Used to show that a refactor leaves behaviour unchanged (issue 12: logs equal within 1e-12 relative):

    python benchmarks/golden_logs.py record DIR      # before the change
    python benchmarks/golden_logs.py compare DIR     # after it: prints the largest relative difference per run

The nine runs: prototype, quad4 and hex6, each through hover-wind, independent-6d and
large-attitude-error, 10 s each, TLC. ``--set mpc`` records the MPC instead (prototype through
hover-wind, independent-6d and hover-uncertain, 4 s each) and one TLC run with the bounded allocator
(prototype, aggressive-6d, 4 s): the systems whose solver state moved into the Context (issue 12, item 9).
The relative difference of an array is max|a - b| / max(max|b|, 1e-300), over every numeric log array.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario

try:  # the run loop's home after issue 12; a tree from before the layout change has it in diagrams
    from diagrams.run import run_simulation
except ImportError:
    from diagrams import run_simulation

REPO = Path(__file__).resolve().parents[1]
ASSEMBLIES = ("prototype", str(REPO / "configs/assemblies/quad4.yaml"), str(REPO / "configs/assemblies/hex6.yaml"))
SCENARIOS = ("hover-wind", "independent-6d", "large-attitude-error")
DURATION = 10.0  # s
# (assembly, scenario, controller, allocator, duration in s)
RUNS = {
    "tlc": [(a, s, "tlc", "pinv", DURATION) for a in ASSEMBLIES for s in SCENARIOS],
    "mpc": [("prototype", s, "mpc", "pinv", 4.0) for s in ("hover-wind", "independent-6d", "hover-uncertain")]
    + [("prototype", "aggressive-6d", "tlc", "bounded", 4.0)],
}


def _run(
    assembly: str, scenario: str, controller: str = "tlc", allocator: str = "pinv", duration: float = DURATION
) -> dict[str, np.ndarray]:
    result = run_simulation(
        load_assembly(assembly), load_scenario(scenario), controller, duration=duration, allocator=allocator
    )
    return {k: np.asarray(v) for k, v in result.log.items() if np.asarray(v).dtype.kind in "fiub"}


def _name(assembly: str, scenario: str, controller: str = "tlc", allocator: str = "pinv") -> str:
    tag = "" if (controller, allocator) == ("tlc", "pinv") else f"__{controller}_{allocator}"
    return f"{Path(assembly).stem}__{scenario}{tag}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("mode", choices=("record", "compare"))
    ap.add_argument("dir", type=Path)
    ap.add_argument("--set", choices=sorted(RUNS), default="tlc", help="which runs (default: the nine TLC runs)")
    args = ap.parse_args(argv)
    args.dir.mkdir(parents=True, exist_ok=True)
    worst = 0.0
    for a, s, c, al, T in RUNS[args.set]:
        name = _name(a, s, c, al)
        log = _run(a, s, c, al, T)
        path = args.dir / f"{name}.npz"
        if args.mode == "record":
            np.savez(path, **log)
            print(f"{name}: {len(log['t'])} samples -> {path}")
            continue
        ref = np.load(path)
        missing = sorted(set(ref.files) ^ set(log))
        rel = 0.0
        for k in ref.files:
            if k not in log:
                continue
            b, x = ref[k], log[k]
            if b.shape != x.shape:
                print(f"{name}: {k} shape {x.shape} != recorded {b.shape}")
                rel = np.inf
                continue
            rel = max(rel, float(np.max(np.abs(x - b), initial=0.0) / max(np.max(np.abs(b), initial=0.0), 1e-300)))
        worst = max(worst, rel)
        print(f"{name}: max relative difference {rel:.3g}" + (f"; keys differ: {missing}" if missing else ""))
    if args.mode == "compare":
        print(f"worst: {worst:.3g}")
        return 0 if worst <= 1e-12 else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
