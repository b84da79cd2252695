"""The central failsafes in the closed loop (CAN SIL, real time, the flight plan from the ground): losing one node of
n = 3. The others cannot fly 6-DoF without it (``ava_drake.reliability.tolerated_failures`` is 0 for the prototype),
so the central cuts every setpoint and every node runs the same failsafe descent on its own estimate: the assembly
comes down together at MPC_LAND_SPEED (its platform tilting: nothing holds the platform's attitude), and every
node disarms by its own land detection. (The FMU-loss and central-loss failsafes are tested across two processes
in ``tests/test_hardware_flight.py``.)"""

from __future__ import annotations

import uuid

import numpy as np
import pytest

from ava_drake.params import load_assembly
from ava_drake.reliability import tolerated_failures
from ava_drake.scenarios import load_scenario
from ava_drake.systems.faults import COM_OF_LOSS_T, MPC_LAND_SPEED
from diagrams.run import run_simulation
from hardware_interface.bus import FaultSpec
from hardware_interface.node import NodeMode
from hardware_interface.supervisor import FlightPhase

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

ASM = load_assembly("prototype")
PLAN = load_scenario("flight-independent-6d")
T_LOSS = 9.0  # s: on the circle at ~1.5 m (2 s ground, 4 s climb)


def test_losing_one_node_of_three_cuts_every_setpoint_and_the_assembly_comes_down_together():
    assert tolerated_failures(ASM) == 0  # the premise: two of three cannot fly it
    faults = FaultSpec(outages=[(T_LOSS, 1e3, (2,))])  # node 2's frames, both ways, lost for good
    r = run_simulation(
        ASM, PLAN, "tlc", "can", duration=16.0, realtime_rate=1.0,
        plant_options={"supervisor": True, "initial_mode": NodeMode.DISARMED, "faults": faults,
                       "channel": f"cf-{uuid.uuid4().hex[:8]}"},
    )  # fmt: skip
    sup = r.ava.plant.systems["supervisor"]
    events = {p: (t, why) for t, p, why in sup.events}
    t_cut, why = events[FlightPhase.CUT]
    assert why == "node 2 (sub2) lost and the others cannot fly without it: setpoints cut, every node fails safe"
    # the bridge's 0.1 s telemetry timeout from the last frame received before the outage (up to a period before it)
    assert T_LOSS + 0.1 - 1 / 256 <= t_cut <= T_LOSS + 0.1 + 2 / 256
    assert events[FlightPhase.DONE][1] == (
        "every node heard reports DISARMED; node 2 (sub2) unheard: its state unknown"
    ), sup.events
    modes = {nd.node_id: nd.mode_log for nd in r.ava.plant.systems["nodes"]}
    for nid, log in modes.items():
        t_fs = next(t for t, m in log if m == NodeMode.FAILSAFE)
        t_last = T_LOSS if nid == 2 else t_cut  # node 2 heard nothing after the loss; the others until the cut
        assert t_last + COM_OF_LOSS_T - 0.02 <= t_fs <= t_last + COM_OF_LOSS_T + 0.02, (nid, log)
        assert log[-1][1] == NodeMode.DISARMED, (nid, log)
    # the descent: level, together, at about MPC_LAND_SPEED; a touchdown at <= 1 m/s
    td = [d for d in r.summary["touchdowns"] if d["t"] > T_LOSS]
    assert td and td[0]["v_down"] <= 1.0, r.summary["touchdowns"]
    log = r.log
    falling = (log["t"] > t_cut + COM_OF_LOSS_T + 0.5) & (log["t"] < td[0]["t"] - 0.2)
    v_down = -log["v0"][falling, 2]
    assert falling.any() and abs(float(np.median(v_down)) - MPC_LAND_SPEED) < 0.1, np.median(v_down)
    tilt = np.degrees(np.arccos(np.clip(log["R0"][falling, 2, 2], -1, 1)))
    print(
        f"cut at {t_cut:.3f} s; descent {np.median(v_down):.3f} m/s; touchdown {td[0]['v_down']:.3f} m/s; "
        f"platform tilt in the descent {tilt.min():.1f}-{tilt.max():.1f} deg"
    )
    # Physical honesty: each node holds *itself* level, nothing holds the platform: its attitude drifts from where
    # the cut found it (measured 16.5-21.7 deg here; 46-48 deg at touchdown in tests/test_hardware_flight.py). Not
    # a level descent: asserted so that a change is seen.
    assert 5.0 < tilt.max() < 60.0, tilt.max()
