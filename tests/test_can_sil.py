"""The CAN bridge, the emulated PX4 nodes and the SIL closed loop over python-can's virtual bus, with faults."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import can
import numpy as np
import pytest
from conftest import cached_run
from pydrake.math import RotationMatrix
from pydrake.systems.framework import LeafSystem

from ava_app.sil import parse_faults, run_sil
from ava_drake.errors import AvaInputError
from ava_drake.metrics import tracking_errors
from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from diagrams import ExitStatus
from hardware_interface.bridge import _PER_NODE, CanBridge, TelemetryStore
from hardware_interface.bus import FaultSpec, FaultyBus, NodeBusHub, SimClock
from hardware_interface.codec import Codec
from hardware_interface.ids import Health, Mode, MsgType, central_unique_id, frame_id
from hardware_interface.messages import Heartbeat, Setpoint
from hardware_interface.node import NodeEmulator

ASM = load_assembly("prototype")
PERIOD = 1.0 / 256.0  # s, the bridge's setpoint period and the nodes' update period
DECODE = Codec(ASM)  # role "any": decodes both directions


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x)))


@functools.cache
def sil(scenario: str, duration: float, faults: str = "") -> object:
    spec, restarts = parse_faults([f for f in faults.split() if f])
    return run_sil(ASM, load_scenario(scenario), "tlc", duration=duration, faults=spec, restarts=restarts)


# --------------------------------------------------------------------- the closed loop over the bus


@pytest.mark.slow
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


@pytest.mark.slow
def test_ten_percent_random_loss_stays_bounded():
    """10 % of the frames lost at random in both directions: errors after 5 s stay under 5 cm / 1 deg."""
    r = sil("hover", 10.0, "drop=0.1 seed=3")
    assert r.status is ExitStatus.COMPLETE, r.message
    assert 0.08 < r.can["faults"]["dropped"] / (r.can["bridge"]["sent"] + r.can["bridge"]["received"]) < 0.12
    ep, eR = tracking_errors(r.log)
    late = r.log["t"] >= 5.0
    assert ep[late].max() < 0.05 and eR[late].max() < 1.0
    assert r.can["bridge"]["link_losses"] == 0  # 10 % loss never starves a node for 0.1 s


@pytest.mark.slow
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


@pytest.fixture(scope="module")
def telemetry_loss():
    """The SIL on hover for 5 s with node 1's frames to the central cut over [2, 3) s, and link_health as the
    bridge computed it at every update: a spy on ``CanBridge._update`` (it records, changes nothing)."""

    rows: list[tuple[float, np.ndarray]] = []
    original = CanBridge._update

    def spy(self, context, discrete_state) -> None:
        original(self, context, discrete_state)
        x = discrete_state.get_mutable_vector(self._xd).get_value()
        # per node: q(4) w(3) thrust, seq, t_last, health, mode (bridge._PER_NODE values), then the arming status
        rows.append((context.get_time(), np.array(x[10 : _PER_NODE * ASM.n : _PER_NODE])))

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(CanBridge, "_update", spy)
        spec, _ = parse_faults(["outage=2:3:1", "recv-only"])
        r = run_sil(ASM, load_scenario("hover"), "tlc", duration=5.0, faults=spec)
    return r, np.array([t for t, _ in rows]), np.array([h for _, h in rows])


@pytest.mark.slow
def test_telemetry_loss_marks_the_node_lost_and_reported(telemetry_loss):
    """Node 1's ATT and RATE frames vanish on the way to the central over [2, 3) s (the injector's clock is the
    bridge's last update time). Only node 1 is marked lost, once: at its last frame before 2 s (sent at about
    2 - 1/256 s, seen by the next update) plus telemetry_timeout = 0.1 s, so at 2.1 s give or take 2 periods
    of frame and thread latency; it is healthy again once frames from t >= 3 s reach an update, by 3 s + 3
    periods. Nodes 2 and 3 stay healthy throughout. Measured (3 runs): lost at 2.09766 s, back at 3.0 or 3.0039 s;
    513 frames cut."""
    r, t, health = telemetry_loss
    assert r.status is ExitStatus.COMPLETE, r.message
    assert r.can["bridge"]["link_losses"] == 1
    assert r.can["faults"]["outage"] > 0.9 * 2 * 1.0 / PERIOD  # its ATT and RATE frames for 1 s
    # node 1's 2 frames a period and no other node's (3 nodes would be 1536); thread lag adds a few
    assert r.can["faults"]["outage"] <= 1.1 * 2 * 1.0 / PERIOD
    started = t >= 0.05  # (before a node's first frame arrives its link reads 0)
    assert np.all(health[started][:, [1, 2]] == 1.0)  # nodes 2 and 3
    lost = t[started & (health[:, 0] < 0.5)]
    assert lost.size > 0
    t_lost, t_back = lost[0], lost[-1] + PERIOD
    # Under load the Notifier thread delivers frames late; the injector (clocked by the bridge's updates) then
    # also cuts frames sent just before 2 s, so the loss comes earlier: measured 2.0859 s = 2.1 - 3.6 periods
    # with a second simulation sharing the 2 cores (CI), 2.09766 s alone.
    assert 2.1 - 5 * PERIOD <= t_lost <= 2.1 + 2 * PERIOD, t_lost
    assert 3.0 <= t_back <= 3.0 + 3 * PERIOD, t_back
    assert lost.size == pytest.approx((t_back - t_lost) / PERIOD, abs=0.5)  # one unbroken stretch


@pytest.mark.slow
def test_node_restart_is_detected_from_uptime_going_backwards():
    r = sil("hover", 4.5, "restart=1@2.5")
    assert r.status is ExitStatus.COMPLETE, r.message
    assert r.can["bridge"]["restarts"] == {1: 1, 2: 0, 3: 0}


@pytest.mark.slow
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

    store = TelemetryStore(Codec(ASM), [1, 2, 3])
    frames = _random_frames(100_000, 1, [1, 2, 3])
    for f in frames:
        store.on_message_received(f)  # nothing may escape
    assert store.rejects.total + store.received == len(frames)
    assert store.rejects.total > 0.7 * len(frames)
    assert store.rejects.by_reason.get("BadLengthError", 0) >= 0.25 * len(frames) * 0.99
    assert store.rejects.by_reason.get("ForeignNodeError", 0) > 0


def test_node_receive_path_survives_1e5_random_frames():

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


class _CaptureBus(can.BusABC):
    """A bus that keeps every frame the bridge sends, with the simulation time it was sent at.

    ``fail(attempt)`` (attempts numbered from 1) says which send attempts raise ``CanOperationError``
    (bus-off, full queue) instead; those frames are not kept.
    """

    def __init__(self, fail: Callable[[int], bool] | None = None):
        self.fail = fail or (lambda k: False)
        self.attempts = 0
        self.frames: list[tuple[float, can.Message]] = []
        self.clock = SimClock()
        super().__init__(channel="capture")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.attempts += 1
        if self.fail(self.attempts):
            raise can.CanOperationError("bus-off (test)")
        self.frames.append((self.clock.t, msg))

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        return None, False

    def decoded(self) -> list[tuple[float, object]]:
        return [(t, DECODE.decode(m)) for t, m in self.frames]

    def setpoints(self, node_id: int) -> list[tuple[float, Setpoint]]:
        return [(t, m) for t, m in self.decoded() if isinstance(m, Setpoint) and m.node_id == node_id]


def _yaw_quat(psi: float) -> np.ndarray:
    """q_WB (w, x, y, z) of a rotation by ``psi`` about +z: (cos psi/2, 0, 0, sin psi/2)."""
    return np.array([math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2)])


YAW = [0.1, 0.2, 0.3]  # rad, node i's commanded heading (ENU)


def _thrust_ramp(t: float) -> float:
    """N, every node's thrust command at time t: distinct each period, so 'the last good one' is identifiable."""
    return 10.0 + 4.0 * t


