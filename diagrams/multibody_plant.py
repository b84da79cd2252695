"""``plant="multibody"``: the assembly as a Drake MultibodyPlant, driven by the reduced plant's sub-aircraft.

The reduced plant (``diagrams.plants.add_simulated_plant``) flies eqs. (1)-(5), which are exact only with each
ball joint at its quadrotor's COM and no joint friction (the paper's Remark 1). This plant side is the same
assembly as a continuous Drake ``MultibodyPlant`` (``time_step=0``), which carries what the reduction leaves
out (``../shared/DESIGN.md`` §8):

- a floating payload body (mass m_0, inertia M_0 about its COM, on a ``QuaternionFloatingJoint`` from the world);
- per sub-aircraft a body (mass m_i, inertia J_i about its COM) on a ``BallRpyJoint``: parent frame F_i on the
  payload at h_i (F2, from the payload COM, turned by the quadrotor's heading), child frame M_i on the quadrotor
  at its ``joint_offset`` (body FLU, from its COM), viscous ``joint_damping`` (N·m·s/rad) on the relative rate;
- gravity −g e3 (``assembly.gravity``).

The sub-aircraft are flown by exactly what drives the reduced plant (``add_sub_aircraft_actuation``: PX4's
attitude and rate loops and whatever actuators they have); :class:`AssemblyForces` applies their thrust
(along each body's current +z, at its COM) and body torque, the joint stops' couple
(:class:`~ava_drake.systems.joint_stops.JointStops`) and the scenario's disturbance as
``ExternallyAppliedSpatialForce``. :class:`AssemblyKinematics` turns the plant's state into the project's
``payload_state`` and ``sub_states`` (``ava_drake.state``). With zero offsets and no damping the two plant sides
describe the same physics and agree to integration accuracy (``tests/test_multibody_plant.py``).

``payload_state`` is the motion of the point fixed in the platform at the nominal AVA COM (``assembly.h_c``
in F2): for zero offsets exactly the AVA COM; with offsets the quadrotors' COMs move relative to the platform
and the true COM with them, and the port reports what a platform-mounted estimator would.

The run loop's envelope monitor (``diagrams.run``) reads the reduced plant's systems' continuous states
(``systems["payload"]``, ``systems["sub_dynamics"]``); this plant side gives it views of its own ``payload_state``
and ``sub_states`` under those names (:class:`PayloadStateView`, :class:`SubStateView`), so the envelope, floor
and sub-aircraft rate checks work unchanged. Options (``plant_options``, :data:`OPTIONS`) override the assembly's
``joint_offset`` and ``joint_damping`` for every sub-aircraft; anything else is an :class:`AvaInputError`.

Limits: the run starts at rest (Drake's MultibodyPlant keeps no default velocities, so a scenario's initial
velocity or angular velocity is refused); a ``BallRpyJoint`` is singular at a relative pitch of ±90°, which
the joint stops keep out of reach (cones up to 55°), but a run without stops that tips a quadrotor over its
joint is not modelled.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce, MultibodyPlant
from pydrake.multibody.tree import (
    BallRpyJoint,
    FixedOffsetFrame,
    QuaternionFloatingJoint,
    RigidBody,
    RotationalInertia,
    SpatialInertia,
)
from pydrake.systems.framework import Context, DiagramBuilder, LeafSystem, OutputPort

from ava_drake.errors import AvaInputError
from ava_drake.params import Assembly
from ava_drake.rotations import quat_multiply_f, quat_to_rotmat, quat_to_rotmat_f
from ava_drake.scenarios import Scenario
from ava_drake.state import PAYLOAD_STATE_SIZE, SUB_STATE_SIZE, V, W
from ava_drake.systems import DisturbanceSource, JointStops

from .plants import PlantPorts, actuated_plant_ports, add_sub_aircraft_actuation, initial_sub_states

# The options add_multibody_plant takes (plant_options of build_diagram / run_simulation), each overriding the
# assembly's field of the same name for every sub-aircraft.
OPTIONS = {
    "joint_offset": "m, (3,): the joint centre from each quadrotor's COM, body FLU (the assembly's joint_offset)",
    "joint_damping": "N·m·s/rad, >= 0: each ball joint's viscous damping (the assembly's joint_damping)",
}


def _rotational_inertia(I: np.ndarray) -> RotationalInertia:
    return RotationalInertia(I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2])


def _rpy_quat_f(r: float, p: float, y: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of ``Rz(y) Ry(p) Rx(r)`` (a BallRpyJoint's R_FM), by half angles: continuous in the angles.

    Not made canonical (w >= 0): a quaternion that follows the joint angles stays on one sheet, as the reduced
    plant's integrated quaternions do (2π added to one angle flips its sign).
    """
    cr, sr = math.cos(0.5 * r), math.sin(0.5 * r)
    cp, sp = math.cos(0.5 * p), math.sin(0.5 * p)
    cy, sy = math.cos(0.5 * y), math.sin(0.5 * y)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def _mv(R: Sequence[float], a: Sequence[float]) -> tuple[float, float, float]:
    """R a for a row-major 9-sequence R."""
    return (
        R[0] * a[0] + R[1] * a[1] + R[2] * a[2],
        R[3] * a[0] + R[4] * a[1] + R[5] * a[2],
        R[6] * a[0] + R[7] * a[1] + R[8] * a[2],
    )


