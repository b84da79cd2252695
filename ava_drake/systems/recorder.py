"""Flight recorder: samples the closed loop into the log's arrays, through Drake's own log sink."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import Multiplexer, VectorLogSink

from ..rotations import quat_to_rotmat_batch
from ..state import PAYLOAD_STATE_SIZE, REFERENCE_SIZE, SUB_STATE_SIZE


class FlightRecorder(Diagram):
    """Samples the loop every ``period`` (default: the sub-aircraft rate loop) into a Drake ``VectorLogSink``.

    A small diagram: a ``Multiplexer`` of its inputs feeding a ``VectorLogSink`` that publishes
    periodically. The samples live in the sink's log, which Drake keeps per Context, so one built
    diagram can run several times, or under several Contexts, each with its own log
    (:meth:`log` takes the root context).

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
        - stop_torque
        - motor_thrust
        - allocation_saturated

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
      - ``stop_torque`` (3n): the joint stops' couple on each quadrotor, N·m, world frame (a function
        of the state: logged as sampled at t_k; zeros from a plant without stops).
      - ``motor_thrust`` (4n): each motor's thrust, N (held: the one applied over [t_k, t_k+1)).
      - ``allocation_saturated`` (n): 1 while that PX4's allocation clipped its motors (torque setpoint not met;
        held: the allocation whose commands the motors follow over [t_k+1, t_k+2), as PX4 computed it at t_k).
    """

    def __init__(self, n: int, period: float):
        super().__init__()
        self.n = n
        self.period = period
        self._sizes = {
            "payload_state": PAYLOAD_STATE_SIZE,
            "sub_states": SUB_STATE_SIZE * n,
            "thrust": n,
            "torque": 3 * n,
            "reference": REFERENCE_SIZE,
            "wrench_command": 6,
            "thrust_command": n,
            "stop_torque": 3 * n,
            "motor_thrust": 4 * n,
            "allocation_saturated": n,
        }
        b = DiagramBuilder()
        mux = b.AddNamedSystem("samples_mux", Multiplexer(list(self._sizes.values())))
        for i, name in enumerate(self._sizes):
            b.ExportInput(mux.get_input_port(i), name)
        self._sink = b.AddNamedSystem("log_sink", VectorLogSink(sum(self._sizes.values()), period))
        b.Connect(mux.get_output_port(0), self._sink.get_input_port())
        b.BuildInto(self)
        offsets = np.cumsum([0, *self._sizes.values()])
        self._slices = {k: slice(int(offsets[j]), int(offsets[j + 1])) for j, k in enumerate(self._sizes)}

    def _samples(self, root_context: Context) -> tuple[np.ndarray, np.ndarray]:
        log = self._sink.FindLog(root_context)  # the sink finds its own context in the root
        t = np.asarray(log.sample_times()).copy()
        data = np.asarray(log.data()).T.copy()  # [samples, size]
        keep = np.concatenate([[True], np.diff(t) > 0]) if t.size else np.zeros(0, bool)  # a repeated publish
        return t[keep], data[keep]

    def num_samples(self, root_context: Context) -> int:
        return max(0, len(self._samples(root_context)[0]) - 1)

    def log(self, root_context: Context) -> dict[str, np.ndarray]:
        """The log arrays of the run in ``root_context`` (names and shapes as in the README's "The log")."""
        times, data = self._samples(root_context)
        K, n = max(0, len(times) - 1), self.n
        if K == 0:
            raise RuntimeError("the recorder holds fewer than 2 samples; simulate for at least one period")
        rows = {k: data[:, sl] for k, sl in self._slices.items()}
        t = times[:K]
        x = rows["payload_state"][:K]
        subs = rows["sub_states"][:K].reshape(K, n, SUB_STATE_SIZE)
        ref = rows["reference"][:K]
        # held (discrete) values: the one read at t_k+1 is the one applied over [t_k, t_k+1)
        held = {
            k: rows[k][1 : K + 1]
            for k in ("thrust", "torque", "wrench_command", "motor_thrust", "allocation_saturated")
        }
        # the allocator is direct feedthrough: what the PX4 loop sampled at t_k is what we read at t_k
        held["thrust_command"] = rows["thrust_command"][:K]
        stop_torque = rows["stop_torque"][:K].reshape(K, n, 3)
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
            "stop_torque": stop_torque,
            "motor_thrust": held["motor_thrust"].reshape(K, n, 4),
            "allocation_saturated": held["allocation_saturated"],
        }
