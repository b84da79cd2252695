"""The run metrics, in one place: tracking errors, settling time, the run summary, the comparison figures.

- :func:`tracking_errors`: |p0 − p0_ref| (m) and the angle of R0_refᵀ R0 (deg) per log sample;
- :func:`settling_time`: when an error enters a bound for good;
- :func:`summarize_run`: what ``ava sim`` prints (RMS / max over the run and its last 20 %, final errors,
  joint-cone and thrust-limit counts);
- :func:`comparison_metrics`: the figures ``ava compare`` and ``ava campaign`` tabulate (steady part from
  :func:`steady_start`).

Log keys are the recorder's (README, "The log"). A log with a non-finite error sample is refused with a clear
error: metrics of a diverged state would be meaningless, and a run that diverges stops with an ExitStatus first.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from .errors import AvaInputError
from .params import Assembly
from .rotations import rotation_angle
from .scenarios import Failure


def log_array(log: dict, key: str, shape_tail: tuple[int | None, ...], K: int | None = None) -> np.ndarray:
    """``log[key]`` as floats, checked to be [K, *shape_tail] (``None``: any size); a clear error otherwise."""
    if key not in log:
        raise AvaInputError(f"log: key '{key}' is missing; the log needs t, p0, p0_ref, R0, R0_ref (recorder layout)")
    a = np.asarray(log[key], dtype=float)
    ok = a.ndim == 1 + len(shape_tail) and all(s is None or a.shape[1 + j] == s for j, s in enumerate(shape_tail))
    if not ok or (K is not None and a.shape[0] != K):
        want = ", ".join(["K" if K is None else str(K)] + ["n" if s is None else str(s) for s in shape_tail])
        raise AvaInputError(f"log: '{key}' has shape {a.shape}; expected [{want}]")
    return a


def tracking_errors(log: dict) -> tuple[np.ndarray, np.ndarray]:
    """Position error norm |p0 - p0_ref| (m) and attitude error angle of R0_ref^T R0 (deg), each [K].

    Reads the log keys ``p0`` [K,3], ``p0_ref`` [K,3], ``R0`` [K,3,3] and ``R0_ref`` [K,3,3].
    The angle is 0..180 deg; a non-finite sample gives NaN.
    """
    p0 = log_array(log, "p0", (3,))
    K = p0.shape[0]
    p0_ref = log_array(log, "p0_ref", (3,), K)
    R0 = log_array(log, "R0", (3, 3), K)
    R0_ref = log_array(log, "R0_ref", (3, 3), K)
    pos_err = np.linalg.norm(p0 - p0_ref, axis=1)
    att_err = np.array([rotation_angle(R0_ref[k].T @ R0[k]) for k in range(K)])
    att_err[~(np.isfinite(R0).all(axis=(1, 2)) & np.isfinite(R0_ref).all(axis=(1, 2)))] = np.nan
    return pos_err, np.degrees(att_err)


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


CONE_OVERRUN_LIMIT_DEG = 1.0  # deg: a run whose quadrotors pass their cone by more is not physical


def summarize_run(
    log: dict[str, np.ndarray], assembly: Assembly | None = None, failures: Iterable[Failure] = ()
) -> dict[str, Any]:
    """RMS / max errors over the run and its last 20 %, final errors, limit counts.

    The limit counts (``cone_violation_samples``, ``thrust_saturation_samples``: samples × sub-aircraft
    with the tilt past the joint cone, i.e. pressing its stop, or the thrust command outside
    [T_min, T_max]) and ``cone_overrun_max_deg`` (how far past its cone a quadrotor went; ``physical``
    is False past :data:`CONE_OVERRUN_LIMIT_DEG`) leave out a
    sub-aircraft from its failure time on (``failures``: the scenario's :class:`Failure` list): a dead
    vehicle's zero command or limp tilt is not a limit the allocator broke. With the stops' couple
    logged (``stop_torque``): ``stop_contact_s`` (s with any quadrotor on its stop) and
    ``stop_torque_peak_Nm`` (the largest couple on one quadrotor). With the motors logged
    (``allocation_saturated``, ``motor_thrust``): ``motor_clip_s`` (s during which some live sub-aircraft's PX4
    allocation clipped its motors, the torque setpoint not met), ``motor_thrust_max_N`` (the largest motor thrust).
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
    if "stop_torque" in log:  # the joint stops' couple on each quadrotor, [K, n, 3] N·m
        mag = np.linalg.norm(log["stop_torque"], axis=2)
        dt = float(np.median(np.diff(log["t"]))) if K > 1 else 0.0
        out["stop_contact_s"] = float(np.count_nonzero(mag.max(axis=1) > 0.0) * dt)
        out["stop_torque_peak_Nm"] = float(mag.max(initial=0.0))
    dt = float(np.median(np.diff(log["t"]))) if K > 1 else 0.0
    alive = np.ones_like(log["tilt"], dtype=bool)
    if assembly is not None:
        ids = [s.node_id for s in assembly.subs]
        for f in failures:
            alive[log["t"] >= f.time, ids.index(f.node_id)] = False
    if "allocation_saturated" in log:
        clipped = (np.asarray(log["allocation_saturated"]) > 0.5) & alive
        out["motor_clip_s"] = float(np.count_nonzero(clipped.any(axis=1)) * dt)
    if "motor_thrust" in log:
        out["motor_thrust_max_N"] = float(np.max(log["motor_thrust"], initial=0.0))
    if assembly is not None:
        alive = np.ones_like(log["tilt"], dtype=bool)
        for f in failures:
            alive[log["t"] >= f.time, ids.index(f.node_id)] = False
        cone = np.array([s.cone_half_angle for s in assembly.subs])
        tilt = log["tilt"]
        out["max_tilt_deg"] = float(np.degrees(np.max(np.where(alive, tilt, 0.0))))
        out["cone_violation_samples"] = int(np.sum((tilt > cone[None, :]) & alive))
        # the stops are springs: pressed, a quadrotor sits a little past its cone; past 1 deg the run
        # rests on a state the hardware's stop would not allow
        overrun = np.degrees(np.max(np.where(alive, tilt - cone[None, :], 0.0), initial=0.0))
        out["cone_overrun_max_deg"] = max(0.0, float(overrun))
        out["physical"] = bool(out["cone_overrun_max_deg"] <= CONE_OVERRUN_LIMIT_DEG)
        tcmd = log["thrust_command"]
        out["thrust_saturation_samples"] = int(
            np.sum(
                ((tcmd > assembly.thrust_max[None, :] + 1e-9) | (tcmd < assembly.thrust_min[None, :] - 1e-9)) & alive
            )
        )
    return out


def steady_start(duration: float) -> float:
    """Where the 'steady' part of a run starts: 10 s, or half the run if shorter (s)."""
    return min(10.0, 0.5 * duration)


def comparison_metrics(
    log: dict[str, np.ndarray],
    summary: dict[str, Any],
    sim_time: float,
    step_times: Sequence[float],
    fallbacks: int,
) -> dict[str, Any]:
    """The comparison's figures for one run (``ava compare``, ``ava campaign``).

    From its log and run summary (:func:`summarize_run`), the simulated time (s), the controller's
    per-step compute times (s) and its count of QP fallbacks.
    """
    t = log["t"]
    e_p, e_R = tracking_errors(log)
    steady = t >= steady_start(sim_time)
    T = log["thrust"]
    times = np.asarray(list(step_times) or [np.nan])

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(x * x))) if len(x) else math.nan

    return {
        "pos_rms_m": rms(e_p),
        "pos_max_m": float(e_p.max()),
        "pos_rms_steady_m": rms(e_p[steady]),
        "att_rms_deg": rms(e_R),
        "att_max_deg": float(e_R.max()),
        "att_rms_steady_deg": rms(e_R[steady]),
        "thrust_mean_N": float(T.sum(axis=1).mean()),
        "thrust_dev_rms_N": rms((T - T.mean(axis=0)).ravel()),
        "cone_violations": int(summary.get("cone_violation_samples", 0)),
        "thrust_saturations": int(summary.get("thrust_saturation_samples", 0)),
        "compute_median_ms": float(np.median(times) * 1e3),
        "compute_p99_ms": float(np.percentile(times, 99) * 1e3),
        "fallbacks": int(fallbacks),
    }