def _mtv(R: Sequence[float], a: Sequence[float]) -> tuple[float, float, float]:
    """Rᵀ a for a row-major 9-sequence R."""
    return (
        R[0] * a[0] + R[3] * a[1] + R[6] * a[2],
        R[1] * a[0] + R[4] * a[1] + R[7] * a[2],
        R[2] * a[0] + R[5] * a[1] + R[8] * a[2],
    )


def _cross(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@dataclass
class MultibodyAssembly:
    """The MultibodyPlant of an assembly and what maps its state to the project's (and back).

    State layout: the plant's own [q; v]; the payload's ``QuaternionFloatingJoint`` holds q_WP (w, x, y, z),
    p_WPo_W (m), w_WP_W (rad/s, world) and v_WPo_W (m/s); joint i holds the angles (rad) of
    R_FM = Rz(y) Ry(p) Rx(r) and w_FM_F (rad/s, in F_i).
    """

    assembly: Assembly
    plant: MultibodyPlant
    payload: RigidBody
    bodies: list[RigidBody]
    floating_joint: QuaternionFloatingJoint
    joints: list[BallRpyJoint]
    q_PF: list[tuple[float, float, float, float]]  # each joint's parent frame F_i in F2, (w, x, y, z)
    R_PF: list[tuple[float, ...]] = field(default_factory=list)  # the same, row-major 9-tuples

    def __post_init__(self) -> None:
        self.R_PF = [quat_to_rotmat_f(q) for q in self.q_PF]

    @property
    def num_states(self) -> int:
        return self.plant.num_positions() + self.plant.num_velocities()

    def plant_state(self, payload_state: np.ndarray, sub_states: Sequence[np.ndarray]) -> np.ndarray:
        """The plant's [q; v] for a ``payload_state`` (13) and each quadrotor's ``sub_state`` (7).

        The payload's point at h_c is put at payload_state's position, moving with its velocity; each joint's
        angles and rate are those that give the quadrotor its q_WB and w_WB_B. The joint yaw is shifted by 2π
        where that makes :class:`AssemblyKinematics` report q_WB with the sign given (the same rotation).
        """
        plant, asm = self.plant, self.assembly
        x = np.asarray(payload_state, dtype=float)
        nq = plant.num_positions()
        out = np.zeros(self.num_states)
        q_WP = x[3:7] / np.linalg.norm(x[3:7])
        R_WP = quat_to_rotmat(q_WP)
        r_W = R_WP @ asm.h_c
        w_W = R_WP @ x[W]
        fq, fv = self.floating_joint.position_start(), nq + self.floating_joint.velocity_start()
        out[fq : fq + 4] = q_WP
        out[fq + 4 : fq + 7] = x[0:3] - r_W
        out[fv : fv + 3] = w_W
        out[fv + 3 : fv + 6] = x[V] - np.cross(w_W, r_W)
        for i, joint in enumerate(self.joints):
            s = np.asarray(sub_states[i], dtype=float)
            R_PF = np.array(self.R_PF[i]).reshape(3, 3)
            R_FM = R_PF.T @ R_WP.T @ quat_to_rotmat(s[0:4])
            rpy = RollPitchYaw(RotationMatrix(R_FM)).vector()
            q_WB = quat_multiply_f(quat_multiply_f(q_WP.tolist(), self.q_PF[i]), _rpy_quat_f(*rpy.tolist()))
            if float(np.dot(q_WB, s[0:4])) < 0.0:
                rpy[2] += 2.0 * math.pi
            qi, vi = joint.position_start(), nq + joint.velocity_start()
            out[qi : qi + 3] = rpy
            out[vi : vi + 3] = R_FM @ s[4:7] - R_PF.T @ x[W]  # w_FM_F = R_FM w_WB_B - w_WP_F
        return out

    def set_state(self, plant_context: Context, payload_state: np.ndarray, sub_states: Sequence[np.ndarray]) -> None:
        """Set the plant's positions and velocities in ``plant_context`` (see :meth:`plant_state`)."""
        self.plant.SetPositionsAndVelocities(plant_context, self.plant_state(payload_state, sub_states))

    def set_default_state(self, payload_state: np.ndarray, sub_states: Sequence[np.ndarray]) -> None:
        """Make the configuration the plant's default (new Contexts start there, at rest: velocities must be 0)."""
        x = self.plant_state(payload_state, sub_states)
        nq = self.plant.num_positions()
        if np.any(x[nq:] != 0.0):
            raise AvaInputError("a MultibodyPlant's default state is at rest: the velocities given are not zero")
        self.plant.SetDefaultPositions(x[:nq])


def add_assembly_multibody_plant(
    builder: DiagramBuilder, asm: Assembly, name: str = "multibody_plant"
) -> MultibodyAssembly:
    """Add the continuous MultibodyPlant of ``asm`` to ``builder`` (finalised; no forces connected).

    Bodies, joints and gravity as in this module's docstring. Each joint's parent frame F_i is turned by the
    quadrotor's heading about the platform normal, so a quadrotor level with the platform at its heading has
    joint angles 0 (and the joint's gimbal lock, at a relative pitch of ±90°, is as far as it can be from a
    thrust axis inside its cone: |pitch| <= the tilt from the platform normal).
    """
    plant = builder.AddNamedSystem(name, MultibodyPlant(time_step=0.0))
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, -asm.gravity])
    payload = plant.AddRigidBody(
        "payload",
        SpatialInertia.MakeFromCentralInertia(asm.payload_mass, np.zeros(3), _rotational_inertia(asm.payload_inertia)),
    )
    floating = plant.AddJoint(QuaternionFloatingJoint("payload_floating", plant.world_frame(), payload.body_frame()))
    bodies, joints, q_PF = [], [], []
    for sub in asm.subs:
        body = plant.AddRigidBody(
            sub.name, SpatialInertia.MakeFromCentralInertia(sub.mass, np.zeros(3), _rotational_inertia(sub.inertia))
        )
        q = (math.cos(0.5 * sub.heading), 0.0, 0.0, math.sin(0.5 * sub.heading))
        X_PF = RigidTransform(RotationMatrix.MakeZRotation(sub.heading), np.asarray(sub.h_P, dtype=float))
        F = plant.AddFrame(FixedOffsetFrame(f"{sub.name}_joint_on_payload", payload.body_frame(), X_PF))
        X_BM = RigidTransform(np.asarray(sub.joint_offset, dtype=float))
        M = plant.AddFrame(FixedOffsetFrame(f"{sub.name}_joint_on_body", body.body_frame(), X_BM))
        joints.append(plant.AddJoint(BallRpyJoint(f"{sub.name}_ball", F, M, damping=float(sub.joint_damping))))
        bodies.append(body)
        q_PF.append(q)
    plant.Finalize()
    return MultibodyAssembly(asm, plant, payload, bodies, floating, joints, q_PF)


