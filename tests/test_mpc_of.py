"""The offset-free MPC (``mpc-of``), the reference preview port and the MPC's deadline.

The offset-free MPC estimates a force/torque disturbance from the one-step prediction error of the
velocity and angular rate and plans to the steady-state input that holds the reference under it.
Checked against physics it does not see (the mass the controller does not know, times g), and against
the TLC on the paper's uncertain hover and on the nominal cases.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from ava_drake.metrics import comparison_metrics
from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from ava_drake.state import REFERENCE_SIZE, payload_state
from ava_drake.systems import ReferenceSource
from ava_drake.systems.statistics import OVERRUNS
from ava_drake.trajectories import setpoint
from diagrams import ExitStatus, build_diagram, run_simulation
from mpc import MpcController, MpcStepper
from mpc.config import MpcConfigError

ASM = load_assembly("prototype")


def _metrics(r) -> dict:
    s = r.controller_statistics
    return comparison_metrics(r.log, r.summary, r.sim_time, s.step_times, s.fallbacks)


@pytest.fixture(scope="module")
def hover_uncertain() -> dict:
    """Section 4.5's uncertain hover (20 s: steady from 10 s), once per controller."""
    sc = load_scenario("hover-uncertain").with_duration(20.0)
    return {c: run_simulation(ASM, sc, c) for c in ("tlc", "mpc", "mpc-of")}


@pytest.mark.slow
def test_mpc_of_removes_the_offset_of_the_uncertain_hover(hover_uncertain):
    """The plain MPC settles low (no integral action); mpc-of's steady errors are within 1.5x the TLC's."""
    m = {c: _metrics(r) for c, r in hover_uncertain.items()}
    for r in hover_uncertain.values():
        assert r.status is ExitStatus.COMPLETE
    tlc, plain, of = m["tlc"], m["mpc"], m["mpc-of"]
    # the claim about today: the plain MPC's steady position error is an offset, several times the TLC's
    assert plain["pos_rms_steady_m"] > 4 * tlc["pos_rms_steady_m"]
    assert of["pos_rms_steady_m"] <= 1.5 * tlc["pos_rms_steady_m"]
    assert of["att_rms_steady_deg"] <= 1.5 * tlc["att_rms_steady_deg"]
    # and the offset itself: the plain MPC's mean steady height error against mpc-of's
    steady = hover_uncertain["mpc"].log["t"] >= 10.0
    z_err = {c: float(np.mean(r.log["p0"][steady, 2] - r.log["p0_ref"][steady, 2])) for c, r in hover_uncertain.items()}
    assert z_err["mpc"] < -0.2  # m: settles low
    assert abs(z_err["mpc-of"]) < 0.02  # m


@pytest.mark.slow
def test_the_estimate_finds_the_mass_the_controller_does_not_know():
    """Hover with only a mass error (no wind, no noise): d̂_z converges to (m_believed − m_true) g.

    The MPC's model believes m_t; the plant carries 0.5 kg more, so the model's velocity prediction
    misses −0.5 g N of force. An independent figure: the estimate must find it within 2 % after 10
    time constants of its 1 rad/s bandwidth, and its horizontal force and torque must stay near 0."""
    base = load_scenario("hover")
    sc = replace(base, name="hover-heavy", added_mass=0.5, duration=12.0)
    ava = build_diagram(ASM, sc, "mpc-of")
    sim = Simulator(ava.diagram)
    sim.Initialize()
    sim.AdvanceTo(sc.duration)
    ctx = ava.controller.GetMyContextFromRoot(sim.get_context())
    d = ava.controller.GetOutputPort("disturbance_estimate").Eval(ctx)
    expected = -0.5 * ASM.gravity  # N, world z
    assert d[2] == pytest.approx(expected, rel=0.02)
    assert np.all(np.abs(d[0:2]) < 0.05 * abs(expected))
    # the added mass sits on the COM: no torque to find (what remains is the attitude lag's residue)
    assert np.all(np.abs(d[3:6]) < 0.02)  # N·m
    ava.close()


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["hover", "independent-6d"])
def test_mpc_of_stays_competent_on_the_nominal_cases(scenario):
    """On the nominal cases mpc-of keeps within 1.25x the TLC's RMS errors, as the plain MPC does."""
    sc = load_scenario(scenario)
    m = {c: _metrics(run_simulation(ASM, sc, c)) for c in ("tlc", "mpc-of")}
    assert m["mpc-of"]["pos_rms_m"] <= 1.25 * m["tlc"]["pos_rms_m"]
    assert m["mpc-of"]["att_rms_deg"] <= 1.25 * m["tlc"]["att_rms_deg"]
    assert m["mpc-of"]["fallbacks"] == 0


