"""The reduced plant (eqs. 1-5) against an independent Drake MultibodyPlant of the same assembly.

As Drake tests its quadrotor plant against a MultibodyPlant (``../shared/DESIGN.md`` §6): a free
floating payload body and n sub-aircraft bodies on ``BallRpyJoint``s at their COMs, each pushed by
its thrust T_i along its CURRENT body z-axis and by its body torque tau_i, all under gravity -g e3.
Eqs. (1)-(3) are exact for this system (a ball joint at the COM transmits no torque, so the payload
plus the sub-aircraft as point masses is one rigid body of inertia M_t about the AVA COM), so the
two models must agree to integration accuracy.

Both models are driven by the same smooth deterministic random inputs (fixed seed) from random,
non-trivial initial conditions, and integrated with Drake's error-controlled RK5 (Dormand-Prince)
at a target accuracy of 1e-10, steps <= 1/64 s. (Error control also exercises the plant's state
declaration: Drake's error norm maps qdot to v, so a LeafSystem declaring num_q != num_v without
that mapping aborts here.) A negative check shows the comparison is sensitive: reduced plants built
with a wrong inertia or mass disagree by far more than the tolerance. A last test checks that the
project's default integrator settings keep the reduced plant as accurate.

The joint stops (DESIGN.md §8) extend the check: larger body torques press each quadrotor onto its
ball joint's cone, where a one-sided spring-damper couple acts, +tau_i on the quadrotor and -tau_i
on the platform. The reduced plant gets it from ``JointStops`` (wired as ``add_simulated_plant``
wires it), the MultibodyPlant as ExternallyAppliedSpatialForce computed by ``stop_couples`` from its
own state. Again the two must agree to integration accuracy (a pure couple leaves eqs. (1)-(3)
exact), and a reduced plant without the platform's reaction must not.
"""

from __future__ import annotations

import copy
import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.math import SpatialForce, SpatialVelocity
from pydrake.multibody.plant import (
    ExternallyAppliedSpatialForce,
    ExternallyAppliedSpatialForceMultiplexer,
)
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import (
    BasicVector,
    DiagramBuilder,
    LeafSystem,
    PublishEvent,
    WitnessFunctionDirection,
)
from pydrake.systems.primitives import Demultiplexer, Multiplexer

from ava_drake.params import Assembly, load_assembly
from ava_drake.rotations import quat_to_rotmat, rotmat_to_quat
from ava_drake.state import SUB_Q, SUB_W, P, Q, V, W, payload_state, sub_state
from ava_drake.systems.joint_stops import JointStops, stop_couples
from ava_drake.systems.plant import PayloadDynamics, SubAircraftAttitudeDynamics
from diagrams.multibody_plant import add_assembly_multibody_plant
from diagrams.run import DEFAULT_SIMULATOR_CONFIG as config

ROOT = Path(__file__).parents[1]
ASSEMBLY_SPECS = {
    "prototype": "prototype",
    "quad4": ROOT / "configs" / "assemblies" / "quad4.yaml",
    "hex6": ROOT / "configs" / "assemblies" / "hex6.yaml",
}

SEED = 20221013
T_FINAL = 2.0  # s
SAMPLE_TIMES = tuple(np.round(np.arange(0.0, T_FINAL + 1e-9, 0.25), 6))  # s, compared at each
# Tight reference integration: Dormand-Prince RK5 with error control at a target accuracy of 1e-10.
# The two models then differ by <= 4e-8 over 2 s (measured, every quantity), and by <= 4e-10 at
# 1e-12: the difference converges with the accuracy, so it is integration error, not modelling.
TIGHT_SCHEME = "runge_kutta5"
TIGHT_ACCURACY = 1e-10
TIGHT_MAX_STEP = 1.0 / 64  # s

# Tolerances, per quantity. The models describe the same physics exactly, so what separates them is
# the two integrations' error in different coordinates (BallRpyJoint angles and a quaternion floating
# joint vs the reduced plant's quaternions): <= 4e-8 with the settings above. 1e-6 leaves a margin of
# 25x over that, and is still 20,000x below the smallest modelling error of the negative check
# (sub-aircraft inertias wrongly added to M_t: >2e-2 in R_WP). Velocities are one integration
# closer to the inputs than positions, but with rates ~1 rad/s over 2 s their errors are of the same
# order (measured 1e-8..4e-8), so the same bound applies to them.
TOL_POSITION = 1e-6  # m, AVA COM position, world
TOL_ROTATION = 1e-6  # -, max |entry| of R_mbp - R_reduced (payload and each sub-aircraft)
TOL_VELOCITY = 1e-6  # m/s, AVA COM velocity, world
TOL_ANGULAR_VELOCITY = 1e-6  # rad/s, w_WP_P and each w_WB_B
# Gimbal lock of BallRpyJoint is at relative pitch +-90 deg; the inputs keep well clear of it (the
# largest joint pitch sampled is ~46 deg, on hex6) and the test asserts they do.
MAX_JOINT_PITCH = math.radians(60.0)
# The defaults must agree with the tight integration to this level (m, -, m/s, rad/s): the accuracy
# the multibody check certifies for the plant, so the defaults must not spend more than it.
TOL_DEFAULTS = 1e-6

