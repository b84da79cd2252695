"""The landing gear on the floor (``envelope.ground_contact``), touchdowns, and the flight plan that uses them.

Hand figures use the prototype's gear (``ava_drake/assemblies/prototype.yaml``): 3 feet 0.15 m below the COM,
k = 10 kN/m and c = 200 N s/m per foot, mu = 0.5, slip speed 0.05 m/s; m_t = 6.24 kg, g = 9.81 m/s^2.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import cached_run
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from ava_app.sil import run_sil
from ava_drake.errors import AssemblyError, AvaInputError
from ava_drake.metrics import tracking_errors
from ava_drake.params import load_assembly
from ava_drake.rotations import rotmat_to_rpy
from ava_drake.scenarios import ScenarioError, load_scenario
from ava_drake.state import payload_state
from ava_drake.systems import GroundContact, PayloadDynamics
from ava_drake.trajectories import FlightPlan
from diagrams import ExitStatus, build_diagram, run_simulation
from diagrams.run import DEFAULT_SIMULATOR_CONFIG

ASM = load_assembly("prototype")
GEAR = ASM.landing_gear
G = ASM.gravity
FEET_DROP = 0.15  # m, the prototype's feet below its COM


def free_platform(x0: np.ndarray, asm=ASM, duration: float = 3.0):
    """The payload dynamics on the floor with zero thrust (no controller, quadrotors level): the gear alone.
    Returns the final state and the GroundContact's last status."""
    b = DiagramBuilder()
    payload = b.AddSystem(PayloadDynamics(asm, x0))
    ground = b.AddSystem(GroundContact(asm, 0.0))
    level = np.tile([1.0, 0, 0, 0, 0, 0, 0], asm.n)
    b.Connect(b.AddSystem(ConstantVectorSource(level)).get_output_port(), payload.GetInputPort("sub_states"))
    b.Connect(b.AddSystem(ConstantVectorSource(np.zeros(asm.n))).get_output_port(), payload.GetInputPort("thrust"))
    b.Connect(payload.GetOutputPort("payload_state"), ground.GetInputPort("payload_state"))
    b.Connect(ground.GetOutputPort("ground_wrench"), payload.GetInputPort("disturbance_wrench"))
    d = b.Build()
    sim = Simulator(d)
    ApplySimulatorConfig(DEFAULT_SIMULATOR_CONFIG, sim)  # the runs' own integrator: RK3, fixed 1/512 s steps
    sim.AdvanceTo(duration)
    ctx = sim.get_context()
    x = payload.GetMyContextFromRoot(ctx).get_continuous_state_vector().CopyToVector()
    status = ground.GetOutputPort("contact_status").Eval(ground.GetMyContextFromRoot(ctx))
    wrench = ground.GetOutputPort("ground_wrench").Eval(ground.GetMyContextFromRoot(ctx))
    return x, status, wrench


def at(p, v=(0.0, 0.0, 0.0)) -> np.ndarray:
    return payload_state(np.asarray(p, float), np.array([1.0, 0, 0, 0]), np.asarray(v, float), np.zeros(3))


# ------------------------------------------------------------------------------------------ the gear alone


def test_resting_on_the_gear_sinks_m_g_over_3k_with_no_drift():
    """By hand: each foot carries m_t g / 3 = 20.40 N and sinks 20.40 / 10000 = 2.04 mm; nothing pushes sideways."""
    x0 = at([0.3, -0.2, FEET_DROP])  # feet just touching, at rest, away from the origin
    x, status, wrench = free_platform(x0)
    d_hand = ASM.m_t * G / (GEAR.n_feet * GEAR.stiffness)
    assert d_hand == pytest.approx(0.00204, abs=1e-5)
    assert FEET_DROP - x[2] == pytest.approx(d_hand, rel=0.01)
    assert status[0] == 3 and status[1] == pytest.approx(d_hand, rel=0.01)
    assert wrench[2] == pytest.approx(ASM.m_t * G, rel=1e-3)  # the floor carries the weight
    assert np.abs(x[0:2] - x0[0:2]).max() < 1e-9  # m: no lateral drift
    assert np.abs(x[7:13]).max() < 1e-6  # at rest
    assert np.abs(x[3:7] - [1, 0, 0, 0]).max() < 1e-9  # level


