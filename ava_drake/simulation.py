"""Running a closed loop: integrator settings, exit conditions, metrics, the log file.

Default integrator (``DEFAULT_INTEGRATOR``): Drake's RK3 in fixed-step mode with steps
of 1/512 s (the prototype's PX4 rate-loop period). The plant's inputs are zero-order
holds that change only at discrete events, where the simulator stops anyway, so every
step integrates a smooth ODE. Measured: against an error-controlled RK5 at accuracy
1e-10 the open-loop plant differs by at most 3.7e-8 over 2 s
(``tests/test_multibody_check.py``); in closed loop (independent-6d, 4 s) RK3 fixed and
error-controlled RK3 at 1e-8 give the same trajectory to 4e-10, at the same cost —
the step is bounded by the 512 Hz events, not by the error control.
"""

from __future__ import annotations

import enum
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import EventStatus

from .errors import AvaInputError, SimulationDiverged
from .plotting import tracking_errors

DEFAULT_INTEGRATOR: dict[str, Any] = {
    "scheme": "runge_kutta3",
    "accuracy": 1e-8,
    "max_step": 1.0 / 512.0,
    "fixed_step": True,
}


def configure_integrator(simulator: Simulator, settings: dict | None = None) -> None:
    """Apply integrator ``settings`` (keys ``scheme``, ``accuracy``, ``max_step``; defaults above)."""
    s = dict(DEFAULT_INTEGRATOR)
    if settings:
        unknown = set(settings) - set(DEFAULT_INTEGRATOR)
        if unknown:
            raise AvaInputError(
                f"unknown integrator setting(s) {sorted(unknown)}; allowed: {sorted(DEFAULT_INTEGRATOR)}"
            )
        s.update(settings)
    integrator = ResetIntegratorFromFlags(simulator, s["scheme"], s["max_step"])
    if s["scheme"] not in ("runge_kutta2", "explicit_euler", "semi_explicit_euler"):
        integrator.set_target_accuracy(s["accuracy"])
        integrator.set_fixed_step_mode(bool(s["fixed_step"]))


class ExitStatus(enum.Enum):
    """Why a run ended (after RotorPy's ExitStatus)."""

    COMPLETE = "completed the requested duration"
    NONFINITE_STATE = "the state became NaN or infinite"
    POSITION_RUNAWAY = "the position error exceeded the scenario's envelope"
    ANGULAR_RATE_RUNAWAY = "the payload angular rate exceeded the scenario's envelope"
    SUB_RATE_RUNAWAY = "a sub-aircraft's angular rate exceeded the scenario's envelope"


@dataclass
class SimResult:
    log: dict[str, np.ndarray]
    summary: dict[str, Any]
    status: ExitStatus
    message: str
    wall_time: float  # s
    sim_time: float  # s

    @property
    def ok(self) -> bool:
        return self.status is ExitStatus.COMPLETE