# The joint stops (DESIGN.md section 8): the same comparison with each quadrotor driven onto its
# stop by StopExcitation, the couple applied to the multibody model as ExternallyAppliedSpatialForce.
# Measured (prototype / quad4 / hex6, all with the prototype's stops: 2000 N m/rad, 8.16 N m s/rad):
# each quadrotor pushed by its stop for 42-84 % of the 2 s (mean 68 / 68 / 64 %), contact made 2-8
# times per quadrotor, peak couples 3.2-28 N m (impacts: the platform turns at up to 8 rad/s), the
# thrust axis past the cone by at most 0.49 deg, so the joint pitch stays <= 55.2 deg, clear of
# MAX_JOINT_PITCH (a thrust axis within a tilt theta of the platform normal has |joint pitch| <= theta).
STOP_PRESS = 0.4  # N m, constant body torque pressing each quadrotor onto its stop
STOP_SWING = 0.4  # N m, sum of the sinusoids' amplitudes per body axis (as large: the contact breaks)
# Compared every 1/128 s, not only every 0.25 s: samples then fall within impacts, and measure the contact.
STOP_SAMPLE_TIMES = tuple(np.round(np.arange(0.0, T_FINAL + 1e-9, 1.0 / 128), 9))  # s
# Accuracy. The stops are stiff (sqrt(k / J_xx) = 343 rad/s) and their couple switches: on at the
# cone with a jump of c theta_dot (the damper), off with a kink. Two consequences, measured:
# - An error-controlled step across a switch is accepted with an error far above its target, at
#   switching times that differ between the models. Without witness functions the tight 1e-10
#   leaves w_WB_B differing by 2.2e-4 (prototype; p_WC by 4.4e-6), and 1e-12 still by 2.0e-5. So
#   both models carry a witness function per stop (StopWitnesses): every step ends at a switch.
# - In contact the spring turns an attitude difference d into rate differences of up to 343 d, so
#   w_WB_B needs more than the tight accuracy: at 1e-10 (with the witnesses) it differs by
#   1.4e-6 / 1.3e-6 / 5.7e-6 (> TOL_ANGULAR_VELOCITY; every other quantity by <= 2.8e-7), at 1e-11
#   by 1.4e-7 / 1.0e-7 / 4.5e-7 and every other quantity by <= 5.4e-8 (margins 2.2x and 18x). The
#   differences fall with the accuracy (5-15x per decade): integration error, not modelling.
STOP_ACCURACY = 1e-11
# Not vacuous (measured minima in brackets): every quadrotor pushed by its stop for > 30 % of the
# run (42 %) and the quadrotors for > 50 % on average (64 %), contact made at least twice (2), a
# peak couple > 2 N m on each (3.2).
STOP_MIN_CONTACT_FRACTION = 0.3
STOP_MIN_MEAN_CONTACT_FRACTION = 0.5
STOP_MIN_CONTACTS = 2
STOP_MIN_PEAK_COUPLE = 2.0  # N m
# The stops hold: no thrust axis passes its cone by more than this (measured 0.49 deg).
STOP_MAX_OVERSHOOT = math.radians(1.0)
# Without the platform's reaction -sum tau_i the reduced plant differs by 0.40 in R_WP and 1.3 rad/s
# in w_WP_P (prototype): 4e5 x the tolerance; asserted > 100 x, as for the wrong models above.
STOP_MIN_DETECTED = 100


# --------------------------------------------------------------------------- inputs


class Excitation:
    """Smooth deterministic random inputs: T_i(t) (N) and tau_i(t) (N m, body frame) as sums of sinusoids."""

    def __init__(self, assembly: Assembly, seed: int):
        rng = np.random.default_rng(seed)
        n = assembly.n
        self.n = n
        self.hover = assembly.m_t * assembly.gravity / n  # N per sub-aircraft
        k = 3  # sinusoids per channel
        # Thrust: relative deviations from hover of at most 0.2 (+-20%) in all: a common part (amplitudes
        # summing to 0.12) that drives the COM, and a per-sub-aircraft part (summing to 0.08) that turns the
        # payload, each sinusoid at 3..10 rad/s (the payload turns by tens of degrees but does not
        # tumble in 2 s, so the sub-aircraft stay far from the joints' gimbal lock).
        a = rng.uniform(0.2, 1.0, (1, k))
        d = rng.uniform(0.2, 1.0, (n, k))
        self.thrust_amp = np.vstack([0.12 * a / a.sum(), 0.08 * d / d.sum(axis=1, keepdims=True)])
        self.thrust_freq = rng.uniform(3.0, 10.0, (n + 1, k))
        self.thrust_phase = rng.uniform(0.0, 2 * math.pi, (n + 1, k))
        # Torque: |tau_ij| <= 0.02 N m per axis, 4..12 rad/s (a low frequency would tilt too far).
        b = rng.uniform(0.2, 1.0, (n, 3, k))
        self.torque_amp = 0.02 * b / b.sum(axis=2, keepdims=True)
        self.torque_freq = rng.uniform(4.0, 12.0, (n, 3, k))
        self.torque_phase = rng.uniform(0.0, 2 * math.pi, (n, 3, k))

    def thrust(self, t: float) -> np.ndarray:
        s = (self.thrust_amp * np.sin(self.thrust_freq * t + self.thrust_phase)).sum(axis=1)
        return self.hover * (1.0 + s[0] + s[1:])

    def torque(self, t: float) -> np.ndarray:
        """[n, 3] body torques, N m."""
        return (self.torque_amp * np.sin(self.torque_freq * t + self.torque_phase)).sum(axis=2)


