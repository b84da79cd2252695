"""The closed loop's compiled kernels (issue #16, ``ava_drake.jit``) compute what their Python source computes.

Each kernel is numba's compilation of a Python function (``kernel.py_func``), whose helpers are the same plain
Python functions the rest of the code calls (``jitable``). The source is what the other tests check against PX4,
the paper and independent models; here the machine code is checked against the source, bit for bit, on random
inputs that reach every branch (saturated allocations, stops hit, attitude and rate ticks, failed motors, a
state outside the envelope). No fast-math, no fused multiply-add: equal, not close.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ava_drake.params import load_assembly
from ava_drake.rotations import quat_to_rotmat
from ava_drake.systems import allocator, joint_stops, motors, plant, px4, tlc
from ava_drake.systems.motors import MotorDynamics
from ava_drake.systems.px4 import _MEMORY_SIZE, Px4AttitudeController
from ava_drake.systems.tlc import TlcController
from diagrams import run as run_module

RNG = np.random.default_rng(16)
ASM = load_assembly("prototype")


def _unit_quaternions(k: int) -> np.ndarray:
    q = RNG.normal(size=(k, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _same(got, want) -> None:
    """Equal bit for bit (NaN where NaN), through tuples and arrays alike."""
    if isinstance(want, tuple):
        assert isinstance(got, tuple) and len(got) == len(want)
        for g, w in zip(got, want, strict=True):
            _same(g, w)
        return
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


@pytest.mark.parametrize("airmode", [0, 1, 2])
def test_px4_rate_tick_is_its_python_source(airmode):
    ctl = Px4AttitudeController(ASM, 0, 4.0)
    k = ctl._params.copy()
    k[px4._K_AIRMODE] = airmode
    saturated = 0
    for trial in range(300):
        m = np.zeros(_MEMORY_SIZE)
        m[0:24] = RNG.normal(scale=0.3, size=24)
        m[18:24] = RNG.integers(0, 2, size=6)  # saturation flags
        m[px4._TICK] = trial % 2  # attitude and rate ticks
        m[px4._INIT] = float(trial % 7 != 0)  # and the first tick
        m[px4._HELD_RATE : px4._HELD_RATE + 3] = RNG.normal(size=3)
        x = np.r_[_unit_quaternions(1)[0], RNG.normal(scale=4.0 if trial % 3 == 0 else 0.5, size=3)]
        t_sp = [math.nan, -1.0, 0.0, 40.0][trial % 4] if trial % 5 == 0 else float(RNG.uniform(0.0, 45.0))
        args = (m, x, _unit_quaternions(1)[0], t_sp, k)
        got, want = px4.px4_rate_tick(*args), px4.px4_rate_tick.py_func(*args)
        _same(got, want)
        saturated += int(got[px4._O_SAT] > 0.5)
    assert 30 < saturated < 270  # both the saturated and the unsaturated allocation were compared


def test_plant_derivatives_are_their_python_source():
    pd = plant.PayloadDynamics(ASM)
    sd = plant.SubAircraftAttitudeDynamics(ASM, 0)
    n = ASM.n
    for trial in range(200):
        x = np.r_[RNG.normal(size=3), _unit_quaternions(1)[0], RNG.normal(size=6)]
        subs = np.concatenate([np.r_[q, RNG.normal(size=3)] for q in _unit_quaternions(n)])
        d = RNG.normal(size=6) if trial % 2 else np.zeros(6)
        ts = RNG.normal(size=3) if trial % 3 else np.zeros(3)
        args = (x, subs, RNG.uniform(0, 20, n), d, ts, pd._m_t, pd._M_t_rows, pd._M_t_inv_rows, pd._g, pd._l_P)
        _same(plant.payload_derivatives(*args), plant.payload_derivatives.py_func(*args))
        xs = np.r_[_unit_quaternions(1)[0], RNG.normal(scale=3, size=3)]
        args = (xs, RNG.normal(size=3), ts, d[0:3], sd._J_rows, sd._J_inv_rows)
        _same(plant.sub_attitude_derivatives(*args), plant.sub_attitude_derivatives.py_func(*args))


def test_motor_tick_is_its_python_source():
    mot = MotorDynamics(ASM, np.full(ASM.n, 5.0), fail_times=[None, 0.5, None])
    for trial in range(200):
        s = RNG.uniform(0, 1, 4 * ASM.n)
        x = RNG.uniform(-0.2, 1.2, 4 * ASM.n)
        if trial % 10 == 0:
            x[RNG.integers(0, x.size)] = math.nan  # a non-finite command: motor off
        args = (s, x, float(RNG.uniform(0, 1)), mot._k)
        _same(motors.motor_tick(*args), motors.motor_tick.py_func(*args))
        _same(motors.motor_outputs(s, mot._k), motors.motor_outputs.py_func(s, mot._k))


def test_stops_inside_test_and_allocator_setpoints_are_their_python_source():
    stops = joint_stops.JointStops(ASM)
    headings = np.array([s.heading for s in ASM.subs])
    outside = 0
    for trial in range(300):
        x = np.r_[np.zeros(3), _unit_quaternions(1)[0], np.zeros(6)]
        q = np.tile(x[3:7], (ASM.n, 1)) + RNG.normal(scale=0.3, size=(ASM.n, 4))
        subs = np.concatenate([np.r_[qi / np.linalg.norm(qi), np.zeros(3)] for qi in q])
        got = joint_stops.every_axis_inside(x, subs, stops._cos_cone)
        assert got == joint_stops.every_axis_inside.py_func(x, subs, stops._cos_cone)
        outside += int(not got)
        Y = RNG.normal(scale=5.0, size=(ASM.n, 3))
        if trial % 10 == 0:
            Y[0] = 0.0  # no thrust: the platform normal
        R = np.ascontiguousarray(quat_to_rotmat(x[3:7]))
        _same(allocator.allocation_setpoints(Y, R, headings), allocator.allocation_setpoints.py_func(Y, R, headings))
    assert 30 < outside < 270


def test_tlc_step_and_the_envelope_check_are_their_python_source():
    ctl = TlcController(ASM)
    for trial in range(300):
        x = np.r_[RNG.normal(size=3), _unit_quaternions(1)[0], RNG.normal(size=6)]
        ref = np.r_[RNG.normal(size=9), _unit_quaternions(1)[0], RNG.normal(size=6)]
        args = (x, ref, RNG.normal(scale=0.1, size=3), RNG.normal(scale=0.1, size=3), 1 / 128, trial % 4 == 0, ctl._k)
        _same(tlc.tlc_step(*args), tlc.tlc_step.py_func(*args))
        subs = RNG.normal(scale=10.0, size=7 * ASM.n)
        if trial % 10 == 0:
            subs[RNG.integers(0, subs.size)] = math.inf
        args = (x * (1.0 if trial % 20 else math.nan), ref, subs, 2.0, 2.0, 25.0)
        _same(run_module.envelope_check(*args), run_module.envelope_check.py_func(*args))
