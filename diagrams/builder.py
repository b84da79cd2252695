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
input ports ``payload_state`` (13) and ``reference`` (19), output ports ``wrench_command``
(6, F1) and ``controller_statistics`` (10, ``ava_drake.systems.statistics``), and a ``period``
attribute (s), at which the statistics are logged.

Plant factory contract: ``factory(builder, plant_assembly, scenario) -> PlantPorts``: it
adds its systems and returns the ports that the controller side connects to.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, VectorLogSink

from ava_drake.errors import AvaInputError
from ava_drake.params import Assembly
from ava_drake.reliability import tolerated_failures
from ava_drake.scenarios import Scenario
from ava_drake.systems import (
    FlightRecorder,
    PayloadStateSensor,
    PseudoInverseAllocator,
    ReferenceSource,
    TlcController,
)
from ava_drake.systems.allocator import BoundedAllocator
from ava_drake.systems.faults import FailureMonitor, SafeModeReference
from ava_drake.systems.statistics import STATISTICS_SIZE, ControllerStatistics, statistics_from_samples
from ava_drake.visualization import MeshcatAssemblyVisualizer
from mpc import MpcController

from .can_plant import add_can_plant
from .multibody_plant import add_multibody_plant
from .plants import PlantPorts, add_simulated_plant


def _tlc_factory(asm: Assembly, scenario: Scenario, **options: object) -> LeafSystem:
    if options:
        raise AvaInputError(f"the TLC takes no controller options (got {', '.join(sorted(options))})")
    return TlcController(asm)


def _mpc_factory(asm: Assembly, scenario: Scenario, **options: object) -> LeafSystem:
    return MpcController(asm, scenario.trajectory, **options)


def _mpc_of_factory(asm: Assembly, scenario: Scenario, **options: object) -> LeafSystem:
    return MpcController(asm, scenario.trajectory, offset_free=True, **options)


CONTROLLERS: dict[str, Callable[..., LeafSystem]] = {
    "tlc": _tlc_factory,  # the paper's geometric TLC
    "mpc": _mpc_factory,  # the paper's plain LTV-MPC (no integral action)
    "mpc-of": _mpc_of_factory,  # the LTV-MPC with a disturbance estimate and steady-state target: offset-free
}
MPC_CONTROLLERS = ("mpc", "mpc-of")  # the controllers that take controller_options (mpc.MpcController: compute_delay)


PLANTS: dict[str, Callable[..., PlantPorts]] = {
    "sim": add_simulated_plant,
    "can": add_can_plant,
    "multibody": add_multibody_plant,  # the same assembly as a Drake MultibodyPlant (joint offset, damping)
}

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
    visualizer: MeshcatAssemblyVisualizer | None = None
    statistics_log: VectorLogSink | None = None
    allocation_log: VectorLogSink | None = None  # the bounded allocator's allocation_status, per log period

    def new_context(self, disturbance_seed: int | None = None, noise_seed: int | None = None) -> Context:
        """A fresh root Context flying the given disturbance and noise seeds (the scenario's by default).

        The seeds are Context parameters, so one built diagram flies every seed of a campaign."""
        context = self.diagram.CreateDefaultContext()
        dist = self.plant.systems.get("disturbance")
        if disturbance_seed is not None and dist is not None:
            dist.set_seed(context, disturbance_seed)
        if noise_seed is not None and self.sensor is not None:
            self.sensor.set_seed(context, noise_seed)
        return context

    def controller_statistics(self, root_context: Context) -> ControllerStatistics:
        """The payload controller's statistics of the run in ``root_context`` (its log sink, then its state now)."""
        port = self.controller.GetOutputPort("controller_statistics")
        final = port.Eval(self.controller.GetMyContextFromRoot(root_context))
        if self.statistics_log is None:
            return statistics_from_samples(final.reshape(1, -1))
        data = self.statistics_log.FindLog(root_context).data().T
        return statistics_from_samples(data, final)

    def allocation_fallbacks(self, root_context: Context) -> int | None:
        """Logged samples (one per log period) at which the bounded allocator fell back to N⁺; None without it."""
        if self.allocation_log is None:
            return None
        return int(np.count_nonzero(self.allocation_log.FindLog(root_context).data()[1] > 0.5))

    def close(self) -> None:
        """Release what the plant side holds (Notifier threads, buses); safe to call twice."""
        while self.plant.closers:
            self.plant.closers.pop()()


