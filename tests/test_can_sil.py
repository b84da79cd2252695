"""The CAN bridge, the emulated PX4 nodes and the SIL closed loop over python-can's virtual bus, with faults."""

from __future__ import annotations

import functools

import can
import numpy as np
import pytest
from conftest import cached_run

from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from ava_drake.simulation import ExitStatus, tracking_errors
from hardware_interface.node import NodeMode
from hardware_interface.protocol import Codec, MsgType, frame_id
from hardware_interface.sil import parse_faults, run_sil

ASM = load_assembly("prototype")
PERIOD = 1.0 / 256.0  # s, the bridge's setpoint period and the nodes' update period


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x)))


@functools.cache
def sil(scenario: str, duration: float, faults: str = "") -> object:
    spec, restarts = parse_faults([f for f in faults.split() if f])
    return run_sil(ASM, load_scenario(scenario), "tlc", duration=duration, faults=spec, restarts=restarts)


# --------------------------------------------------------------------- the closed loop over the bus


@pytest.mark.parametrize(("scenario", "duration"), [("hover", 10.0), ("independent-6d", 15.0)])
def test_sil_tracks_within_1p5x_of_the_pure_simulation(scenario, duration):
    r = sil(scenario, duration)
    pure = cached_run("prototype", scenario, duration)
    assert r.status is ExitStatus.COMPLETE, r.message
    ep, eR = tracking_errors(r.log)
    ep0, eR0 = tracking_errors(pure.log)
    assert rms(ep) <= 1.5 * rms(ep0), (rms(ep), rms(ep0))
    assert rms(eR) <= 1.5 * rms(eR0), (rms(eR), rms(eR0))
    b = r.can["bridge"]
    # every period one setpoint per node, nothing rejected, no link ever lost
    assert b["sent"] >= 0.99 * ASM.n * duration / PERIOD
    assert b["rejected"] == {} and b["link_losses"] == 0 and b["send_errors"] == 0
    assert all(nd["modes"][0][1] == "OFFBOARD" and len(nd["modes"]) == 1 for nd in r.can["nodes"])
    # the run was paced at real time (it may fall behind, never run ahead)
    assert r.can["realtime_rate"] <= 1.05


def test_ten_percent_random_loss_stays_bounded():
    """10 % of the frames lost at random in both directions: errors after 5 s stay under 5 cm / 1 deg."""
    r = sil("hover", 10.0, "drop=0.1 seed=3")
    assert r.status is ExitStatus.COMPLETE, r.message
    assert 0.08 < r.can["faults"]["dropped"] / (r.can["bridge"]["sent"] + r.can["bridge"]["received"]) < 0.12
    ep, eR = tracking_errors(r.log)
    late = r.log["t"] >= 5.0
    assert ep[late].max() < 0.05 and eR[late].max() < 1.0
    assert r.can["bridge"]["link_losses"] == 0  # 10 % loss never starves a node for 0.1 s


def test_setpoint_outage_holds_then_fails_safe_at_the_right_times():
    """Setpoints to node 2 cut over [3, 5) s: HOLD after 3 periods, FAILSAFE after COM_OF_LOSS_T = 1 s, back after."""
    r = sil("hover", 7.0, "outage=3:5:2 send-only")
    assert r.status is ExitStatus.COMPLETE, r.message
    node2 = next(nd for nd in r.can["nodes"] if nd["node_id"] == 2)
    modes = node2["modes"]
    names = [m for _, m in modes]
    assert names == ["OFFBOARD", "HOLD", "FAILSAFE", "OFFBOARD"], modes
    t_hold, t_fs, t_back = (t for t, m in modes[1:])
    # the last frame before the cut is sent one period before 3 s and seen half a period later
    seen = 3.0 - PERIOD + 0.5 * PERIOD
    assert t_hold == pytest.approx(seen + 3 * PERIOD, abs=1.01 * PERIOD)  # "a few missed periods": 3
    assert t_fs == pytest.approx(seen + 1.0, abs=1.01 * PERIOD)  # COM_OF_LOSS_T = 1 s
    assert t_back == pytest.approx(5.0 + 0.5 * PERIOD, abs=1.01 * PERIOD)
    others = [nd for nd in r.can["nodes"] if nd["node_id"] != 2]
    assert all(len(nd["modes"]) == 1 for nd in others)
    # the node's telemetry kept flowing: the central side never marked it lost; the platform stayed up
    assert r.can["bridge"]["link_losses"] == 0
    assert r.log["p0"][:, 2].min() > 0.5