class AssemblyKinematics(LeafSystem):
    """The MultibodyPlant's state in the project's conventions (``ava_drake.state``).

    .. pydrake_system::

        name: AssemblyKinematics
        input_ports:
        - multibody_state
        output_ports:
        - payload_state
        - sub_states

    Input ports:
      - ``multibody_state`` (nq + nv): the plant's [q; v] (its ``get_state_output_port()``;
        layout in :class:`MultibodyAssembly`), required.

    Output ports:
      - ``payload_state`` (13): the point fixed in the platform at the nominal AVA COM h_c (F2): position
        and velocity, world ENU, m and m/s; q_WP (w, x, y, z, the plant's own, not renormalised); w_WP_P, rad/s,
        payload frame. For zero joint offsets h_c is the AVA COM.
      - ``sub_states`` (7n): each quadrotor's q_WB (w, x, y, z; continuous along the joint angles) and
        w_WB_B (rad/s, body FLU).
    """

    def __init__(self, mb: MultibodyAssembly):
        super().__init__()
        asm = mb.assembly
        self._n = asm.n
        nq = mb.plant.num_positions()
        self._fq = mb.floating_joint.position_start()
        self._fv = nq + mb.floating_joint.velocity_start()
        self._jq = [j.position_start() for j in mb.joints]
        self._jv = [nq + j.velocity_start() for j in mb.joints]
        self._h_c = tuple(asm.h_c.tolist())
        self._q_PF = list(mb.q_PF)
        self._R_PF = list(mb.R_PF)
        self._x_port = self.DeclareVectorInputPort("multibody_state", mb.num_states)
        self.DeclareVectorOutputPort("payload_state", PAYLOAD_STATE_SIZE, self._calc_payload)
        self.DeclareVectorOutputPort("sub_states", SUB_STATE_SIZE * asm.n, self._calc_subs)

    def payload_state(self, x: np.ndarray) -> np.ndarray:
        """``payload_state`` (13) of the plant state [q; v]."""
        xl = x.tolist()
        fq, fv = self._fq, self._fv
        q = xl[fq : fq + 4]
        R = quat_to_rotmat_f(q)
        w_W = xl[fv : fv + 3]
        r = _mv(R, self._h_c)
        vc = _cross(w_W, r)
        p, v = xl[fq + 4 : fq + 7], xl[fv + 3 : fv + 6]
        return np.array(
            [p[0] + r[0], p[1] + r[1], p[2] + r[2], *q, v[0] + vc[0], v[1] + vc[1], v[2] + vc[2], *_mtv(R, w_W)]
        )

    def sub_states(self, x: np.ndarray) -> np.ndarray:
        """``sub_states`` (7n) of the plant state [q; v]."""
        xl = x.tolist()
        fq, fv = self._fq, self._fv
        q_WP = xl[fq : fq + 4]
        w_P = _mtv(quat_to_rotmat_f(q_WP), xl[fv : fv + 3])
        out: list[float] = []
        for i in range(self._n):
            a, b = self._jq[i], self._jv[i]
            q_FM = _rpy_quat_f(*xl[a : a + 3])
            q_WB = quat_multiply_f(quat_multiply_f(q_WP, self._q_PF[i]), q_FM)
            w_F = _mtv(self._R_PF[i], w_P)  # w_WP in F_i
            w_FM = xl[b : b + 3]
            w_B = _mtv(quat_to_rotmat_f(q_FM), (w_F[0] + w_FM[0], w_F[1] + w_FM[1], w_F[2] + w_FM[2]))
            out += [*q_WB, *w_B]
        return np.array(out)

    def _calc_payload(self, context, output):
        output.SetFromVector(self.payload_state(self._x_port.Eval(context)))

    def _calc_subs(self, context, output):
        output.SetFromVector(self.sub_states(self._x_port.Eval(context)))


