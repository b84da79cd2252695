"""Arming (``hardware_interface.arming``): the node's transition table, the emulated node on a virtual bus, the
central's all-or-none :class:`CentralArming`, and the pre-arm checks on version, identity and mode."""

from __future__ import annotations

import re
from pathlib import Path

import can
import numpy as np
import pytest
from test_node import OneNode

from ava_drake.params import AssemblyError, load_assembly
from hardware_interface.arming import (
    COM_DISARM_PRFLT,
    NODE_TRANSITIONS,
    CentralArming,
    Event,
    Status,
    central_heartbeat_mode,
    node_step,
    node_transition,
    transition_table_markdown,
)
from hardware_interface.codec import Codec
from hardware_interface.ids import PROTOCOL_VERSION, Mode, MsgType, frame_id, sil_unique_id
from hardware_interface.messages import Heartbeat
from hardware_interface.node import NodeMode
from hardware_interface.preflight import listen

ASM = load_assembly("prototype")
P = 1.0 / 256.0
PROTOCOL_MD = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"

# The specification, written out independently of the module: row = mode, columns in Event order
# (DISARM, ARM, SETPOINT, HOLD_TIMEOUT, LOSS_TIMEOUT, LANDED, PREFLIGHT_TIMEOUT); "." = no change
SPEC = """
DISARMED   .        ARMED    .        .        .        .        .
ARMED      DISARMED .        OFFBOARD .        .        .        DISARMED
OFFBOARD   DISARMED .        .        HOLD     FAILSAFE .        .
HOLD       DISARMED .        OFFBOARD .        FAILSAFE .        .
FAILSAFE   DISARMED .        OFFBOARD .        .        DISARMED .
"""


def _spec() -> dict[tuple[Mode, Event], Mode]:
    out = {}
    for line in SPEC.strip().splitlines():
        name, *cells = line.split()
        m = Mode[name]
        for e, c in zip(Event, cells, strict=True):
            out[(m, e)] = m if c == "." else Mode[c]
    return out


@pytest.mark.parametrize(("mode", "event"), [(m, e) for m in Mode for e in Event])
def test_every_row_of_the_node_table(mode, event):
    assert node_transition(mode, event) is _spec()[(mode, event)]


def test_the_table_is_complete_and_docs_print_it():
    assert len(NODE_TRANSITIONS) == 5 * 7 == len(_spec())
    text = PROTOCOL_MD.read_text()
    m = re.search(r"<!-- arming-table -->\n(.*?)\n<!-- /arming-table -->", text, re.S)
    assert m is not None, "docs/protocol.md §8 lost its arming-table markers"
    assert m.group(1) == transition_table_markdown()
    for param in ("COM_DISARM_PRFLT", "COM_DISARM_LAND", "COM_OF_LOSS_T", "COM_OBL_RC_ACT"):
        assert param in text


def test_one_update_applies_its_events_in_order():
    assert node_step(Mode.DISARMED, [Event.SETPOINT, Event.ARM]) is Mode.OFFBOARD  # arm, then fly
    assert node_step(Mode.OFFBOARD, [Event.SETPOINT, Event.DISARM]) is Mode.DISARMED  # a kill wins
    assert node_step(Mode.OFFBOARD, [Event.LOSS_TIMEOUT, Event.HOLD_TIMEOUT]) is Mode.FAILSAFE
    assert node_step(Mode.FAILSAFE, [Event.LANDED, Event.SETPOINT]) is Mode.OFFBOARD  # a setpoint before landing
    with pytest.raises(ValueError, match="mode 7 is not a Swarmlink mode"):
        node_transition(7, Event.ARM)
    with pytest.raises(TypeError, match="is not an arming.Event"):
        node_transition(Mode.ARMED, "arm")


# --------------------------------------------------------------------------------------- the node on a bus


class Node(OneNode):
    """Node 1 of the prototype alone in a diagram on a private virtual channel (``test_node``'s harness, at 1 m and at
    rest); the test plays the central, and its ARM_MODE frames count up as a central's do."""

    def __init__(self, channel: str, initial_mode: NodeMode = NodeMode.DISARMED):
        super().__init__(channel, (1.0, 0.0), initial_mode)

    @property
    def t(self) -> float:
        return self.sim.get_context().get_time()

    def arm(self, mode: Mode) -> None:
        self.k = (self.k + 1) % 256
        self.central.send(self.codec.encode_arm(1, mode, self.k))

    def heartbeats(self) -> list[Heartbeat]:
        out = []
        while (m := self.central.recv(timeout=0.0)) is not None:
            if m.arbitration_id == frame_id(MsgType.HEARTBEAT, 1):
                out.append(self.codec.decode(m))
        return out


