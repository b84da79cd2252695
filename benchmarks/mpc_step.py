"""MPC step time per case: median and p99 per step, the problem size, where the time goes, and fallbacks.

Usage: python benchmarks/mpc_step.py [--scenario NAME ...] [--controller mpc mpc-of] [--steps 400] [--horizon N]
       [--solver daqp|osqp] [--repeat R] [--json OUT.json]

Each case drives the MPC with the payload states of a closed-loop TLC run of its scenario, sampled at the MPC's
rate (``diagrams.bench.closed_loop_states``), so every step solves a realistic, changing problem, timed by
``mpc.bench.step_times`` (as ``ava bench``). In a scenario with sensor noise the states are what the
controller would be handed: the true states through the scenario's own ``PayloadStateSensor`` (same seed,
same times); the MPC is built for the scenario's controller assembly (its model errors). Cases (default):

- ``independent-6d``: nominal tracking (Figure 9);
- ``hover-uncertain``: Section 4.5's uncertainty set (model errors, wind, noise);
- ``independent-6d-noisy``: independent-6d flown in hover-uncertain's wind and sensor noise (a noisy
  tracking case; nominal model), defined here.

Per case it prints the QP size (variables, constraints, non-zeros), the step time median / p99 (ms) against the
issue's targets (median <= 1 ms, p99 <= 3 ms) as ratios, the phases' medians (CasADi rollout + Jacobians,
cost assembly, QP data update, QP solve, and the rest: reference preview, glue, the Context's copies), the
solver's iterations and the fallbacks (count and share of all steps, target <= 0.5 %). ``--repeat R`` times each
case R times on the same states and reports the median over the repeats of each figure (the machine is shared).
Both MPCs are timed (``--controller``): mpc-of adds its disturbance estimate to each step; on the TLC's states
its estimate is not of its own loop, which changes its plans, not the size of its work.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np
import yaml

from ava_drake.params import Assembly, load_assembly
from ava_drake.scenarios import Scenario, load_scenario
from ava_drake.systems.sensor import PayloadStateSensor
from diagrams.bench import closed_loop_states
from mpc import load_mpc_config
from mpc.bench import step_times
from mpc.config import DEFAULT

TARGET_MEDIAN_MS, TARGET_P99_MS, TARGET_FALLBACK_PCT = 1.0, 3.0, 0.5  # issue #15 item 2

NOISY_TRACKING = {
    "base": "independent-6d",
    "name": "independent-6d-noisy",
    "description": "independent-6d in hover-uncertain's wind and sensor noise (benchmarks/mpc_step.py)",
    "duration": 40.0,  # s
    "disturbance": {"force_bound": 3.0, "torque_bound": 0.3, "sub_bound": 1.5, "bias_fraction": 0.5, "seed": 21},
    "noise": {
        "position": 0.01,  # m
        "velocity": 0.02,  # m/s
        "attitude_deg": 0.3,  # deg
        "angular_velocity": 0.01,  # rad/s
        "period": "1/128",  # s
        "seed": 22,
    },
}
CASES = {
    "independent-6d": "independent-6d",
    "hover-uncertain": "hover-uncertain",
    "independent-6d-noisy": NOISY_TRACKING,
}


def measured_states(scenario: Scenario, ts: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The payload states [K, 13] as the scenario's sensor reports them at times ``ts`` (s): x itself without noise."""
    if not scenario.noise.active:
        return x
    sensor = PayloadStateSensor(scenario.noise)
    ctx = sensor.CreateDefaultContext()
    port = sensor.GetInputPort("payload_state")
    out = sensor.GetOutputPort("payload_state_measured")
    meas = np.empty_like(x)
    for k, (t, xk) in enumerate(zip(ts, x, strict=True)):
        ctx.SetTime(float(t))
        port.FixValue(ctx, xk)
        meas[k] = out.Eval(ctx)
    return meas