class _Monitor:
    """Checks the envelope at every simulator step; stops the run with a reason.

    Called once per integration step, so it keeps the subsystem contexts it reads (they live as
    long as the root context) and reads the reference from the reference system's output port,
    whose cached value the recorder and the controller share at that time.
    """

    def __init__(self, ava: Any):
        self.ava = ava
        env = ava.scenario.envelope
        self.max_pos, self.max_w, self.max_sub = env.max_position_error, env.max_angular_rate, env.max_sub_rate
        self.payload = ava.plant.systems.get("payload")
        self.subs = ava.plant.systems.get("sub_dynamics", [])
        self.traj = ava.scenario.trajectory
        reference = getattr(ava, "reference", None)
        self._ref_port = reference.GetOutputPort("reference") if reference is not None else None
        self._root = None
        self.status = ExitStatus.COMPLETE
        self.message = ""

    def _bind(self, root) -> None:
        self._root = root
        self._payload_ctx = self.payload.GetMyContextFromRoot(root)
        self._sub_ctxs = [s.GetMyContextFromRoot(root) for s in self.subs]
        self._ref_ctx = self.ava.reference.GetMyContextFromRoot(root) if self._ref_port is not None else None
        # the sim plant's payload reads every sub-aircraft state through one input (a C++ multiplexer)
        port = self.payload.GetInputPort("sub_states") if self.payload.HasInputPort("sub_states") else None
        self._subs_port = port if port is not None and self.subs and port.HasValue(self._payload_ctx) else None

    def _stop(self, root, status: ExitStatus, detail: str) -> EventStatus:
        t = root.get_time()
        self.status = status
        self.message = f"run stopped at t = {t:.3f} s: {status.value} ({detail})"
        return EventStatus.ReachedTermination(self.ava.diagram, self.message)

    def __call__(self, root) -> EventStatus:
        if self.payload is None:
            return EventStatus.Succeeded()
        if root is not self._root:
            self._bind(root)
        x = self._payload_ctx.get_continuous_state_vector().CopyToVector().tolist()
        if not all(map(math.isfinite, x)):
            return self._stop(root, ExitStatus.NONFINITE_STATE, "payload state")
        if self._ref_port is not None:
            p_d = self._ref_port.Eval(self._ref_ctx)[0:3].tolist()
        else:
            p_d = self.traj.position(root.get_time()).tolist()
        e = math.sqrt((x[0] - p_d[0]) ** 2 + (x[1] - p_d[1]) ** 2 + (x[2] - p_d[2]) ** 2)
        if e > self.max_pos:
            return self._stop(root, ExitStatus.POSITION_RUNAWAY, f"|e_p| = {e:.2f} m > {self.max_pos:g} m")
        w = math.sqrt(x[10] ** 2 + x[11] ** 2 + x[12] ** 2)
        if w > self.max_w:
            return self._stop(root, ExitStatus.ANGULAR_RATE_RUNAWAY, f"|w_0| = {w:.2f} rad/s > {self.max_w:g} rad/s")
        if self._subs_port is not None:  # all sub-aircraft in one evaluation of the plant's own input
            xs = self._subs_port.Eval(self._payload_ctx).reshape(-1, 7)
            if not math.isfinite(float(xs.sum())):
                i = int(np.flatnonzero(~np.isfinite(xs).all(axis=1))[0])
                return self._stop(root, ExitStatus.NONFINITE_STATE, f"sub-aircraft {i + 1} state")
            ws = np.sqrt((xs[:, 4:7] ** 2).sum(axis=1))
            if float(ws.max()) > self.max_sub:
                i = int(np.argmax(ws > self.max_sub))
                detail = f"sub-aircraft {i + 1}: |w| = {ws[i]:.1f} rad/s > {self.max_sub:g}"
                return self._stop(root, ExitStatus.SUB_RATE_RUNAWAY, detail)
            return EventStatus.Succeeded()
        for i, ctx in enumerate(self._sub_ctxs):
            xs = ctx.get_continuous_state_vector().CopyToVector().tolist()
            if not all(map(math.isfinite, xs)):
                return self._stop(root, ExitStatus.NONFINITE_STATE, f"sub-aircraft {i + 1} state")
            ws = math.sqrt(xs[4] ** 2 + xs[5] ** 2 + xs[6] ** 2)
            if ws > self.max_sub:
                return self._stop(
                    root, ExitStatus.SUB_RATE_RUNAWAY, f"sub-aircraft {i + 1}: |w| = {ws:.1f} rad/s > {self.max_sub:g}"
                )
        return EventStatus.Succeeded()


def _require_finite(t: np.ndarray, x: np.ndarray, what: str) -> None:
    bad = ~np.isfinite(x)
    if bad.any():
        k = int(np.argmax(bad))
        raise AvaInputError(
            f"{what} has {int(bad.sum())} non-finite samples, the first at t = {float(t[k]):.4g} s: "
            "metrics of such a log would be meaningless; a run that diverges stops with an ExitStatus "
            "before its state turns NaN, so check where this log came from"
        )


def settling_time(t: np.ndarray, err: np.ndarray, bound: float) -> float:
    """First time after which ``err`` stays below ``bound`` to the end (inf if never).

    Raises :class:`AvaInputError` if ``err`` has a non-finite sample: nothing is known after it.
    """
    _require_finite(t, err, "the error passed to settling_time")
    above = np.nonzero(err >= bound)[0]
    if above.size == 0:
        return float(t[0])
    k = above[-1] + 1
    return float(t[k]) if k < len(t) else math.inf