@pytest.fixture
def node(request):  # noqa: ANN001, ANN201
    made = []

    def make(initial_mode: NodeMode = NodeMode.DISARMED) -> Node:
        n = Node(f"arming-{request.node.name}-{len(made)}", initial_mode)
        made.append(n)
        return n

    yield make
    for n in made:
        n.close()


def test_node_arms_heartbeats_at_once_flies_and_a_disarm_cuts_the_thrust(node):
    """DISARMED start: 3 setpoints ignored (counted), thrust 0. ARM_MODE at t = 0.3 s: ARMED, and its HEARTBEAT
    (mode ARMED) is on the bus within one node period, not at the next 1 Hz beat; thrust 0 while ARMED. A setpoint:
    OFFBOARD at 15 N. ARM_MODE DISARMED from OFFBOARD: thrust 0 at the next update."""
    n = node()
    for _ in range(3):
        n.setpoint(15.0)
        n.advance(P)
    assert n.mode() is NodeMode.DISARMED and n.thrust() == 0.0 and n.node.ignored_disarmed == 3
    n.advance(0.3 - n.t)
    assert [h.mode for h in n.heartbeats()] == [Mode.DISARMED]  # the 1 Hz one at t = 0
    t_sent = n.t
    n.arm(Mode.ARMED)
    n.advance(P)
    hb = n.heartbeats()
    assert [(h.mode, h.unique_id, h.protocol_version) for h in hb] == [(Mode.ARMED, sil_unique_id(1), 2)]
    t_hb, mode_hb = n.node.heartbeat_log[-1]
    assert mode_hb is NodeMode.ARMED and t_sent < t_hb <= t_sent + P
    assert n.mode() is NodeMode.ARMED and n.thrust() == 0.0
    n.setpoint(15.0)
    n.advance(P)
    assert n.mode() is NodeMode.OFFBOARD and n.thrust() == pytest.approx(15.0, abs=40.0 / 4095)
    assert [h.mode for h in n.heartbeats()] == [Mode.OFFBOARD]
    n.arm(Mode.DISARMED)
    n.advance(P)
    assert n.mode() is NodeMode.DISARMED and n.thrust() == 0.0
    assert [m.name for _, m in n.node.mode_log] == ["ARMED", "OFFBOARD", "DISARMED"]


def test_armed_without_a_setpoint_disarms_after_com_disarm_prflt(node):
    n = node()
    n.arm(Mode.ARMED)
    n.advance(P)
    ((t_arm, m0),) = n.node.mode_log
    assert m0 is NodeMode.ARMED
    n.advance(COM_DISARM_PRFLT - 0.1)
    assert n.mode() is NodeMode.ARMED and n.thrust() == 0.0
    n.advance(0.2)
    assert n.mode() is NodeMode.DISARMED
    t_dis = n.node.mode_log[-1][0]
    assert t_dis - t_arm == pytest.approx(COM_DISARM_PRFLT, abs=P)
    assert n.node.heartbeat_log[-1] == (t_dis, NodeMode.DISARMED)  # reported at once
    assert COM_DISARM_PRFLT == 10.0  # PX4's default


def test_an_armed_start_still_flies_its_first_setpoint_and_a_second_arm_changes_nothing(node):
    n = node(NodeMode.ARMED)
    n.setpoint(20.0)
    n.advance(P)
    assert n.mode() is NodeMode.OFFBOARD
    n.arm(Mode.ARMED)
    n.setpoint(20.0)
    n.advance(P)
    assert [m.name for _, m in n.node.mode_log] == ["OFFBOARD"]


# --------------------------------------------------------------------------------------- the central side


def _run(c: CentralArming, until: float, acks: dict[int, tuple[float, Mode]] | None = None, t0: float = 0.0):
    """Call ``due`` every control period from ``t0`` to ``until``; each node in ``acks`` reports its mode from the
    given time on (once per period). Returns [(t, node, mode)] of every frame due."""
    sent = []
    for k in range(round((until - t0) / P) + 1):
        t = t0 + k * P
        for nid, (t_ack, mode) in (acks or {}).items():
            if t >= t_ack:
                c.observe(nid, mode, t)
        sent += [(t, nid, m) for nid, m in c.due(t)]
    return sent


