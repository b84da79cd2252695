"""The cross-process CAN bus (``hardware_interface.unix_bus``, python-can interface ``unixdgram``).

Two buses in this process, then a second process that echoes every frame back with its ID + 1, then that process
killed with SIGKILL while we keep sending.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
import uuid

import can
import pytest

from hardware_interface.unix_bus import channel_dir

ECHO = textwrap.dedent(
    """
    import sys, can
    bus = can.Bus(interface="unixdgram", channel=sys.argv[1])
    print("ready", flush=True)
    while True:
        m = bus.recv(timeout=5.0)
        if m is None:
            break
        if m.arbitration_id == 0x7FF:
            break
        bus.send(can.Message(arbitration_id=m.arbitration_id + 1, data=m.data, is_extended_id=m.is_extended_id))
    bus.shutdown()
    """
)


@pytest.fixture
def channel() -> str:
    return f"t-{uuid.uuid4().hex[:10]}"


def test_two_buses_see_each_others_frames_in_order_and_not_their_own(channel):
    a = can.Bus(interface="unixdgram", channel=channel)
    b = can.Bus(interface="unixdgram", channel=channel)
    try:
        for k in range(1000):
            a.send(can.Message(arbitration_id=0x1000 + k, data=k.to_bytes(2, "little"), is_extended_id=True))
        got = [b.recv(timeout=1.0) for _ in range(1000)]
        assert [m.arbitration_id for m in got] == [0x1000 + k for k in range(1000)]  # none lost, in order
        assert all(m.is_extended_id and int.from_bytes(m.data, "little") == k for k, m in enumerate(got))
        assert a.recv(timeout=0.05) is None  # its own frames do not come back
        assert b.recv(timeout=0.0) is None
    finally:
        a.shutdown()
        a.shutdown()  # twice is safe
        b.shutdown()


def test_a_frame_crosses_processes_and_a_killed_peer_is_dropped_and_counted(channel):
    """The echo process returns 200 frames with ID + 1; after SIGKILL its socket refuses, the sender drops it
    (``dead_peers`` = 1) and carries on without an error."""
    proc = subprocess.Popen([sys.executable, "-c", ECHO, channel], stdout=subprocess.PIPE, text=True)
    bus = can.Bus(interface="unixdgram", channel=channel)
    try:
        assert proc.stdout.readline().strip() == "ready"
        for k in range(200):
            bus.send(can.Message(arbitration_id=0x100 + 2 * k, data=[k], is_extended_id=False))
            back = bus.recv(timeout=2.0)
            assert back is not None and back.arbitration_id == 0x101 + 2 * k and back.data == bytes([k])
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=5.0)
        bus.send(can.Message(arbitration_id=0x10, data=[1]))
        bus.send(can.Message(arbitration_id=0x11, data=[2]))
        assert bus.dead_peers == 1
        assert [p for p in channel_dir(channel).glob("*.sock")] == [bus._path]  # noqa: SLF001
    finally:
        if proc.poll() is None:
            proc.kill()
        bus.shutdown()


def test_a_bad_channel_name_is_refused():
    with pytest.raises(ValueError, match=r"unixdgram channel '\.\./x': use 1-64 letters, digits"):
        can.Bus(interface="unixdgram", channel="../x")


def test_receive_timeout_is_honoured(channel):
    bus = can.Bus(interface="unixdgram", channel=channel)
    try:
        tic = time.monotonic()
        assert bus.recv(timeout=0.2) is None
        assert time.monotonic() - tic >= 0.19  # it waited (an upper bound would time the machine)
    finally:
        bus.shutdown()