def run_case(
    asm: Assembly, spec: str | dict, cfg: Any, steps: int, repeat: int, controller: str = "mpc"
) -> dict[str, Any]:
    sc = load_scenario(spec)
    ts, x = closed_loop_states(asm, sc, cfg.period, steps)
    x = measured_states(sc, ts, x)
    ctrl_asm = sc.controller_assembly(asm)
    of = controller == "mpc-of"
    runs = [step_times(ctrl_asm, sc.trajectory, cfg, ts, x, offset_free=of) for _ in range(repeat)]
    out = dict(runs[0])
    for key in ("step_median_ms", "step_p99_ms", "osqp_iterations_median", "setup_s"):
        out[key] = float(np.median([r[key] for r in runs]))
    out["phase_median_ms"] = {
        k: float(np.median([r["phase_median_ms"][k] for r in runs])) for k in runs[0]["phase_median_ms"]
    }
    out["fallbacks"] = int(np.median([r["fallbacks"] for r in runs]))
    out["fallbacks_all_repeats"] = [r["fallbacks"] for r in runs]
    out["total_steps"] = len(ts)  # fallbacks are counted over every step, the warm-up ones included
    out["scenario"] = sc.name
    out["noise"] = sc.noise.active
    out["repeat"] = repeat
    return out


def report(out: dict[str, Any]) -> None:
    med, p99 = out["step_median_ms"], out["step_p99_ms"]
    other = med - sum(out["phase_median_ms"].values())
    pct = 100.0 * out["fallbacks"] / out["total_steps"]
    ok = lambda v, t: "met" if v <= t else "missed"  # noqa: E731
    noise = "noisy" if out["noise"] else "no noise"
    print(
        f"{out['controller']}, {out['scenario']} ({noise}; {out['steps']} timed steps, median of {out['repeat']} "
        "repeats)"
    )
    print(
        f"  QP: {out['variables']} variables, {out['constraints']} constraints, nnz(P) {out['nnz_P']}, "
        f"nnz(A) {out['nnz_A']}; controller build {out['setup_s']:.2f} s"
    )
    print(
        f"  step: median {med:.3f} ms (target {TARGET_MEDIAN_MS:g} ms, ratio {med / TARGET_MEDIAN_MS:.2f}, "
        f"{ok(med, TARGET_MEDIAN_MS)}), p99 {p99:.3f} ms (target {TARGET_P99_MS:g} ms, "
        f"ratio {p99 / TARGET_P99_MS:.2f}, {ok(p99, TARGET_P99_MS)})"
    )
    for k, v in out["phase_median_ms"].items():
        print(f"    {k:<10} {v:.3f} ms")
    print(f"    {'other':<10} {other:.3f} ms (reference preview, glue, the Context's copies)")
    print(
        f"  solver iterations median {out['osqp_iterations_median']:.0f}; fallbacks {out['fallbacks']} of "
        f"{out['total_steps']} steps = {pct:.2f} % (target {TARGET_FALLBACK_PCT:g} %, ratio "
        f"{pct / TARGET_FALLBACK_PCT:.2f}, {ok(pct, TARGET_FALLBACK_PCT)}; per repeat {out['fallbacks_all_repeats']})"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", nargs="+", default=list(CASES), help="built-in names, YAML files or the cases above")
    ap.add_argument("--controller", nargs="+", default=["mpc", "mpc-of"], choices=["mpc", "mpc-of"])
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--horizon", type=int, default=None)
    ap.add_argument("--solver", default=None, help="qp_solver of mpc.yaml to use (daqp or osqp)")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    cfg_raw = yaml.safe_load(DEFAULT.read_text())
    if args.horizon:
        cfg_raw["horizon"] = args.horizon
    if args.solver:
        cfg_raw["qp_solver"] = args.solver
    cfg = load_mpc_config(cfg_raw)
    asm = load_assembly("prototype")
    solver = cfg_raw.get("qp_solver", "osqp")
    print(f"MPC step time, horizon {cfg.horizon} x {cfg.dt:g} s, solved every {cfg.period:g} s, QP solver {solver}")
    results = {}
    for controller in args.controller:
        for name in args.scenario:
            key = f"{controller}/{name}"
            results[key] = run_case(asm, CASES.get(name, name), cfg, args.steps, args.repeat, controller)
            report(results[key])
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
