"""The plant sides the builder can wire: their port bundle (``PlantPorts``) and the simulated plant.

``add_simulated_plant`` is the paper's Figure 3 below the allocator: per sub-aircraft a PX4 attitude
controller and attitude dynamics (eq. 3), the payload dynamics (eqs. 1-2, 4-5), and (on by default,
``joint_stops`` in the scenario) the joints' stops coupling each quadrotor to the platform at its cone, and (off by
default, ``envelope.ground_contact``) the floor under the landing gear. The CAN plant (``diagrams.can_plant``) reuses it
for the emulated nodes' side in SIL.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydrake.systems.framework import DiagramBuilder, InputPort, OutputPort
from pydrake.systems.primitives import Adder, Demultiplexer, Multiplexer

from ava_drake.errors import AvaInputError
from ava_drake.params import Assembly
from ava_drake.rotations import quat_to_rotmat, rotmat_to_quat
from ava_drake.scenarios import Scenario
from ava_drake.state import Q, sub_state
from ava_drake.systems import (
    DisturbanceSource,
    GroundContact,
    JointStops,
    MotorDynamics,
    PayloadDynamics,
    Px4AttitudeController,
    SubAircraftAttitudeDynamics,
)
from ava_drake.systems.ground import lowest_foot_height


@dataclass
class PlantPorts:
    """What a plant side offers the controller side (and the recorder/visualiser)."""

    attitude_command: InputPort  # 4n: q_WB_d per sub-aircraft
    thrust_command: InputPort  # n: T_i, N
    payload_state: OutputPort  # 13: the payload state the controller side measures
    sub_states: OutputPort | None = None  # 7n, when the plant exposes them
    thrust: OutputPort | None = None  # n, applied thrust, N
    torque: OutputPort | None = None  # 3n, applied torques, N·m
    systems: dict[str, Any] = field(default_factory=dict)
    stop_torque: OutputPort | None = None  # 3n, the joint stops' couple on each quadrotor, N·m, world
    true_payload_state: OutputPort | None = None  # 13: the plant's own state when it differs from payload_state
    closers: list[Callable[[], None]] = field(default_factory=list)  # called by AvaDiagram.close()
    link_health: OutputPort | None = None  # n: 1 while a node's telemetry is fresh (the CAN bridge)
    motor_thrust: OutputPort | None = None  # 4n, N, each motor's thrust
    allocation_saturated: OutputPort | None = None  # n: 1 while a sub-aircraft's PX4 allocation clips


START_PENETRATION_LIMIT = 0.01  # m: a foot may start this far into the floor (resting sinks the prototype's 2 mm)
START_CLEARANCE = 0.001  # m: a foot starting at most this far above the floor starts resting on it (motors idle)


def check_feet_above_floor(asm: Assembly, scenario: Scenario, ground: GroundContact) -> None:
    """With ground contact the feet, not the COM, must start on or above the floor: refuse a start with a foot
    more than ``START_PENETRATION_LIMIT`` below it (the penalty spring would launch the platform)."""
    x0 = scenario.initial_payload_state()
    depth = scenario.envelope.ground_height - min(ground.foot_heights(x0))
    if depth > START_PENETRATION_LIMIT:
        raise AvaInputError(
            f"{scenario.source}: field 'initial.position' = {scenario.initial_position.tolist()}: with "
            f"envelope.ground_contact a foot of assembly '{asm.name}' starts {depth * 1000:.1f} mm below the floor "
            f"(envelope.ground_height = {scenario.envelope.ground_height:g} m, at most "
            f"{START_PENETRATION_LIMIT * 1000:g} mm allowed); start higher, e.g. resting on the gear"
        )


def resting_on_gear(asm: Assembly, scenario: Scenario) -> bool:
    """Whether the scenario starts with ground contact and a foot on the floor (within ``START_CLEARANCE``)."""
    if not scenario.envelope.ground_contact:
        return False
    low = lowest_foot_height(asm, scenario.initial_payload_state()) - scenario.envelope.ground_height
    return low <= START_CLEARANCE


def add_ground_contact(builder: DiagramBuilder, asm: Assembly, scenario: Scenario, payload: Any, dist: Any) -> Any:
    """The floor under the landing gear (:class:`GroundContact`), its wrench summed with any disturbance's into the
    payload's ``disturbance_wrench`` (a Drake ``Adder``). Returns the GroundContact."""
    ground = builder.AddNamedSystem("ground_contact", GroundContact(asm, scenario.envelope.ground_height))
    check_feet_above_floor(asm, scenario, ground)
    builder.Connect(payload.GetOutputPort("payload_state"), ground.GetInputPort("payload_state"))
    if dist is None:
        builder.Connect(ground.GetOutputPort("ground_wrench"), payload.GetInputPort("disturbance_wrench"))
        return ground
    adder = builder.AddNamedSystem("payload_wrench_sum", Adder(2, 6))
    builder.Connect(dist.GetOutputPort("disturbance_wrench"), adder.get_input_port(0))
    builder.Connect(ground.GetOutputPort("ground_wrench"), adder.get_input_port(1))
    builder.Connect(adder.get_output_port(0), payload.GetInputPort("disturbance_wrench"))
    return ground


