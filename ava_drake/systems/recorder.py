"""Flight recorder: samples the closed loop into the log's arrays."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from ..rotations import quat_to_rotmat_batch
from ..state import PAYLOAD_STATE_SIZE, REFERENCE_SIZE, SUB_STATE_SIZE


class FlightRecorder(LeafSystem):
    """Samples the loop every ``period`` (default: the sub-aircraft rate loop) by a periodic publish.

    .. pydrake_system::

        name: FlightRecorder
        input_ports:
        - payload_state
        - sub_states
        - thrust
        - torque
        - reference
        - wrench_command
        - thrust_command

    Drake publishes at t_k *before* the discrete updates due at t_k, so a held value read
    at t_k+1 is exactly the one applied over [t_k, t_k+1). :meth:`log` pairs each state
    sample at t_k with the held values read at t_k+1: ``thrust[k]`` and ``torque[k]`` are
    what the plant received over [t_k, t_k+1) (tested against the PX4 law itself).

    Input ports (all required):
      - ``payload_state`` (13): true payload state.
      - ``sub_states`` (7n): true sub-aircraft states.
      - ``thrust`` (n): applied thrust, N.
      - ``torque`` (3n): applied body torques, N·m.
      - ``reference`` (19): the reference.
      - ``wrench_command`` (6): the payload controller's u_0d, F1 (N, N·m).
      - ``thrust_command`` (n): the allocator's T_i before the PX4 clamp, N (feedthrough:
        logged as sampled at t_k, so ``thrust[k] == clip(thrust_command[k])``).
    """

    def __init__(self, n: int, period: float):
        super().__init__()
        self.n = n
        self.period = period
        self._ports = {
            "payload_state": self.DeclareVectorInputPort("payload_state", PAYLOAD_STATE_SIZE),
            "sub_states": self.DeclareVectorInputPort("sub_states", SUB_STATE_SIZE * n),
            "thrust": self.DeclareVectorInputPort("thrust", n),
            "torque": self.DeclareVectorInputPort("torque", 3 * n),
            "reference": self.DeclareVectorInputPort("reference", REFERENCE_SIZE),
            "wrench_command": self.DeclareVectorInputPort("wrench_command", 6),
            "thrust_command": self.DeclareVectorInputPort("thrust_command", n),
        }
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)
        self.reset()

    def reset(self) -> None:
        self._t: list[float] = []
        self._rows: dict[str, list[np.ndarray]] = {k: [] for k in self._ports}
        self._pairs = [(self._rows[k], p) for k, p in self._ports.items()]

    def _publish(self, context):
        t = context.get_time()
        if self._t and t <= self._t[-1]:
            return  # a repeated publish at the same time (e.g. after Initialize)
        self._t.append(t)
        for rows, p in self._pairs:  # Eval returns a fresh array (a copy of the port's value)
            rows.append(p.Eval(context))

    @property
    def num_samples(self) -> int:
        return max(0, len(self._t) - 1)

    def log(self) -> dict[str, np.ndarray]:
        """The log arrays (names and shapes as in the README's "Log format")."""
        K, n = self.num_samples, self.n
        if K == 0:
            raise RuntimeError("the recorder holds fewer than 2 samples; simulate for at least one period")
        t = np.array(self._t[:K])
        x = np.array(self._rows["payload_state"][:K])
        subs = np.array(self._rows["sub_states"][:K]).reshape(K, n, SUB_STATE_SIZE)
        ref = np.array(self._rows["reference"][:K])
        # held (discrete) values: the one read at t_k+1 is the one applied over [t_k, t_k+1)
        held = {k: np.array(self._rows[k][1 : K + 1]) for k in ("thrust", "torque", "wrench_command")}
        # the allocator is direct feedthrough: what the PX4 loop sampled at t_k is what we read at t_k
        held["thrust_command"] = np.array(self._rows["thrust_command"][:K])
        R0 = quat_to_rotmat_batch(x[:, 3:7])
        R_sub = quat_to_rotmat_batch(subs[:, :, 0:4].reshape(K * n, 4)).reshape(K, n, 3, 3)
        R0_ref = quat_to_rotmat_batch(ref[:, 9:13])
        # tilt of each quadrotor's thrust axis from the platform normal (joint cone), rad
        cos_tilt = np.einsum("ki,kni->kn", R0[:, :, 2], R_sub[:, :, :, 2])
        return {
            "t": t,
            "p0": x[:, 0:3],
            "v0": x[:, 7:10],
            "R0": R0,
            "w0": x[:, 10:13],
            "q0": x[:, 3:7],
            "R_sub": R_sub,
            "w_sub": subs[:, :, 4:7],
            "thrust": held["thrust"],
            "torque": held["torque"].reshape(K, n, 3),
            "thrust_command": held["thrust_command"],
            "wrench_command": held["wrench_command"],
            "p0_ref": ref[:, 0:3],
            "v0_ref": ref[:, 3:6],
            "R0_ref": R0_ref,
            "w0_ref": ref[:, 13:16],
            "tilt": np.arccos(np.clip(cos_tilt, -1.0, 1.0)),
        }
