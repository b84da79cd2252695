"""The per-assembly DBC: the Swarmlink template messages copied once per quadrotor, for standard CAN tools
(``ava can dbc``)."""

from __future__ import annotations

import copy
from pathlib import Path

import cantools
from cantools.database.can import Database, Node

from ava_drake.params import Assembly

from .ids import CENTRAL_NODE_ID, DBC_PATH, DIRECTION, Direction, MsgType, frame_id

__all__ = ["dbc_for_assembly"]


def dbc_for_assembly(assembly: Assembly, dbc_path: str | Path = DBC_PATH) -> str:
    """DBC text with one copy of each message per quadrotor (``ATT_SETPOINT_N2`` = node 2's frame ID),
    plus ``HEARTBEAT_CENTRAL`` (node 0), so standard CAN tools decode a real bus by frame ID."""
    template = cantools.database.load_file(str(dbc_path))
    nodes = [Node("CENTRAL", "the central computer (node 0)")]
    messages = []

    def copy_of(t: MsgType, node_id: int, suffix: str, node_name: str, label: str):
        m = copy.deepcopy(template.get_message_by_frame_id(frame_id(t, 0)))
        m.frame_id = frame_id(t, node_id)
        m.name = f"{t.name}_{suffix}"
        to_central = DIRECTION[t] is Direction.NODE_TO_CENTRAL or (t is MsgType.HEARTBEAT and node_id != 0)
        m.senders[:] = [node_name if to_central else "CENTRAL"]  # (no setter: replace in place)
        receivers = ["CENTRAL"] if to_central else [n.name for n in nodes[1:]] if node_id == 0 else [node_name]
        for s in m.signals:
            s.receivers = list(receivers)
        m.comment = f"{label}. {m.comment or ''}".strip()
        return m

    for s in assembly.subs:
        nodes.append(Node(f"N{s.node_id}", f"quadrotor '{s.name}', node {s.node_id}, thrust_max {s.thrust_max:g} N"))
    for s in assembly.subs:
        for t in (MsgType.ARM_MODE, MsgType.ATT_SETPOINT, MsgType.ATT_TELEM, MsgType.RATE_TELEM, MsgType.HEARTBEAT):
            messages.append(copy_of(t, s.node_id, f"N{s.node_id}", f"N{s.node_id}", f"Node {s.node_id} ({s.name})"))
    messages.append(copy_of(MsgType.HEARTBEAT, CENTRAL_NODE_ID, "CENTRAL", "CENTRAL", "The central computer"))
    db = Database(
        messages=messages,
        nodes=nodes,
        version=template.version,
        dbc_specifics=template.dbc,
    )
    return db.as_dbc_string()
