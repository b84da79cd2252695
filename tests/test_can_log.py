"""The CAN traffic log (``hardware_interface.bus.CanLog``, ``ava can sil --can-log``): python-can's own Logger
files, read back by python-can and by ``cantools decode``. The SIL run's log is checked in test_can_cli.py."""

from __future__ import annotations

import subprocess
import sys
import uuid

import can
import numpy as np
import pytest

from ava_app.cli import main
from ava_drake.errors import AvaInputError
from ava_drake.params import load_assembly
from hardware_interface.bus import CAN_LOG_SUFFIXES, CanLog, check_can_log_path
from hardware_interface.codec import Codec
from hardware_interface.dbc import dbc_for_assembly
from hardware_interface.ids import sent_by_central

ASM = load_assembly("prototype")
CODEC = Codec(ASM)


def _traffic() -> tuple[list[can.Message], list[can.Message]]:
    """What the central computer sends (3 setpoints, its heartbeat, an ARM_MODE) and what the nodes send (3
    ATT_TELEM, 3 RATE_TELEM, 3 heartbeats): 5 + 9 frames."""
    R = np.eye(3)
    central = [CODEC.encode_setpoint(n, R, 10.0 + n, n) for n in (1, 2, 3)]
    central += [CODEC.encode_heartbeat(0, 12, 0, 2), CODEC.encode_arm(2, 1, 7)]
    nodes = [CODEC.encode_att_telem(n, R, 9.0, n) for n in (1, 2, 3)]
    nodes += [CODEC.encode_rate_telem(n, np.array([0.1, 0.2, 0.3]), 0, n) for n in (1, 2, 3)]
    nodes += [CODEC.encode_heartbeat(n, 12, 0, 2) for n in (1, 2, 3)]
    return central, nodes


def _session(path, **kwargs) -> tuple[CanLog, list[tuple[bool, int, bytes]]]:
    """A central handle and a node handle on a fresh virtual channel, a log listening on it: the 14 frames sent
    alternately; returns the closed log and (sent by the central, ID, data) of what was sent, in order."""
    ch = f"test-can-log-{uuid.uuid4().hex}"
    central_bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    node_bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    sent = []
    try:
        with CanLog(path, "virtual", ch, **kwargs) as log:
            central, nodes = _traffic()
            for k in range(max(len(central), len(nodes))):
                for bus, frames, by_central in ((central_bus, central, True), (node_bus, nodes, False)):
                    if k < len(frames):
                        bus.send(frames[k])
                        sent.append((by_central, frames[k].arbitration_id, bytes(frames[k].data)))
    finally:
        central_bus.shutdown()
        node_bus.shutdown()
    return log, sent


@pytest.mark.parametrize("suffix", CAN_LOG_SUFFIXES)
def test_every_frame_is_logged_in_order_with_its_direction_and_python_can_reads_it_back(tmp_path, suffix):
    """14 frames, 5 of them the central's: python-can's LogReader gets all 14 back from the file, with their IDs,
    data and direction (the central's marked sent: ``Tx`` / ``T``), in the order they were sent."""
    log, sent = _session(tmp_path / f"run{suffix}", direction=sent_by_central)
    assert (log.frames, log.sent, log.errors) == (14, 5, [])
    back = list(can.LogReader(str(log.path)))
    assert [(not m.is_rx, m.arbitration_id, bytes(m.data)) for m in back] == sent
    assert all(m.is_extended_id and m.dlc == 8 for m in back)
    stamps = [m.timestamp for m in back]
    assert stamps == sorted(stamps)  # receive times: on the wall clock (ASC: relative to the file's start)
    assert (stamps[0] == 0.0) if suffix == ".asc" else (stamps[0] > 1e9)


def test_without_a_direction_function_the_virtual_bus_calls_every_frame_received(tmp_path):
    log, _ = _session(tmp_path / "run.log")
    assert (log.frames, log.sent) == (14, 0)
    assert all(line.endswith(" R") for line in log.path.read_text().splitlines())


def test_cantools_decode_reads_the_candump_log_with_the_assemblys_dbc(tmp_path):
    """``python -m cantools decode`` (its command line) on the candump-format log, with the DBC ``ava can dbc``
    writes: every one of the 14 lines decoded, each by its per-node message name."""
    log, _ = _session(tmp_path / "run.log", direction=sent_by_central)
    dbc = tmp_path / "prototype.dbc"
    dbc.write_text(dbc_for_assembly(ASM))
    with log.path.open() as f:
        r = subprocess.run(
            [sys.executable, "-m", "cantools", "decode", "--single-line", str(dbc)],
            stdin=f,
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    names = [ln.split(" :: ")[1].split("(")[0] for ln in lines]
    assert names == [
        "ATT_SETPOINT_N1", "ATT_TELEM_N1", "ATT_SETPOINT_N2", "ATT_TELEM_N2", "ATT_SETPOINT_N3", "ATT_TELEM_N3",
        "HEARTBEAT_CENTRAL", "RATE_TELEM_N1", "ARM_MODE_N2", "RATE_TELEM_N2", "RATE_TELEM_N3", "HEARTBEAT_N1",
        "HEARTBEAT_N2", "HEARTBEAT_N3",
    ]  # fmt: skip
    assert "ATT_SETPOINT_N2(roll: 0.0 rad, pitch: 0.0 rad, yaw: 1.5708 rad, thrust: 0.30012" in lines[2]
    assert lines[8].endswith(" T :: ARM_MODE_N2(mode: ARMED, counter: 7, reserved: 0)")
    assert (
        "HEARTBEAT_N3(unique_id: 1397312515, uptime_s: 12 s, health: OK, mode: OFFBOARD, protocol_version: 2)"
        in (lines[13])
    )


def test_a_log_suffix_no_tool_reads_is_refused_with_the_suffix_named(tmp_path, capsys):
    with pytest.raises(
        AvaInputError, match=r"^CAN log '.*run\.txt': the suffix '\.txt' is none of \.asc, \.blf, \.log"
    ):
        check_can_log_path(tmp_path / "run.txt")
    assert check_can_log_path("a/b.BLF").name == "b.BLF"  # (the suffix in any case)
    # the command refuses it before it flies
    assert main(["can", "sil", "--duration", "1", "--can-log", str(tmp_path / "run.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the suffix '.csv' is none of .asc, .blf, .log" in err[0], err
    assert not (tmp_path / "run.csv").exists()


def test_closing_twice_is_harmless_and_a_closed_log_holds_what_was_queued(tmp_path):
    """Frames sent just before close are still written: close drains the log's queue after stopping its thread."""
    ch = f"test-can-log-{uuid.uuid4().hex}"
    tx = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    try:
        log = CanLog(tmp_path / "burst.log", "virtual", ch)
        frames = [CODEC.encode_rate_telem(1, np.zeros(3), 0, k % 256) for k in range(2000)]
        for f in frames:
            tx.send(f)
        log.close()
        log.close()
    finally:
        tx.shutdown()
    assert log.frames == 2000 and len(log.path.read_text().splitlines()) == 2000