@pytest.mark.parametrize("mu", [0.25, 0.5])
def test_a_sliding_platform_stops_within_the_coulomb_distance(mu):
    """Sliding at 1 m/s on its gear, Coulomb friction mu N with N = m g decelerates at mu g: it stops after
    v^2 / (2 mu g) = 0.2039 m (mu 0.25) or 0.1019 m (mu 0.5). Only while the rear foot stays loaded: friction
    0.15 m below the COM moves m g mu 0.15 / 0.375 onto the front pair (x = 0.125 m; the rear foot at -0.25 m),
    so past mu = 0.83 the platform tips onto its front feet (mu = 1 stopped 12 % short). The regularisation
    below 0.05 m/s adds at most v_s^2 / (2 mu g) = 0.25 mm (linear decay instead of a constant deceleration),
    and the pitching transient shifts the normal forces briefly (measured -0.45 % at mu 0.5): tolerance
    1 % + 0.3 mm."""
    asm = load_assembly({"base": "prototype", "payload": {"landing_gear": {"friction": mu}}})
    d0 = asm.m_t * G / (3 * GEAR.stiffness)
    x, _, _ = free_platform(at([0.0, 0.0, FEET_DROP - d0], [1.0, 0.0, 0.0]), asm, duration=1.5)
    coulomb = 1.0**2 / (2 * mu * G)
    assert x[0] == pytest.approx(coulomb, rel=0.01, abs=3e-4)
    assert abs(x[1]) < 1e-9 and abs(x[7]) < 1e-3  # straight, and stopped


# ------------------------------------------------------------------------------------------ in the run loop


def drop_scenario(height: float, max_landing_speed: float = 10.0):
    """All motors cut at t = 0 with the feet ``height`` above the floor, ground contact on."""
    return load_scenario({
        "base": "hover", "initial": {"position": [0.0, 0.0, height + FEET_DROP], "rpy_deg": [0.0, 0.0, 0.0]},
        "reference": {"position": {"center": [0.0, 0.0, 1.0]}},
        "failures": [{"node": k, "time": 0.0} for k in (1, 2, 3)], "reallocate": False,
        "envelope": {"ground_contact": True, "max_landing_speed": max_landing_speed},
    })  # fmt: skip


def test_a_drop_touches_down_at_free_fall_speed_and_comes_to_rest_on_the_gear():
    """From 1 m (feet) with the motors cut at t = 0: sqrt(2 g h) = 4.43 m/s at the floor. The motors spin down with
    their 25 ms lag (thrust ~ speed^2: 12.5 ms), so the fall really starts from (t1, z1, v1), where the thrust
    drops below 0.1 % of the weight: free fall from there gives sqrt(v1^2 + 2 g h1); both within 2 %. Then the platform
    settles on its gear, sunk by m g / 3k (motors off)."""
    h = 1.0
    r = run_simulation(ASM, drop_scenario(h), duration=3.0)
    assert r.status is ExitStatus.COMPLETE, r.message  # the floor carries it: no stop at the floor
    tds = r.summary["touchdowns"]
    assert len(tds) >= 1
    td = tds[0]
    log = r.log
    k1 = int(np.argmax(log["thrust"].sum(axis=1) < 1e-3 * ASM.m_t * G))
    h1 = log["p0"][k1, 2] - FEET_DROP
    v_free = math.sqrt(log["v0"][k1, 2] ** 2 + 2 * G * h1)
    assert td["v_down"] == pytest.approx(v_free, rel=0.02)  # measured 4.424 vs 4.428 m/s
    assert td["v_down"] == pytest.approx(math.sqrt(2 * G * h), rel=0.02)  # 4.429 m/s: the spin-down costs 0.1 %
    assert td["t"] == pytest.approx(math.sqrt(2 * h / G), rel=0.04)  # 0.452 s plus the spin-down (measured 0.463)
    assert all(t["v_down"] < td["v_down"] for t in tds[1:])  # any bounce lands slower
    d_rest = ASM.m_t * G / (3 * GEAR.stiffness)
    assert FEET_DROP - log["p0"][-1, 2] == pytest.approx(d_rest, rel=0.02)  # at rest on the gear
    assert np.abs(log["v0"][-1]).max() < 1e-3