# --------------------------------------------------------------------- the preview port


def test_the_reference_source_previews_what_the_mpc_asks_for():
    """``reference_preview`` is the trajectory at t + the MPC's offsets, sample after sample."""
    sc = load_scenario("independent-6d")
    ctrl = MpcController(ASM)
    src = ReferenceSource(sc.trajectory, preview_offsets=ctrl.preview_offsets)
    ctx = src.CreateDefaultContext()
    ctx.SetTime(2.375)
    got = src.GetOutputPort("reference_preview").Eval(ctx).reshape(-1, REFERENCE_SIZE)
    assert got.shape == (2 * ctrl.N + 1, REFERENCE_SIZE)
    np.testing.assert_array_equal(got, sc.trajectory.eval_many(2.375 + ctrl.preview_offsets))
    np.testing.assert_array_equal(ctrl.preview_offsets[::2], ctrl.cfg.dt * np.arange(ctrl.N + 1))


def test_a_bad_preview_offset_is_refused():
    with pytest.raises(ValueError, match=r"preview_offsets \[-0.1\]: give one or more finite offsets >= 0 \(s\)"):
        ReferenceSource(setpoint(np.zeros(3)), preview_offsets=[-0.1])


def _one_update(ctrl: MpcController, preview: np.ndarray, reference: np.ndarray, x: np.ndarray) -> np.ndarray:
    ctx = ctrl.CreateDefaultContext()
    ctrl.GetInputPort("payload_state").FixValue(ctx, x)
    ctrl.GetInputPort("reference").FixValue(ctx, reference)
    ctrl.GetInputPort("reference_preview").FixValue(ctx, preview.reshape(-1))
    ctx.SetDiscreteState(ctrl.EvalUniquePeriodicDiscreteUpdate(ctx))
    return ctrl.GetOutputPort("wrench_command").Eval(ctx).copy()


def test_the_mpc_plans_from_the_port_and_holds_a_safe_mode_reference():
    """The plan comes from ``reference_preview``: a preview that climbs makes the MPC push up; the same
    preview with a ``reference`` that differs from its first sample (a safe mode took over) is ignored,
    and the held reference gives the hover wrench of a setpoint."""
    ctrl = MpcController(ASM)
    hold = setpoint(np.array([0.0, 0.0, 1.0]))
    climb = setpoint(np.array([0.0, 0.0, 1.5]))
    x = payload_state(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3))
    p_hold = ctrl.preview(hold, 0.0)
    p_climb = ctrl.preview(climb, 0.0)
    u_hold = _one_update(ctrl, p_hold, p_hold[0], x)
    u_climb = _one_update(ctrl, p_climb, p_climb[0], x)
    u_safe = _one_update(ctrl, p_climb, p_hold[0], x)
    assert u_hold[2] == pytest.approx(ASM.m_t * ASM.gravity, rel=1e-3)  # at the setpoint: the weight
    assert u_climb[2] > u_hold[2] + 1.0  # N: 0.5 m below its target, it pushes up
    np.testing.assert_allclose(u_safe, u_hold, rtol=0, atol=1e-9)


# --------------------------------------------------------------------- the deadline