def test_every_node_acknowledges_armed():
    c = CentralArming([1, 2, 3])
    assert c.status is Status.IDLE and c.heartbeat_mode() is Mode.DISARMED
    c.request(Mode.ARMED, 0.0)
    assert c.due(0.0) == [(1, Mode.ARMED), (2, Mode.ARMED), (3, Mode.ARMED)]
    c.observe(1, Mode.ARMED, 0.01)
    c.observe(2, Mode.OFFBOARD, 0.01)  # OFFBOARD acknowledges ARMED too
    assert c.due(0.02) == [] and c.status is Status.ARMING and c.heartbeat_mode() is Mode.DISARMED
    assert c.due(0.05) == [(3, Mode.ARMED)]
    c.observe(3, Mode.ARMED, 0.06)
    assert c.status is Status.ARMED and c.pending == [] and c.reason is None
    assert _run(c, 3.0, t0=0.07) == []
    assert c.heartbeat_mode() is Mode.ARMED and c.heartbeat_mode(flying=True) is Mode.OFFBOARD
    c.request(Mode.DISARMED, 3.0)
    assert c.status is Status.DISARMING and c.due(3.0) == [(1, Mode.DISARMED), (2, Mode.DISARMED), (3, Mode.DISARMED)]
    for nid in (1, 2, 3):
        c.observe(nid, Mode.DISARMED, 3.01)
    assert c.status is Status.DISARMED and c.due(4.0) == []


def test_one_silent_node_aborts_after_ack_timeout_and_every_node_is_sent_disarmed():
    c = CentralArming([1, 2, 3], ack_timeout=1.0, repeat_period=0.05)
    c.request(Mode.ARMED, 0.0)
    sent = _run(c, 0.99, acks={1: (0.02, Mode.ARMED), 2: (0.02, Mode.ARMED)})
    assert c.status is Status.ARMING
    to3 = [t for t, nid, m in sent if nid == 3]
    assert all(m is Mode.ARMED for _, _, m in sent)
    assert [nid for t, nid, _ in sent if t == 0.0] == [1, 2, 3] and {nid for t, nid, _m in sent if t > 0} == {3}
    # every 0.05 s on a schedule that does not drift: the first control period at or after k * 0.05 s
    assert len(to3) == 20 and all(0.05 * k - 1e-9 <= t < 0.05 * k + P for k, t in enumerate(to3))
    # the abort: at 1 s (the first call at or after it), DISARMED to every node at once
    sent = _run(c, 1.22, acks={1: (1.01, Mode.DISARMED), 2: (1.01, Mode.DISARMED)}, t0=254 * P)
    t_abort = sent[0][0]
    assert c.status is Status.ABORTED and 1.0 <= t_abort <= 1.0 + P
    assert [(nid, m) for t, nid, m in sent if t == t_abort] == [
        (1, Mode.DISARMED),
        (2, Mode.DISARMED),
        (3, Mode.DISARMED),
    ]
    assert c.reason == "not armed: node 3 (no heartbeat) did not acknowledge ARMED within 1 s; every node sent DISARMED"
    # nodes 1 and 2 acknowledged DISARMED: nothing more to them; node 3 still gets DISARMED every 0.05 s
    later = [(nid, m) for t, nid, m in sent if t > t_abort]
    assert set(later) == {(3, Mode.DISARMED)} and len(later) == 4  # 1.05, 1.10, 1.15, 1.20 (to within a period)
    assert c.heartbeat_mode() is Mode.DISARMED and c.pending == [3]
    c.observe(3, Mode.DISARMED, 1.25)
    assert c.status is Status.ABORTED and _run(c, 2.0, t0=1.25) == []


def test_a_late_acknowledgement_and_the_reason_name_what_each_node_reported():
    c = CentralArming([1, 2, 3], ack_timeout=0.5)
    c.request(Mode.ARMED, 10.0)
    c.observe(1, Mode.ARMED, 10.1)
    c.observe(2, Mode.DISARMED, 10.1)  # heard, refused to arm
    c.observe(3, Mode.ARMED, 10.6)  # too late
    assert c.status is Status.ABORTED
    assert c.reason == (
        "not armed: nodes 2 (reports DISARMED), 3 (no heartbeat) did not acknowledge ARMED within 0.5 s; "
        "every node sent DISARMED"
    )


def test_repeats_every_repeat_period_until_acknowledged_then_nothing():
    c = CentralArming([4], ack_timeout=5.0, repeat_period=0.1)
    c.observe(4, Mode.ARMED, 0.0)  # before the request: acknowledges nothing
    c.request(Mode.ARMED, 0.0)
    sent = _run(c, 0.5, acks={4: (0.42, Mode.ARMED)})
    times = [t for t, _, _ in sent]
    assert len(times) == 5 and times[0] == 0.0  # 0, 0.1, 0.2, 0.3, 0.4 (each the first period at or after)
    assert all(abs(t - 0.1 * i) <= P for i, t in enumerate(times))
    assert c.status is Status.ARMED and _run(c, 3.0, t0=0.5) == []