def initial_sub_states(assembly: Assembly, payload_state: np.ndarray) -> list[np.ndarray]:
    """Each quadrotor starts level with the platform, at its heading, at rest."""
    R_WP = quat_to_rotmat(payload_state[Q])
    out = []
    for s in assembly.subs:
        c, si = np.cos(s.heading), np.sin(s.heading)
        Rz = np.array([[c, -si, 0.0], [si, c, 0.0], [0.0, 0.0, 1.0]])
        out.append(sub_state(rotmat_to_quat(R_WP @ Rz), np.zeros(3)))
    return out


@dataclass
class Actuation:
    """The sub-aircraft's own flight controllers (PX4) and their motors, for any plant side.

    ``thrust`` (n, N) and ``torque`` (3n, N·m, each in its body frame FLU) are what the motors produce: the plant
    side (reduced or multibody) applies exactly these.
    """

    attitude_command: InputPort | None  # 4n: q_WB_d per sub-aircraft (None with external setpoints)
    thrust_command: InputPort | None  # n: T_i, N (None with external setpoints)
    thrust: OutputPort  # n, N, applied along each body's +z
    torque: OutputPort  # 3n, N·m, body frame of each sub-aircraft
    controllers: list[Any]  # the Px4AttitudeController of each sub-aircraft
    motors: Any = None  # the MotorDynamics of all of them
    motor_thrust: OutputPort | None = None  # 4n, N, each motor's thrust
    allocation_saturated: OutputPort | None = None  # n: 1 while a PX4 allocation clips (torque setpoint not met)
    thrust_demux: Any = None  # per sub-aircraft thrust (output i: 1, N), e.g. for the CAN nodes' telemetry


def hover_thrusts(asm: Assembly, payload_state: np.ndarray) -> np.ndarray:
    """N: each sub-aircraft's share of the hover wrench by N⁺ (eq. 26) at this attitude: where the motors start."""
    F_P = quat_to_rotmat(payload_state[Q]).T @ np.array([0.0, 0.0, asm.m_t * asm.gravity])
    Y = asm.N_pinv @ np.concatenate([F_P, np.zeros(3)])
    return np.linalg.norm(Y.reshape(asm.n, 3), axis=1)


