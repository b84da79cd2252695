"""The emulated node's arming and failsafe (``hardware_interface.node.NodeEmulator``), frame by frame.

One node in a small diagram on a private ``virtual`` channel; the test plays the central with the central codec
and feeds the node a fixed quadrotor state and a chosen height and vertical speed.
"""

from __future__ import annotations

import can
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from ava_drake.params import load_assembly
from ava_drake.systems.faults import descent_thrust_fraction
from hardware_interface.codec import Codec
from hardware_interface.node import NodeEmulator, NodeMode

ASM = load_assembly("prototype")
P = 1.0 / 256.0
HOVER = ASM.m_t * ASM.gravity / ASM.n  # N


class OneNode:
    def __init__(self, channel: str, vertical: tuple[float, float] | None, initial_mode=NodeMode.ARMED):  # noqa: ANN001
        self.central = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.codec = Codec(ASM, role="central")
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        b = DiagramBuilder()
        self.node = b.AddSystem(NodeEmulator(ASM, 0, self.bus, initial_mode=initial_mode))
        state = b.AddSystem(ConstantVectorSource([1.0, 0, 0, 0, 0, 0, 0]))
        thrust = b.AddSystem(ConstantVectorSource([HOVER]))
        b.Connect(state.get_output_port(), self.node.GetInputPort("sub_state"))
        b.Connect(thrust.get_output_port(), self.node.GetInputPort("thrust"))
        if vertical is not None:
            self.vertical = b.AddSystem(ConstantVectorSource(list(vertical)))
            b.Connect(self.vertical.get_output_port(), self.node.GetInputPort("vertical_estimate"))
        self.diagram = b.Build()
        self.sim = Simulator(self.diagram)
        self.sim.Initialize()
        self.k = 0

    def ctx(self):  # noqa: ANN201
        return self.node.GetMyContextFromRoot(self.sim.get_context())

    def mode(self) -> NodeMode:
        return NodeMode(int(self.node.GetOutputPort("mode").Eval(self.ctx())[0]))

    def thrust(self) -> float:
        return float(self.node.GetOutputPort("thrust_setpoint").Eval(self.ctx())[0])

    def setpoint(self, T: float) -> None:
        self.k = (self.k + 1) % 16
        self.central.send(self.codec.encode_setpoint(1, np.eye(3), T, self.k))

    def arm(self, mode: int) -> None:
        self.central.send(self.codec.encode_arm(1, mode, 0))

    def advance(self, dt: float) -> None:
        self.sim.AdvanceTo(self.sim.get_context().get_time() + dt)

    def close(self) -> None:
        self.central.shutdown()
        self.bus.shutdown()


@pytest.fixture
def node(request):  # noqa: ANN001, ANN201
    made = []

    def make(vertical=(1.0, 0.0), initial_mode=NodeMode.ARMED):  # noqa: ANN001, ANN202
        n = OneNode(f"node-{request.node.name}-{len(made)}", vertical, initial_mode)
        made.append(n)
        return n

    yield make
    for n in made:
        n.close()


def test_disarmed_node_ignores_setpoints_until_armed_and_a_disarm_kills(node):
    """Starting DISARMED: two setpoints are ignored (counted) and the thrust stays 0; ARM_MODE ARMED arms it;
    the next setpoint takes it to OFFBOARD at that thrust; ARM_MODE DISARMED in flight cuts the thrust to 0."""
    n = node(initial_mode=NodeMode.DISARMED)
    n.setpoint(15.0)
    n.advance(P)
    n.setpoint(15.0)
    n.advance(P)
    assert n.mode() is NodeMode.DISARMED and n.thrust() == 0.0 and n.node.ignored_disarmed == 2
    n.arm(1)
    n.advance(P)
    assert n.mode() is NodeMode.ARMED
    n.setpoint(15.0)
    n.advance(P)
    assert n.mode() is NodeMode.OFFBOARD and n.thrust() == pytest.approx(15.0, abs=40.0 / 4095)
    n.arm(0)
    n.advance(P)
    assert n.mode() is NodeMode.DISARMED and n.thrust() == 0.0
    assert [m.name for _, m in n.node.mode_log] == ["ARMED", "OFFBOARD", "DISARMED"]


def test_failsafe_descends_on_the_speed_error_and_lands_only_near_the_ground(node):
    """Setpoints stop: HOLD, then FAILSAFE at COM_OF_LOSS_T, whose thrust is the hover share times
    1 + 2 (−0.7 − v_z)/9.81 (at v_z = −0.3 m/s: 0.9185). Still at 1 m above home (held up by the others) it does
    not disarm however long it waits; still at 0.1 m it disarms 1 s after it came to rest there."""
    n = node(vertical=(1.0, -0.3))
    n.setpoint(20.0)
    n.advance(P)
    n.advance(1.2)
    assert n.mode() is NodeMode.FAILSAFE
    assert n.thrust() == pytest.approx(HOVER * (1 + 2 * (-0.7 + 0.3) / 9.81), rel=1e-12)
    assert descent_thrust_fraction(-0.3) == pytest.approx(0.918450560652395, rel=1e-12)
    high = node(vertical=(1.0, 0.0))  # still, but 1 m up
    high.setpoint(20.0)
    high.advance(P)
    high.advance(4.0)
    assert high.mode() is NodeMode.FAILSAFE
    low = node(vertical=(0.1, 0.0))  # still, 0.1 m up: on the ground
    low.setpoint(20.0)
    low.advance(P)
    low.advance(1.0 + 0.5)  # FAILSAFE from about 1.0 s; still from then on
    assert low.mode() is NodeMode.FAILSAFE
    low.advance(1.0)
    assert low.mode() is NodeMode.DISARMED and low.thrust() == 0.0
    t_fs, t_dis = [tm for tm, m in low.node.mode_log if m.name in ("FAILSAFE", "DISARMED")]
    assert t_dis - t_fs == pytest.approx(1.0, abs=2 * P)


def test_without_a_vertical_estimate_the_failsafe_holds_the_hover_share(node):
    n = node(vertical=None)
    n.setpoint(20.0)
    n.advance(P)
    n.advance(3.0)
    assert n.mode() is NodeMode.FAILSAFE and n.thrust() == pytest.approx(HOVER, rel=1e-12)
