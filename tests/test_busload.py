"""CAN frame lengths, Swarmlink bus load and the ``ava can busload`` command."""

from __future__ import annotations

import re

import pytest

from ava_app.cli import main as ava_main
from ava_drake.errors import AvaInputError
from ava_drake.params import load_assembly
from diagrams.can_plant import add_can_plant
from hardware_interface.bridge import CanBridge
from hardware_interface.can_timing import FD_LENGTHS, bus_load, fd_frame_bits, frame_bits, frame_time, max_nodes
from hardware_interface.ids import CONTROL_RATE_HZ
from hardware_interface.node import NodeEmulator
from hardware_interface.schedule import swarmlink_load, swarmlink_max_nodes, swarmlink_messages


def linux_can_frame_bits(is_fd: bool, is_eff: bool, stuffing: bool, data_len: int) -> int:
    """An independent count: Linux's ``can_frame_bits()`` (include/linux/can/length.h), intermission included."""

    def stuffed(n: int) -> int:
        return n + (n - 1) // 4 if stuffing else n

    if is_fd:
        header = 41 if is_eff else 22
        crc_field = 28 if data_len <= 16 else 33  # stuff count, CRC 17/21, delimiter, fixed stuff bits
        return stuffed(header + 8 * data_len) + crc_field + 9 + 3
    header = 39 if is_eff else 19
    return stuffed(header + 8 * data_len + 16) + 9 + 3


def test_classic_frames_match_design_md():
    assert frame_bits(8, extended=True) == 160
    assert frame_bits(8, extended=True, worst_case_stuffing=False) == 131
    assert frame_bits(8, extended=False) == 135
    assert frame_bits(8, extended=False, worst_case_stuffing=False) == 111