class _Commands(LeafSystem):
    """Attitude ``_yaw_quat(YAW[i])`` and thrust ``_thrust_ramp(t)`` for each node; node index ``bad`` gets
    ``bad_value`` (a quaternion or a thrust, by ``bad_kind``) from ``t_bad`` on."""

    def __init__(self, bad: int | None = None, t_bad: float = math.inf, bad_kind: str = "q", bad_value=None):
        super().__init__()
        self.bad, self.t_bad, self.bad_kind, self.bad_value = bad, t_bad, bad_kind, bad_value
        self.DeclareVectorOutputPort("q", 4 * ASM.n, self._q)
        self.DeclareVectorOutputPort("T", ASM.n, self._T)

    def _is_bad(self, context, i: int, kind: str) -> bool:
        return i == self.bad and kind == self.bad_kind and context.get_time() >= self.t_bad

    def _q(self, context, out) -> None:
        q = [self.bad_value if self._is_bad(context, i, "q") else _yaw_quat(YAW[i]) for i in range(ASM.n)]
        out.SetFromVector(np.concatenate(q))

    def _T(self, context, out) -> None:
        T = [
            self.bad_value if self._is_bad(context, i, "T") else _thrust_ramp(context.get_time()) for i in range(ASM.n)
        ]
        out.SetFromVector(np.array(T, dtype=float))


