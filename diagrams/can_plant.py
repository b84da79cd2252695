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
from pydrake.systems.primitives import MatrixGain

from ava_drake.errors import AvaInputError
from ava_drake.params import Assembly
from ava_drake.scenarios import Scenario
from ava_drake.state import PAYLOAD_STATE_SIZE, P, V
from hardware_interface.bridge import CanBridge
from hardware_interface.bus import FaultSpec, FaultyBus, SimClock, open_bus
from hardware_interface.codec import Codec
from hardware_interface.fmu import FmuEncoder, FmuStateSource, open_fmu_pty_link
from hardware_interface.node import NodeEmulator

from .plants import PlantPorts, add_simulated_plant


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
) -> PlantPorts:
    """Add the CAN bridge (and in SIL the emulated sub-aircraft); returns ``PlantPorts``.

    Rates (measured on independent-6d, 15 s, SIL vs the pure simulation's attitude RMS error):
    setpoints and telemetry every 1/128 s with the FMU state at 1/128 s gave 2.1x the pure
    simulation's error; 1/256 s and the FMU at 1/512 s gave 1.24x. At 1/256 s a node costs 3
    frames a period: 37 % bus load for n = 3 at 1 Mbit/s (``ava can busload --rate 256``).

    ``fmu`` (SIL): ``"standin"`` samples the emulated plant's state directly (:class:`FmuStandIn`); ``"mavlink"``
    runs the real path: the plant's state → MAVLink v2 ``ODOMETRY`` (``hardware_interface.fmu.FmuEncoder``) → a
    pty → :class:`hardware_interface.fmu.FmuStateSource`, which converts it back to ENU/FLU at the COM.
    """
    if fmu not in ("standin", "mavlink"):
        raise AvaInputError(f"fmu '{fmu}': choose 'standin' or 'mavlink'")

    codec = Codec(asm, role="central")
    node_codec = Codec(asm, role="node")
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
        central = open_bus(interface, channel, bitrate)
    bus = FaultyBus(central, faults, clock) if faults is not None else central
    bridge = builder.AddNamedSystem(
        "can_bridge", CanBridge(asm, bus, codec, period=period, telemetry_timeout=telemetry_timeout, clock=clock)
    )
    closers = [bus.shutdown, bridge.close]  # popped last first: the bridge drains the bus before it is shut
    if not sil:
        src = builder.AddNamedSystem("payload_state_source", state_source)
        return PlantPorts(
            attitude_command=bridge.GetInputPort("attitude_command"),
            thrust_command=bridge.GetInputPort("thrust_command"),
            payload_state=src.GetOutputPort("payload_state"),
            sub_states=bridge.GetOutputPort("sub_states"),
            thrust=bridge.GetOutputPort("thrust"),
            torque=None,
            systems={"bridge": bridge, "bus": bus},
            closers=closers,
            link_health=bridge.GetOutputPort("link_health"),
        )

    # ---- SIL plant side: one bus handle per emulated node on the same virtual channel
    sim = add_simulated_plant(builder, asm, scenario, external_setpoints=True)
    # each node's own height above home and vertical speed (its PX4's EKF): the platform's, above the ground
    select = np.zeros((2, PAYLOAD_STATE_SIZE))
    select[0, P.start + 2] = select[1, V.start + 2] = 1.0
    vz = builder.AddNamedSystem("vertical_estimate", MatrixGain(select))
    builder.Connect(sim.payload_state, vz.get_input_port())
    nodes = []
    for i, sub in enumerate(asm.subs):
        nb = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        closers.append(nb.shutdown)
        node = builder.AddNamedSystem(
            f"sub{i}_can_node",
            NodeEmulator(
                asm, i, nb, node_codec, period=period, telemetry_period=period,
                restart_times=[t for nid, t in (restarts or []) if nid == sub.node_id],
            ),
        )  # fmt: skip
        ctl, dyn = sim.systems["sub_controllers"][i], sim.systems["sub_dynamics"][i]
        builder.Connect(node.GetOutputPort("attitude_setpoint"), ctl.GetInputPort("attitude_setpoint"))
        builder.Connect(node.GetOutputPort("thrust_setpoint"), ctl.GetInputPort("thrust_setpoint"))
        builder.Connect(dyn.GetOutputPort("sub_state"), node.GetInputPort("sub_state"))
        builder.Connect(sim.systems["thrust_demux"].get_output_port(i), node.GetInputPort("thrust"))
        builder.Connect(vz.get_output_port(), node.GetInputPort("vertical_estimate"))
        nodes.append(node)
    if fmu == "mavlink":  # the real path over a pty: what the onboard computer reads from the FMU's USB port
        link = open_fmu_pty_link()
        closers.append(link.close)
        p_PF = asm.fmu_position_P
        enc = builder.AddNamedSystem("fmu_mavlink_encoder", FmuEncoder(link.fmu, asm, p_PF, period=fmu_period))
        builder.Connect(sim.payload_state, enc.GetInputPort("payload_state"))
        fmu_sys = builder.AddNamedSystem(
            "fmu_state_source",
            FmuStateSource(link.host, asm, p_PF, period=fmu_period, no_estimate_state=scenario.initial_payload_state()),
        )
    else:
        fmu_sys = builder.AddNamedSystem("fmu_stand_in", FmuStandIn(fmu_period, scenario.initial_payload_state()))
        builder.Connect(sim.payload_state, fmu_sys.GetInputPort("payload_state"))
    systems = dict(sim.systems, bridge=bridge, bus=bus, nodes=nodes, clock=clock)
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


__all__ = ["add_can_plant", "PayloadStateSource", "FmuStandIn"]