def test_a_fast_touchdown_is_a_crash_with_its_speed():
    """The same drop from 0.2 m: 1.98 m/s at the floor, faster than the default 1 m/s landing limit."""
    r = run_simulation(ASM, drop_scenario(0.2, 1.0), duration=2.0)
    assert r.status is ExitStatus.CRASHED, r.message
    v = r.summary["touchdowns"][-1]["v_down"]
    assert 1.0 < v < math.sqrt(2 * G * 0.2) * 1.01
    assert "touchdown at t = " in r.message and "limit 1 m/s" in r.message
    assert f"{v:.2f} m/s down" in r.message


def test_without_ground_contact_the_summary_has_no_touchdowns_and_the_floor_still_ends_the_run():
    sc = load_scenario({"base": "hover", "initial": {"position": [0.0, 0.0, 1.0]},
                        "failures": [{"node": k, "time": 0.0} for k in (1, 2, 3)], "reallocate": False})  # fmt: skip
    assert sc.envelope.ground_contact is False
    r = run_simulation(ASM, sc, duration=2.0)
    assert r.status is ExitStatus.CRASHED and "touchdowns" not in r.summary
    assert "ground_contact" not in r.ava.plant.systems


# ------------------------------------------------------------------------------------------ bad input


@pytest.mark.parametrize(
    ("gear", "match"),
    [
        ({"feet": [[0, 0, -0.1], [1, 0, -0.1]]}, r"'payload.landing_gear.feet' = .*at least 3"),
        ({"feet": [[0, 0, -0.1], [1, 0, -0.1], [2, 0, -0.1]]}, r"collinear seen from above"),
        ({"stiffness": -5.0}, r"'payload.landing_gear.stiffness' = -5.0: must be > 0 \(N/m per foot\)"),
        ({"slip_speed": 0.0}, r"'payload.landing_gear.slip_speed' = 0.0: must be > 0 \(m/s\)"),
        ({"spring": 1.0}, r"unknown key 'payload.landing_gear.spring'"),
    ],
)
def test_a_bad_landing_gear_is_refused_with_the_field_named(gear, match):
    with pytest.raises(AssemblyError, match=match):
        load_assembly({"base": "prototype", "payload": {"landing_gear": gear}})


def test_ground_contact_needs_a_gear_feet_above_the_floor_and_a_plant_that_has_it():
    no_gear = load_assembly({"base": "prototype", "payload": {"landing_gear": None}})
    assert no_gear.landing_gear is None
    sc = load_scenario("flight-independent-6d")
    with pytest.raises(AvaInputError, match=r"has no landing gear: ground contact needs payload.landing_gear"):
        build_diagram(no_gear, sc)
    with pytest.raises(AvaInputError, match=r"plant 'multibody' has no floor contact.*fly it with plant 'sim'"):
        build_diagram(ASM, sc, plant="multibody")
    sunk = load_scenario({"base": "flight-independent-6d", "initial": {"position": [0.0, 0.0, 0.1]}})
    with pytest.raises(AvaInputError, match=r"field 'initial.position' = \[0.0, 0.0, 0.1\]: .* 50.0 mm below"):
        build_diagram(ASM, sunk)
    with pytest.raises(ScenarioError, match=r"'envelope.ground_contact' = 'yes': must be true or false"):
        load_scenario({"base": "hover", "envelope": {"ground_contact": "yes"}})
    # the added mass moves the payload COM: the feet move with the platform (re-expressed from the new COM)
    heavy = ASM.with_added_mass(1.0, np.array([0.0, 0.0, 0.1]))
    assert heavy.landing_gear.feet_P[:, 2] == pytest.approx(GEAR.feet_P[:, 2] - 0.1 / 2.5)