def test_telemetry_loss_marks_the_node_lost_and_reported():
    r = sil("hover", 5.0, "outage=2:3:1 recv-only")
    assert r.status is ExitStatus.COMPLETE, r.message
    assert r.can["bridge"]["link_losses"] == 1
    assert r.can["faults"]["outage"] > 0.9 * 2 * 1.0 / PERIOD  # its ATT and RATE frames for 1 s


def test_node_restart_is_detected_from_uptime_going_backwards():
    r = sil("hover", 4.5, "restart=1@2.5")
    assert r.status is ExitStatus.COMPLETE, r.message
    assert r.can["bridge"]["restarts"] == {1: 1, 2: 0, 3: 0}


def test_duplicated_and_reordered_frames_are_counted_not_used():
    r = sil("hover", 4.0, "duplicate=0.1 reorder=0.05 seed=5 recv-only")
    assert r.status is ExitStatus.COMPLETE, r.message
    b = r.can["bridge"]
    assert r.can["faults"]["duplicated"] > 100 and r.can["faults"]["reordered"] > 50
    # each duplicate of a telemetry frame carries a counter already seen: refused and counted
    assert b["repeated_counters"] > 0.9 * r.can["faults"]["duplicated"]
    ep, _ = tracking_errors(r.log)
    assert ep[r.log["t"] >= 3.0].max() < 0.05


def test_fault_words_are_checked():
    from ava_drake.errors import AvaInputError

    with pytest.raises(AvaInputError, match=r"fault 'drop' = 2.0: a probability must be in \[0, 1\]"):
        parse_faults(["drop=2"])
    with pytest.raises(AvaInputError, match=r"unknown fault 'jitter'"):
        parse_faults(["jitter=1"])
    spec, restarts = parse_faults(["outage=1:2:2,3", "restart=1@3"])
    assert spec.outages == [(1.0, 2.0, (2, 3))] and restarts == [(1, 3.0)]


# --------------------------------------------------------------------- receive paths under garbage


def _random_frames(n: int, seed: int, node_ids: list[int]) -> list[can.Message]:
    rng = np.random.default_rng(seed)
    codec = Codec(ASM)
    frames = []
    types = list(MsgType)
    for k in range(n):
        kind = k % 4
        if kind == 0:  # anything
            ext = bool(rng.integers(2))
            aid = int(rng.integers(0, 1 << 29)) if ext else int(rng.integers(0, 1 << 11))
            data = bytes(rng.integers(0, 256, int(rng.integers(0, 9)), dtype=np.uint8))
            frames.append(can.Message(arbitration_id=aid, is_extended_id=ext, data=data))
        elif kind == 1:  # a known type to a node that is not ours
            aid = frame_id(types[int(rng.integers(len(types)))], int(rng.choice([4, 9, 100, 127])))
            frames.append(
                can.Message(
                    arbitration_id=aid, is_extended_id=True, data=bytes(rng.integers(0, 256, 8, dtype=np.uint8))
                )
            )
        elif kind == 2:  # a known type and node, random payload (may decode out of range)
            aid = frame_id(types[int(rng.integers(len(types)))], int(rng.choice(node_ids)))
            frames.append(
                can.Message(
                    arbitration_id=aid, is_extended_id=True, data=bytes(rng.integers(0, 256, 8, dtype=np.uint8))
                )
            )
        else:  # a valid frame with a wrong length
            m = codec.encode_rate_telem(int(rng.choice(node_ids)), rng.normal(size=3), 0, int(rng.integers(256)))
            frames.append(
                can.Message(
                    arbitration_id=m.arbitration_id, is_extended_id=True, data=bytes(m.data)[: int(rng.integers(0, 8))]
                )
            )
    return frames  # fmt: skip


