"""Payload state measurement with seeded, zero-order-held noise."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..rotations import quat_multiply, quat_normalize
from ..state import PAYLOAD_STATE_SIZE, P, Q, V, W
from .seeded import SeededSystem


@dataclass(frozen=True)
class NoiseSpec:
    """Standard deviations of the measurement noise (white, held for one ``period``)."""

    position: float = 0.0  # m
    velocity: float = 0.0  # m/s
    attitude: float = 0.0  # rad, per axis of a small rotation
    angular_velocity: float = 0.0  # rad/s
    period: float = 1.0 / 128.0  # s, how long one noise sample is held
    seed: int = 0

    @property
    def active(self) -> bool:
        return max(self.position, self.velocity, self.attitude, self.angular_velocity) > 0


class PayloadStateSensor(SeededSystem):
    """What the central FMU reports: the true payload state plus noise.

    .. pydrake_system::

        name: PayloadStateSensor
        input_ports:
        - payload_state
        output_ports:
        - payload_state_measured

    The noise of sample k = floor(t / period) is a pure function of (seed, k), so runs
    are reproducible and the system needs no state. The seed is a numeric parameter of the
    Context (:meth:`set_seed`), the spec's by default. Attitude noise is a small rotation
    applied in the payload frame: q_meas = q ⊗ exp(δθ/2).

    Input ports:
      - ``payload_state`` (13): true state (``ava_drake.state``), required.

    Output ports:
      - ``payload_state_measured`` (13): the measurement, same layout.
    """

    def __init__(self, spec: NoiseSpec):
        super().__init__()
        self.spec = spec
        self._sigma = np.concatenate(
            [
                np.full(3, spec.position),
                np.full(3, spec.velocity),
                np.full(3, spec.attitude),
                np.full(3, spec.angular_velocity),
            ]
        )
        # the last sample (seed, k, noise): held for a period, asked for many times
        self._memo: tuple[int, int, np.ndarray] | None = None
        # the seed is a numeric parameter of the Context: one built diagram flies any seed
        self._declare_seed(spec.seed, "noise")
        self._in = self.DeclareVectorInputPort("payload_state", PAYLOAD_STATE_SIZE)
        self.DeclareVectorOutputPort("payload_state_measured", PAYLOAD_STATE_SIZE, self._calc)

    def noise(self, k: int, seed: int | None = None) -> np.ndarray:
        """The 12 noise values of sample k (position, velocity, attitude, rate) for ``seed`` (the spec's by default)."""
        seed = self.spec.seed if seed is None else seed
        return np.random.default_rng([seed, k]).normal(size=12) * self._sigma

    def _held_noise(self, k: int, seed: int) -> np.ndarray:
        if self._memo is None or self._memo[0] != seed or self._memo[1] != k:
            self._memo = (seed, k, self.noise(k, seed))
        return self._memo[2]

    def _calc(self, context, output):
        x = self._in.Eval(context)
        k = int(math.floor(context.get_time() / self.spec.period + 1e-9))
        e = self._held_noise(k, self.seed(context))
        x[P] += e[0:3]
        x[V] += e[3:6]
        dth = e[6:9]
        ang = float(np.linalg.norm(dth))
        if ang > 0:
            dq = np.concatenate([[math.cos(ang / 2)], math.sin(ang / 2) * dth / ang])
            x[Q] = quat_normalize(quat_multiply(x[Q], dq))
        x[W] += e[9:12]
        output.SetFromVector(x)