@pytest.mark.parametrize("extended", [False, True])
@pytest.mark.parametrize("stuffing", [False, True])
def test_classic_and_fd_lengths_agree_with_an_independent_count(extended, stuffing):
    for dlc in range(9):
        assert frame_bits(dlc, extended, stuffing) == linux_can_frame_bits(False, extended, stuffing, dlc)
    for n in FD_LENGTHS:
        nominal, data = fd_frame_bits(n, extended, stuffing)
        assert nominal + data == linux_can_frame_bits(True, extended, stuffing, n)
        assert nominal == (36 if extended else 17) + 13 + ((((36 if extended else 17) - 1) // 4) if stuffing else 0)


def test_fd_frame_time_splits_the_two_rates():
    assert fd_frame_bits(8, True) == (57, 114)
    assert frame_time(8, True, 1e6, fd=True, data_bitrate=5e6) == pytest.approx(57e-6 + 114 / 5e6, rel=1e-15)
    assert frame_time(8, True, 1e6, fd=True, data_bitrate=1e6) == pytest.approx(171e-6, rel=1e-15)  # no switch
    assert frame_time(8, True, 1e6) == pytest.approx(160e-6, rel=1e-15)


def test_bad_lengths_and_rates_are_refused():
    with pytest.raises(AvaInputError, match="0..8 bytes"):
        frame_bits(9, True)
    with pytest.raises(AvaInputError, match="a CAN FD frame carries one of"):
        fd_frame_bits(9, True)
    with pytest.raises(AvaInputError, match="applies to CAN FD only"):
        frame_time(8, True, 1e6, data_bitrate=2e6)
    with pytest.raises(AvaInputError, match="below the nominal"):
        frame_time(8, True, 1e6, fd=True, data_bitrate=5e5)
    with pytest.raises(AvaInputError, match="rate = 0"):
        bus_load(3, 0.0, 3)


def test_three_nodes_at_100_hz_with_heartbeats():
    heartbeats = 3 + 1  # one a second from each node and one from the central computer
    want = (3 * 100 * 3 + heartbeats) * 160 / 1e6
    assert abs(bus_load(3, 100.0, 3) - want) <= 1e-12
    assert abs(swarmlink_load(3, 100.0) - want) <= 1e-12  # the same traffic, read from the DBC


def test_the_dbc_schedule_is_three_frames_per_period_and_a_heartbeat():
    msgs = {m.name: m for m in swarmlink_messages()}
    assert {n for n, m in msgs.items() if m.schedule == "ControlPeriod"} == {"ATT_SETPOINT", "ATT_TELEM", "RATE_TELEM"}
    assert msgs["HEARTBEAT"].schedule == "Heartbeat" and msgs["HEARTBEAT"].cycle_time_ms == 1000
    assert msgs["ARM_MODE"].schedule == "Event"
    assert all(m.length == 8 and m.extended for m in msgs.values())
    assert msgs["ATT_SETPOINT"].direction == "CentralToNode" and msgs["RATE_TELEM"].direction == "NodeToCentral"


@pytest.mark.parametrize("rate", [50.0, 100.0, 128.0, 250.0, 400.0])
@pytest.mark.parametrize("fd", [False, True])
def test_max_nodes_is_the_boundary_of_bus_load(rate, fd):
    kw = {"fd": fd, "data_bitrate": 5e6 if fd else None}
    n = max_nodes(rate, 3, 0.5, **kw)
    assert bus_load(n, rate, 3, **kw) <= 0.5 < bus_load(n + 1, rate, 3, **kw)
    m = swarmlink_max_nodes(rate, 0.5, **kw)
    assert m == n
    assert swarmlink_load(m, rate, **kw) <= 0.5 < swarmlink_load(m + 1, rate, **kw)


def test_max_nodes_edge_cases():
    assert max_nodes(100.0, 3) == 10  # 160 bit: (0.5 * 1e6 / 160 - 1) / 301 = 10.38
    assert max_nodes(100.0, 3, limit=1e-5) == 0  # not even the central's heartbeat fits
    with pytest.raises(AvaInputError, match="unbounded"):
        max_nodes(100.0, 0, heartbeat_hz=0.0)


# --------------------------------------------------------------------- the command


def run(argv: list[str], capsys) -> tuple[int, str]:
    code = ava_main(argv)
    return code, capsys.readouterr().out


def test_busload_command_prints_the_numbers(capsys):
    code, out = run(["can", "busload", "--rate", "100"], capsys)
    assert code == 0
    assert "assembly 'prototype' (n = 3), control rate 100 Hz, classic CAN 1 Mbit/s" in out
    for name in ("ATT_SETPOINT", "ATT_TELEM", "RATE_TELEM", "HEARTBEAT", "ARM_MODE"):
        row = next(line for line in out.splitlines() if line.split()[:1] == [name])
        assert re.search(r"\b8\s+131\s+160\s+160\.0$", row), row
    load = bus_load(3, 100.0, 3)
    assert f"bus load at n = 3     {100 * load:.2f} %" in out  # 14.46 %
    assert "frames per second     904" in out
    assert "largest n at <= 50 %  10 (node IDs allow 127)" in out
    assert f"bus load at n = 10    {100 * bus_load(10, 100.0, 3):.2f} %" in out


def test_busload_defaults_to_the_rate_the_bridge_sends_at(capsys):
    """256 Hz, the CanBridge's and the SIL plant's setpoint period 1/256 s (not the TLC's 128 Hz, which reported
    half the load): 3 x 3 x 256 + 4 = 2308 frames/s of 160 bits, 36.93 %; 4 nodes at most under 50 %."""
    import inspect

    assert CONTROL_RATE_HZ == 256.0 and 1.0 / load_assembly("prototype").tlc.period == 128.0
    for f in (CanBridge, NodeEmulator, add_can_plant):
        assert inspect.signature(f).parameters["period"].default == 1.0 / CONTROL_RATE_HZ, f
    _, out = run(["can", "busload"], capsys)
    assert "control rate 256 Hz" in out
    assert "frames per second     2308" in out and 2308 == 3 * 3 * 256 + 4
    assert f"bus load at n = 3     {100 * bus_load(3, 256.0, 3):.2f} %" in out
    assert "bus load at n = 3     36.93 %" in out
    assert "largest n at <= 50 %  4 (node IDs allow 127)" in out and max_nodes(256.0, 3) == 4


def test_busload_fd(capsys):
    code, out = run(["can", "busload", "--rate", "100", "--fd", "--data-bitrate", "5000000"], capsys)
    assert code == 0 and "CAN FD 1 / 5 Mbit/s" in out
    row = next(line for line in out.splitlines() if line.split()[:1] == ["ATT_SETPOINT"])
    assert "49 + 96" in row and "57 + 114" in row and row.endswith(f"{(57e-6 + 114 / 5e6) * 1e6:.1f}")
    kw = {"fd": True, "data_bitrate": 5e6}
    assert f"bus load at n = 3     {100 * bus_load(3, 100.0, 3, **kw):.2f} %" in out
    assert f"largest n at <= 50 %  {max_nodes(100.0, 3, **kw)} " in out


def test_busload_input_errors(capsys, tmp_path):
    assert ava_main(["can", "busload", "--data-bitrate", "2000000"]) == 2
    assert capsys.readouterr().err == "ava: error: --data-bitrate applies to CAN FD only: add --fd\n"
    assert ava_main(["can", "busload", "--assembly", str(tmp_path / "nope.yaml")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ava: error: ") and "nope.yaml" in err and err.count("\n") == 1
    with pytest.raises(SystemExit) as e:
        ava_main(["can", "busload", "--rate", "-5"])
    assert e.value.code == 2


def test_can_without_a_subcommand_prints_its_help_and_exits_2(capsys):
    code, out = run(["can"], capsys)
    assert code == 2
    for sub in ("busload", "sil", "dbc"):
        assert sub in out
