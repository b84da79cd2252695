"""``plant="can"``: the controller side talks to the sub-aircraft only through the CAN bridge.

Two configurations, one factory (:func:`add_can_plant`):

- **SIL** (the default, on the ``virtual`` interface): the plant side is emulated in the
  same diagram — payload dynamics, and per quadrotor a :class:`~hardware_interface.node.NodeEmulator`
  bus node driving the PX4 attitude controller and the attitude dynamics. The two sides
  exchange nothing but CAN frames, plus the payload state from the FMU stand-in.
- **Hardware** (``sil=False``, a real python-can channel): the bridge alone; the quadrotors
  are real PX4s behind the bus, and the payload state comes from a
  :class:`PayloadStateSource` you supply (the paper's central FMU sends it over USB serial).

**The payload-state interface.** A ``PayloadStateSource`` is any Drake system with an output
port ``payload_state`` (13, layout in ``ava_drake.state``: AVA COM position and velocity in
world ENU, R_WP as a quaternion, w_WP_P), sampled-and-held at the FMU's rate. In SIL it is
:class:`FmuStandIn`: a zero-order hold of the emulated plant's state at ``fmu_period``
(standing in for the serial link; not a CAN frame). On hardware, subclass
:class:`PayloadStateSource` and implement :meth:`PayloadStateSource.read` (e.g. MAVLink
``ODOMETRY`` from the FMU, converted from NED/FRD with ``ava_drake.rotations``).
"""

from __future__ import annotations

import uuid

import can
import numpy as np
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Multiplexer, VectorLogSink

from ava_drake.errors import AvaInputError
from ava_drake.params import Assembly
from ava_drake.reliability import tolerated_failures
from ava_drake.scenarios import Scenario
from ava_drake.state import PAYLOAD_STATE_SIZE
from hardware_interface.bridge import ARMING_CODES, CanBridge
from hardware_interface.bus import FaultSpec, FaultyBus, NodeBusHub, SimClock, open_bus
from hardware_interface.codec import Codec
from hardware_interface.fmu import FmuStateSource, open_fmu_pty_link
from hardware_interface.node import NodeMode
from hardware_interface.supervisor import FlightLimits, FlightSupervisor

from .plants import PlantPorts
from .vehicle import add_emulated_vehicle


class PayloadStateSource(LeafSystem):
    """Base for the FMU link on hardware: override :meth:`read`; the output holds the newest state.

    .. pydrake_system::

        name: PayloadStateSource
        output_ports:
        - payload_state

    Output ports:
      - ``payload_state`` (13): the newest state :meth:`read` returned (``ava_drake.state`` layout).
    """

    def __init__(self, period: float, initial_state: np.ndarray):
        super().__init__()
        self._xd = self.DeclareDiscreteState(BasicVector(np.asarray(initial_state, dtype=float)))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareStateOutputPort("payload_state", self._xd)

    def read(self) -> np.ndarray | None:  # pragma: no cover - hardware specific
        """The newest payload state (13), or None if nothing new arrived. Must not block."""
        raise NotImplementedError("subclass PayloadStateSource.read() for your FMU link")

    def _update(self, context, discrete_state) -> None:
        x = self.read()
        if x is not None and np.all(np.isfinite(x)) and len(x) == PAYLOAD_STATE_SIZE:
            discrete_state.get_mutable_vector(self._xd).SetFromVector(x)


class FmuStandIn(LeafSystem):
    """SIL's FMU: the emulated plant's payload state, sampled and held every ``period`` (s).

    .. pydrake_system::

        name: FmuStandIn
        input_ports:
        - payload_state
        output_ports:
        - payload_state

    Input ports:
      - ``payload_state`` (13): the emulated plant's state, required.

    Output ports:
      - ``payload_state`` (13): the newest sample (taken at initialization too).
    """

    def __init__(self, period: float, initial_state: np.ndarray):
        super().__init__()
        self._in = self.DeclareVectorInputPort("payload_state", PAYLOAD_STATE_SIZE)
        self._xd = self.DeclareDiscreteState(BasicVector(np.asarray(initial_state, dtype=float)))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._sample)
        self.DeclareInitializationDiscreteUpdateEvent(self._sample)
        self.DeclareStateOutputPort("payload_state", self._xd)

    def _sample(self, context, discrete_state) -> None:
        discrete_state.get_mutable_vector(self._xd).SetFromVector(self._in.Eval(context))


