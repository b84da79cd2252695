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
from pydrake.multibody.plant import ExternallyAppliedSpatialForce, MultibodyPlant
from pydrake.multibody.tree import BallRpyJoint, FixedOffsetFrame, RotationalInertia, SpatialInertia
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Multiplexer

from ava_drake.params import Assembly, load_assembly
from ava_drake.rotations import quat_to_rotmat, rotmat_to_quat
from ava_drake.state import SUB_Q, SUB_W, P, Q, V, W, payload_state, sub_state
from ava_drake.systems.plant import PayloadDynamics, SubAircraftAttitudeDynamics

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


def _sample(sim: Simulator, read) -> dict[str, np.ndarray]:
    """Advance ``sim`` through SAMPLE_TIMES and stack the ``read(context)`` dicts."""
    out: dict[str, list] = {}
    for t in SAMPLE_TIMES:
        if t > sim.get_context().get_time():
            sim.AdvanceTo(t)
        for k, v in read(sim.get_context()).items():
            out.setdefault(k, []).append(np.asarray(v, dtype=float))
    return {k: np.array(v) for k, v in out.items()}


def _configure_tight(sim: Simulator) -> None:
    integ = ResetIntegratorFromFlags(sim, TIGHT_SCHEME, TIGHT_MAX_STEP)
    integ.set_target_accuracy(TIGHT_ACCURACY)
    sim.Initialize()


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


def _rotational_inertia(I: np.ndarray) -> RotationalInertia:
    return RotationalInertia(I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2])


def run_multibody(assembly: Assembly, seed: int = SEED) -> dict[str, np.ndarray]:
    """Simulate the MultibodyPlant of the assembly; the samples in the reduced plant's quantities."""
    exc = Excitation(assembly, seed)
    ic = InitialConditions(assembly, seed)
    builder = DiagramBuilder()
    plant = builder.AddSystem(MultibodyPlant(time_step=0.0))
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, -assembly.gravity])
    payload = plant.AddRigidBody(
        "payload",
        SpatialInertia.MakeFromCentralInertia(
            assembly.payload_mass, np.zeros(3), _rotational_inertia(assembly.payload_inertia)
        ),
    )
    bodies, joints = [], []
    for i, sub in enumerate(assembly.subs):
        body = plant.AddRigidBody(
            sub.name, SpatialInertia.MakeFromCentralInertia(sub.mass, np.zeros(3), _rotational_inertia(sub.inertia))
        )
        F = plant.AddFrame(FixedOffsetFrame(f"joint_{i}", payload.body_frame(), RigidTransform(sub.h_P)))
        joints.append(plant.AddJoint(BallRpyJoint(f"ball_{i}", F, body.body_frame())))
        bodies.append(body)
    plant.Finalize()
    assert plant.num_positions() == 7 + 3 * assembly.n and plant.num_velocities() == 6 + 3 * assembly.n

    forces = builder.AddSystem(ThrustAndTorque(bodies, exc))
    builder.Connect(plant.get_body_poses_output_port(), forces.get_input_port(0))
    builder.Connect(forces.get_output_port(0), plant.get_applied_spatial_force_input_port())
    diagram = builder.Build()

    sim = Simulator(diagram)
    ctx = plant.GetMyMutableContextFromRoot(sim.get_mutable_context())
    plant.SetFreeBodyPose(ctx, payload, RigidTransform(ic.R_WP, ic.p_WPo))
    plant.SetFreeBodySpatialVelocity(ctx, payload, SpatialVelocity(w=ic.w_WP_W, v=ic.v_WPo))
    R_PW = ic.R_WP.inverse().matrix()
    for i, joint in enumerate(joints):
        joint.set_angles(ctx, RollPitchYaw(ic.R_PB[i]).vector())
        joint.set_angular_velocity(ctx, R_PW @ (ic.w_WB_W[i] - ic.w_WP_W))  # w_FM_F, F parallel to P
    _configure_tight(sim)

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
        return out

    return _sample(sim, read)


# --------------------------------------------------------------------------- the reduced model


def run_reduced(assembly: Assembly, configure=_configure_tight, seed: int = SEED, ic_assembly: Assembly | None = None):
    """Simulate PayloadDynamics + SubAircraftAttitudeDynamics; ``configure(simulator)`` sets the integrator.

    ``ic_assembly`` (default ``assembly``) is the true assembly the initial conditions and inputs
    are drawn for, so that a wrongly parametrised plant starts from the same state.
    """
    truth = assembly if ic_assembly is None else ic_assembly
    exc = Excitation(truth, seed)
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

    return _sample(sim, read), sim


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
    for k in COMPARED:
        np.testing.assert_allclose(mbp[k][0], red[k][0], rtol=0, atol=1e-12, err_msg=f"{name} {k} at t=0")

    err = max_errors(mbp, red)
    print(
        f"\n{name}: max |multibody - reduced| over t in {SAMPLE_TIMES[0]}..{SAMPLE_TIMES[-1]} s: "
        + ", ".join(f"{k} {v:.2e}" for k, v in err.items())
    )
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

    from diagrams.run import DEFAULT_SIMULATOR_CONFIG as config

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
