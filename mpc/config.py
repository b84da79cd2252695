"""MPC settings, read from ``mpc/mpc.yaml`` (or a file / mapping given by the user)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ava_drake.config_io import Reader, read_yaml
from ava_drake.errors import AvaInputError

DEFAULT = Path(__file__).with_name("mpc.yaml")
QP_SOLVERS = ("daqp", "osqp")


class MpcConfigError(AvaInputError):
    """Invalid MPC settings."""


@dataclass(frozen=True)
class MpcConfig:
    period: float  # s
    dt: float  # s
    horizon: int
    constraint_stages: int
    r_acc: float
    q_pos: float
    q_vel: float
    q_att: float
    q_rate: float
    osqp_max_iter: int  # the QP solver's iteration limit (OSQP's max_iter; DAQP's iter_limit over a step's rounds)
    osqp_eps: float
    # offset-free MPC (``mpc-of``) only
    disturbance_bandwidth: float = 1.0  # rad/s, of the force and torque estimate (first order, per axis)
    disturbance_force_max: float = 0.5  # × m_t g, per axis: the estimate's force is clipped to this
    disturbance_torque_max: float = 0.5  # × m_t g × the farthest joint's arm (N·m), per axis
    qp_solver: str = "osqp"  # "daqp": condensed QP, dual active set (mpc/dense_qp.py); "osqp": sparse QP (mpc/qp.py)
    daqp_screen_margin: float = 3.0  # N: thrust rows with less slack at the nominal are handed to DAQP


def load_mpc_config(spec: str | Path | dict[str, Any] | None = None) -> MpcConfig:
    source = str(spec) if spec is not None and not isinstance(spec, dict) else str(DEFAULT)
    data = spec if isinstance(spec, dict) else read_yaml(Path(spec) if spec else DEFAULT, "MPC config", MpcConfigError)
    r = Reader(data, "", source, MpcConfigError)
    horizon = r.number("horizon", positive=True)
    if horizon != int(horizon) or horizon < 2:
        raise r.err("horizon", horizon, "must be a whole number of steps >= 2")
    max_iter = r.number("osqp_max_iter", positive=True)
    nc = r.number("constraint_stages", horizon, positive=True)
    if nc != int(nc) or nc > horizon:
        raise r.err("constraint_stages", nc, f"must be a whole number of stages from 1 to the horizon ({int(horizon)})")
    cfg = MpcConfig(
        period=r.period("period"),
        dt=r.period("dt"),
        horizon=int(horizon),
        constraint_stages=int(nc),
        r_acc=r.number("r_acc", positive=True),
        q_pos=r.number("q_pos", nonneg=True),
        q_vel=r.number("q_vel", nonneg=True),
        q_att=r.number("q_att", nonneg=True),
        q_rate=r.number("q_rate", nonneg=True),
        osqp_max_iter=int(max_iter),
        osqp_eps=r.number("osqp_eps", positive=True),
        disturbance_bandwidth=r.number("disturbance_bandwidth", 1.0, positive=True, unit="rad/s"),
        disturbance_force_max=r.number("disturbance_force_max", 0.5, positive=True, unit="x m_t g"),
        disturbance_torque_max=r.number("disturbance_torque_max", 0.5, positive=True, unit="x m_t g x arm"),
        qp_solver=str(r.raw("qp_solver", "osqp")),
        daqp_screen_margin=r.number("daqp_screen_margin", 3.0, nonneg=True, unit="N"),
    )
    r.finish()
    if cfg.qp_solver not in QP_SOLVERS:
        raise r.err("qp_solver", cfg.qp_solver, f"must be one of {', '.join(QP_SOLVERS)}")
    if cfg.dt < cfg.period:
        raise r.err("dt", cfg.dt, f"the prediction step must be at least the update period {cfg.period} s")
    return cfg