class AssemblyForces(LeafSystem):
    """Everything that pushes the multibody assembly except gravity and the joints, as ExternallyAppliedSpatialForce.

    .. pydrake_system::

        name: AssemblyForces
        input_ports:
        - payload_state
        - sub_states
        - thrust
        - torque
        - stop_torque (optional)
        - disturbance_wrench (optional)
        - sub_disturbance (optional)
        output_ports:
        - spatial_forces

    On quadrotor i, at its COM (its body origin): the thrust T_i R_WB e3 and the torque
    R_WB (tau_i + J_i d_i) + tau_stop_i. On the payload body: the disturbance force f_W at the platform's point
    h_c (the nominal AVA COM, F2) and the torque R_WP tau_d − Σ tau_stop_i. The same inputs, in the same
    frames, as the reduced plant's PayloadDynamics and SubAircraftAttitudeDynamics (d_i there adds to the
    angular acceleration, here as the torque J_i d_i that does so).

    Input ports:
      - ``payload_state`` (13): the platform (only q_WP is read), required.
      - ``sub_states`` (7n): the quadrotors (only q_WB is read), required.
      - ``thrust`` (n): T_i, N, along each body's +z, required.
      - ``torque`` (3n): tau_i, N·m, each in its body frame FLU, required.
      - ``stop_torque`` (3n): the joint stops' couple on each quadrotor, N·m, world
        (:class:`~ava_drake.systems.joint_stops.JointStops`); the platform gets −Σ; optional (zero).
      - ``disturbance_wrench`` (6): d_0 = (f_W in N, world; tau_P in N·m, payload frame F1), optional (zero).
      - ``sub_disturbance`` (3n): d_i, rad/s², each in its body frame, optional (zero).

    Output ports:
      - ``spatial_forces`` (abstract, ``list[ExternallyAppliedSpatialForce]``, n + 1 entries): for the
        MultibodyPlant's ``applied_spatial_force`` input.
    """

    def __init__(self, mb: MultibodyAssembly):
        super().__init__()
        asm = mb.assembly
        n = self._n = asm.n
        self._J_f = [tuple(s.inertia.ravel().tolist()) for s in asm.subs]
        self._forces = []
        for body in [*mb.bodies, mb.payload]:
            f = ExternallyAppliedSpatialForce()
            f.body_index = body.index()
            f.p_BoBq_B = np.zeros(3)
            self._forces.append(f)
        self._forces[-1].p_BoBq_B = np.asarray(asm.h_c, dtype=float)  # the disturbance force acts at h_c
        self._x_port = self.DeclareVectorInputPort("payload_state", PAYLOAD_STATE_SIZE)
        self._subs_port = self.DeclareVectorInputPort("sub_states", SUB_STATE_SIZE * n)
        self._thrust_port = self.DeclareVectorInputPort("thrust", n)
        self._torque_port = self.DeclareVectorInputPort("torque", 3 * n)
        self._stop_port = self.DeclareVectorInputPort("stop_torque", 3 * n)
        self._dist_port = self.DeclareVectorInputPort("disturbance_wrench", 6)
        self._sub_dist_port = self.DeclareVectorInputPort("sub_disturbance", 3 * n)
        self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]), self._calc
        )

    def wrenches(self, context) -> list[tuple[tuple[float, ...], tuple[float, ...]]]:
        """(torque, force) on each quadrotor, then on the payload, N·m and N, world (at the points above)."""
        n = self._n
        subs = self._subs_port.Eval(context).tolist()
        thrust = self._thrust_port.Eval(context).tolist()
        tau = self._torque_port.Eval(context).tolist()
        stop = self._stop_port.Eval(context).tolist() if self._stop_port.HasValue(context) else None
        dsub = self._sub_dist_port.Eval(context).tolist() if self._sub_dist_port.HasValue(context) else None
        out = []
        s0 = s1 = s2 = 0.0
        for i in range(n):
            R = quat_to_rotmat_f(subs[7 * i : 7 * i + 4])
            t_B = tau[3 * i : 3 * i + 3]
            if dsub is not None:
                Jd = _mv(self._J_f[i], dsub[3 * i : 3 * i + 3])
                t_B = [t_B[0] + Jd[0], t_B[1] + Jd[1], t_B[2] + Jd[2]]
            t_W = _mv(R, t_B)
            if stop is not None:
                a, b, c = stop[3 * i : 3 * i + 3]
                t_W = (t_W[0] + a, t_W[1] + b, t_W[2] + c)
                s0, s1, s2 = s0 + a, s1 + b, s2 + c
            T = thrust[i]
            out.append((t_W, (T * R[2], T * R[5], T * R[8])))
        t_P, f_P = (-s0, -s1, -s2), (0.0, 0.0, 0.0)
        if self._dist_port.HasValue(context):
            d = self._dist_port.Eval(context).tolist()
            dt = _mv(quat_to_rotmat_f(self._x_port.Eval(context)[3:7].tolist()), d[3:6])
            t_P, f_P = (t_P[0] + dt[0], t_P[1] + dt[1], t_P[2] + dt[2]), tuple(d[0:3])
        out.append((t_P, f_P))
        return out

    def _calc(self, context, output) -> None:
        for f, (t, F) in zip(self._forces, self.wrenches(context), strict=True):
            f.F_Bq_W = SpatialForce(tau=np.array(t), f=np.array(F))
        output.set_value(self._forces)


