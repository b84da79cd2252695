"""The central's FlightSupervisor alone, its inputs set by hand: every phase change at the time and with the reason
the module docstring states (hardware_interface/supervisor.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from ava_drake.errors import AvaInputError
from ava_drake.params import load_assembly
from ava_drake.rotations import rotmat_to_quat, rpy_to_rotmat
from ava_drake.state import payload_state
from hardware_interface.arming import Status
from hardware_interface.bridge import ARMING_CODES
from hardware_interface.ids import Mode
from hardware_interface.supervisor import FlightLimits, FlightPhase, FlightSupervisor

ASM = load_assembly("prototype")
PERIOD = 1.0 / 256.0
CODE = {s: i for i, s in enumerate(Status)}
HOME = np.array([0.0, 0.0, 0.148])


class Plan:
    """A stand-in flight plan: its phases, and the land_from calls it received."""

    def __init__(self, descend_at: float = 100.0):
        self.phases = {"descend": (descend_at, descend_at + 3.0), "landed": (descend_at + 3.0, descend_at + 5.0)}
        self.landings: list[tuple[float, np.ndarray, float, float]] = []

    def land_from(self, t0, p0, yaw0, speed):
        self.landings.append((t0, np.array(p0), yaw0, speed))


class Harness:
    def __init__(self, reallocatable: bool = False, limits: FlightLimits | None = None, plan: Plan | None = None):
        self.plan = plan or Plan()
        self.sup = FlightSupervisor(ASM, self.plan, HOME, period=PERIOD, reallocatable=reallocatable,
                                    arming_codes=ARMING_CODES, limits=limits)  # fmt: skip
        self.sim = Simulator(self.sup)
        self.ctx = self.sim.get_mutable_context()
        self.set(p=[0.0, 0.0, 1.0], fresh=1.0, links=[1, 1, 1], modes=[Mode.DISARMED] * 3, arming=Status.IDLE)
        self.sim.Initialize()

    def set(self, p=None, v=(0.0, 0.0, 0.0), yaw=0.0, fresh=None, links=None, modes=None, arming=None):
        if p is not None:
            q = rotmat_to_quat(rpy_to_rotmat(np.array([0.0, 0.0, yaw])))
            x = payload_state(np.asarray(p, float), q, np.asarray(v, float), np.zeros(3))
            self.sup.GetInputPort("payload_state").FixValue(self.ctx, x)
        if fresh is not None:
            self.sup.GetInputPort("estimate_status").FixValue(self.ctx, [0.0 if fresh else math.inf, fresh])
        if links is not None:
            self.sup.GetInputPort("link_health").FixValue(self.ctx, np.asarray(links, float))
        if modes is not None:
            self.sup.GetInputPort("node_modes").FixValue(self.ctx, np.asarray([int(m) for m in modes], float))
        if arming is not None:
            self.sup.GetInputPort("arming_status").FixValue(self.ctx, [float(CODE[arming])])

    def to(self, t: float) -> None:
        self.sim.AdvanceTo(t)

    def out(self, name: str) -> float:
        return float(self.sup.GetOutputPort(name).Eval(self.ctx)[0])

    @property
    def phase(self) -> FlightPhase:
        return self.sup.phase(self.ctx)

    def event(self, phase: FlightPhase) -> tuple[float, str]:
        t, why = next((t, why) for t, p, why in self.sup.events if p == phase)
        return t, why

    def flying(self) -> Harness:
        self.to(0.5)
        self.set(arming=Status.ARMED, modes=[Mode.ARMED] * 3)
        self.to(0.6)
        assert self.phase == FlightPhase.FLYING
        return self


def test_prearm_then_arming_then_flying_with_setpoints_only_once_every_node_acknowledged():
    h = Harness()
    h.to(0.49)
    assert h.phase == FlightPhase.PREARM and h.out("arm_request") == -1.0 and h.out("send_enable") == 0.0
    h.to(0.51)
    assert h.phase == FlightPhase.ARMING and h.out("arm_request") == float(Mode.ARMED)
    assert h.out("send_enable") == 0.0  # no setpoint before every node has acknowledged
    h.set(arming=Status.ARMED, modes=[Mode.ARMED] * 3)
    h.to(0.51 + 2 * PERIOD)
    assert h.phase == FlightPhase.FLYING and h.out("send_enable") == 1.0 and h.out("flight_status") == 2.0
    assert h.event(FlightPhase.FLYING)[1] == "every node acknowledged ARMED"


def test_a_refused_arming_aborts_and_disarms():
    h = Harness()
    h.to(0.6)
    h.set(arming=Status.ABORTED)
    h.to(0.6 + 2 * PERIOD)
    assert h.phase == FlightPhase.ABORTED
    assert h.out("arm_request") == float(Mode.DISARMED) and h.out("send_enable") == 0.0


def test_fmu_loss_cuts_the_setpoints_after_fmu_timeout_and_done_once_every_node_disarmed():
    h = Harness().flying()
    h.to(2.0)
    h.set(fresh=0.0)  # Drake runs the update at t = 2.0 on the next advance: it is the first that sees it stale
    h.to(2.5)
    t_cut, why = h.event(FlightPhase.CUT)
    # the last fresh sample was seen at 2.0 s - 1 period; lost at the first update more than 0.2 s after it
    assert 2.2 - PERIOD < t_cut <= 2.2 + 1e-9
    assert why == "FMU estimate lost for 0.2 s: setpoints cut, every node fails safe"
    assert h.out("send_enable") == 0.0 and h.out("arm_request") == float(Mode.ARMED)  # never a disarm in the air
    h.set(modes=[Mode.FAILSAFE, Mode.DISARMED, Mode.DISARMED])
    h.to(3.0)
    assert h.phase == FlightPhase.CUT  # one node still descending
    h.set(modes=[Mode.DISARMED] * 3)
    h.to(3.0 + 2 * PERIOD)
    assert h.phase == FlightPhase.DONE


def test_losing_one_of_three_nodes_cuts_every_setpoint_naming_it():
    h = Harness(reallocatable=False).flying()
    h.set(links=[1, 0, 1])
    h.to(1.0)
    assert h.phase == FlightPhase.CUT and h.out("send_enable") == 0.0
    assert h.event(FlightPhase.CUT)[1] == (
        "node 2 (sub2) lost and the others cannot fly without it: setpoints cut, every node fails safe"
    )
    assert h.plan.landings == []


def test_losing_a_node_the_others_can_fly_without_lands_on_the_others_where_it_is():
    h = Harness(reallocatable=True).flying()
    h.set(p=[0.3, -0.2, 1.4], yaw=0.5, links=[1, 1, 0])
    h.to(1.0)
    assert h.phase == FlightPhase.LANDING and h.out("send_enable") == 1.0
    assert h.event(FlightPhase.LANDING)[1] == "node 3 (sub3) lost: landing on the others"
    (t0, p0, yaw0, speed), *_ = h.plan.landings
    assert 0.6 < t0 <= 0.6 + 2 * PERIOD
    np.testing.assert_allclose(p0, [0.3, -0.2, 1.4], atol=1e-12)
    assert yaw0 == pytest.approx(0.5, abs=1e-12) and speed == 0.5


@pytest.mark.parametrize(
    ("p", "reason"),
    [
        ([4.01, 0.0, 1.0], "geofence: 4.01 m from home > 4 m: landing here"),
        ([0.0, 0.0, 3.01], "ceiling: z = 3.01 m > 3 m: landing here"),
    ],
)
def test_geofence_and_ceiling_make_the_central_land_where_it_is(p, reason):
    h = Harness().flying()
    h.set(p=[3.99, 0.0, 2.99])  # inside both: nothing happens
    h.to(1.0)
    assert h.phase == FlightPhase.FLYING
    h.set(p=p)
    h.to(1.1)
    assert h.phase == FlightPhase.LANDING and h.event(FlightPhase.LANDING)[1] == reason
    assert len(h.plan.landings) == 1 and h.plan.landings[0][3] == 0.5


def test_landed_for_land_time_in_the_plans_descent_disarms_then_done():
    h = Harness(plan=Plan(descend_at=1.0)).flying()
    h.set(p=HOME + [0, 0, 0.01], v=(0.0, 0.0, -0.05))  # on the ground and still, but before the plan's descent
    h.to(0.99)
    assert h.phase == FlightPhase.FLYING
    h.to(2.0 - 2 * PERIOD)  # still since 1.0 s (the first update in the descent): not yet 1 s
    assert h.phase == FlightPhase.FLYING
    h.to(2.0 + 2 * PERIOD)
    t, why = h.event(FlightPhase.DISARMING)
    assert 2.0 - 1e-9 <= t <= 2.0 + PERIOD + 1e-9 and why == "landed: disarming"
    assert h.out("arm_request") == float(Mode.DISARMED) and h.out("send_enable") == 0.0
    h.set(modes=[Mode.DISARMED] * 3)
    h.to(2.1)
    assert h.phase == FlightPhase.DONE


def test_moving_on_the_ground_is_not_landed():
    h = Harness(plan=Plan(descend_at=0.0)).flying()
    h.set(p=HOME, v=(0.15, 0.0, 0.0))  # sliding at 0.15 m/s > 0.1 m/s
    h.to(3.0)
    assert h.phase == FlightPhase.FLYING


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"radius": 0.0}, "flight limit radius = 0.0: must be a finite number > 0"),
        ({"ceiling": math.nan}, "flight limit ceiling = nan: must be a finite number > 0"),
        ({"arm_at": -1.0}, "flight limit arm_at = -1.0: must be a finite number of seconds >= 0"),
    ],
)
def test_bad_limits_are_refused_naming_them(kw, message):
    with pytest.raises(AvaInputError) as e:
        FlightLimits(**kw).validate()
    assert str(e.value) == message


def test_a_node_reporting_disarmed_in_flight_is_a_lost_node():
    h = Harness(reallocatable=False).flying()
    h.set(modes=[Mode.OFFBOARD, Mode.OFFBOARD, Mode.DISARMED])  # node 3 rebooted (or disarmed itself)
    h.to(1.0)
    assert h.phase == FlightPhase.CUT
    assert h.event(FlightPhase.CUT)[1].startswith("node 3 (sub3) lost and the others cannot fly without it")