def test_bridge_receive_path_survives_1e5_random_frames():
    from hardware_interface.bridge import TelemetryStore

    store = TelemetryStore(Codec(ASM), [1, 2, 3])
    frames = _random_frames(100_000, 1, [1, 2, 3])
    for f in frames:
        store.on_message_received(f)  # nothing may escape
    assert store.rejects.total + store.received == len(frames)
    assert store.rejects.total > 0.7 * len(frames)
    assert store.rejects.by_reason.get("BadLengthError", 0) >= 0.25 * len(frames) * 0.99
    assert store.rejects.by_reason.get("ForeignNodeError", 0) > 0


def test_node_receive_path_survives_1e5_random_frames():
    from hardware_interface.node import NodeEmulator

    ch = "test-node-fuzz"
    tx = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    rx = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    node = NodeEmulator(ASM, 0, rx, Codec(ASM))
    frames = _random_frames(100_000, 2, [1, 2, 3])
    try:
        for k in range(0, len(frames), 1000):  # stay below the virtual bus's queue limit
            for f in frames[k : k + 1000]:
                tx.send(f)
            node._drain()
    finally:
        tx.shutdown()
        rx.shutdown()
    assert node.rejects.total + node.received + node.ignored == len(frames)
    # every frame of the wrong length is rejected as such; frames for other nodes are skipped, counted
    assert node.rejects.by_reason["BadLengthError"] == len(frames) // 4
    assert node.ignored > 0.2 * len(frames)
    assert node.rejects.by_reason["UnknownFrameError"] > 0.2 * len(frames)