def test_central_arming_refuses_bad_input():
    with pytest.raises(ValueError, match="requests ARMED .1. or DISARMED .0.; a node enters OFFBOARD by itself"):
        CentralArming([1]).request(Mode.OFFBOARD, 0.0)
    with pytest.raises(ValueError, match=r"node 9 is not one of this assembly's nodes \[1, 2\]"):
        CentralArming([1, 2]).observe(9, Mode.ARMED, 0.0)
    with pytest.raises(ValueError, match="ack_timeout = 0 must be a finite number of seconds > 0"):
        CentralArming([1], ack_timeout=0)
    with pytest.raises(ValueError, match=r"node IDs \[1, 1\] repeat one"):
        CentralArming([1, 1])
    c = CentralArming([1])
    c.request(Mode.ARMED, 0.0)
    c.observe(1, Mode.ARMED, 0.1)
    c.request(Mode.DISARMED, 1.0)
    with pytest.raises(ValueError, match="cannot arm while disarming"):
        c.request(Mode.ARMED, 1.1)
    assert central_heartbeat_mode(Status.ABORTED, flying=True) is Mode.DISARMED


# --------------------------------------------------------------------------------------- pre-arm checks


def _asm(uids: list[int | None]):  # noqa: ANN202
    pos = [[0.45, 0.0, 0.0], [-0.225, 0.389711, 0.0], [-0.225, -0.389711, 0.0]]
    subs = [{"name": f"sub{i + 1}", "node_id": i + 1, "position": p} for i, p in enumerate(pos)]
    for s, u in zip(subs, uids, strict=True):
        if u is not None:
            s["unique_id"] = u
    return load_assembly({"base": "prototype", "sub_aircraft": subs})


def _heard(request, asm, beats: dict[int, dict]):  # noqa: ANN001, ANN202
    """listen() on a virtual bus on which each node sent one heartbeat (fields as given) and telemetry."""
    ch = f"prearm-{request.node.name}"
    rx = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    tx = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    codec = Codec(asm, role="node")
    try:
        for nid, kw in beats.items():
            tx.send(codec.encode_heartbeat(nid, 5, 0, kw.pop("mode", Mode.DISARMED), **kw))
            tx.send(codec.encode_att_telem(nid, np.eye(3), 20.0, 1))
        return listen(rx, asm, 0.2)
    finally:
        rx.shutdown()
        tx.shutdown()


def test_prearm_passes_with_three_disarmed_sil_nodes_of_the_right_identity(request):
    asm = _asm([sil_unique_id(1), None, sil_unique_id(3)])
    r = _heard(request, asm, {1: {}, 2: {}, 3: {}})
    assert r.failures() == [] and r.nodes[3].unique_id == 0x53494C03 and r.nodes[3].protocol_version == 2
    assert r.failures(fmu_fresh=True) == [] and r.failures(fmu_fresh=False) == ["FMU estimate not fresh"]


def test_prearm_names_a_version_mismatch(request):
    r = _heard(request, ASM, {1: {}, 2: {"protocol_version": 1}, 3: {}})
    assert PROTOCOL_VERSION == 2
    assert r.failures() == ["node 2 (sub2) speaks protocol version 1, not 2"]


def test_prearm_names_an_identity_mismatch_and_duplicate_identities(request):
    asm = _asm([0x00C0FFEE, None, None])
    r = _heard(request, asm, {1: {}, 2: {"unique_id": 0x53494C03}, 3: {}})
    assert r.failures() == [
        "node 1 (sub1) unique ID 0x53494C01 heard, 0x00C0FFEE expected (the assembly's unique_id: another board "
        "on this node ID)",
        "nodes 2 (sub2), 3 (sub3) report one unique ID 0x53494C03",
    ]


def test_prearm_names_a_node_already_armed(request):
    r = _heard(request, ASM, {1: {}, 2: {"mode": Mode.ARMED}, 3: {"mode": Mode.OFFBOARD}})
    assert r.failures() == ["node 2 (sub2) ARMED, 3 (sub3) OFFBOARD not DISARMED: disarm before arming"]


@pytest.mark.parametrize(
    ("uids", "match"),
    [
        ([-1, None, None], r"'sub_aircraft\[0\].unique_id' = -1: must be the node's 32-bit unique ID"),
        ([None, 2**32, None], r"'sub_aircraft\[1\].unique_id' = 4294967296: must be .* an integer 0..0xFFFFFFFF"),
        ([None, None, "0x1"], r"'sub_aircraft\[2\].unique_id' = '0x1': must be"),
        ([True, None, None], r"'sub_aircraft\[0\].unique_id' = True"),
        ([7, None, 7], r"'sub_aircraft\[\*\].unique_id' = \['0x00000007', '0x00000007'\]: unique IDs must differ"),
    ],
)
def test_assembly_unique_id_is_validated(uids, match):
    with pytest.raises(AssemblyError, match=match):
        _asm(uids)