class _VectorView:
    """An output port's value (or a slice of it) where the monitor reads a continuous state vector."""

    def __init__(self, port: OutputPort, context: Context, part: slice = slice(None)):
        self._port, self._context, self._part = port, context, part

    def CopyToVector(self) -> np.ndarray:
        return self._port.Eval(self._context)[self._part]


class _ContextView:
    """The kinematics system's Context, answering ``get_continuous_state_vector`` with one of its outputs."""

    def __init__(self, port: OutputPort, context: Context, part: slice = slice(None)):
        self.context = context
        self._state = _VectorView(port, context, part)

    def get_continuous_state_vector(self) -> _VectorView:
        return self._state


class _PortView:
    """The ``sub_states`` output where the monitor reads the reduced payload's ``sub_states`` input."""

    def __init__(self, port: OutputPort):
        self._port = port

    def HasValue(self, context: _ContextView) -> bool:
        return True

    def Eval(self, context: _ContextView) -> np.ndarray:
        return self._port.Eval(context.context)


class PayloadStateView:
    """``systems["payload"]`` of this plant side, for ``diagrams.run``'s envelope monitor.

    The monitor reads the reduced plant's PayloadDynamics: the continuous state of its Context (the 13 of
    ``payload_state``) and its ``sub_states`` input (when ``systems["sub_dynamics"]`` is not empty: see
    :class:`SubStateView`). The MultibodyPlant's state is [q; v] in its own layout, so this view answers those
    same calls (``GetMyContextFromRoot``, ``get_continuous_state_vector().CopyToVector()``, ``HasInputPort`` /
    ``GetInputPort("sub_states")``, ``HasValue``, ``Eval``) from :class:`AssemblyKinematics`' output ports: the
    envelope, floor and sub-aircraft rate checks see this plant's ``payload_state`` and ``sub_states``. Not a
    Drake System; nothing else should use it.
    """

    def __init__(self, kinematics: AssemblyKinematics):
        self._kinematics = kinematics
        self._port = kinematics.GetOutputPort("payload_state")
        self._subs = _PortView(kinematics.GetOutputPort("sub_states"))

    def GetMyContextFromRoot(self, root: Context) -> _ContextView:
        return _ContextView(self._port, self._kinematics.GetMyContextFromRoot(root))

    def HasInputPort(self, name: str) -> bool:
        return name == "sub_states"

    def GetInputPort(self, name: str) -> _PortView:
        if name != "sub_states":
            raise KeyError(f"PayloadStateView has only 'sub_states', not {name!r}")
        return self._subs


