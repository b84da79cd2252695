"""The hardware loop's deadlines (``hardware_interface.realtime.DeadlineLoop``), on a fake clock.

The loop drives the hardware-mode diagram (``plant="can"``, ``sil=False``: the CAN bridge and the controller
side, no emulated plant) on a ``virtual`` bus; a second handle on the bus counts what goes out. The fake clock
makes each period's work and an injected stall exact, so the counts are exact too.
"""

from __future__ import annotations

import can
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from diagrams.builder import build_diagram
from diagrams.can_plant import PayloadStateSource
from hardware_interface.codec import Codec
from hardware_interface.realtime import DeadlineLoop

P = 1.0 / 256.0  # s, the bridge's setpoint period
ASM = load_assembly("prototype")


class FrozenFmu(PayloadStateSource):
    """A payload-state source whose FMU never speaks (the state stays the initial one)."""

    def read(self):  # noqa: ANN201
        return None


class FakeClock:
    """A monotonic clock that moves only when slept on or told to."""

    def __init__(self) -> None:
        self.t = 100.0

    def clock(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt


@pytest.fixture
def hardware_loop(request):  # noqa: ANN001, ANN201
    channel = f"rt-{request.node.name}"
    sc = load_scenario("hover")
    ava = build_diagram(
        ASM, sc, plant="can",
        # the bridge without the flight supervisor: setpoints every period whether or not a node answers
        # (with it nothing is sent before every node has acknowledged ARMED: tests/test_supervisor.py)
        plant_options={"sil": False, "interface": "virtual", "channel": channel, "supervisor": False,
                       "state_source": FrozenFmu(P, sc.initial_payload_state())},
    )  # fmt: skip
    listener = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    sim = Simulator(ava.diagram)
    sim.Initialize()
    yield ava, sim, listener
    ava.close()
    listener.shutdown()


def _setpoints_on_the_bus(ava, listener) -> int:  # noqa: ANN001
    """How many setpoint frames the listener read from the bus."""
    codec = Codec(ASM, role="node")  # what a node reads: setpoints and the central heartbeat
    n = 0
    while (msg := listener.recv(timeout=0.0)) is not None:
        n += type(codec.decode(msg)).__name__ == "Setpoint"
    return n


def test_every_period_sends_one_setpoint_per_node_and_keeps_to_the_clock(hardware_loop):
    """1 s at 256 Hz with 1 ms of work a period: 256 periods run, none skipped, lateness 0 (the fake clock), the
    diagram's time equal to the wall clock's, and exactly 3 × 256 setpoints sent."""
    ava, sim, listener = hardware_loop
    fake = FakeClock()
    loop = DeadlineLoop(sim, P, fake.clock, fake.sleep)

    sent_after = []

    def work(k: int, t: float) -> bool:
        fake.t += 0.001
        sent_after.append(ava.plant.systems["bridge"].sent)
        return False

    st = loop.run(1.0, work)
    assert (st.periods_run, st.periods_skipped, st.skips) == (256, 0, 0)
    assert max(st.lateness) == 0.0
    assert sim.get_context().get_time() == pytest.approx(1.0, abs=1e-12)
    per_period = np.diff([0, *sent_after])  # 3 setpoints, plus the 1 Hz heartbeat at 0 s and at 1 s
    assert per_period.tolist() == [4] + [3] * 254 + [4]
    assert _setpoints_on_the_bus(ava, listener) == 3 * 256
    # no node ever answered: each counts as one lost link once the bridge's 0.1 s timeout from the start has passed
    bridge = ava.plant.systems["bridge"]
    assert bridge.stats()["link_losses"] == 3
    health = bridge.GetOutputPort("link_health").Eval(bridge.GetMyContextFromRoot(sim.get_context()))
    assert health.tolist() == [0.0, 0.0, 0.0]


def test_a_100_ms_stall_is_skipped_not_replayed(hardware_loop):
    """A 100 ms stall in the work of period 99 (25.6 periods): the loop wakes for period 100 24.6 periods late,
    skips the 24 whole periods it missed (counted), jumps the diagram's clock over them, runs period 124 0.6 of a
    period (2.34 ms) late and the rest on time. No burst: the bridge sends exactly 3 setpoints in every period it
    runs (256 − 24), never more, and the diagram ends at the wall time."""
    ava, sim, listener = hardware_loop
    fake = FakeClock()
    loop = DeadlineLoop(sim, P, fake.clock, fake.sleep)
    sent_after = []

    def work(k: int, t: float) -> bool:
        sent_after.append(ava.plant.systems["bridge"].sent)
        if k == 100:
            fake.t += 0.100
        return False

    st = loop.run(1.0, work)
    assert (st.periods_skipped, st.skips, st.periods_run) == (24, 1, 256 - 24)
    per_period = np.diff([0, *sent_after])
    assert per_period.max() == 4 and np.count_nonzero(per_period == 4) == 2  # heartbeats at 0 s and 1 s only
    assert np.all(per_period >= 3)
    late_ms = np.asarray(st.lateness) * 1e3
    assert late_ms.max() == pytest.approx((0.100 - 25 * P) * 1e3, abs=1e-9)  # 2.34 ms into the period it runs
    assert sim.get_context().get_time() == pytest.approx(1.0, abs=1e-12)
    hist = dict(st.histogram())
    assert sum(hist.values()) == st.periods_run and hist["2-4 ms"] == 1 and hist[">= 4 ms"] == 0


def test_bad_period_is_refused():
    with pytest.raises(ValueError, match=r"period 0 s: give a positive, finite period"):
        DeadlineLoop(None, 0)  # type: ignore[arg-type]