def _run_bridge(bus: can.BusABC, duration: float) -> dict:
    """A bridge alone on ``bus`` with constant level-hover commands for ``duration`` s; its stats."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from hardware_interface.bridge import CanBridge

    b = DiagramBuilder()
    br = b.AddSystem(CanBridge(ASM, bus, period=PERIOD, notifier=False))
    q = b.AddSystem(ConstantVectorSource(np.tile([1.0, 0, 0, 0], 3)))
    t = b.AddSystem(ConstantVectorSource(np.full(3, 20.0)))
    b.Connect(q.get_output_port(), br.GetInputPort("attitude_command"))
    b.Connect(t.get_output_port(), br.GetInputPort("thrust_command"))
    Simulator(b.Build()).AdvanceTo(duration)
    return br.stats()


def test_bridge_send_errors_are_counted_and_retried_never_raised():
    """A bus that raises CanOperationError (bus-off, full queue) on every other send."""

    class Flaky(can.BusABC):
        def __init__(self):
            self.k = 0
            self.ok = 0
            super().__init__(channel="flaky")

        def send(self, msg, timeout=None):
            self.k += 1
            if self.k % 2 == 0:
                raise can.CanOperationError("bus-off (test)")
            self.ok += 1

        def _recv_internal(self, timeout):
            return None, False

    bus = Flaky()
    st = _run_bridge(bus, 1.0)
    assert st["send_errors"] > 0 and st["sent"] == bus.ok
    assert st["sent"] >= 3 * 128  # every setpoint got through on its retry
    assert st["send_retries_failed"] == 0
    assert NodeMode.FAILSAFE == 4


# --------------------------------------------------------------------- the fault injector itself, and full queues


def test_fault_injector_delays_and_cuts_by_simulation_time():
    from hardware_interface.bus import FaultSpec, FaultyBus, SimClock

    ch = "test-faulty-unit"
    a = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    b = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    clock = SimClock()
    fb = FaultyBus(a, FaultSpec(delay=0.05, outages=[(1.0, 2.0, (2,))], directions="send"), clock)
    codec = Codec(ASM)
    try:
        fb.send(codec.encode_rate_telem(1, np.zeros(3), 0, 1))
        assert b.recv(timeout=0.01) is None  # held: not yet 50 ms of simulation time
        clock.t = 0.06
        fb.send(codec.encode_rate_telem(1, np.zeros(3), 0, 2))  # releases the first, holds the second
        got = b.recv(timeout=0.1)
        assert got is not None and codec.decode(got).counter == 1
        clock.t = 1.5  # inside node 2's outage: its frames vanish, node 1's go through (after their delay)
        fb.send(codec.encode_rate_telem(2, np.zeros(3), 0, 3))
        assert fb.counts["outage"] == 1 and fb.counts["delayed"] == 2
    finally:
        fb.shutdown()
        b.shutdown()


def test_full_receive_queue_is_a_counted_send_error():
    """python-can's virtual bus raises CanOperationError when a receiver's queue is full: counted, no crash."""

    ch = "test-full-queue"
    tx = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    stuck = can.Bus(interface="virtual", channel=ch, receive_own_messages=False, rx_queue_size=10)  # never read
    try:
        st = _run_bridge(tx, 0.5)
        assert st["sent"] == 10  # the queue's size
        assert st["send_errors"] > 100 and st["send_retries_failed"] > 50
    finally:
        tx.shutdown()
        stuck.shutdown()


def test_can_sil_cli_bad_input_is_one_line():
    import os
    import subprocess
    import sys

    env = {**os.environ, "MPLBACKEND": "Agg"}
    for args, fragment in (
        (["--fault", "drop=x"], "--fault 'drop=x': cannot read its value"),
        (["--fault", "restart=9@1"], "node 9 is not in the assembly"),
        (["--duration", "-2"], "--duration -2.0: must be a finite number of seconds > 0"),
    ):
        r = subprocess.run([sys.executable, "-m", "ava_drake.cli", "can", "sil", *args], capture_output=True,
                           text=True, env=env, timeout=120)  # fmt: skip
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 2 and len(lines) == 1 and fragment in lines[0], r.stderr


def test_a_stale_link_takes_its_node_out_of_the_allocation_where_the_rest_can_fly():
    """tetra4 (tolerates one loss) over the bus: node 3's frames vanish both ways from 2 s. The bridge marks its
    link lost 0.1 s later and the failure monitor takes it out of N. It still flies what PX4 flies on setpoint
    loss — level at its hover share, then 85 % of it after COM_OF_LOSS_T = 1 s — so the allocator commands it
    exactly that (in case it still hears) and takes that wrench off the other three's task. Measured: errors
    after the loss 0.049 m and 2.0 deg, as without the fault. On the prototype (n = 3) a stale link does not
    reallocate (no margin without it): see the tests above."""
    from conftest import ASSEMBLIES

    tetra = load_assembly(str(ASSEMBLIES / "tetra4.yaml"))
    spec, _ = parse_faults(["outage=2:6:3"])
    r = run_sil(tetra, load_scenario("hover"), "tlc", duration=6.0, faults=spec)
    assert r.status is ExitStatus.COMPLETE, r.message
    assert r.can["bridge"]["link_losses"] >= 1  # node 3 (a loaded machine can starve the Notifier thread briefly)
    t, cmd = r.log["t"], r.log["thrust_command"]
    k3 = [s.node_id for s in tetra.subs].index(3)
    hover = tetra.m_t * tetra.gravity / tetra.n
    held = np.isclose(cmd[:, k3], hover, atol=1e-9) & (t > 1.0)
    t_out = t[np.argmax(held)]
    assert 2.1 - 2 * PERIOD <= t_out <= 2.1 + 4 * PERIOD
    t_fs = t[np.argmax(np.isclose(cmd[:, k3], 0.85 * hover, atol=1e-9) & (t > 1.0))]
    assert np.all(held[(t >= t_out) & (t < t_fs)])
    assert abs(t_fs - (t_out + 0.9)) <= 2 * PERIOD  # COM_OF_LOSS_T after the last setpoint it heard
    e_p, e_R = tracking_errors(r.log)
    after = t >= 2.0
    assert e_p[after].max() < 0.08 and e_R[after].max() < 3.0
    names = [s.get_name() for s in r.ava.diagram.GetSystems()]
    assert "failure_monitor" in names
    assert "failure_monitor" not in [
        s.get_name() for s in sil("hover", 5.0, "outage=2:3:1 recv-only").ava.diagram.GetSystems()
    ]