def _deadline_loop(compute_delay, duration=0.25, target=None):
    """The MPC alone with a constant measured state, as a diagram, so its events run as in a simulation."""
    b = DiagramBuilder()
    ctrl = b.AddSystem(MpcController(ASM, compute_delay=compute_delay))
    target = setpoint(np.array([0.0, 0.0, 1.2])) if target is None else target
    src = b.AddSystem(ReferenceSource(target, preview_offsets=ctrl.preview_offsets))
    x = payload_state(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3))
    xs = b.AddSystem(ConstantVectorSource(x))
    b.Connect(xs.get_output_port(), ctrl.GetInputPort("payload_state"))
    b.Connect(src.GetOutputPort("reference"), ctrl.GetInputPort("reference"))
    b.Connect(src.GetOutputPort("reference_preview"), ctrl.GetInputPort("reference_preview"))
    d = b.Build()
    sim = Simulator(d)
    sim.Initialize()
    ctx = ctrl.GetMyContextFromRoot(sim.get_context())
    samples = []
    rate = ASM.px4.rate_period
    for k in range(1, int(round(duration / rate)) + 1):
        sim.AdvanceTo(k * rate)
        samples.append(ctrl.GetOutputPort("wrench_command").Eval(ctx).copy())
    stats = ctrl.GetOutputPort("controller_statistics").Eval(ctx)
    return np.array(samples), stats, ctrl


def test_a_fixed_compute_delay_applies_each_wrench_on_the_rate_tick_after_it():
    """With a 5 ms delay each new wrench reaches the output 3 rate ticks (3/512 s) after its update; without a
    delay at the update itself. The wrenches are the same, only later."""
    now, s0, ctrl = _deadline_loop(None)
    late, s1, _ = _deadline_loop(0.005)
    ticks = math.ceil(0.005 * 512)  # 3
    per = round(ctrl.period * 512)  # 8 rate ticks per MPC period
    # sample j holds the output at (j+1)/512 s; an update at k/64 s shows from sample 8k - 1 (undelayed)
    for k in range(1, 10):
        j = per * k - 1
        np.testing.assert_array_equal(late[j + ticks], now[j])
        np.testing.assert_array_equal(late[j + ticks - 1], now[j - 1])
    assert s0[OVERRUNS] == s1[OVERRUNS] == 0


def test_a_step_past_its_period_applies_the_previous_plans_next_input_and_is_counted():
    """A delay of a whole period overruns every step: the output is the previous plan's input for now, and
    the overruns are counted (one per periodic update). The reference moves (independent-6d's), so each
    step's plan differs from the one before."""
    moving = load_scenario("independent-6d").trajectory
    late, stats, ctrl = _deadline_loop(1 / 64, target=moving)
    steps = int(stats[0])
    assert stats[OVERRUNS] == steps - 1  # all but the initialisation update, which has no deadline
    # the previous plan at one period (half its 1/32 s step) is its first input: the wrench the undelayed run
    # applied one period earlier, while this step's own wrench is not applied
    now, _, _ = _deadline_loop(None, target=moving)
    per = round(ctrl.period * 512)
    np.testing.assert_allclose(late[2 * per :], now[per:-per], rtol=0, atol=1e-9)
    assert np.abs(late[2 * per :] - now[2 * per :]).max() > 1e-3  # N or N·m: and they do differ from now


def test_a_bad_compute_delay_is_refused_with_what_to_give():
    with pytest.raises(
        MpcConfigError, match=r"compute_delay 'soon': give None, a delay in seconds >= 0, or 'measured'"
    ):
        MpcController(ASM, compute_delay="soon")
    with pytest.raises(MpcConfigError, match=r"compute_delay -0.001: a delay must be a finite number of seconds >= 0"):
        MpcController(ASM, compute_delay=-0.001)


def test_the_stepper_needs_a_trajectory():
    with pytest.raises(MpcConfigError, match=r"MpcStepper: give the trajectory to preview \(the controller has none\)"):
        MpcStepper(MpcController(ASM))