def add_can_plant(
    builder: DiagramBuilder,
    asm: Assembly,
    scenario: Scenario,
    *,
    sil: bool = True,
    interface: str | None = None,
    channel: str | None = None,
    bitrate: int | None = None,
    faults: FaultSpec | None = None,
    period: float = 1.0 / 256.0,
    telemetry_timeout: float = 0.1,
    fmu_period: float = 1.0 / 512.0,
    state_source: LeafSystem | None = None,
    restarts: list[tuple[int, float]] | None = None,
    fmu: str = "standin",
    supervisor: bool | None = None,
    limits: FlightLimits | None = None,
    bus: can.BusABC | None = None,
    initial_mode: NodeMode = NodeMode.ARMED,
    realtime_rate: float = 1.0,
) -> PlantPorts:
    """Add the CAN bridge (and in SIL the emulated sub-aircraft); returns ``PlantPorts``.

    Rates (measured on independent-6d, 15 s, SIL vs the pure simulation's attitude RMS error):
    setpoints and telemetry every 1/128 s with the FMU state at 1/128 s gave 2.1x the pure
    simulation's error; 1/256 s and the FMU at 1/512 s gave 1.24x. At 1/256 s a node costs 3
    frames a period: 37 % bus load for n = 3 at 1 Mbit/s (``ava can busload --rate 256``).

    ``fmu`` (SIL): ``"standin"`` samples the emulated plant's state directly (:class:`FmuStandIn`); ``"mavlink"``
    runs the real path: the plant's state → MAVLink v2 ``ODOMETRY`` (``hardware_interface.fmu.FmuEncoder``) → a
    pty → :class:`hardware_interface.fmu.FmuStateSource`, which converts it back to ENU/FLU at the COM.

    ``supervisor`` (default: on hardware, not in SIL): the central's
    :class:`~hardware_interface.supervisor.FlightSupervisor` with ``limits`` decides arming (``ARM_MODE``,
    all-or-none), when setpoints go out, and the central failsafes; its phases are logged (``systems["flight_log"]``).
    ``bus``: on hardware, a bus already opened (``ava fly`` listens on it for the pre-arm checks first); the caller
    shuts it down. ``initial_mode`` (SIL): the emulated nodes' mode at start (DISARMED for a ground start).
    ``realtime_rate`` (hardware): the rate the loop keeps (``DeadlineLoop(rate=...)``; 1 on the aircraft): the
    bridge measures frame ages in diagram time with it.
    """
    if fmu not in ("standin", "mavlink"):
        raise AvaInputError(f"fmu '{fmu}': choose 'standin' or 'mavlink'")

    codec = Codec(asm, role="central")
    clock = SimClock()
    if sil:
        if interface not in (None, "virtual"):
            raise AvaInputError(f"SIL runs on the 'virtual' interface, not '{interface}' (use sil=False for hardware)")
        channel = channel or f"ava-sil-{uuid.uuid4().hex[:8]}"  # a private channel: parallel runs never cross-talk
        central = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    else:
        if state_source is None:
            raise AvaInputError(
                "plant='can' on hardware needs a payload state source (the FMU link): "
                "pass state_source=<a PayloadStateSource subclass>"
            )
        central = bus if bus is not None else open_bus(interface, channel, bitrate)
    own_bus = sil or bus is None
    bus = FaultyBus(central, faults, clock) if faults is not None else central
    bridge = builder.AddNamedSystem(
        "can_bridge",
        CanBridge(
            asm,
            bus,
            codec,
            period=period,
            telemetry_timeout=telemetry_timeout,
            clock=clock,
            time_scale=1.0 if sil else realtime_rate,
        ),  # fmt: skip
    )
    # popped last first: the bridge drains the bus before it is shut
    closers = [bus.shutdown, bridge.close] if own_bus else [bridge.close]
    if supervisor is None:
        supervisor = not sil
    if not sil:
        src = builder.AddNamedSystem("payload_state_source", state_source)
        systems = {"bridge": bridge, "bus": bus, "clock": clock}
        if supervisor:
            systems.update(_add_supervisor(builder, asm, scenario, bridge, src, period, limits))
        return PlantPorts(
            attitude_command=bridge.GetInputPort("attitude_command"),
            thrust_command=bridge.GetInputPort("thrust_command"),
            payload_state=src.GetOutputPort("payload_state"),
            sub_states=bridge.GetOutputPort("sub_states"),
            thrust=bridge.GetOutputPort("thrust"),
            torque=None,
            systems=systems,
            closers=closers,
            link_health=bridge.GetOutputPort("link_health"),
        )

    # ---- SIL plant side: the emulated vehicle on the same virtual channel
    fmu_link = open_fmu_pty_link() if fmu == "mavlink" else None  # the FMU's USB port, as a pty
    if fmu_link is not None:
        closers.append(fmu_link.close)
    # one handle on the channel for all the nodes, each view passing what that node's CAN filter would
    hub = NodeBusHub(
        can.Bus(interface="virtual", channel=channel, receive_own_messages=False), [s.node_id for s in asm.subs]
    )
    vehicle = add_emulated_vehicle(
        builder, asm, scenario, hub.view,
        period=period, restarts=restarts, fmu_link=fmu_link.fmu if fmu_link is not None else None,
        fmu_period=fmu_period, initial_mode=initial_mode,
    )  # fmt: skip
    closers.extend(vehicle.closers)
    sim, nodes = vehicle.plant, vehicle.nodes
    if fmu_link is not None:  # the real path over a pty: what the onboard computer reads from the FMU's USB port
        fmu_sys = builder.AddNamedSystem(
            "fmu_state_source",
            FmuStateSource(
                fmu_link.host, asm, asm.fmu_position_P, period=fmu_period,
                no_estimate_state=scenario.initial_payload_state(),
            ),
        )  # fmt: skip
    else:
        fmu_sys = builder.AddNamedSystem("fmu_stand_in", FmuStandIn(fmu_period, scenario.initial_payload_state()))
        builder.Connect(sim.payload_state, fmu_sys.GetInputPort("payload_state"))
    systems = dict(sim.systems, bridge=bridge, bus=bus, nodes=nodes, clock=clock)
    if supervisor:
        systems.update(_add_supervisor(builder, asm, scenario, bridge, fmu_sys, period, limits))
    return PlantPorts(
        attitude_command=bridge.GetInputPort("attitude_command"),
        thrust_command=bridge.GetInputPort("thrust_command"),
        payload_state=fmu_sys.GetOutputPort("payload_state"),
        sub_states=sim.sub_states,
        thrust=sim.thrust,
        torque=sim.torque,
        systems=systems,
        true_payload_state=sim.payload_state,
        closers=closers,
        link_health=bridge.GetOutputPort("link_health"),
        stop_torque=sim.stop_torque,
        motor_thrust=sim.motor_thrust,
        allocation_saturated=sim.allocation_saturated,
    )


