"""``ava fly``'s pre-arm checks (``hardware_interface.preflight``) on a ``virtual`` bus.

The bus is in-process, so ``ava fly`` runs through ``ava_app.cli.main`` in this process, with a second handle on
the same channel that records every frame ``ava fly`` sends, and (for the cases with nodes) a thread that plays
the nodes: a heartbeat every second and telemetry at 256 Hz, encoded by the node's codec.
"""

from __future__ import annotations

import threading
import time

import can
import numpy as np
import pytest

from ava_app.cli import main
from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from hardware_interface.codec import Codec
from hardware_interface.fmu import MavlinkLink, encode_state, open_pty
from hardware_interface.preflight import listen

ASM = load_assembly("prototype")


class Nodes(threading.Thread):
    """Emulated nodes on ``channel``: heartbeats at 1 Hz (the first at once; DISARMED, as before arming) and
    ATT/RATE telemetry at 256 Hz."""

    def __init__(self, channel: str, node_ids: list[int], health: dict[int, int] | None = None, telemetry=True):  # noqa: ANN001
        super().__init__(daemon=True)
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.codec = Codec(load_assembly({"base": "prototype", "sub_aircraft": [
            {"name": f"n{i}", "node_id": i, "position": p} for i, p in zip(
                node_ids, [[0.45, 0.0, 0.0], [-0.225, 0.389711, 0.0], [-0.225, -0.389711, 0.0], [0.0, 0.0, 0.1]],
                strict=False)]}), role="node")  # fmt: skip
        self.node_ids, self.health, self.telemetry = node_ids, health or {}, telemetry
        self.stop = threading.Event()

    def run(self) -> None:
        k, t0 = 0, time.monotonic()
        while not self.stop.is_set():
            for nid in self.node_ids:
                if k % 256 == 0:
                    self.bus.send(self.codec.encode_heartbeat(nid, k // 256, self.health.get(nid, 0), 0))
                if self.telemetry:
                    self.bus.send(self.codec.encode_att_telem(nid, np.eye(3), 20.0, k % 16))
                    self.bus.send(self.codec.encode_rate_telem(nid, np.zeros(3), 0, k % 256))
            k += 1
            time.sleep(max(0.0, t0 + k / 256 - time.monotonic()))

    def close(self) -> None:
        self.stop.set()
        self.join(timeout=2.0)
        self.bus.shutdown()


class FakeFmu(threading.Thread):
    """A fake FMU on a pty: MAVLink v2 ODOMETRY of the resting platform at 50 Hz; ``device`` is the port's path."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.pty = open_pty()
        self.link = MavlinkLink(self.pty.master_fd, threaded=False, source_system=1, source_component=1)
        self.device = self.pty.device
        self.stop = threading.Event()
        self.x = load_scenario("hover").initial_payload_state()

    def run(self) -> None:
        t0 = time.monotonic()
        while not self.stop.is_set():
            for m in encode_state(self.link.mav, self.x, np.zeros(3), time.monotonic() - t0, ("odometry",), "body"):
                self.link.send(m)
            time.sleep(0.02)

    def close(self) -> None:
        self.stop.set()
        self.join(timeout=2.0)
        self.link.close()
        self.pty.close()


def _spy(channel: str) -> can.BusABC:
    return can.Bus(interface="virtual", channel=channel, receive_own_messages=False)


def _drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (m := bus.recv(timeout=0.0)) is not None:
        out.append(m)
    return out


def test_no_nodes_on_the_bus_refuses_to_arm_naming_them_and_sends_nothing(capsys, request):
    """The issue's must-show: nothing on the bus → one line naming the three missing nodes, exit 2, within 5 s,
    and not one frame sent (the spy on the same channel reads nothing)."""
    ch = f"fly-{request.node.name}"
    spy = _spy(ch)
    tic = time.monotonic()
    code = main(["fly", "--interface", "virtual", "--channel", ch, "--fmu", "/dev/ttyACM0", "--wait", "2.5"])
    took = time.monotonic() - tic
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and took < 5.0
    assert err == [
        f"ava: error: pre-arm failed on virtual:{ch}: no heartbeat from nodes 1 (sub1), 2 (sub2), 3 (sub3) "
        "within 2.5 s; cannot open the FMU link: connection = '/dev/ttyACM0': cannot open the serial device (No "
        "such file or directory); not armed, no setpoint sent"
    ]
    assert _drain(spy) == []
    spy.shutdown()


def test_check_passes_with_every_node_fit_and_names_what_fails_otherwise(capsys, request):
    """All three nodes heartbeating healthy with telemetry: ``--check`` prints ``pre-arm: OK`` and exits 0,
    having sent nothing. Node 2 unhealthy, a node 9 the assembly does not name, node 3 silent and no FMU:
    each is named, exit 2."""
    ch = f"fly-{request.node.name}"
    spy = _spy(ch)
    nodes = Nodes(ch, [1, 2, 3])
    nodes.start()
    fmu = FakeFmu()
    fmu.start()
    try:
        code = main(["fly", "--interface", "virtual", "--channel", ch, "--fmu", fmu.device, "--wait", "1.5",
                     "--check"])  # fmt: skip
    finally:
        nodes.close()
        fmu.close()
    out = capsys.readouterr().out
    assert code == 0, out
    assert out.strip().splitlines()[-1] == "pre-arm: OK"
    assert "node 1 (sub1): heartbeat mode 0, health 0" in out
    sent = [m for m in _drain(spy) if (m.arbitration_id & 0x7F) == 0]  # frames from the central (node 0)
    assert sent == []

    nodes = Nodes(ch, [1, 2, 9], health={2: 2})
    nodes.start()
    try:
        code = main(["fly", "--interface", "virtual", "--channel", ch, "--wait", "1.5", "--check"])
    finally:
        nodes.close()
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert code == 2
    assert last == (
        "pre-arm: FAILED: no heartbeat from node 3 (sub3) within 1.5 s; node 2 (sub2) health 2 not OK; "
        "nodes not in the assembly file on the bus: 9; no FMU link (give --fmu)"
    )
    spy.shutdown()


def test_silent_telemetry_is_a_failure_even_with_heartbeats(request):
    """Heartbeats alone (a node whose estimator is down): every node named for its telemetry."""
    ch = f"fly-{request.node.name}"
    nodes = Nodes(ch, [1, 2, 3], telemetry=False)
    bus = _spy(ch)
    nodes.start()
    try:
        report = listen(bus, ASM, 1.5)
    finally:
        nodes.close()
        bus.shutdown()
    assert report.failures() == ["no fresh telemetry from node 1 (sub1), 2 (sub2), 3 (sub3)"]
    assert all(report.nodes[n].heartbeat_at > -np.inf for n in (1, 2, 3))


@pytest.mark.parametrize("bad", [0.0, -1.0])
def test_bad_wait_is_refused(capsys, bad):
    with pytest.raises(SystemExit) as e:
        main(["fly", "--interface", "virtual", "--wait", str(bad)])
    assert e.value.code == 2
    assert f"argument --wait: '{bad}' must be a finite number > 0" in capsys.readouterr().err
