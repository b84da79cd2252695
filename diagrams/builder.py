"""One diagram builder for every configuration of the paper's Figure 3.

``build_diagram(assembly, scenario, controller="tlc", plant="sim", meshcat=None)``
wires:

    reference ─┐
               ├─► payload controller ─► allocator ─► [plant side] ─► payload_state ─► sensor ─┐
    sensor ────┘        (TLC | …)        (N⁺)                                                  │
       ▲───────────────────────────────────────────────────────────────────────────────────────┘

The controller side (sensor, payload controller, allocator) is the same for every plant.
The payload controller and the plant side are chosen by name from two registries
(:data:`CONTROLLERS`, :data:`PLANTS`); a new controller (the MPC) or plant (the CAN
bus to real PX4s) registers a factory and is picked by the same argument — the diagram
is never copied.

Controller factory contract: ``factory(controller_assembly, scenario) -> LeafSystem`` with
input ports ``payload_state`` (13) and ``reference`` (19) and output port
``wrench_command`` (6, F1).

Plant factory contract: ``factory(builder, plant_assembly, scenario) -> PlantPorts``: it
adds its systems and returns the ports that the controller side connects to.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder, InputPort, LeafSystem, OutputPort
from pydrake.systems.primitives import Demultiplexer, Multiplexer

from ava_drake.errors import AvaInputError
from ava_drake.params import Assembly
from ava_drake.reliability import tolerated_failures
from ava_drake.rotations import quat_to_rotmat, rotmat_to_quat
from ava_drake.scenarios import Scenario
from ava_drake.state import Q, sub_state
from ava_drake.systems import (
    DisturbanceSource,
    FlightRecorder,
    PayloadDynamics,
    PayloadStateSensor,
    PseudoInverseAllocator,
    Px4AttitudeController,
    ReferenceSource,
    SubAircraftAttitudeDynamics,
    TlcController,
)
from ava_drake.systems.allocator import BoundedAllocator
from ava_drake.systems.faults import FailureMonitor, SafeModeReference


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
    true_payload_state: OutputPort | None = None  # 13: the plant's own state when it differs from payload_state
    closers: list[Callable[[], None]] = field(default_factory=list)  # called by AvaDiagram.close()
    link_health: OutputPort | None = None  # n: 1 while a node's telemetry is fresh (the CAN bridge)


def _tlc_factory(asm: Assembly, scenario: Scenario) -> LeafSystem:
    return TlcController(asm)


def _mpc_factory(asm: Assembly, scenario: Scenario) -> LeafSystem:
    from mpc import MpcController

    return MpcController(asm, scenario.trajectory)


CONTROLLERS: dict[str, Callable[[Assembly, Scenario], LeafSystem]] = {"tlc": _tlc_factory, "mpc": _mpc_factory}


def initial_sub_states(assembly: Assembly, payload_state: np.ndarray) -> list[np.ndarray]:
    """Each quadrotor starts level with the platform, at its heading, at rest."""
    R_WP = quat_to_rotmat(payload_state[Q])
    out = []
    for s in assembly.subs:
        c, si = np.cos(s.heading), np.sin(s.heading)
        Rz = np.array([[c, -si, 0.0], [si, c, 0.0], [0.0, 0.0, 1.0]])
        out.append(sub_state(rotmat_to_quat(R_WP @ Rz), np.zeros(3)))
    return out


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
    payload = builder.AddNamedSystem("payload_dynamics", PayloadDynamics(asm, x0, joint_stops=scenario.joint_stops))
    if not external_setpoints:
        att_demux = builder.AddNamedSystem("attitude_command_demux", Demultiplexer(4 * n, 4))
        thr_demux = builder.AddNamedSystem("thrust_command_demux", Demultiplexer(n, 1))
    sub_mux = builder.AddNamedSystem("sub_states_mux", Multiplexer([7] * n))
    thrust_mux = builder.AddNamedSystem("thrust_mux", Multiplexer([1] * n))
    torque_mux = builder.AddNamedSystem("torque_mux", Multiplexer([3] * n))
    dist = None
    if scenario.disturbance.active:
        dist = builder.AddNamedSystem("disturbance", DisturbanceSource(scenario.disturbance, n))
        builder.Connect(dist.GetOutputPort("disturbance_wrench"), payload.GetInputPort("disturbance_wrench"))
        sub_dist_demux = builder.AddNamedSystem("sub_disturbance_demux", Demultiplexer(3 * n, 3))
        builder.Connect(dist.GetOutputPort("sub_disturbance"), sub_dist_demux.get_input_port(0))
    subs, ctrls = [], []
    for i, xs0 in enumerate(initial_sub_states(asm, x0)):
        dyn = builder.AddNamedSystem(f"sub{i}_attitude_dynamics", SubAircraftAttitudeDynamics(asm, i, xs0))
        fail = [f.time for f in scenario.failures if f.node_id == asm.subs[i].node_id]
        ctl = builder.AddNamedSystem(
            f"sub{i}_attitude_controller", Px4AttitudeController(asm, i, fail_time=min(fail) if fail else None)
        )
        if not external_setpoints:
            builder.Connect(att_demux.get_output_port(i), ctl.GetInputPort("attitude_setpoint"))
            builder.Connect(thr_demux.get_output_port(i), ctl.GetInputPort("thrust_setpoint"))
        builder.Connect(dyn.GetOutputPort("sub_state"), ctl.GetInputPort("sub_state"))
        builder.Connect(ctl.GetOutputPort("torque"), dyn.GetInputPort("torque"))
        builder.Connect(dyn.GetOutputPort("sub_state"), sub_mux.get_input_port(i))
        builder.Connect(ctl.GetOutputPort("thrust"), thrust_mux.get_input_port(i))
        builder.Connect(ctl.GetOutputPort("torque"), torque_mux.get_input_port(i))
        if dist is not None:
            builder.Connect(sub_dist_demux.get_output_port(i), dyn.GetInputPort("disturbance"))
        subs.append(dyn)
        ctrls.append(ctl)
    builder.Connect(sub_mux.get_output_port(0), payload.GetInputPort("sub_states"))
    builder.Connect(thrust_mux.get_output_port(0), payload.GetInputPort("thrust"))
    return PlantPorts(
        attitude_command=None if external_setpoints else att_demux.get_input_port(0),
        thrust_command=None if external_setpoints else thr_demux.get_input_port(0),
        payload_state=payload.GetOutputPort("payload_state"),
        sub_states=sub_mux.get_output_port(0),
        thrust=thrust_mux.get_output_port(0),
        torque=torque_mux.get_output_port(0),
        systems={"payload": payload, "sub_dynamics": subs, "sub_controllers": ctrls, "disturbance": dist},
    )


def _can_plant(builder: DiagramBuilder, asm: Assembly, scenario: Scenario, **options: Any) -> PlantPorts:
    from hardware_interface.plant import add_can_plant

    return add_can_plant(builder, asm, scenario, **options)


PLANTS: dict[str, Callable[..., PlantPorts]] = {"sim": add_simulated_plant, "can": _can_plant}

ALLOCATORS: dict[str, Callable[[Assembly], LeafSystem]] = {
    "pinv": PseudoInverseAllocator,  # eq. (26): N⁺, limits not considered (the paper's)
    "bounded": BoundedAllocator,  # within thrust limits and joint cones (OSQP), N⁺ as fallback
}


@dataclass
class AvaDiagram:
    """A built closed loop and handles to its parts."""

    diagram: Diagram
    plant_assembly: Assembly
    controller_assembly: Assembly
    scenario: Scenario
    controller_name: str
    plant_name: str
    controller: LeafSystem
    allocator: PseudoInverseAllocator
    reference: ReferenceSource
    recorder: FlightRecorder | None
    plant: PlantPorts
    sensor: PayloadStateSensor | None
    visualizer: Any = None

    def close(self) -> None:
        """Release what the plant side holds (Notifier threads, buses); safe to call twice."""
        while self.plant.closers:
            self.plant.closers.pop()()


def build_diagram(
    assembly: Assembly,
    scenario: Scenario,
    controller: str = "tlc",
    plant: str = "sim",
    meshcat: Any = None,
    *,
    record: bool = True,
    log_period: float | None = None,
    visualizer_period: float = 1.0 / 32.0,
    plant_options: dict[str, Any] | None = None,
    allocator: str = "pinv",
) -> AvaDiagram:
    """Build the closed loop for ``assembly`` flying ``scenario``.

    ``controller``: a key of :data:`CONTROLLERS` (``"tlc"``). ``plant``: a key of
    :data:`PLANTS` (``"sim"``). ``meshcat``: a ``pydrake.geometry.Meshcat`` to draw in,
    or None. The plant flies ``scenario.plant_assembly(assembly)``; the controller and
    allocator use ``scenario.controller_assembly(assembly)`` (model uncertainty).
    ``log_period`` defaults to the sub-aircraft rate-loop period, so the log holds every
    value the PX4 loop applied.
    """
    if controller not in CONTROLLERS:
        raise AvaInputError(f"unknown controller '{controller}': choose one of {', '.join(sorted(CONTROLLERS))}")
    if plant not in PLANTS:
        raise AvaInputError(f"unknown plant '{plant}': choose one of {', '.join(sorted(PLANTS))}")
    if allocator not in ALLOCATORS:
        raise AvaInputError(f"unknown allocator '{allocator}': choose one of {', '.join(sorted(ALLOCATORS))}")
    plant_asm = scenario.plant_assembly(assembly)
    ctrl_asm = scenario.controller_assembly(assembly)
    builder = DiagramBuilder()
    ports = PLANTS[plant](builder, plant_asm, scenario, **(plant_options or {}))

    ref = builder.AddNamedSystem("reference", ReferenceSource(scenario.trajectory))
    sensor = None
    measured = ports.payload_state
    if scenario.noise.active:
        sensor = builder.AddNamedSystem("payload_state_sensor", PayloadStateSensor(scenario.noise))
        builder.Connect(ports.payload_state, sensor.GetInputPort("payload_state"))
        measured = sensor.GetOutputPort("payload_state_measured")
    ctrl = builder.AddNamedSystem(f"{controller}_controller", CONTROLLERS[controller](ctrl_asm, scenario))
    alloc = builder.AddNamedSystem("allocator", ALLOCATORS[allocator](ctrl_asm))
    builder.Connect(measured, ctrl.GetInputPort("payload_state"))
    reference = ref.GetOutputPort("reference")
    # A stale CAN link removes its node from N only where the others can fly without it (a control margin
    # after any one loss, ava_drake.reliability.tolerated_failures): a node that lost its link still flies
    # (PX4 holds level at hover thrust), so for n = 3 keeping it in N is better than a safe mode.
    link = ports.link_health if ports.link_health is not None and tolerated_failures(ctrl_asm) >= 1 else None
    if (scenario.failures or link is not None) and scenario.reallocate:
        # the controller side learns of each loss (after its detection delay, or from a stale CAN link),
        # removes the lost sub-aircraft from N, and drops to a safe-mode descent if 6-DoF control is gone
        monitor = builder.AddNamedSystem("failure_monitor", FailureMonitor(ctrl_asm, scenario.failures))
        if link is not None:
            builder.Connect(link, monitor.GetInputPort("link_health"))
            builder.Connect(monitor.GetOutputPort("held_thrust"), alloc.GetInputPort("held_thrust"))
        builder.Connect(monitor.GetOutputPort("sub_available"), alloc.GetInputPort("sub_available"))
        safe = builder.AddNamedSystem("safe_mode", SafeModeReference(ctrl_asm))
        builder.Connect(reference, safe.GetInputPort("reference"))
        builder.Connect(monitor.GetOutputPort("sub_available"), safe.GetInputPort("sub_available"))
        builder.Connect(measured, safe.GetInputPort("payload_state"))
        reference = safe.GetOutputPort("reference")
    builder.Connect(reference, ctrl.GetInputPort("reference"))
    builder.Connect(ctrl.GetOutputPort("wrench_command"), alloc.GetInputPort("wrench_command"))
    builder.Connect(measured, alloc.GetInputPort("payload_state"))
    builder.Connect(alloc.GetOutputPort("thrust_command"), ports.thrust_command)
    builder.Connect(alloc.GetOutputPort("attitude_command"), ports.attitude_command)

    recorder = None
    if record and ports.sub_states is not None:
        period = plant_asm.px4.rate_period if log_period is None else log_period
        recorder = builder.AddNamedSystem("recorder", FlightRecorder(plant_asm.n, period))
        builder.Connect(ports.true_payload_state or ports.payload_state, recorder.GetInputPort("payload_state"))
        builder.Connect(ports.sub_states, recorder.GetInputPort("sub_states"))
        builder.Connect(ports.thrust, recorder.GetInputPort("thrust"))
        builder.Connect(ports.torque, recorder.GetInputPort("torque"))
        builder.Connect(reference, recorder.GetInputPort("reference"))
        builder.Connect(ctrl.GetOutputPort("wrench_command"), recorder.GetInputPort("wrench_command"))
        builder.Connect(alloc.GetOutputPort("thrust_command"), recorder.GetInputPort("thrust_command"))

    viz = None
    if meshcat is not None and ports.sub_states is not None:
        from ava_drake.visualization import MeshcatAssemblyVisualizer

        viz = builder.AddNamedSystem(
            "meshcat_visualizer", MeshcatAssemblyVisualizer(meshcat, plant_asm, visualizer_period)
        )
        builder.Connect(ports.true_payload_state or ports.payload_state, viz.GetInputPort("payload_state"))
        builder.Connect(ports.sub_states, viz.GetInputPort("sub_states"))
        builder.Connect(ports.thrust, viz.GetInputPort("thrust"))
        builder.Connect(ref.GetOutputPort("reference"), viz.GetInputPort("reference"))

    diagram = builder.Build()
    diagram.set_name(f"ava_{controller}_{plant}")
    return AvaDiagram(
        diagram, plant_asm, ctrl_asm, scenario, controller, plant, ctrl, alloc, ref, recorder, ports, sensor, viz
    )