def _add_supervisor(
    builder: DiagramBuilder,
    asm: Assembly,
    scenario: Scenario,
    bridge: CanBridge,
    state_source: LeafSystem,
    period: float,
    limits: FlightLimits | None,
) -> dict:
    """The central's FlightSupervisor between the state source and the bridge, and a log of its decisions."""
    sup = builder.AddNamedSystem(
        "flight_supervisor",
        FlightSupervisor(
            asm, scenario.trajectory, scenario.initial_position, period=period,
            reallocatable=tolerated_failures(asm) >= 1, arming_codes=ARMING_CODES, limits=limits,
        ),
    )  # fmt: skip
    builder.Connect(state_source.GetOutputPort("payload_state"), sup.GetInputPort("payload_state"))
    if state_source.HasOutputPort("estimate_status"):
        builder.Connect(state_source.GetOutputPort("estimate_status"), sup.GetInputPort("estimate_status"))
    for name in ("link_health", "node_modes", "arming_status"):
        builder.Connect(bridge.GetOutputPort(name), sup.GetInputPort(name))
    builder.Connect(sup.GetOutputPort("arm_request"), bridge.GetInputPort("arm_request"))
    builder.Connect(sup.GetOutputPort("send_enable"), bridge.GetInputPort("send_enable"))
    n = asm.n
    mux = builder.AddNamedSystem("flight_log_mux", Multiplexer([1, 1, 1, 1, n]))
    for i, port in enumerate((
        sup.GetOutputPort("flight_status"), sup.GetOutputPort("arm_request"), sup.GetOutputPort("send_enable"),
        bridge.GetOutputPort("arming_status"), bridge.GetOutputPort("node_modes"),
    )):  # fmt: skip
        builder.Connect(port, mux.get_input_port(i))
    log = builder.AddNamedSystem("flight_log", VectorLogSink(4 + n, period))
    builder.Connect(mux.get_output_port(0), log.get_input_port())
    return {"supervisor": sup, "flight_log": log}


FLIGHT_LOG_COLUMNS = ("flight_status", "arm_request", "send_enable", "arming_status")  # then node_modes (n)


__all__ = ["add_can_plant", "PayloadStateSource", "FmuStandIn", "FLIGHT_LOG_COLUMNS"]