# ------------------------------------------------------------------------------------------ the flight plan

INNER = load_scenario("independent-6d").trajectory
REST = np.array([0.0, 0.0, 0.148])


def plan() -> FlightPlan:
    return FlightPlan(INNER, REST, wait_time=2.0, climb_time=4.0, track_time=16.0, return_time=5.0, hover_height=1.0)


def test_flight_plan_phases_are_where_the_numbers_put_them():
    fp = plan()
    descend = 0.852 / 0.5 + 1.0  # m / (m/s) + one blend (s)
    want = {"ground": (0, 2), "climb": (2, 6), "track": (6, 22), "return": (22, 27), "descend": (27, 27 + descend),
            "landed": (27 + descend, math.inf)}  # fmt: skip
    assert list(fp.phases) == list(want)
    for name, (a, b) in want.items():
        assert fp.phases[name] == pytest.approx((a, b)), name
    for tau in (0.0, 3.3, 15.9):  # the track is the inner reference, shifted
        assert np.allclose(fp.eval(6.0 + tau), INNER.eval(tau), atol=1e-12)
    assert np.allclose(fp.eval(0.5)[0:3], REST) and np.allclose(fp.eval(100.0)[0:3], REST)
    assert np.allclose(fp.eval(24.0), fp.eval_many(np.array([24.0]))[0])


def _check_c2(fp: FlightPlan, ts) -> None:
    """Every output continuous at each t, and the analytic derivatives those of the position and attitude."""
    eps, h = 1e-7, 1e-4
    for t in ts:
        jump = np.abs(fp.eval(t - eps) - fp.eval(t + eps))
        assert jump[0:9].max() < 1e-5, (t, jump)  # p, v, a (C2 in position)
        assert jump[9:19].max() < 1e-5, (t, jump)  # q, w, alpha
        for s in (t - 2 * h, t + 2 * h):  # finite differences on either side agree with v and a
            r0, rm, rp = fp.eval(s), fp.eval(s - h), fp.eval(s + h)
            assert np.allclose((rp[0:3] - rm[0:3]) / (2 * h), r0[3:6], atol=1e-6)
            assert np.allclose((rp[3:6] - rm[3:6]) / (2 * h), r0[6:9], atol=1e-5)
            assert np.allclose((rp[13:16] - rm[13:16]) / (2 * h), r0[16:19], atol=1e-5)


def test_flight_plan_is_continuous_to_the_acceleration_at_every_phase_boundary():
    fp = plan()
    _check_c2(fp, [b for a, b in fp.phases.values() if math.isfinite(b)])
    v = fp.eval_many(np.linspace(0.0, 32.0, 6401))[:, 3:6]
    desc = fp.phases["descend"]
    ts = np.linspace(*desc, 1001)
    vz = fp.eval_many(ts)[:, 5]
    assert -vz.min() == pytest.approx(0.5, abs=1e-9)  # the landing speed, never faster
    assert np.isfinite(v).all()


def test_land_from_descends_level_at_its_speed_and_leaves_the_past_alone():
    fp, ref = plan(), plan()
    fp.land_from(10.0, np.array([0.5, 0.2, 1.3]), 0.3, speed=0.3)
    for t in np.linspace(0.0, 10.0 - 1e-9, 57):
        assert np.array_equal(fp.eval(t), ref.eval(t))
    assert fp.phases["track"] == (6.0, 10.0) and "return" not in fp.phases
    T = (1.3 - 0.148) / 0.3 + 1.0
    assert fp.phases["descend"] == pytest.approx((10.0, 10.0 + T))
    assert fp.phases["landed"][0] == pytest.approx(10.0 + T)
    ts = np.linspace(10.0, 10.0 + T + 2.0, 2001)
    R = fp.eval_many(ts)
    assert -R[:, 5].min() == pytest.approx(0.3, abs=1e-9) and R[:, 5].max() <= 0.0
    assert np.allclose(R[:, 0:2], [0.5, 0.2]) and R[-1, 2] == pytest.approx(0.148, abs=1e-12)
    assert np.allclose([rotmat_to_rpy(fp.rotation(t)) for t in ts[::100]], [0.0, 0.0, 0.3], atol=1e-12)
    _check_c2(fp, [10.0 + T])  # the descent's own end is smooth
    with pytest.raises(AvaInputError, match=r"speed = 0.8 m/s must be in \(0, 0.5\] m/s"):
        fp.land_from(12.0, np.array([0.5, 0.2, 1.0]), 0.3, speed=0.8)