class StopExcitation(Excitation):
    """:class:`Excitation`'s thrusts, with body torques that drive each quadrotor onto its stop, again and again.

    Each body torque is a constant press of STOP_PRESS about a random horizontal body axis (it tilts
    the quadrotor away from the platform normal until the stop holds it) plus sinusoids of up to
    STOP_SWING per axis at 4..12 rad/s, as large as the press, so that the contact breaks and forms
    anew. (The thrusts, tilted with the quadrotors up to 55 deg from the platform normal, turn the
    platform fast: its motion drives the quadrotors onto their stops too.)
    """

    def __init__(self, assembly: Assembly, seed: int):
        super().__init__(assembly, seed)
        rng = np.random.default_rng(seed + 2)
        n, k = assembly.n, 3
        az = rng.uniform(-math.pi, math.pi, n)
        self.press = STOP_PRESS * np.stack([np.cos(az), np.sin(az), np.zeros(n)], axis=1)
        b = rng.uniform(0.2, 1.0, (n, 3, k))
        self.torque_amp = STOP_SWING * b / b.sum(axis=2, keepdims=True)
        self.torque_freq = rng.uniform(4.0, 12.0, (n, 3, k))
        self.torque_phase = rng.uniform(0.0, 2 * math.pi, (n, 3, k))

    def torque(self, t: float) -> np.ndarray:
        return self.press + super().torque(t)


class ExcitationSource(LeafSystem):
    """Outputs ``thrust`` (n) and ``torque_i`` (3 each) as functions of time."""

    def __init__(self, excitation: Excitation):
        super().__init__()
        self._x = excitation
        self.DeclareVectorOutputPort("thrust", excitation.n, self._calc_thrust)
        for i in range(excitation.n):
            self.DeclareVectorOutputPort(
                f"torque_{i}", 3, lambda c, o, i=i: o.SetFromVector(self._x.torque(c.get_time())[i])
            )

    def _calc_thrust(self, context, output: BasicVector) -> None:
        output.SetFromVector(self._x.thrust(context.get_time()))


# --------------------------------------------------------------------------- initial conditions


class InitialConditions:
    """Random, non-trivial initial state of the assembly (world ENU)."""

    def __init__(self, assembly: Assembly, seed: int):
        rng = np.random.default_rng(seed + 1)
        self.R_WP = RotationMatrix(RollPitchYaw(rng.uniform(-0.35, 0.35, 3) + [0, 0, rng.uniform(-math.pi, math.pi)]))
        self.p_WC = rng.uniform(-1.0, 1.0, 3) + [0, 0, 2.0]  # m, AVA COM
        self.v_WC = rng.uniform(-0.5, 0.5, 3)  # m/s, AVA COM
        self.w_WP_W = rng.uniform(-0.2, 0.2, 3)  # rad/s
        # Each sub-aircraft tilted 10-20 deg from the payload normal, with some relative yaw.
        self.R_PB = []
        self.w_WB_W = []
        for _ in range(assembly.n):
            tilt = math.radians(rng.uniform(10.0, 20.0))
            az = rng.uniform(-math.pi, math.pi)
            rpy = [tilt * math.cos(az), tilt * math.sin(az), rng.uniform(-0.5, 0.5)]
            self.R_PB.append(RotationMatrix(RollPitchYaw(rpy)))
            self.w_WB_W.append(self.w_WP_W + rng.uniform(-0.1, 0.1, 3))
        R = self.R_WP.matrix()
        r_PoC_W = R @ assembly.h_c
        self.p_WPo = self.p_WC - r_PoC_W
        self.v_WPo = self.v_WC - np.cross(self.w_WP_W, r_PoC_W)  # v_C = v_Po + w x r_PoC

    def R_WB(self, i: int) -> RotationMatrix:
        return self.R_WP.multiply(self.R_PB[i])

    def reduced_payload_state(self) -> np.ndarray:
        R = self.R_WP.matrix()
        return payload_state(self.p_WC, rotmat_to_quat(R), self.v_WC, R.T @ self.w_WP_W)

    def reduced_sub_state(self, i: int) -> np.ndarray:
        R = self.R_WB(i).matrix()
        return sub_state(rotmat_to_quat(R), R.T @ self.w_WB_W[i])


# --------------------------------------------------------------------------- samples of a trajectory


def _sample(sim: Simulator, read, times=SAMPLE_TIMES) -> dict[str, np.ndarray]:
    """Advance ``sim`` through ``times`` and stack the ``read(context)`` dicts."""
    out: dict[str, list] = {}
    for t in times:
        if t > sim.get_context().get_time():
            sim.AdvanceTo(t)
        for k, v in read(sim.get_context()).items():
            out.setdefault(k, []).append(np.asarray(v, dtype=float))
    return {k: np.array(v) for k, v in out.items()}


def _configure_tight(sim: Simulator) -> None:
    integ = ResetIntegratorFromFlags(sim, TIGHT_SCHEME, TIGHT_MAX_STEP)
    integ.set_target_accuracy(TIGHT_ACCURACY)
    sim.Initialize()


