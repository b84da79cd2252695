"""The hot path's scalar kernels (issue #6) agree with the references they replace: Drake's rotation
conversions, the generic (backend-agnostic) equations of motion, per-signal disturbances."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.math import RollPitchYaw, RotationMatrix

from ava_drake import eom
from ava_drake.rotations import (
    cross3,
    quat_derivative,
    quat_multiply,
    quat_to_rotmat,
    quat_z_axes,
    rotmat_to_quat,
    rpy_to_rotmat,
)
from ava_drake.systems.disturbance import DisturbanceSource, DisturbanceSpec
from ava_drake.systems.sensor import NoiseSpec, PayloadStateSensor

RNG = np.random.default_rng(6)


def _quats(k: int) -> np.ndarray:
    q = RNG.normal(size=(k, 4))
    q[: k // 4, 0] = 0.0  # rotations by pi: the branches of Shepperd's method other than the trace's
    q[k // 4 : k // 2, 0] = 1e-3
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_rotmat_to_quat_matches_drake():
    for q in _quats(2000):
        R = quat_to_rotmat(q)
        ref = RotationMatrix(R).ToQuaternion().wxyz()
        ref = ref if ref[0] >= 0 else -ref
        got = rotmat_to_quat(R)
        if abs(ref[0]) < 1e-12:  # w = 0: q and -q are both canonical; compare the rotation
            np.testing.assert_allclose(quat_to_rotmat(got), R, atol=1e-14)
        else:
            np.testing.assert_allclose(got, ref, atol=1e-14)
        assert got[0] >= 0 and abs(np.linalg.norm(got) - 1) < 1e-15
        if abs(q[0]) > 1e-12:
            np.testing.assert_allclose(got, q * np.sign(q[0]), atol=1e-12)  # back to the quaternion it came from


def test_quaternion_kernels_match_drake_and_each_other():
    for q in _quats(500):
        R_drake = RotationMatrix(__import__("pydrake").common.eigen_geometry.Quaternion(q)).matrix()
        np.testing.assert_allclose(quat_to_rotmat(2.5 * q), R_drake, atol=1e-15)  # normalised first
    Q = _quats(50)
    np.testing.assert_allclose(quat_z_axes(3.0 * Q), np.array([quat_to_rotmat(q)[:, 2] for q in Q]), atol=1e-15)
    assert quat_z_axes(np.zeros((0, 4))).shape == (0, 3)
    a, b = RNG.normal(size=3), RNG.normal(size=3)
    np.testing.assert_allclose(cross3(a, b), np.cross(a, b), atol=1e-15)
    q, r, w = _quats(2)[0], _quats(2)[1], RNG.normal(size=3)
    np.testing.assert_allclose(quat_to_rotmat(quat_multiply(q, r)), quat_to_rotmat(q) @ quat_to_rotmat(r), atol=1e-14)
    qd = quat_derivative(q, w)  # q̇ = ½ q ⊗ (0, w)
    np.testing.assert_allclose(qd, 0.5 * quat_multiply(q, np.array([0.0, *w])), atol=1e-15)
    with pytest.raises(ValueError, match="cannot be normalised"):
        quat_to_rotmat(np.zeros(4))
    with pytest.raises(ValueError, match="cannot be normalised"):
        quat_to_rotmat(np.array([np.nan, 0, 0, 1.0]))


def test_rpy_to_rotmat_matches_drake():
    for rpy in RNG.uniform(-3.2, 3.2, size=(500, 3)):
        np.testing.assert_allclose(rpy_to_rotmat(rpy), RotationMatrix(RollPitchYaw(rpy)).matrix(), atol=1e-15)


def test_scalar_equations_of_motion_match_the_generic_ones():
    for _ in range(200):
        A = RNG.normal(size=(3, 3))
        J = A @ A.T + 0.1 * np.eye(3)
        Ji = np.linalg.inv(J)
        w, tau, d = RNG.normal(size=3), RNG.normal(size=3), RNG.normal(size=3)
        for dd in (None, d):
            ref = eom.sub_aircraft_angular_acceleration(J, Ji, w, tau, dd)
            got = eom.sub_aircraft_angular_acceleration_f(J.ravel(), Ji.ravel(), w.tolist(), tau.tolist(), dd)
            np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
        R = quat_to_rotmat(_quats(1)[0])
        F, t0, df, dt = (RNG.normal(size=3) for _ in range(4))
        for dfx, dtx in ((None, None), (df, dt)):
            a_ref, al_ref = eom.payload_accelerations(6.24, J, Ji, 9.81, R, w, F, t0, dfx, dtx)
            a, al = eom.payload_accelerations_f(6.24, J.ravel(), Ji.ravel(), 9.81, R.ravel(), w, F, t0, dfx, dtx)
            np.testing.assert_allclose(a, a_ref, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(al, al_ref, rtol=1e-12, atol=1e-12)


def test_vectorised_disturbance_equals_each_signal():
    d = DisturbanceSource(DisturbanceSpec(force_bound=3.0, torque_bound=0.3, sub_bound=1.5, seed=9), 5)
    for t in (0.0, 0.37, 12.5):
        np.testing.assert_allclose(d.wrench(t), np.concatenate([d._f(t), d._tau(t)]), atol=1e-15)
        np.testing.assert_allclose(d.sub(t), np.concatenate([s(t) for s in d._subs]), atol=1e-15)
        assert np.linalg.norm(d.wrench(t)[0:3]) <= 3.0 and np.linalg.norm(d.sub(t)[3:6]) <= 1.5


def test_held_sensor_noise_is_the_seeded_sample():
    s = PayloadStateSensor(NoiseSpec(position=0.01, attitude=0.005, seed=3))
    for k in (0, 0, 1, 7, 7, 0):
        np.testing.assert_array_equal(s._held_noise(k), np.random.default_rng([3, k]).normal(size=12) * s._sigma)


@pytest.mark.parametrize("n", [3, 7])
def test_scalar_wrench_matches_eqs_4_5(n):
    from ava_drake.bench import ring_assembly

    asm = ring_assembly(n)
    R = quat_to_rotmat(_quats(1)[0])
    Q = _quats(n) * RNG.uniform(0.5, 2.0, size=(n, 1))  # not normalised: the kernel normalises
    T = RNG.uniform(1.0, 40.0, size=n)
    states = np.concatenate([Q, RNG.normal(size=(n, 3))], axis=1).ravel()  # 7 per sub-aircraft
    F_ref, tau_ref = eom.wrench_from_thrust_vectors(asm.N, eom.thrust_vectors_P(R, quat_z_axes(Q), T))
    for q_subs in (states.tolist(), Q.ravel().tolist()):
        F, tau = eom.wrench_from_sub_attitudes_f(R.ravel().tolist(), q_subs, T.tolist(), asm.l_P.tolist())
        np.testing.assert_allclose(F, F_ref, rtol=1e-12, atol=1e-11)
        np.testing.assert_allclose(tau, tau_ref, rtol=1e-12, atol=1e-11)


@pytest.mark.parametrize(
    "envelope, status, fragment",
    [
        ({"max_sub_rate": 0.2}, "SUB_RATE_RUNAWAY", "rad/s > 0.2"),
        ({"max_angular_rate": 0.01}, "ANGULAR_RATE_RUNAWAY", "|w_0| ="),
    ],
)
def test_monitor_stops_with_the_reason(envelope, status, fragment):
    """The per-step monitor (one evaluation of the plant's sub-aircraft input) names what left the envelope."""
    from ava_drake.params import load_assembly
    from ava_drake.scenarios import load_scenario
    from ava_drake.simulation import run_simulation

    sc = load_scenario({"base": "large-attitude-error", "name": "tight", "envelope": envelope})
    r = run_simulation(load_assembly("prototype"), sc, duration=1.0)
    assert r.status.name == status and fragment in r.message, r.message
    assert 0.0 < r.sim_time < 1.0
    if status == "SUB_RATE_RUNAWAY":
        i = int(r.message.split("sub-aircraft ")[1].split(":")[0]) - 1
        assert np.linalg.norm(r.log["w_sub"][-1, i]) > 0.1  # the named one was spinning up (a step or two earlier)


@pytest.mark.parametrize("name", ["hover", "independent-6d"])
def test_reference_port_equals_the_trajectory_at_every_time(name):
    """A setpoint is computed once and cached; a moving reference follows time."""
    from pydrake.systems.analysis import Simulator

    from ava_drake.scenarios import load_scenario
    from ava_drake.systems.reference import ReferenceSource

    traj = load_scenario(name).trajectory
    src = ReferenceSource(traj)
    sim = Simulator(src)
    ctx = sim.get_mutable_context()
    for t in (0.0, 0.3, 2.7, 11.0):
        sim.AdvanceTo(t)
        np.testing.assert_allclose(src.get_output_port(0).Eval(ctx), traj.eval(t), rtol=0, atol=1e-15)
    moving = not np.allclose(traj.eval(0.0), traj.eval(2.7))
    assert moving == (name == "independent-6d")