def test_a_flight_plan_scenario_is_refused_with_the_field_named():
    base = {"base": "flight-independent-6d"}
    with pytest.raises(ScenarioError, match=r"'reference.flight_plan.landing_speed' = 0.7: must be at most 0.5"):
        load_scenario({**base, "reference": {"flight_plan": {"landing_speed": 0.7}}})
    with pytest.raises(ScenarioError, match=r"'reference.flight_plan.hover_height' = 0.1: must be above"):
        load_scenario({**base, "reference": {"flight_plan": {"hover_height": 0.1}}})
    with pytest.raises(ScenarioError, match=r"'reference.position' = .*takes nothing else"):
        load_scenario({**base, "reference": {"position": {"center": [0, 0, 1]}}})


# ------------------------------------------------------------------------------------------ whole flights


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x)))


@pytest.mark.slow
def test_a_whole_flight_takes_off_tracks_like_in_the_air_and_lands_softly_where_it_took_off():
    r = cached_run("prototype", "flight-independent-6d")
    air = cached_run("prototype", "independent-6d", 16.0)  # the same inner reference from rest at its start
    assert r.status is ExitStatus.COMPLETE, r.message
    fp = r.ava.scenario.trajectory
    t, p = r.log["t"], r.log["p0"]
    e_p, e_R = tracking_errors(r.log)
    a, b = fp.phases["track"]
    m = (t >= a) & (t < b)
    ea_p, ea_R = tracking_errors(air.log)
    ma = air.log["t"] < b - a
    # measured: flight 0.01081 m / 0.09384 deg, in the air 0.01077 m / 0.09383 deg (the climb ends at rest, so the
    # track starts as the in-air run does; what remains is the integrators' state after the climb): within 5 %
    assert rms(e_p[m]) <= 1.05 * rms(ea_p[ma]), (rms(e_p[m]), rms(ea_p[ma]))
    assert rms(e_R[m]) <= 1.05 * rms(ea_R[ma]), (rms(e_R[m]), rms(ea_R[ma]))
    assert p[:, 2].max() > 1.3  # it flew
    # on the ground before take-off: still resting on its gear (no touchdown: it never left by 2 cm)
    g = t < fp.phases["ground"][1]
    assert p[g, 2].max() < 0.148 + 0.02
    tds = r.summary["touchdowns"]
    assert len(tds) >= 1
    d0, d1 = fp.phases["descend"]
    assert d0 < tds[0]["t"] < d1 + 1.0  # the first touchdown is the landing
    assert max(td["v_down"] for td in tds) <= 0.5  # measured 0.074 m/s
    # at rest within 2 cm of the landing spot (the rest pose), level
    assert np.linalg.norm(p[-1] - REST) < 0.02
    assert np.abs(r.log["v0"][-1]).max() < 0.01
    assert e_R[-1] < 0.5


@pytest.mark.slow
def test_the_can_sil_plant_stands_on_the_gear_and_takes_off():
    """The CAN SIL plant reuses the simulated plant, gear included: 2 s on the ground, then 2 s of the climb."""
    sc = load_scenario("flight-independent-6d")
    r = run_sil(ASM, sc, "tlc", duration=4.0)
    assert r.status is ExitStatus.COMPLETE, r.message
    assert "ground_contact" in r.ava.plant.systems
    t, z = r.log["t"], r.log["p0"][:, 2]
    assert z[t < 2.0].min() > 0.148 - 0.003  # resting, not sinking
    assert abs(z[-1] - sc.trajectory.position(t[-1])[2]) < 0.05  # climbing with the reference
