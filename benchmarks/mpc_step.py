"""MPC step time: median and p99 per step, the problem size, and where the time goes.

Usage: python benchmarks/mpc_step.py [--steps 400] [--horizon N] [--json OUT.json]

Drives the MPC with the payload states of a closed-loop TLC run on independent-6d (at the
MPC's own rate), so every step solves a realistic, changing problem, and prints:
- the QP size (variables, constraints, non-zeros) and horizon;
- step time median / p99 (ms) against the issue's targets (median <= 1 ms, p99 <= 3 ms);
- the split: CasADi rollout + Jacobians, cost assembly (numpy), OSQP data update (includes
  the KKT refactorisation that new matrix values force), OSQP solve; and OSQP iterations.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from diagrams import run_simulation
from mpc import MpcController, load_mpc_config
from mpc.config import DEFAULT


def main() -> None:
    import yaml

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
    period_ticks = int(round(cfg.period / asm.px4.rate_period))
    T = args.steps * cfg.period + 0.1
    r = run_simulation(asm, sc, "tlc", duration=T)
    log = r.log
    x = np.concatenate([log["p0"], log["q0"], log["v0"], log["w0"]], axis=1)[::period_ticks][: args.steps]
    ts = log["t"][::period_ticks][: args.steps]
    t0 = time.perf_counter()
    ctrl = MpcController(asm, sc.trajectory, cfg)
    build = time.perf_counter() - t0
    for t, xk in zip(ts, x, strict=True):
        ctrl.compute(float(t), xk)
    st = np.array(ctrl.step_times[5:]) * 1e3
    ph = {k: np.array(v[5:]) * 1e3 for k, v in ctrl.phase_times.items()}
    out = {
        "horizon": cfg.horizon,
        "dt_s": cfg.dt,
        "period_s": cfg.period,
        "variables": ctrl.qp.nz,
        "constraints": ctrl.qp.m,
        "nnz_P": int(ctrl.qp.P.n_entries),
        "nnz_A": int(ctrl.qp.A.n_entries),
        "steps": int(len(st)),
        "setup_s": build,
        "step_median_ms": float(np.median(st)),
        "step_p99_ms": float(np.percentile(st, 99)),
        "phase_median_ms": {k: float(np.median(v)) for k, v in ph.items()},
        "osqp_iterations_median": float(np.median(ctrl.iterations[5:])),
        "fallbacks": ctrl.fallbacks,
    }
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
