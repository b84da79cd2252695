"""Bounded, smooth, seeded disturbances d_0 and d_i (wind, gusts, unmodelled effects)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .seeded import SeededSystem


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


class DisturbanceSource(SeededSystem):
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

    The seed is a numeric parameter of the Context (:meth:`set_seed`), the spec's by default: one
    built diagram flies any seed, and a seed's draws are a pure function of it.

    Input ports: none.

    Output ports:
      - ``disturbance_wrench`` (6): d_0 = (f_W in N, world; tau_P in N·m, F1),
        |f| <= force_bound, |tau| <= torque_bound.
      - ``sub_disturbance`` (3n): d_i of each sub-aircraft, rad/s², body frame, |d_i| <= sub_bound.
    """

    def __init__(self, spec: DisturbanceSpec, n: int):
        super().__init__()
        self.spec = spec
        self._n = n
        self._draws: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # seed -> (bias, phase, dirs)
        self._f, self._tau, *self._subs = self._signals(spec.seed)
        self._omega = self._f.omega
        self._memo: tuple[int, float, np.ndarray] | None = None
        # the seed is a numeric parameter of the Context: one built diagram flies any seed
        self._declare_seed(spec.seed, "disturbance")
        deps = {self.time_ticket(), self.all_parameters_ticket()}
        self.DeclareVectorOutputPort("disturbance_wrench", 6, self._calc_wrench, prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("sub_disturbance", 3 * n, self._calc_subs, prerequisites_of_calc=deps)

    def _signals(self, seed: int) -> list[_BoundedSignal]:
        """The 2 + n signals of ``seed``: force, torque, then each sub-aircraft's (drawn in that order)."""
        rng = np.random.default_rng(seed)
        spec = self.spec
        return [
            _BoundedSignal(rng, spec.force_bound, spec),
            _BoundedSignal(rng, spec.torque_bound, spec),
            *[_BoundedSignal(rng, spec.sub_bound, spec) for _ in range(self._n)],
        ]

    def _draw(self, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(bias [2 + n, 3], phase [2 + n, K], dirs [2 + n, K, 3]) of ``seed``, drawn once per seed."""
        if seed not in self._draws:
            sig = self._signals(seed)
            self._draws[seed] = (
                np.array([g.bias for g in sig]),
                np.array([g.phase for g in sig]),
                np.array([g.dirs for g in sig]),
            )
        return self._draws[seed]

    def _all(self, t: float, seed: int | None = None) -> np.ndarray:
        """[2 + n, 3]: force, torque, then each sub-aircraft's d_i at time t (memo of the last t)."""
        seed = self.spec.seed if seed is None else seed
        if self._memo is None or self._memo[0] != seed or self._memo[1] != t:
            bias, phase, dirs = self._draw(seed)
            # value_j(t) = bias_j + Σ_k sin(ω_k t + φ_jk) dirs_jk, all 2 + n signals at once
            S = np.sin(self._omega[None, :] * t + phase)  # [2 + n, K]
            self._memo = (seed, t, bias + np.einsum("jk,jkd->jd", S, dirs))
        return self._memo[2]

    def wrench(self, t: float, seed: int | None = None) -> np.ndarray:
        """d_0 at time t (s) for ``seed`` (the spec's by default): (f_W in N, tau_P in N·m)."""
        return self._all(t, seed)[0:2].reshape(6)

    def sub(self, t: float, seed: int | None = None) -> np.ndarray:
        """Every d_i at time t (s) for ``seed`` (the spec's by default), rad/s² (3n)."""
        return self._all(t, seed)[2:].reshape(-1)

    def _calc_wrench(self, context, output):
        output.SetFromVector(self.wrench(context.get_time(), self.seed(context)))

    def _calc_subs(self, context, output):
        output.SetFromVector(self.sub(context.get_time(), self.seed(context)))