def _configure_stops(sim: Simulator) -> None:
    """The tight scheme at STOP_ACCURACY, also in the Context (where the witness isolation reads it)."""
    integ = ResetIntegratorFromFlags(sim, TIGHT_SCHEME, TIGHT_MAX_STEP)
    integ.set_target_accuracy(STOP_ACCURACY)
    sim.get_mutable_context().SetAccuracy(STOP_ACCURACY)
    sim.Initialize()


# --------------------------------------------------------------------------- the stops' switching times


def stop_signals(R_WP, w_WP_P, R_WB, w_WB_B, cone, stiffness, damping) -> np.ndarray:
    """(n,) N m: g_i = k_i (theta_i - cone_i) + min(0, c_i theta_dot_i), positive exactly while stop i pushes.

    ``stop_couples``' couple is nonzero iff theta_i > cone_i and k (theta - cone) + c theta_dot > 0,
    i.e. iff min(k (theta - cone), k (theta - cone) + c theta_dot) = g_i > 0: a continuous function
    whose zeros are the couple's switches, on (at the cone, where the damper makes the couple jump by
    c theta_dot) and off (where the couple falls through zero: a kink). Written out again so that
    the switching times do not come from the code under test.
    """
    n_W = R_WP[:, 2]
    w0_W = R_WP @ w_WP_P
    g = np.empty(len(cone))
    for i in range(len(cone)):
        z = R_WB[i][:, 2]
        theta = math.acos(min(1.0, max(-1.0, float(z @ n_W))))
        a = np.cross(z, n_W)
        s = float(np.linalg.norm(a))
        a = R_WP[:, 0] if s < 1e-12 else a / s
        theta_dot = -float((R_WB[i] @ w_WB_B[i] - w0_W) @ a)
        g[i] = stiffness[i] * (theta - cone[i]) + min(0.0, damping[i] * theta_dot)
    return g


class StopWitnesses:
    """Mixin: a witness function per stop on :func:`stop_signals`, so that no integration step spans a switch.

    An error-controlled step across a switch of the couple (a jump of c theta_dot, tens of N m on a
    0.017 kg m^2 quadrotor) is accepted with an error far above the target accuracy, at times that
    differ between the two models. Drake's simulator isolates each zero crossing of a witness function
    to within 0.01 x the Context's accuracy (in s) and ends the step there: the couple is then smooth
    within every step. The witnesses only place step boundaries (their publish event counts the
    contacts made); the dynamics are untouched. ``_stop_kinematics(context)`` -> (R_WP, w_WP_P,
    R_WB, w_WB_B).
    """

    def _declare_stop_witnesses(self, assembly: Assembly, enabled: bool = True) -> None:
        self._stop_params = (
            np.array([s.cone_half_angle for s in assembly.subs]),
            np.array([s.stop_stiffness for s in assembly.subs]),
            np.array([s.stop_damping for s in assembly.subs]),
        )
        self.contacts = np.zeros(assembly.n, dtype=int)  # contacts made (g_i crossing to positive)
        self._signal_memo: tuple[bytes, np.ndarray] | None = None
        self._witnesses = (
            [
                self.MakeWitnessFunction(
                    f"stop_{i}",
                    WitnessFunctionDirection.kCrossesZero,
                    lambda c, i=i: float(self._stop_signals(c)[i]),
                    PublishEvent(lambda c, e, i=i: self._count(c, i)),
                )
                for i in range(assembly.n)
            ]
            if enabled
            else []
        )

    def _stop_signals(self, context) -> np.ndarray:
        kin = self._stop_kinematics(context)
        key = b"".join(np.ascontiguousarray(k).tobytes() for k in kin)
        if self._signal_memo is None or self._signal_memo[0] != key:
            self._signal_memo = (key, stop_signals(*kin, *self._stop_params))
        return self._signal_memo[1]

    def _count(self, context, i: int) -> None:
        if self._stop_signals(context)[i] > 0.0:
            self.contacts[i] += 1

    def DoGetWitnessFunctions(self, context):
        return self._witnesses


class ReducedStopWitnesses(StopWitnesses, LeafSystem):
    """:class:`StopWitnesses` on the reduced plant's ``payload_state`` and ``sub_states``."""

    def __init__(self, assembly: Assembly):
        LeafSystem.__init__(self)
        self._n = assembly.n
        self._x = self.DeclareVectorInputPort("payload_state", 13)
        self._subs = self.DeclareVectorInputPort("sub_states", 7 * assembly.n)
        self._declare_stop_witnesses(assembly)

    def _stop_kinematics(self, context):
        x = self._x.Eval(context)
        s = self._subs.Eval(context).reshape(self._n, 7)
        return quat_to_rotmat(x[Q]), x[W], np.array([quat_to_rotmat(q) for q in s[:, SUB_Q]]), s[:, SUB_W]


# --------------------------------------------------------------------------- the multibody model


class ThrustAndTorque(LeafSystem):
    """ExternallyAppliedSpatialForce on each sub-aircraft: R_WB e3 T_i at its COM and R_WB tau_i."""

    def __init__(self, bodies, excitation: Excitation):
        super().__init__()
        self._bodies = bodies
        self._x = excitation
        self._poses = self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]), self._calc
        )

    def _calc(self, context, output) -> None:
        poses = self._poses.Eval(context)
        t = context.get_time()
        thrust, torque = self._x.thrust(t), self._x.torque(t)
        forces = []
        for i, body in enumerate(self._bodies):
            R_WB = poses[int(body.index())].rotation().matrix()
            f = ExternallyAppliedSpatialForce()
            f.body_index = body.index()
            f.p_BoBq_B = np.zeros(3)  # the body origin is its COM
            f.F_Bq_W = SpatialForce(tau=R_WB @ torque[i], f=R_WB[:, 2] * thrust[i])
            forces.append(f)
        output.set_value(forces)