def build_diagram(
    assembly: Assembly,
    scenario: Scenario,
    controller: str = "tlc",
    plant: str = "sim",
    meshcat: Meshcat | None = None,
    *,
    record: bool = True,
    log_period: float | None = None,
    visualizer_period: float = 1.0 / 32.0,
    plant_options: dict[str, object] | None = None,
    allocator: str = "pinv",
    controller_options: dict[str, object] | None = None,
) -> AvaDiagram:
    """Build the closed loop for ``assembly`` flying ``scenario``.

    ``controller``: a key of :data:`CONTROLLERS` (``"tlc"``). ``plant``: a key of
    :data:`PLANTS` (``"sim"``). ``meshcat``: a ``pydrake.geometry.Meshcat`` to draw in,
    or None. ``controller_options``: keyword arguments of the controller's factory (the MPCs':
    ``compute_delay``). The plant flies ``scenario.plant_assembly(assembly)``; the controller and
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

    ctrl = builder.AddNamedSystem(
        f"{controller}_controller", CONTROLLERS[controller](ctrl_asm, scenario, **(controller_options or {}))
    )
    # a predictive controller declares the future it needs; the reference source samples it (reference_preview)
    ref = builder.AddNamedSystem(
        "reference", ReferenceSource(scenario.trajectory, preview_offsets=getattr(ctrl, "preview_offsets", None))
    )
    if ctrl.HasInputPort("reference_preview"):
        builder.Connect(ref.GetOutputPort("reference_preview"), ctrl.GetInputPort("reference_preview"))
    sensor = None
    measured = ports.payload_state
    if scenario.noise.active:
        sensor = builder.AddNamedSystem("payload_state_sensor", PayloadStateSensor(scenario.noise))
        builder.Connect(ports.payload_state, sensor.GetInputPort("payload_state"))
        measured = sensor.GetOutputPort("payload_state_measured")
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
            builder.Connect(measured, monitor.GetInputPort("payload_state"))  # predicts a lost node's descent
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
    if ctrl.HasInputPort("allocation_saturated"):  # the TLC's anti-windup
        builder.Connect(alloc.GetOutputPort("allocation_saturated"), ctrl.GetInputPort("allocation_saturated"))

    recorder = None
    if record and ports.sub_states is not None:
        period = plant_asm.px4.rate_period if log_period is None else log_period
        recorder = builder.AddNamedSystem("recorder", FlightRecorder(plant_asm.n, period))
        builder.Connect(ports.true_payload_state or ports.payload_state, recorder.GetInputPort("payload_state"))
        builder.Connect(ports.sub_states, recorder.GetInputPort("sub_states"))
        builder.Connect(ports.thrust, recorder.GetInputPort("thrust"))
        builder.Connect(reference, recorder.GetInputPort("reference"))
        builder.Connect(ctrl.GetOutputPort("wrench_command"), recorder.GetInputPort("wrench_command"))
        builder.Connect(alloc.GetOutputPort("thrust_command"), recorder.GetInputPort("thrust_command"))
        # a plant without stops or motors (or one that does not expose them): zeros
        for name, port, size in (
            ("torque", ports.torque, 3),  # real PX4s do not report their torques
            ("stop_torque", ports.stop_torque, 3),
            ("motor_thrust", ports.motor_thrust, 4),
            ("allocation_saturated", ports.allocation_saturated, 1),
        ):
            if port is None:
                zeros = builder.AddNamedSystem(f"no_{name}", ConstantVectorSource(np.zeros(size * plant_asm.n)))
                port = zeros.get_output_port()
            builder.Connect(port, recorder.GetInputPort(name))

    stats_log = alloc_log = None
    if record and alloc.HasOutputPort("allocation_status"):
        period = plant_asm.px4.rate_period if log_period is None else log_period
        alloc_log = builder.AddNamedSystem("allocation_status_log", VectorLogSink(2, period))
        builder.Connect(alloc.GetOutputPort("allocation_status"), alloc_log.get_input_port())
    if record:
        stats_log = builder.AddNamedSystem(
            "controller_statistics_log", VectorLogSink(STATISTICS_SIZE, float(ctrl.period))
        )
        builder.Connect(ctrl.GetOutputPort("controller_statistics"), stats_log.get_input_port())

    viz = None
    if meshcat is not None and ports.sub_states is not None:
        # The camera frames the assembly and follows its COM; the ground plane is the scenario's floor.
        # What it draws: in simulation (and CAN SIL) the plant's own state; on hardware (plant="can",
        # sil=False) the ground station's view: the FMU's payload estimate and the attitudes the nodes
        # report over CAN (the CAN plant offers no true_payload_state there).
        viz = builder.AddNamedSystem(
            "meshcat_visualizer",
            MeshcatAssemblyVisualizer(
                meshcat, plant_asm, visualizer_period, ground_height=scenario.envelope.ground_height
            ),
        )
        builder.Connect(ports.true_payload_state or ports.payload_state, viz.GetInputPort("payload_state"))
        builder.Connect(ports.sub_states, viz.GetInputPort("sub_states"))
        builder.Connect(ports.thrust, viz.GetInputPort("thrust"))
        builder.Connect(ref.GetOutputPort("reference"), viz.GetInputPort("reference"))
        # every plant: the allocator's q_WB_d per sub-aircraft, what goes to ports.attitude_command (on CAN
        # the bridge's attitude_command), as translucent ghosts beside the attitudes the plant reports
        builder.Connect(alloc.GetOutputPort("attitude_command"), viz.GetInputPort("attitude_setpoint"))

    diagram = builder.Build()
    diagram.set_name(f"ava_{controller}_{plant}")
    return AvaDiagram(
        diagram, plant_asm, ctrl_asm, scenario, controller, plant, ctrl, alloc, ref, recorder, ports, sensor, viz,
        stats_log, alloc_log,
    )  # fmt: skip
