"""Bounded, smooth, seeded disturbances d_0 and d_i (wind, gusts, unmodelled effects)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import LeafSystem


@dataclass(frozen=True)
class DisturbanceSpec:
    """Bounds of the disturbances (the paper's b_0, b_i), and the seed that shapes them."""

    force_bound: float = 0.0  # N, |f_W| <= this (world)
    torque_bound: float = 0.0  # N·m, |tau_P| <= this (F1)
    sub_bound: float = 0.0  # rad/s², |d_i| <= this (body)
    bias_fraction: float = 0.5  # share of each bound given to a constant bias (steady wind)
    frequencies_hz: tuple[float, ...] = (0.11, 0.37, 1.3)  # Hz, the gust components
    seed: int = 0

    @property
    def active(self) -> bool:
        return self.force_bound > 0 or self.torque_bound > 0 or self.sub_bound > 0


class _BoundedSignal:
    """bias + Σ a_k u_k sin(ω_k t + φ_k) with |bias| + Σ a_k = bound: |signal| <= bound always."""

    def __init__(self, rng: np.random.Generator, bound: float, spec: DisturbanceSpec, dim: int = 3):
        K = len(spec.frequencies_hz)
        d = rng.normal(size=(K + 1, dim))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        self.bias = bound * spec.bias_fraction * d[0]
        self.dirs = (bound * (1 - spec.bias_fraction) / max(K, 1)) * d[1:]
        self.omega = 2 * np.pi * np.asarray(spec.frequencies_hz)
        self.phase = rng.uniform(0, 2 * np.pi, size=K)

    def __call__(self, t: float) -> np.ndarray:
        return self.bias + np.sin(self.omega * t + self.phase) @ self.dirs


class DisturbanceSource(LeafSystem):
    """Disturbance inputs of eqs. (1) and (3), bounded by construction (Theorem 1's b_0, b_i).

    .. pydrake_system::

        name: DisturbanceSource
        output_ports:
        - disturbance_wrench
        - sub_disturbance

    Each is a constant bias plus gusts at a few frequencies with random directions and
    phases drawn from ``seed``; the bias takes ``bias_fraction`` of the bound and the gusts
    share the rest, so the triangle inequality bounds every value. Smooth in time, so
    error-controlled and fixed-step integrators both treat it well.

    Input ports: none.

    Output ports:
      - ``disturbance_wrench`` (6): d_0 = (f_W in N, world; tau_P in N·m, F1),
        |f| <= force_bound, |tau| <= torque_bound.
      - ``sub_disturbance`` (3n): d_i of each sub-aircraft, rad/s², body frame, |d_i| <= sub_bound.
    """

    def __init__(self, spec: DisturbanceSpec, n: int):
        super().__init__()
        self.spec = spec
        rng = np.random.default_rng(spec.seed)
        self._f = _BoundedSignal(rng, spec.force_bound, spec)
        self._tau = _BoundedSignal(rng, spec.torque_bound, spec)
        self._subs = [_BoundedSignal(rng, spec.sub_bound, spec) for _ in range(n)]
        # all 2 + n signals at once (the outputs are evaluated at every integration stage):
        # value_j(t) = bias_j + Σ_k sin(ω_k t + φ_jk) dirs_jk
        sig = [self._f, self._tau, *self._subs]
        self._bias = np.array([s.bias for s in sig])  # [2 + n, 3]
        self._phase = np.array([s.phase for s in sig])  # [2 + n, K]
        self._dirs = np.array([s.dirs for s in sig])  # [2 + n, K, 3]
        self._omega = self._f.omega
        self._memo: tuple[float, np.ndarray] | None = None
        self.DeclareVectorOutputPort(
            "disturbance_wrench", 6, self._calc_wrench, prerequisites_of_calc={self.time_ticket()}
        )
        self.DeclareVectorOutputPort(
            "sub_disturbance", 3 * n, self._calc_subs, prerequisites_of_calc={self.time_ticket()}
        )

    def _all(self, t: float) -> np.ndarray:
        """[2 + n, 3]: force, torque, then each sub-aircraft's d_i at time t (memo of the last t)."""
        if self._memo is None or self._memo[0] != t:
            S = np.sin(self._omega[None, :] * t + self._phase)  # [2 + n, K]
            self._memo = (t, self._bias + np.einsum("jk,jkd->jd", S, self._dirs))
        return self._memo[1]

    def wrench(self, t: float) -> np.ndarray:
        return self._all(t)[0:2].reshape(6)

    def sub(self, t: float) -> np.ndarray:
        return self._all(t)[2:].reshape(-1)

    def _calc_wrench(self, context, output):
        output.SetFromVector(self.wrench(context.get_time()))

    def _calc_subs(self, context, output):
        output.SetFromVector(self.sub(context.get_time()))