class SubStateView:
    """``systems["sub_dynamics"][i]`` of this plant side, for ``diagrams.run``'s envelope monitor.

    As :class:`PayloadStateView`: the monitor reads each reduced SubAircraftAttitudeDynamics' continuous state
    (the 7 of quadrotor i's ``sub_state``) through ``GetMyContextFromRoot(root).get_continuous_state_vector()``;
    this view answers from :class:`AssemblyKinematics`' ``sub_states``. Not a Drake System.
    """

    def __init__(self, kinematics: AssemblyKinematics, index: int):
        self.index = index
        self._kinematics = kinematics
        self._port = kinematics.GetOutputPort("sub_states")
        self._part = slice(SUB_STATE_SIZE * index, SUB_STATE_SIZE * (index + 1))

    def GetMyContextFromRoot(self, root: Context) -> _ContextView:
        return _ContextView(self._port, self._kinematics.GetMyContextFromRoot(root), self._part)


def _with_options(asm: Assembly, options: dict[str, Any]) -> Assembly:
    """``asm`` with the plant options applied to every sub-aircraft; AvaInputError naming a bad one."""
    unknown = sorted(set(options) - set(OPTIONS))
    if unknown:
        raise AvaInputError(f"plant 'multibody': unknown option(s) {unknown}; it takes {', '.join(sorted(OPTIONS))}")
    changes: dict[str, Any] = {}
    if "joint_offset" in options:
        raw = options["joint_offset"]
        try:
            off = np.array(raw, dtype=float)
        except (TypeError, ValueError):
            off = None
        if off is None or off.shape != (3,) or not np.isfinite(off).all():
            raise AvaInputError(
                f"plant 'multibody': option joint_offset = {raw!r} must be 3 finite numbers (m, body FLU)"
            )
        changes["joint_offset"] = off
    if "joint_damping" in options:
        raw = options["joint_damping"]
        try:
            c = float(raw)
        except (TypeError, ValueError):
            c = math.nan
        if isinstance(raw, bool) or not (math.isfinite(c) and c >= 0.0):
            raise AvaInputError(
                f"plant 'multibody': option joint_damping = {raw!r} must be a finite number >= 0 (N m s/rad)"
            )
        changes["joint_damping"] = c
    if not changes:
        return asm
    return replace(asm, subs=tuple(replace(s, **changes) for s in asm.subs))