class _Telemetry(LeafSystem):
    """Emulated nodes: every period each node's ATT_TELEM straight into the bridge's store (no thread, so
    the timing is exact), except node ``cut_node``'s over ``[t0, t1)``. A publish event at t_k runs at the
    end of the step reaching t_k, before the bridge's discrete update at t_k: the update at t_k sees it."""

    def __init__(self, bridge, cut_node: int, t0: float, t1: float):
        super().__init__()
        self.bridge, self.cut, self.t0, self.t1 = bridge, cut_node, t0, t1
        self.counter = 0
        self.DeclarePeriodicPublishEvent(PERIOD, 0.0, self._send)

    def _send(self, context) -> None:
        t = context.get_time()
        self.counter = (self.counter + 1) % 16  # a node counts on while its frames are lost
        for nid in [s.node_id for s in ASM.subs]:
            if nid == self.cut and self.t0 <= t < self.t1:
                continue
            self.bridge.store.on_message_received(DECODE.encode_att_telem(nid, np.eye(3), 10.0, self.counter))


class _Probe(LeafSystem):
    """Samples a vector port half a period after each bridge update: (t, value) rows."""

    def __init__(self, size: int):
        super().__init__()
        self.rows: list[tuple[float, np.ndarray]] = []
        self._u = self.DeclareVectorInputPort("u", size)
        self.DeclarePeriodicPublishEvent(PERIOD, 0.5 * PERIOD, self._record)

    def _record(self, context) -> None:
        self.rows.append((context.get_time(), self._u.Eval(context).copy()))