def actuated_plant_ports(
    act: Actuation, payload_state: OutputPort, sub_states: OutputPort, stops: Any, dist: Any, **systems: Any
) -> PlantPorts:
    """The ``PlantPorts`` of a plant side flown by ``act`` (its PX4s and motors), with its stops and disturbance;
    ``systems`` adds the plant's own (``payload``, ``sub_dynamics``, ...)."""
    return PlantPorts(
        attitude_command=act.attitude_command,
        thrust_command=act.thrust_command,
        payload_state=payload_state,
        sub_states=sub_states,
        thrust=act.thrust,
        torque=act.torque,
        systems={
            **systems,
            "sub_controllers": act.controllers,
            "motors": act.motors,
            "thrust_demux": act.thrust_demux,
            "disturbance": dist,
            "joint_stops": stops,
        },
        stop_torque=None if stops is None else stops.GetOutputPort("stop_torque"),
        motor_thrust=act.motor_thrust,
        allocation_saturated=act.allocation_saturated,
    )


def add_sub_aircraft_actuation(
    builder: DiagramBuilder,
    asm: Assembly,
    scenario: Scenario,
    sub_states: OutputPort,
    external_setpoints: bool = False,
) -> Actuation:
    """Per sub-aircraft: the PX4 attitude and rate controller and control allocation fed by its ``sub_state`` (from
    ``sub_states``, 7n), then one :class:`MotorDynamics` for all motors; they start at the hover thrust.

    With ``external_setpoints`` the controllers' ``attitude_setpoint`` / ``thrust_setpoint`` inputs are left for
    the caller to connect (the CAN plant's emulated nodes drive them). A scenario's failure cuts that sub-aircraft's
    motors at its time."""
    n = asm.n
    x0 = scenario.initial_payload_state()
    t0 = hover_thrusts(asm, x0)
    if resting_on_gear(asm, scenario):  # armed on the ground: the motors idle and the gear carries the weight
        t0 = asm.thrust_min.copy()
    if not external_setpoints:
        att_demux = builder.AddNamedSystem("attitude_command_demux", Demultiplexer(4 * n, 4))
        thr_demux = builder.AddNamedSystem("thrust_command_demux", Demultiplexer(n, 1))
    state_demux = builder.AddNamedSystem("sub_state_demux", Demultiplexer(7 * n, 7))
    builder.Connect(sub_states, state_demux.get_input_port(0))
    cmd_mux = builder.AddNamedSystem("motor_command_mux", Multiplexer([4] * n))
    sat_mux = builder.AddNamedSystem("allocation_saturated_mux", Multiplexer([1] * n))
    ctrls, fails = [], []
    for i in range(n):
        fail = [f.time for f in scenario.failures if f.node_id == asm.subs[i].node_id]
        fails.append(min(fail) if fail else None)
        ctl = builder.AddNamedSystem(f"sub{i}_attitude_controller", Px4AttitudeController(asm, i, float(t0[i])))
        if not external_setpoints:
            builder.Connect(att_demux.get_output_port(i), ctl.GetInputPort("attitude_setpoint"))
            builder.Connect(thr_demux.get_output_port(i), ctl.GetInputPort("thrust_setpoint"))
        builder.Connect(state_demux.get_output_port(i), ctl.GetInputPort("sub_state"))
        builder.Connect(ctl.GetOutputPort("motor_command"), cmd_mux.get_input_port(i))
        builder.Connect(ctl.GetOutputPort("allocation_saturated"), sat_mux.get_input_port(i))
        ctrls.append(ctl)
    motors = builder.AddNamedSystem("motors", MotorDynamics(asm, t0, fails))
    builder.Connect(cmd_mux.get_output_port(0), motors.GetInputPort("motor_command"))
    thrust_demux = builder.AddNamedSystem("thrust_demux", Demultiplexer(n, 1))
    builder.Connect(motors.GetOutputPort("thrust"), thrust_demux.get_input_port(0))
    return Actuation(
        attitude_command=None if external_setpoints else att_demux.get_input_port(0),
        thrust_command=None if external_setpoints else thr_demux.get_input_port(0),
        thrust=motors.GetOutputPort("thrust"),
        torque=motors.GetOutputPort("torque"),
        controllers=ctrls,
        motors=motors,
        motor_thrust=motors.GetOutputPort("motor_thrust"),
        allocation_saturated=sat_mux.get_output_port(0),
        thrust_demux=thrust_demux,
    )