class MultibodyStops(StopWitnesses, LeafSystem):
    """The joint stops on the multibody model: ``stop_couples`` of the MultibodyPlant's own state.

    A pure couple, ExternallyAppliedSpatialForce +tau_i (world) on quadrotor body i and -sum tau_i on
    the payload body; the reduced plant's ``JointStops`` is not used, only the shared law.
    """

    def __init__(self, payload, bodies, assembly: Assembly, witnesses: bool = True):
        LeafSystem.__init__(self)
        self._payload = payload
        self._bodies = bodies
        self._cone = np.array([s.cone_half_angle for s in assembly.subs])
        self._k = np.array([s.stop_stiffness for s in assembly.subs])
        self._c = np.array([s.stop_damping for s in assembly.subs])
        self._poses = self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self._velocities = self.DeclareAbstractInputPort(
            "body_spatial_velocities", AbstractValue.Make([SpatialVelocity()])
        )
        self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]), self._calc
        )
        self._declare_stop_witnesses(assembly, witnesses)

    def _stop_kinematics(self, context):
        """R_WP, w_WP_P, R_WB [n, 3, 3], w_WB_B [n, 3] from the plant's body poses and velocities."""
        poses, vels = self._poses.Eval(context), self._velocities.Eval(context)
        p = int(self._payload.index())
        R_WP = poses[p].rotation().matrix()
        w_WP_P = R_WP.T @ vels[p].rotational()
        idx = [int(b.index()) for b in self._bodies]
        R_WB = np.array([poses[j].rotation().matrix() for j in idx])
        w_WB_B = np.array([R.T @ vels[j].rotational() for R, j in zip(R_WB, idx, strict=True)])
        return R_WP, w_WP_P, R_WB, w_WB_B

    def couples(self, context) -> np.ndarray:
        """[n, 3] N m, world: tau_i on each quadrotor."""
        return stop_couples(*self._stop_kinematics(context), self._cone, self._k, self._c)

    def _calc(self, context, output) -> None:
        tau = self.couples(context)
        forces = []
        for body, t in [*zip(self._bodies, tau, strict=True), (self._payload, -tau.sum(axis=0))]:
            f = ExternallyAppliedSpatialForce()
            f.body_index = body.index()
            f.p_BoBq_B = np.zeros(3)
            f.F_Bq_W = SpatialForce(tau=t, f=np.zeros(3))
            forces.append(f)
        output.set_value(forces)


def run_multibody(
    assembly: Assembly, seed: int = SEED, stops: bool = False, times=SAMPLE_TIMES, witnesses: bool = True
) -> dict[str, np.ndarray]:
    """Simulate the MultibodyPlant of the assembly; the samples in the reduced plant's quantities.

    The plant is ``diagrams.multibody_plant``'s (the one ``plant="multibody"`` flies), built by
    ``add_assembly_multibody_plant`` and started by ``MultibodyAssembly.set_state`` from the reduced plant's
    initial states; the forces on it are this test's own (:class:`ThrustAndTorque`, :class:`MultibodyStops`).

    ``stops``: with the joint stops (:class:`MultibodyStops`) and driven by :class:`StopExcitation`;
    the samples then also hold each quadrotor's ``tilt`` from the platform normal (rad) and its
    stop ``couple`` (N m, world).
    """
    # eqs. (1)-(3) are exact only for joints at the COMs without friction (the multibody plant models both)
    assert all(not s.joint_offset.any() and s.joint_damping == 0.0 for s in assembly.subs), assembly.name
    exc = (StopExcitation if stops else Excitation)(assembly, seed)
    ic = InitialConditions(assembly, seed)
    builder = DiagramBuilder()
    mb = add_assembly_multibody_plant(builder, assembly)
    plant, payload, bodies, joints = mb.plant, mb.payload, mb.bodies, mb.joints
    assert plant.num_positions() == 7 + 3 * assembly.n and plant.num_velocities() == 6 + 3 * assembly.n

    forces = builder.AddSystem(ThrustAndTorque(bodies, exc))
    builder.Connect(plant.get_body_poses_output_port(), forces.get_input_port(0))
    if stops:
        couples = builder.AddSystem(MultibodyStops(payload, bodies, assembly, witnesses))
        builder.Connect(plant.get_body_poses_output_port(), couples.GetInputPort("body_poses"))
        builder.Connect(
            plant.get_body_spatial_velocities_output_port(), couples.GetInputPort("body_spatial_velocities")
        )
        fmux = builder.AddSystem(ExternallyAppliedSpatialForceMultiplexer(2))
        builder.Connect(forces.get_output_port(0), fmux.get_input_port(0))
        builder.Connect(couples.get_output_port(0), fmux.get_input_port(1))
        builder.Connect(fmux.get_output_port(0), plant.get_applied_spatial_force_input_port())
    else:
        builder.Connect(forces.get_output_port(0), plant.get_applied_spatial_force_input_port())
    diagram = builder.Build()

    sim = Simulator(diagram)
    ctx = plant.GetMyMutableContextFromRoot(sim.get_mutable_context())
    mb.set_state(ctx, ic.reduced_payload_state(), [ic.reduced_sub_state(i) for i in range(assembly.n)])
    (_configure_stops if stops else _configure_tight)(sim)

    def read(root):
        c = plant.GetMyContextFromRoot(root)
        X_WP = payload.EvalPoseInWorld(c)
        R_WP = X_WP.rotation().matrix()
        w_WP_W = payload.EvalSpatialVelocityInWorld(c).rotational()
        out = {
            # independent of h_c: Drake's own mass-weighted COM of all n + 1 bodies
            "p_WC": plant.CalcCenterOfMassPositionInWorld(c),
            "v_WC": plant.CalcCenterOfMassTranslationalVelocityInWorld(c),
            "R_WP": R_WP,
            "w_WP_P": R_WP.T @ w_WP_W,
            "joint_pitch": [joint.get_angles(c)[1] for joint in joints],
        }
        R_WB = [b.EvalPoseInWorld(c).rotation().matrix() for b in bodies]
        out["R_WB"] = R_WB
        out["w_WB_B"] = [R.T @ b.EvalSpatialVelocityInWorld(c).rotational() for R, b in zip(R_WB, bodies, strict=True)]
        if stops:
            out["tilt"] = [math.acos(np.clip(R[:, 2] @ R_WP[:, 2], -1.0, 1.0)) for R in R_WB]
            out["couple"] = couples.couples(couples.GetMyContextFromRoot(root))
        return out

    samples = _sample(sim, read, times)
    if stops:
        samples["contacts"] = couples.contacts.copy()
    return samples