def _run_bridge(
    bus: can.BusABC,
    duration: float,
    commands: LeafSystem | None = None,
    telemetry: Callable[[object], LeafSystem] | None = None,
    probe: bool = False,
) -> tuple[object, _Probe | None]:
    """A bridge alone on ``bus`` (no Notifier thread) with ``commands`` (default: constant level hover at
    20 N) for ``duration`` s; ``telemetry(bridge)`` adds a telemetry source; ``probe`` samples link_health."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    b = DiagramBuilder()
    br = b.AddSystem(CanBridge(ASM, bus, period=PERIOD, notifier=False, clock=getattr(bus, "clock", None)))
    if commands is None:
        q = b.AddSystem(ConstantVectorSource(np.tile([1.0, 0, 0, 0], 3))).get_output_port()
        t = b.AddSystem(ConstantVectorSource(np.full(3, 20.0))).get_output_port()
    else:
        b.AddSystem(commands)
        q, t = commands.GetOutputPort("q"), commands.GetOutputPort("T")
    b.Connect(q, br.GetInputPort("attitude_command"))
    b.Connect(t, br.GetInputPort("thrust_command"))
    if telemetry is not None:
        b.AddSystem(telemetry(br))
    pr = None
    if probe:
        pr = b.AddSystem(_Probe(ASM.n))
        b.Connect(br.GetOutputPort("link_health"), pr.get_input_port())
    Simulator(b.Build()).AdvanceTo(duration)
    return br, pr


# Frames offered in 1 s (AdvanceTo(1.0)): setpoint updates at k/256 for k = 0..255 (the update due at 1.0 would
# start the next step) x 3 nodes = 768, and the central heartbeat at 0 s and 1 s (a publish at the final time
# is dispatched) = 2; 770 in all.
SETPOINTS_1S = 256
FRAMES_1S = 3 * SETPOINTS_1S + 2


def test_bridge_send_errors_are_counted_and_retried_never_raised():
    """Every even send attempt raises (bus-off). Attempt 1 carries frame 1; every later frame meets a failing
    attempt first (2j) and goes out on its retry (2j + 1): all 770 frames sent, 769 errors, no retry failed,
    1 + 2 * 769 attempts. Without the retry every other frame would be lost (385 sent)."""
    bus = _CaptureBus(fail=lambda k: k % 2 == 0)
    br, _ = _run_bridge(bus, 1.0)
    st = br.stats()
    assert (st["sent"], st["send_errors"], st["send_retries_failed"]) == (FRAMES_1S, FRAMES_1S - 1, 0)
    assert bus.attempts == 1 + 2 * (FRAMES_1S - 1) and len(bus.frames) == FRAMES_1S
    for nid in (1, 2, 3):
        sps = bus.setpoints(nid)
        # one per period, in order: times k/256 and counters (k + 1) mod 16 for k = 0..255
        assert [t for t, _ in sps] == [k * PERIOD for k in range(SETPOINTS_1S)]
        assert [m.counter for _, m in sps] == [(k + 1) % 16 for k in range(SETPOINTS_1S)]


def test_a_bus_off_burst_loses_exactly_the_frames_whose_retry_also_fails():
    """Attempts 101..110 raise. Frames 1..100 go out first time; frame 101 tries 101 and 102 (both fail: lost),
    ... frame 105 tries 109 and 110 (lost); frame 106 goes out on attempt 111. So 5 frames lost, 10 errors, 5
    failed retries, 765 sent. Send order: the heartbeat at t = 0 is frame 1 (Initialize dispatches the publish
    at t = 0 before the first update), then period k's setpoints for nodes 1, 2, 3 are frames 3k + 2..3k + 4:
    frames 101..105 are period 33 (nodes 1, 2, 3) and period 34 (nodes 1, 2)."""
    bus = _CaptureBus(fail=lambda k: 101 <= k <= 110)
    br, _ = _run_bridge(bus, 1.0)
    st = br.stats()
    assert (st["sent"], st["send_errors"], st["send_retries_failed"]) == (FRAMES_1S - 5, 10, 5)
    missing = {nid: sorted(set(range(SETPOINTS_1S)) - {round(t / PERIOD) for t, _ in bus.setpoints(nid)})
               for nid in (1, 2, 3)}  # fmt: skip
    assert missing == {1: [33, 34], 2: [33, 34], 3: [33]}


def test_full_receive_queue_is_a_counted_send_error():
    """python-can's virtual bus raises CanOperationError when a receiver's queue is full: counted, no crash.

    In 0.5 s the bridge offers 128 periods x 3 setpoints + the heartbeat at 0 = 385 frames; the never-read
    receiver holds 10, so the other 375 fail on both attempts: 750 errors, 375 failed retries."""
    ch = "test-full-queue"
    tx = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    stuck = can.Bus(interface="virtual", channel=ch, receive_own_messages=False, rx_queue_size=10)  # never read
    try:
        br, _ = _run_bridge(tx, 0.5)
        st = br.stats()
        assert (st["sent"], st["send_errors"], st["send_retries_failed"]) == (10, 2 * 375, 375)
    finally:
        tx.shutdown()
        stuck.shutdown()


@pytest.mark.parametrize(
    ("kind", "value"),
    [("q", np.full(4, np.nan)), ("q", np.zeros(4)), ("q", np.array([1.0, np.inf, 0, 0])), ("T", np.nan),
     ("T", np.inf)],
    ids=["nan-quaternion", "zero-quaternion", "inf-quaternion", "nan-thrust", "inf-thrust"],
)  # fmt: skip
def test_a_bad_command_is_replaced_by_the_last_good_one_and_counted(kind, value):
    """Node index 1 (node 2) commands garbage from t = 0.5 s = period 128 on. Its frames from then on carry its
    last good command, period 127's: yaw 0.2 rad and T = 10 + 4 * 127/256 = 11.984375 N (decoded back from
    the wire, to its quantum: 40 N / 4095 / 2 in thrust); the other nodes keep the ramp; 128 periods
    (128..255) replaced, each counted once."""
    bus = _CaptureBus()
    br, _ = _run_bridge(bus, 1.0, commands=_Commands(bad=1, t_bad=0.5, bad_kind=kind, bad_value=value))
    assert sum(br.stats()["encode_rejects"].values()) == 128
    q_tol = 0.5 * 40.0 / 4095 + 1e-9  # N: half the 12-bit quantum of node 2's thrust_max
    for i, nid in enumerate((1, 2, 3)):
        sps = bus.setpoints(nid)
        assert len(sps) == SETPOINTS_1S  # a replaced command is still sent
        R_expected = RotationMatrix.MakeZRotation(YAW[i]).matrix()  # (pydrake, not the codec)
        for t, m in sps:
            t_cmd = 127 * PERIOD if (i == 1 and t >= 0.5) else t
            assert m.thrust == pytest.approx(_thrust_ramp(t_cmd), abs=q_tol), (nid, t)
            np.testing.assert_allclose(m.R_WB_d, R_expected, atol=2e-4)
    assert bus.setpoints(2)[-1][1].thrust == pytest.approx(11.984375, abs=q_tol)


def test_thrust_commands_outside_the_limits_are_clamped_not_dropped():
    """-5 N goes out as 0 and 1.5 thrust_max as thrust_max (40 N); the commands are still sent, none replaced."""

    class Clamp(_Commands):
        def _T(self, context, out) -> None:
            out.SetFromVector(np.array([-5.0, 60.0, 20.0]))

    bus = _CaptureBus()
    br, _ = _run_bridge(bus, 0.1, commands=Clamp())
    assert br.stats()["encode_rejects"] == {}
    assert {round(m.thrust, 9) for _, m in bus.setpoints(1)} == {0.0}
    assert {round(m.thrust, 9) for _, m in bus.setpoints(2)} == {40.0}


def test_link_health_marks_only_the_silent_node_lost_and_recovers_when_its_telemetry_returns():
    """Node 2's ATT_TELEM is cut over [2, 3) s; nodes 1 and 3 report every period.

    Node 2's last frame is period 511's (t = 511/256 s), seen by that period's update. The bridge marks it lost
    at the first update with t - 511/256 > telemetry_timeout = 0.1 s: k > 511 + 25.6, k = 537, t = 537/256 =
    2.09766 s. Its next frame is period 768's (t = 3.0 s) and its counter is new (257 frames later, 257 mod 16 =
    1 ahead), so the update at 3.0 s marks it healthy again: lost for exactly [537/256, 3) s, one link loss."""
    bus = _CaptureBus()
    br, pr = _run_bridge(bus, 4.0, telemetry=lambda b: _Telemetry(b, cut_node=2, t0=2.0, t1=3.0), probe=True)
    t = np.array([r[0] for r in pr.rows]) - 0.5 * PERIOD  # the update each sample shows
    health = np.array([r[1] for r in pr.rows])
    assert len(t) == 4 * 256
    lost = t[health[:, 1] < 0.5]
    assert lost.size == 768 - 537
    assert lost[0] == pytest.approx(537 * PERIOD, abs=1e-9) and lost[-1] == pytest.approx(767 * PERIOD, abs=1e-9)
    assert np.all(health[:, [0, 2]] == 1.0)  # nodes 1 and 3: healthy from their first frame at t = 0
    assert br.stats()["link_losses"] == 1
    # frames published at k/256 for k = 0..1024 (the publish at the final time is dispatched); node 2 lost 256
    assert br.store.nodes[2].att_seq == 1025 - 256 and br.store.nodes[1].att_seq == 1025


@pytest.mark.parametrize(
    "n_lost",
    [
        pytest.param(256, id="256-frames"),
        pytest.param(264, id="264-frames"),
    ],
)
def test_link_health_recovers_on_the_first_frame_after_an_outage_of_any_length(n_lost):
    """CAN keeps one sender's frames in order (DESIGN.md section 7), so the first frame after an outage is new,
    whatever its counter: node 2 must be healthy again at the update that sees it, t1 = 2 + n_lost/256 s, and
    no frame of it counted stale or repeated."""
    t1 = 2.0 + n_lost * PERIOD
    br, pr = _run_bridge(_CaptureBus(), 4.0, telemetry=lambda b: _Telemetry(b, cut_node=2, t0=2.0, t1=t1), probe=True)
    t = np.array([r[0] for r in pr.rows]) - 0.5 * PERIOD
    lost = t[np.array([r[1] for r in pr.rows])[:, 1] < 0.5]
    assert lost[-1] + PERIOD == pytest.approx(t1, abs=1e-9)
    assert br.stats()["stale_counters"] == 0 and br.stats()["repeated_counters"] == 0


def test_the_central_heartbeat_goes_out_at_1_hz_with_the_protocol_fields():
    """In 2.5 s: HEARTBEATs at 0, 1 and 2 s from node 0, ID priority 16 | type 20640 | node 0 = 0x1050A000
    (extended), payload (DBC: unique_id u32 at bit 0, uptime u24 at 32, health u2 at 56, mode u3 at 58, protocol
    version u3 at 61, little endian) = this computer's unique ID, uptime k s, and health OK (0) | mode OFFBOARD
    (2) << 2 | version 2 << 5 = 0x48: bytes uid[0..3] k 0 0 0x48."""
    bus = _CaptureBus()
    _run_bridge(bus, 2.5)
    hb = [(t, m) for t, m in bus.frames if m.arbitration_id == 0x1050A000]
    assert [t for t, _ in hb] == [0.0, 1.0, 2.0]
    uid = central_unique_id()
    for k, (_, m) in enumerate(hb):
        assert m.is_extended_id and m.dlc == 8
        assert bytes(m.data) == uid.to_bytes(4, "little") + bytes([k, 0, 0, 0x48])
        d = DECODE.decode(m)
        assert isinstance(d, Heartbeat) and (d.node_id, d.uptime_s, d.health, d.mode, d.unique_id) == (
            0,
            k,
            Health.OK,
            Mode.OFFBOARD,
            uid,
        )
        assert d.protocol_version == 2
    assert len(bus.frames) == 3 * 640 + 3  # and nothing else but the setpoints of periods 0..639


def test_a_node_heartbeat_updates_its_state_and_uptime_going_backwards_is_a_restart():
    """Node 2 reports uptime 5 s then 6 s (no restart), then 3 s: one restart of node 2 only, and its counters
    start afresh: an ATT_TELEM with the counter last accepted (a repeat before the restart) is accepted after."""

    store = TelemetryStore(Codec(ASM, role="central"), [1, 2, 3])
    att = [DECODE.encode_att_telem(2, np.eye(3), 10.0, 7), DECODE.encode_att_telem(2, np.eye(3), 10.0, 7)]
    for m in att:
        store.on_message_received(m)
    assert store.nodes[2].att_seq == 1 and store.counters.repeated == 1  # the second 7 is a repeat
    store.on_message_received(DECODE.encode_heartbeat(2, 5, Health.OK, Mode.OFFBOARD))
    assert (store.nodes[2].uptime, store.nodes[2].mode) == (5, Mode.OFFBOARD)
    assert store.nodes[1].uptime is None and store.nodes[3].uptime is None
    store.on_message_received(DECODE.encode_heartbeat(2, 6, Health.OK, Mode.HOLD))
    assert (store.nodes[2].uptime, store.nodes[2].mode, store.restarts[2]) == (6, Mode.HOLD, 0)
    store.on_message_received(DECODE.encode_heartbeat(2, 6, Health.OK, Mode.HOLD))  # same uptime: no restart
    assert store.restarts == {1: 0, 2: 0, 3: 0}
    store.on_message_received(DECODE.encode_heartbeat(2, 3, Health.OK, Mode.ARMED))
    assert store.restarts == {1: 0, 2: 1, 3: 0}
    assert (store.nodes[2].uptime, store.nodes[2].mode) == (3, Mode.ARMED)
    store.on_message_received(att[0])  # counter 7 again: new after the restart
    assert store.nodes[2].att_seq == 2 and store.counters.repeated == 1


# --------------------------------------------------------------------- the fault injector itself, and full queues


def test_fault_injector_delays_and_cuts_by_simulation_time():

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
        r = subprocess.run([sys.executable, "-m", "ava_app.cli", "can", "sil", *args], capture_output=True,
                           text=True, env=env, timeout=120)  # fmt: skip
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 2 and len(lines) == 1 and fragment in lines[0], r.stderr


@pytest.mark.slow
def test_a_stale_link_takes_its_node_out_of_the_allocation_where_the_rest_can_fly(telemetry_loss):
    """tetra4 (tolerates one loss) over the bus: node 3's frames vanish both ways from 2 s. The bridge marks its
    link lost 0.1 s later and the failure monitor takes it out of N. It still flies what PX4 flies on setpoint
    loss — level at its hover share, then after COM_OF_LOSS_T = 1 s its failsafe descent, whose thrust the
    monitor predicts from the measured vertical speed — so the allocator commands it exactly that (in case it
    still hears) and takes that wrench off the other three's task. Measured: errors after the loss 0.048 m and
    2.0 deg (0.049 m and 2.0 deg with the old 85 % sink, before the motors), as without the fault.
    On the prototype (n = 3) a stale link does not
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
    # a period earlier when the Notifier thread reads the last frames sent before 2 s only after the injector's
    # clock (the bridge's update time) has passed 2 s, so they fall in the outage too (seen once under load: 2.0918)
    assert 2.1 - 3 * PERIOD <= t_out <= 2.1 + 4 * PERIOD
    # level at the hover share until the node's COM_OF_LOSS_T (counted from its last setpoint, about one bridge
    # timeout before the loss was seen), then its failsafe descent's thrust at the measured v_z (0.857 of the share
    # while the others hold the platform still: measured)
    t_fs = t_out - 0.1 + 1.0
    assert np.all(held[(t >= t_out) & (t < t_fs - PERIOD)])
    later = t > t_fs + PERIOD
    frac = cmd[later, k3] / hover
    assert np.all((0.5 <= frac) & (frac <= 1.5)) and abs(np.median(frac) - (1 - 2 * 0.7 / 9.81)) < 0.01
    # the node itself: HOLD a few periods after its last setpoint (2 s), its failsafe descent COM_OF_LOSS_T after it
    node = r.ava.plant.systems["nodes"][k3]
    modes = {m.name: tm for tm, m in node.mode_log}
    assert abs(modes["HOLD"] - 2.0) <= 5 * PERIOD and abs(modes["FAILSAFE"] - 3.0) <= 2 * PERIOD, node.mode_log
    e_p, e_R = tracking_errors(r.log)
    after = t >= 2.0
    assert e_p[after].max() < 0.08 and e_R[after].max() < 3.0
    names = [s.get_name() for s in r.ava.diagram.GetSystems()]
    assert "failure_monitor" in names
    assert "failure_monitor" not in [s.get_name() for s in telemetry_loss[0].ava.diagram.GetSystems()]