def add_simulated_plant(
    builder: DiagramBuilder, asm: Assembly, scenario: Scenario, external_setpoints: bool = False, **options: Any
) -> PlantPorts:
    """The simulated plant: PX4 attitude controllers, sub-aircraft dynamics, payload dynamics.

    With ``external_setpoints`` the PX4 controllers' ``attitude_setpoint`` / ``thrust_setpoint``
    inputs are left for the caller to connect (the CAN plant's emulated nodes drive them) and
    the returned command ports are None.
    """
    if options:
        raise AvaInputError(f"plant 'sim' takes no options; got {sorted(options)}")
    n = asm.n
    x0 = scenario.initial_payload_state()
    payload = builder.AddNamedSystem("payload_dynamics", PayloadDynamics(asm, x0))
    sub_mux = builder.AddNamedSystem("sub_states_mux", Multiplexer([7] * n))
    torque_demux = builder.AddNamedSystem("torque_demux", Demultiplexer(3 * n, 3))
    dist = None
    if scenario.disturbance.active:
        dist = builder.AddNamedSystem("disturbance", DisturbanceSource(scenario.disturbance, n))
        if not scenario.envelope.ground_contact:
            builder.Connect(dist.GetOutputPort("disturbance_wrench"), payload.GetInputPort("disturbance_wrench"))
        sub_dist_demux = builder.AddNamedSystem("sub_disturbance_demux", Demultiplexer(3 * n, 3))
        builder.Connect(dist.GetOutputPort("sub_disturbance"), sub_dist_demux.get_input_port(0))
    ground = add_ground_contact(builder, asm, scenario, payload, dist) if scenario.envelope.ground_contact else None
    subs = []
    for i, xs0 in enumerate(initial_sub_states(asm, x0)):
        dyn = builder.AddNamedSystem(f"sub{i}_attitude_dynamics", SubAircraftAttitudeDynamics(asm, i, xs0))
        builder.Connect(torque_demux.get_output_port(i), dyn.GetInputPort("torque"))
        builder.Connect(dyn.GetOutputPort("sub_state"), sub_mux.get_input_port(i))
        if dist is not None:
            builder.Connect(sub_dist_demux.get_output_port(i), dyn.GetInputPort("disturbance"))
        subs.append(dyn)
    act = add_sub_aircraft_actuation(builder, asm, scenario, sub_mux.get_output_port(0), external_setpoints)
    builder.Connect(act.torque, torque_demux.get_input_port(0))
    builder.Connect(sub_mux.get_output_port(0), payload.GetInputPort("sub_states"))
    builder.Connect(act.thrust, payload.GetInputPort("thrust"))
    stops = None
    if scenario.joint_stops:  # the cones as hard stops: a couple between each quadrotor and the platform
        stops = builder.AddNamedSystem("joint_stops", JointStops(asm))
        builder.Connect(payload.GetOutputPort("payload_state"), stops.GetInputPort("payload_state"))
        builder.Connect(sub_mux.get_output_port(0), stops.GetInputPort("sub_states"))
        builder.Connect(stops.GetOutputPort("platform_stop_torque"), payload.GetInputPort("platform_stop_torque"))
        stop_demux = builder.AddNamedSystem("stop_torque_demux", Demultiplexer(3 * n, 3))
        builder.Connect(stops.GetOutputPort("stop_torque"), stop_demux.get_input_port(0))
        for i, dyn in enumerate(subs):
            builder.Connect(stop_demux.get_output_port(i), dyn.GetInputPort("stop_torque"))
    ports = actuated_plant_ports(
        act, payload.GetOutputPort("payload_state"), sub_mux.get_output_port(0), stops, dist,
        payload=payload, sub_dynamics=subs,
    )  # fmt: skip
    if ground is not None:
        ports.systems["ground_contact"] = ground
    return ports