# --------------------------------------------------------------------------- the reduced model


def run_reduced(
    assembly: Assembly,
    configure=_configure_tight,
    seed: int = SEED,
    ic_assembly: Assembly | None = None,
    stops: str | None = None,
    times=SAMPLE_TIMES,
    witnesses: bool = True,
):
    """Simulate PayloadDynamics + SubAircraftAttitudeDynamics; ``configure(simulator)`` sets the integrator.

    ``ic_assembly`` (default ``assembly``) is the true assembly the initial conditions and inputs
    are drawn for, so that a wrongly parametrised plant starts from the same state.

    ``stops`` (driven by :class:`StopExcitation` when set): ``"full"`` wires ``JointStops`` as
    ``diagrams.plants.add_simulated_plant`` does; ``"no_reaction"`` the same without the platform's
    reaction (``platform_stop_torque`` left unconnected: a wrong model for the negative check). With
    stops the default ``configure`` is ``_configure_stops``, and ``witnesses`` adds
    :class:`ReducedStopWitnesses`.
    """
    assert stops in (None, "full", "no_reaction"), stops
    if stops is not None and configure is _configure_tight:
        configure = _configure_stops
    truth = assembly if ic_assembly is None else ic_assembly
    exc = (Excitation if stops is None else StopExcitation)(truth, seed)
    ic = InitialConditions(truth, seed)
    builder = DiagramBuilder()
    src = builder.AddSystem(ExcitationSource(exc))
    payload = builder.AddSystem(PayloadDynamics(assembly, ic.reduced_payload_state()))
    mux = builder.AddSystem(Multiplexer([7] * assembly.n))
    subs = []
    for i in range(assembly.n):
        sub = builder.AddSystem(SubAircraftAttitudeDynamics(assembly, i, ic.reduced_sub_state(i)))
        builder.Connect(src.GetOutputPort(f"torque_{i}"), sub.GetInputPort("torque"))
        builder.Connect(sub.GetOutputPort("sub_state"), mux.get_input_port(i))
        subs.append(sub)
    builder.Connect(mux.get_output_port(0), payload.GetInputPort("sub_states"))
    builder.Connect(src.GetOutputPort("thrust"), payload.GetInputPort("thrust"))
    if stops is not None:  # as in add_simulated_plant
        joint_stops = builder.AddSystem(JointStops(assembly))
        builder.Connect(payload.GetOutputPort("payload_state"), joint_stops.GetInputPort("payload_state"))
        builder.Connect(mux.get_output_port(0), joint_stops.GetInputPort("sub_states"))
        if stops == "full":
            builder.Connect(
                joint_stops.GetOutputPort("platform_stop_torque"), payload.GetInputPort("platform_stop_torque")
            )
        demux = builder.AddSystem(Demultiplexer(3 * assembly.n, 3))
        builder.Connect(joint_stops.GetOutputPort("stop_torque"), demux.get_input_port(0))
        for i, sub in enumerate(subs):
            builder.Connect(demux.get_output_port(i), sub.GetInputPort("stop_torque"))
        if witnesses:
            wit = builder.AddSystem(ReducedStopWitnesses(assembly))
            builder.Connect(payload.GetOutputPort("payload_state"), wit.GetInputPort("payload_state"))
            builder.Connect(mux.get_output_port(0), wit.GetInputPort("sub_states"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    configure(sim)

    def read(root):
        x = payload.GetOutputPort("payload_state").Eval(payload.GetMyContextFromRoot(root))
        xs = [s.GetOutputPort("sub_state").Eval(s.GetMyContextFromRoot(root)) for s in subs]
        return {
            "p_WC": x[P],
            "v_WC": x[V],
            "R_WP": quat_to_rotmat(x[Q]),
            "w_WP_P": x[W],
            "R_WB": [quat_to_rotmat(s[SUB_Q]) for s in xs],
            "w_WB_B": [s[SUB_W] for s in xs],
        }

    return _sample(sim, read, times), sim


# --------------------------------------------------------------------------- comparison


COMPARED = ("p_WC", "v_WC", "R_WP", "w_WP_P", "R_WB", "w_WB_B")


def max_errors(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, float]:
    """Max abs difference over the sample times (and sub-aircraft, and entries) per quantity."""
    return {k: float(np.abs(a[k] - b[k]).max()) for k in COMPARED}


@cache
def _assembly(name: str) -> Assembly:
    return load_assembly(ASSEMBLY_SPECS[name])


@cache
def _multibody(name: str) -> dict[str, np.ndarray]:
    return run_multibody(_assembly(name))


@cache
def _reduced_tight(name: str) -> dict[str, np.ndarray]:
    return run_reduced(_assembly(name))[0]


ASSEMBLIES = list(ASSEMBLY_SPECS)


@pytest.mark.parametrize("name", ASSEMBLIES)
def test_reduced_plant_matches_multibody_plant(name: str) -> None:
    asm = _assembly(name)
    mbp = _multibody(name)
    red = _reduced_tight(name)

    # The check is only valid away from BallRpyJoint's gimbal lock, and only meaningful if the
    # assembly actually moved: the sub-aircraft tilt, the payload turns, the COM travels.
    assert np.abs(mbp["joint_pitch"]).max() < MAX_JOINT_PITCH
    # largest tilt of each sub-aircraft's thrust axis from world vertical over the run, deg
    tilt = [math.degrees(math.acos(np.clip(mbp["R_WB"][:, i, 2, 2], -1, 1).min())) for i in range(asm.n)]
    assert min(tilt) > 5.0, f"sub-aircraft tilts from vertical (deg): {tilt}"
    turn = math.degrees(math.acos(np.clip((np.trace(mbp["R_WP"][0].T @ mbp["R_WP"][-1]) - 1) / 2, -1, 1)))
    assert turn > 10.0, f"payload turned only {turn:.2f} deg"
    assert np.linalg.norm(mbp["p_WC"][-1] - mbp["p_WC"][0]) > 0.1

    # t = 0: the initial-condition mapping (p_WC = p_WPo + R_WP h_c, v_C = v_Po + w x R h_c) is
    # consistent with Drake's own COM of the n + 1 bodies.
    _assert_agree(mbp, red, f"\n{name}: max |multibody - reduced| over t in {SAMPLE_TIMES[0]}..{SAMPLE_TIMES[-1]} s")


def _assert_agree(mbp: dict[str, np.ndarray], red: dict[str, np.ndarray], label: str) -> None:
    """The same start to 1e-12, then every compared quantity within its tolerance (printed with ``label``)."""
    for k in COMPARED:
        np.testing.assert_allclose(mbp[k][0], red[k][0], rtol=0, atol=1e-12, err_msg=f"{label}: {k} at t=0")
    err = max_errors(mbp, red)
    print(f"{label}: " + ", ".join(f"{k} {v:.2e}" for k, v in err.items()))
    assert err["p_WC"] < TOL_POSITION, err
    assert err["R_WP"] < TOL_ROTATION, err
    assert err["R_WB"] < TOL_ROTATION, err
    assert err["v_WC"] < TOL_VELOCITY, err
    assert err["w_WP_P"] < TOL_ANGULAR_VELOCITY, err
    assert err["w_WB_B"] < TOL_ANGULAR_VELOCITY, err


def _with_inertia(asm: Assembly, M_t: np.ndarray) -> Assembly:
    """A copy whose eq. (1) uses the inertia ``M_t`` (the other derived quantities untouched)."""
    wrong = copy.copy(asm)
    object.__setattr__(wrong, "M_t", np.array(M_t, dtype=float))
    object.__setattr__(wrong, "M_t_inv", np.linalg.inv(M_t))
    return wrong


def _without_sub_masses(asm: Assembly) -> Assembly:
    """A copy whose eq. (1) divides the thrust by the payload mass m_0 instead of m_t."""
    wrong = copy.copy(asm)
    object.__setattr__(wrong, "m_t", asm.payload_mass)
    return wrong


WRONG_MODELS = {
    # the payload's inertia alone, without the sub-aircraft masses at l_i
    "payload_inertia_only": lambda a: _with_inertia(a, a.payload_inertia),
    # the sub-aircraft's own rotational inertias added to M_t (they do not belong: the joints are at the COMs)
    "plus_sub_inertias": lambda a: _with_inertia(a, a.M_t + sum(s.inertia for s in a.subs)),
    # the sub-aircraft masses left out of m_t in eq. (1)
    "payload_mass_only": _without_sub_masses,
}


@pytest.mark.parametrize("wrong", list(WRONG_MODELS))
@pytest.mark.parametrize("name", ASSEMBLIES)
def test_comparison_detects_a_wrong_model(name: str, wrong: str) -> None:
    """Sensitivity: a reduced plant with a wrong parameter disagrees by far more than the tolerance."""
    asm = _assembly(name)
    mbp = _multibody(name)
    bad, _ = run_reduced(WRONG_MODELS[wrong](asm), ic_assembly=asm)
    err = max_errors(mbp, bad)
    print(f"\n{name}, {wrong}: " + ", ".join(f"{k} {v:.2e}" for k, v in err.items()))
    if wrong == "payload_mass_only":
        assert err["p_WC"] > 100 * TOL_POSITION, err
        assert err["v_WC"] > 100 * TOL_VELOCITY, err
    else:
        assert err["R_WP"] > 100 * TOL_ROTATION, err
        assert err["w_WP_P"] > 100 * TOL_ANGULAR_VELOCITY, err


@pytest.mark.parametrize("name", ASSEMBLIES)
def test_default_integrator_settings_keep_the_plant_accurate(name: str) -> None:
    """The run loop's ``DEFAULT_SIMULATOR_CONFIG`` (Drake's SimulatorConfig, applied as ``ava sim`` applies it)."""
    from pydrake.systems.analysis import ApplySimulatorConfig

    def configure(sim: Simulator) -> None:
        ApplySimulatorConfig(config, sim)
        sim.Initialize()

    default, sim = run_reduced(_assembly(name), configure=configure)
    integ = sim.get_integrator()
    assert config.integration_scheme == "runge_kutta3" and not config.use_error_control
    assert integ.get_fixed_step_mode()
    assert integ.get_maximum_step_size() == pytest.approx(1.0 / 512.0, abs=0)
    settings = f"{config.integration_scheme}, fixed step {config.max_step_size:g} s"
    err = max_errors(_reduced_tight(name), default)
    print(f"\n{name}, defaults {settings}: " + ", ".join(f"{k} {v:.2e}" for k, v in err.items()))
    for k, v in err.items():
        assert v < TOL_DEFAULTS, f"{k}: {v:.3e} with {settings}"


# --------------------------------------------------------------------------- the joint stops


@cache
def _multibody_stops(name: str) -> dict[str, np.ndarray]:
    return run_multibody(_assembly(name), stops=True, times=STOP_SAMPLE_TIMES)


@cache
def _reduced_stops(name: str, stops: str = "full") -> dict[str, np.ndarray]:
    return run_reduced(_assembly(name), stops=stops, times=STOP_SAMPLE_TIMES)[0]


# slow: 61 / 77 / 157 s (prototype / quad4 / hex6, measured on one core), about half in either model,
# nearly all of it while a quadrotor is on its stop (at 1e-10: 30-40 steps per 1/128 s there, 2-6 off).
@pytest.mark.slow
@pytest.mark.parametrize("name", ASSEMBLIES)
def test_reduced_plant_with_joint_stops_matches_multibody_plant(name: str) -> None:
    """The stops' couple: JointStops into the reduced plant, stop_couples as applied forces into the MultibodyPlant."""
    asm = _assembly(name)
    mbp = _multibody_stops(name)
    red = _reduced_stops(name)
    cone = np.array([s.cone_half_angle for s in asm.subs])

    # Clear of gimbal lock (a thrust axis held within its 55 deg cone keeps |joint pitch| <= the tilt).
    assert np.abs(mbp["joint_pitch"]).max() < MAX_JOINT_PITCH
    # Not vacuous: every quadrotor pushed by its stop for a good share of the run, contact made more
    # than once, with a real couple. And the stops hold (so the couple pushes back: a couple of the
    # wrong sign, the same in both models, would pass the comparison but not this).
    push = np.linalg.norm(mbp["couple"], axis=2)  # [samples, n], N m
    fraction = (push > 0.0).mean(axis=0)
    overshoot = (mbp["tilt"] - cone).max(axis=0)
    print(
        f"\n{name}: pushed by the stop for {np.round(fraction, 2).tolist()} of the run, contacts made "
        f"{mbp['contacts'].tolist()}, peak couple {np.round(push.max(axis=0), 2).tolist()} N m, past the cone by "
        f"{np.round(np.degrees(overshoot), 2).tolist()} deg, max joint pitch "
        f"{math.degrees(np.abs(mbp['joint_pitch']).max()):.1f} deg"
    )
    assert fraction.min() > STOP_MIN_CONTACT_FRACTION, fraction
    assert fraction.mean() > STOP_MIN_MEAN_CONTACT_FRACTION, fraction
    assert mbp["contacts"].min() >= STOP_MIN_CONTACTS, mbp["contacts"]
    assert push.max(axis=0).min() > STOP_MIN_PEAK_COUPLE, push.max(axis=0)
    assert overshoot.max() < STOP_MAX_OVERSHOOT, np.degrees(overshoot)

    _assert_agree(mbp, red, f"{name}, stops: max |multibody - reduced| on the 1/128 s grid")


# slow: 27 s, plus the prototype's multibody run (~30 s) on a worker that has not cached it. One
# assembly: the reaction is wired the same way for every n.
@pytest.mark.slow
def test_comparison_detects_a_missing_stop_reaction() -> None:
    """Sensitivity: the stops' couple on the quadrotors only (no -sum tau_i on the platform) disagrees by far more."""
    mbp = _multibody_stops("prototype")
    bad = _reduced_stops("prototype", "no_reaction")
    err = max_errors(mbp, bad)
    print("\nprototype, no platform reaction: " + ", ".join(f"{k} {v:.2e}" for k, v in err.items()))
    assert err["R_WP"] > STOP_MIN_DETECTED * TOL_ROTATION, err
    assert err["w_WP_P"] > STOP_MIN_DETECTED * TOL_ANGULAR_VELOCITY, err