@pytest.mark.slow
def test_every_setpoint_cut_lands_the_assembly_at_the_land_speed():
    """The central goes silent at 2 s (every setpoint lost, telemetry still flowing): each node holds its last
    state, enters its failsafe COM_OF_LOSS_T = 1 s after its last setpoint (measured 3.002 s, all three), and
    descends level at MPC_LAND_SPEED on its own vertical-speed estimate; the assembly comes down at 0.69 m/s and
    the run ends LANDED on the floor (touchdown at most 1 m/s), not COMPLETE in mid-fall. (Before this the nodes
    sank at 85 % of their hover thrust and the platform fell through z = 0 at 4.3 m/s, still accelerating.)"""
    asm = load_assembly("prototype")
    spec, _ = parse_faults(["outage=2:100", "send-only"])
    r = run_sil(asm, load_scenario("hover"), "tlc", duration=8.0, faults=spec)
    assert r.status is ExitStatus.LANDED, r.message
    for node in r.ava.plant.systems["nodes"]:
        modes = {m.name: tm for tm, m in node.mode_log}
        assert 2.0 < modes["FAILSAFE"] <= 2.0 + 1.0 + 0.1, node.mode_log  # within COM_OF_LOSS_T + 0.1 s
    t, vz = r.log["t"], r.log["v0"][:, 2]
    assert vz.min() > -1.0  # never faster than 1 m/s down (measured 0.688)
    assert abs(vz[t > 4.0].mean() + 0.7) < 0.1  # the land speed
    assert -1.0 <= vz[-1] < -0.5  # the touchdown speed the run reports


