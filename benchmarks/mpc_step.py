"""MPC step time: median and p99 per step, the problem size, and where the time goes.

Usage: python benchmarks/mpc_step.py [--steps 400] [--horizon N] [--json OUT.json]

Drives the MPC with the payload states of a closed-loop TLC run on independent-6d (at the
MPC's own rate; ``diagrams.bench.closed_loop_states``), so every step solves a realistic, changing
problem, timed by ``mpc.bench.step_times`` (as ``ava bench``), and prints:
- the QP size (variables, constraints, non-zeros) and horizon;
- step time median / p99 (ms) against the issue's targets (median <= 1 ms, p99 <= 3 ms);
- the split: CasADi rollout + Jacobians, cost assembly (numpy), OSQP data update (includes
  the KKT refactorisation that new matrix values force), OSQP solve; and OSQP iterations.
"""

from __future__ import annotations

import argparse
import json

import yaml

from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from diagrams.bench import closed_loop_states
from mpc import load_mpc_config
from mpc.bench import step_times
from mpc.config import DEFAULT


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--horizon", type=int, default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    cfg_raw = yaml.safe_load(DEFAULT.read_text())
    if args.horizon:
        cfg_raw["horizon"] = args.horizon
    cfg = load_mpc_config(cfg_raw)
    asm = load_assembly("prototype")
    sc = load_scenario("independent-6d")
    ts, x = closed_loop_states(asm, sc, cfg.period, args.steps)
    out = step_times(asm, sc.trajectory, cfg, ts, x)
    build = out["setup_s"]
    other = out["step_median_ms"] - sum(out["phase_median_ms"].values())
    print(f"MPC step time, horizon {cfg.horizon} x {cfg.dt:g} s, solved every {cfg.period:g} s")
    print(
        f"  QP: {out['variables']} variables, {out['constraints']} constraints, nnz(P) {out['nnz_P']}, "
        f"nnz(A) {out['nnz_A']}; setup {build:.2f} s"
    )
    print(
        f"  step: median {out['step_median_ms']:.3f} ms (target 1 ms, ratio {out['step_median_ms'] / 1.0:.2f}), "
        f"p99 {out['step_p99_ms']:.3f} ms (target 3 ms, ratio {out['step_p99_ms'] / 3.0:.2f})"
    )
    for k, v in out["phase_median_ms"].items():
        print(f"    {k:<10} {v:.3f} ms")
    print(f"    {'other':<10} {other:.3f} ms (reference preview, glue)")
    print(f"  OSQP iterations median {out['osqp_iterations_median']:.0f}; fallbacks {out['fallbacks']}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