def add_multibody_plant(
    builder: DiagramBuilder, asm: Assembly, scenario: Scenario, external_setpoints: bool = False, **options: Any
) -> PlantPorts:
    """The multibody plant side (this module's docstring): PX4 controllers, MultibodyPlant, applied forces.

    ``options`` (``plant_options``; see :data:`OPTIONS`): ``joint_offset`` (m, (3,), body FLU) and
    ``joint_damping`` (N·m·s/rad) for every sub-aircraft, replacing the assembly's. With ``external_setpoints``
    the PX4 controllers' setpoint inputs are left for the caller (as in ``add_simulated_plant``) and the
    returned command ports are None.
    """
    asm = _with_options(asm, options)
    if scenario.envelope.ground_contact:
        raise AvaInputError(
            f"plant 'multibody' has no floor contact: scenario '{scenario.name}' sets envelope.ground_contact; "
            "fly it with plant 'sim' (or 'can'), or set envelope.ground_contact false"
        )
    x0 = scenario.initial_payload_state()
    if np.any(x0[V] != 0.0) or np.any(x0[W] != 0.0):
        raise AvaInputError(
            f"plant 'multibody' starts at rest (a MultibodyPlant keeps no default velocities): scenario "
            f"'{scenario.name}' gives initial velocity {x0[V].tolist()} m/s and angular velocity "
            f"{x0[W].tolist()} rad/s; fly it with plant 'sim'"
        )
    n = asm.n
    mb = add_assembly_multibody_plant(builder, asm)
    mb.set_default_state(x0, initial_sub_states(asm, x0))
    kin = builder.AddNamedSystem("multibody_kinematics", AssemblyKinematics(mb))
    builder.Connect(mb.plant.get_state_output_port(), kin.GetInputPort("multibody_state"))
    payload_state, sub_states = kin.GetOutputPort("payload_state"), kin.GetOutputPort("sub_states")
    forces = builder.AddNamedSystem("multibody_forces", AssemblyForces(mb))
    builder.Connect(payload_state, forces.GetInputPort("payload_state"))
    builder.Connect(sub_states, forces.GetInputPort("sub_states"))
    builder.Connect(forces.GetOutputPort("spatial_forces"), mb.plant.get_applied_spatial_force_input_port())

    act = add_sub_aircraft_actuation(builder, asm, scenario, sub_states, external_setpoints)
    builder.Connect(act.thrust, forces.GetInputPort("thrust"))
    builder.Connect(act.torque, forces.GetInputPort("torque"))
    dist = None
    if scenario.disturbance.active:
        dist = builder.AddNamedSystem("disturbance", DisturbanceSource(scenario.disturbance, n))
        builder.Connect(dist.GetOutputPort("disturbance_wrench"), forces.GetInputPort("disturbance_wrench"))
        builder.Connect(dist.GetOutputPort("sub_disturbance"), forces.GetInputPort("sub_disturbance"))
    stops = None
    if scenario.joint_stops:
        stops = builder.AddNamedSystem("joint_stops", JointStops(asm))
        builder.Connect(payload_state, stops.GetInputPort("payload_state"))
        builder.Connect(sub_states, stops.GetInputPort("sub_states"))
        builder.Connect(stops.GetOutputPort("stop_torque"), forces.GetInputPort("stop_torque"))
    return actuated_plant_ports(
        act, payload_state, sub_states, stops, dist,
        payload=PayloadStateView(kin),  # what diagrams.run's envelope monitor reads
        sub_dynamics=[SubStateView(kin, i) for i in range(n)],  # the same
        plant=mb.plant, multibody=mb, kinematics=kin, forces=forces,
    )  # fmt: skip