def test_node_bus_hub_routes_each_frame_as_the_nodes_filters_would():
    """The SIL's nodes share one virtual-bus handle (NodeBusHub): each view gets its own setpoints and ARM_MODEs,
    every view gets what no node's filter claims (the central's HEARTBEAT, unknown or malformed frames), what a
    view sends reaches the central once, and the hub's handle closes with its last view (twice is safe)."""
    ch = "test-node-hub"
    central = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    hub = NodeBusHub(can.Bus(interface="virtual", channel=ch, receive_own_messages=False), [1, 2, 3])
    views = {n: hub.view(n) for n in (1, 2, 3)}
    sent = [
        can.Message(arbitration_id=frame_id(MsgType.ATT_SETPOINT, 2), is_extended_id=True, data=bytes(8)),
        can.Message(arbitration_id=frame_id(MsgType.ARM_MODE, 3), is_extended_id=True, data=bytes(8)),
        can.Message(arbitration_id=frame_id(MsgType.HEARTBEAT, 0), is_extended_id=True, data=bytes(8)),
        can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes(3)),  # not ours: every node rejects it
    ]
    for m in sent:
        central.send(m)
    got = {n: [] for n in views}
    for n, v in views.items():
        while (m := v.recv(timeout=0.0)) is not None:
            got[n].append(m.arbitration_id)
    assert got[1] == [sent[2].arbitration_id, 0x123]
    assert got[2] == [sent[0].arbitration_id, sent[2].arbitration_id, 0x123]
    assert got[3] == [sent[1].arbitration_id, sent[2].arbitration_id, 0x123]
    assert (hub.routed, hub.broadcast) == (2, 2)
    telem = can.Message(arbitration_id=frame_id(MsgType.ATT_TELEM, 1), is_extended_id=True, data=bytes(8))
    views[1].send(telem)
    assert central.recv(timeout=0.5).arbitration_id == telem.arbitration_id
    assert central.recv(timeout=0.0) is None  # once: one handle on the channel for the three nodes
    assert views[2].recv(timeout=0.0) is None and views[3].recv(timeout=0.0) is None  # a node never hears a node
    with pytest.raises(AvaInputError, match="node 4 is not one of"):
        hub.view(4)
    for v in views.values():
        v.shutdown()
        v.shutdown()
    assert hub.bus._is_shutdown
    central.shutdown()
