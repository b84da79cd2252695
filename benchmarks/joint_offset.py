"""What the paper's reduction costs: the prototype on ``plant="multibody"`` with each ball joint below the COM.

The reduced plant (eqs. 1-5, ``plant="sim"``) needs each joint exactly at its quadrotor's COM (Remark 1). The
multibody plant (``diagrams.multibody_plant``) can put it elsewhere: here at ``[0, 0, -d]`` in each quadrotor's
body frame FLU (below the COM, as on a quadrotor hung from its underside) for d = 0, 1, 2, 5 cm. Each run is the
prototype under the TLC, 10 s of ``independent-6d`` and of ``hover-wind``; the errors are those of the log
(``payload_state``: the platform point at the nominal AVA COM, what a platform-mounted estimator reports).

Printed per scenario: position error RMS / max (m) and attitude error RMS / max (deg) against the reference,
the largest difference from the d = 0 multibody run over the log (position, m; payload attitude, deg), the wall
time of each run and its speed relative to the reduced plant's run of the same scenario (real-time factor of
multibody / that of sim). The d = 0 row's difference from the reduced plant itself is printed under the table.

Usage: python benchmarks/joint_offset.py [--duration S] [--offsets CM ...] [--scenarios NAME ...]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np

from ava_drake.params import load_assembly
from ava_drake.rotations import vee
from ava_drake.scenarios import load_scenario
from diagrams.run import SimResult, run_simulation

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = ("independent-6d", "hover-wind")
OFFSETS_CM = (0.0, 1.0, 2.0, 5.0)
DURATION = 10.0  # s


def attitude_difference(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """[K] rad: the angle of Raᵀ Rb from its skew part (asin, exact to rounding for small angles; acos of the trace
    is not, its floor is ~1.5e-8 rad)."""
    S = np.einsum("kji,kjl->kil", Ra, Rb)
    return np.arcsin(np.clip([np.linalg.norm(vee(s - s.T)) / 2 for s in S], 0.0, 1.0))


def log_difference(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> tuple[float, float]:
    """(m, rad): the largest position and payload-attitude difference between two logs of the same length."""
    K = min(len(a["t"]), len(b["t"]))
    dp = float(np.linalg.norm(a["p0"][:K] - b["p0"][:K], axis=1).max())
    return dp, float(attitude_difference(a["R0"][:K], b["R0"][:K]).max())


def fly(scenario: str, plant: str, offset_cm: float | None = None, duration: float = DURATION) -> SimResult:
    options = None if offset_cm is None else {"joint_offset": [0.0, 0.0, -offset_cm / 100.0]}
    return run_simulation(
        load_assembly("prototype"), load_scenario(scenario), plant=plant, duration=duration, plant_options=options
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=DURATION, help=f"simulated time per run, s ({DURATION:g})")
    ap.add_argument("--offsets", type=float, nargs="+", default=list(OFFSETS_CM), help="joint depths d, cm")
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    args = ap.parse_args(argv)
    offsets = sorted(set(args.offsets) | {0.0})
    commit = subprocess.run(
        ["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain"], capture_output=True, text=True).stdout
    print(f"prototype, TLC, {args.duration:g} s per run; joint at [0, 0, -d] (body FLU); commit {commit}"
          + (" (working tree has uncommitted changes)" if dirty.strip() else ""))  # fmt: skip
    header = (
        f"{'d (cm)':>6}  {'pos RMS (m)':>11}  {'pos max (m)':>11}  {'att RMS (deg)':>13}  {'att max (deg)':>13}  "
        f"{'dpos vs d=0 (m)':>15}  {'datt vs d=0 (deg)':>17}  {'wall (s)':>8}  {'RTF mb/sim':>10}  status"
    )
    for name in args.scenarios:
        sim = fly(name, "sim", duration=args.duration)
        runs = {d: fly(name, "multibody", d, args.duration) for d in offsets}
        base = runs[0.0]
        rtf_sim = sim.summary["realtime_factor"]
        print(f"\n{name}  (plant sim: wall {sim.wall_time:.2f} s, real-time factor {rtf_sim:.2f})")
        print(header)
        for d, r in runs.items():
            s = r.summary
            dp, dR = log_difference(r.log, base.log)
            rtf = s["realtime_factor"] / rtf_sim
            print(
                f"{d:>6g}  {s['pos_rms_m']:>11.5f}  {s['pos_max_m']:>11.5f}  {s['att_rms_deg']:>13.4f}  "
                f"{s['att_max_deg']:>13.4f}  {dp:>15.3e}  {np.degrees(dR):>17.3e}  {r.wall_time:>8.2f}  {rtf:>10.2f}  "
                f"{r.status.name}"
            )
        dp, dR = log_difference(base.log, sim.log)
        print(f"d = 0 against plant sim: max |dp| {dp:.2e} m, max attitude difference {np.degrees(dR):.2e} deg")
    return 0


if __name__ == "__main__":
    sys.exit(main())