def summarize(log: dict[str, np.ndarray], assembly: Any = None, failures: Any = ()) -> dict[str, Any]:
    """RMS / max errors over the run and its last 20 %, final errors, limit counts.

    The limit counts (``cone_violation_samples``, ``thrust_saturation_samples``: samples × sub-aircraft
    with the tilt past the joint cone, or the thrust command outside [T_min, T_max]) leave out a
    sub-aircraft from its failure time on (``failures``: the scenario's :class:`Failure` list): a dead
    vehicle's zero command or limp tilt is not a limit the allocator broke.
    """
    e_p, e_R = tracking_errors(log)
    _require_finite(log["t"], e_p, "the position error (log keys p0, p0_ref)")
    _require_finite(log["t"], e_R, "the attitude error (log keys R0, R0_ref)")
    K = len(log["t"])
    k0 = int(math.floor(0.8 * K))

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(x * x)))

    out: dict[str, Any] = {
        "samples": K,
        "pos_rms_m": rms(e_p),
        "pos_max_m": float(e_p.max()),
        "att_rms_deg": rms(e_R),
        "att_max_deg": float(e_R.max()),
        "pos_rms_last20_m": rms(e_p[k0:]),
        "pos_max_last20_m": float(e_p[k0:].max()),
        "att_rms_last20_deg": rms(e_R[k0:]),
        "att_max_last20_deg": float(e_R[k0:].max()),
        "pos_final_m": float(e_p[-1]),
        "att_final_deg": float(e_R[-1]),
        "max_tilt_deg": float(np.degrees(log["tilt"].max())),
        "thrust_max_N": float(log["thrust"].max()),
        "thrust_min_N": float(log["thrust"].min()),
    }
    if assembly is not None:
        ids = [s.node_id for s in assembly.subs]
        alive = np.ones_like(log["tilt"], dtype=bool)
        for f in failures:
            alive[log["t"] >= f.time, ids.index(f.node_id)] = False
        cone = np.array([s.cone_half_angle for s in assembly.subs])
        tilt = log["tilt"]
        out["max_tilt_deg"] = float(np.degrees(np.max(np.where(alive, tilt, 0.0))))
        out["cone_violation_samples"] = int(np.sum((tilt > cone[None, :]) & alive))
        tcmd = log["thrust_command"]
        out["thrust_saturation_samples"] = int(
            np.sum(
                ((tcmd > assembly.thrust_max[None, :] + 1e-9) | (tcmd < assembly.thrust_min[None, :] - 1e-9)) & alive
            )
        )
    return out


def run_simulation(
    assembly: Any,
    scenario: Any,
    controller: str = "tlc",
    plant: str = "sim",
    *,
    duration: float | None = None,
    meshcat: Any = None,
    realtime_rate: float = 0.0,
    integrator: dict | None = None,
    progress: Callable[[float, float], None] | None = None,
    chunk: float = 0.5,
    plant_options: dict | None = None,
    allocator: str = "pinv",
) -> SimResult:
    """Build and run the closed loop; never raises for a diverging run (see ``status``)."""
    from diagrams import build_diagram

    if duration is not None:
        scenario = scenario.with_duration(duration)
    ava = build_diagram(
        assembly, scenario, controller, plant, meshcat, plant_options=plant_options, allocator=allocator
    )
    try:
        return _run(ava, scenario, integrator, realtime_rate, progress, chunk)
    finally:
        ava.close()


def _run(
    ava: Any, scenario: Any, integrator: dict | None, realtime_rate: float, progress: Any, chunk: float
) -> SimResult:
    sim = Simulator(ava.diagram)
    configure_integrator(sim, integrator)
    sim.set_target_realtime_rate(realtime_rate)
    monitor = _Monitor(ava)
    sim.set_monitor(monitor)
    T = scenario.duration
    wall0 = time.perf_counter()
    sim.Initialize()
    t = 0.0
    while t < T - 1e-12:
        t_next = min(T, t + chunk)
        status = sim.AdvanceTo(t_next)
        t = sim.get_context().get_time()
        if progress is not None:
            progress(t, T)
        if monitor.status is not ExitStatus.COMPLETE or status.reason() != status.reason().kReachedBoundaryTime:
            break
    wall = time.perf_counter() - wall0
    log = ava.recorder.log() if ava.recorder is not None else {}
    summary = summarize(log, ava.plant_assembly, scenario.failures) if log else {}
    summary.update({"wall_time_s": wall, "sim_time_s": t, "realtime_factor": t / wall if wall > 0 else math.inf})
    summary["status"] = monitor.status.name
    msg = monitor.message or f"completed {t:.2f} s"
    result = SimResult(log, summary, monitor.status, msg, wall, t)
    result.ava = ava  # type: ignore[attr-defined]
    return result


def raise_if_diverged(result: SimResult) -> SimResult:
    """Raise :class:`SimulationDiverged` if the run stopped early."""
    if not result.ok:
        raise SimulationDiverged(result.status, result.message, result.sim_time)
    return result


def save_log(path: str | Path, result: SimResult, extra: dict[str, Any] | None = None) -> Path:
    """Write the log ``.npz`` (array names in the README's "Log format")."""
    ava = result.ava  # type: ignore[attr-defined]
    path = Path(path)
    if path.suffix != ".npz":
        raise AvaInputError(f"log file '{path}' must end in .npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    from .scenarios import scenario_summary

    meta = {
        "controller": ava.controller_name,
        "plant": ava.plant_name,
        "scenario": scenario_summary(ava.scenario),
        "status": result.status.name,
        "message": result.message,
        "summary": result.summary,
        **(extra or {}),
    }
    np.savez_compressed(
        path,
        **result.log,
        params=np.array(json.dumps(ava.plant_assembly.params_dict())),
        controller_params=np.array(json.dumps(ava.controller_assembly.params_dict())),
        meta=np.array(json.dumps(meta)),
    )
    return path
