"""One built diagram, several runs: the log lives in the run's Context (Drake's VectorLogSink), so a diagram
simulated twice from fresh Contexts, or under two Contexts advanced in alternation, gives the same logs as
separate runs. Checked for the TLC with the pseudo-inverse allocator on hover-wind (disturbances and sensor
noise on), the configuration whose every system keeps its state in the Context. (The MPC's plan and duals,
and the bounded allocator's warm start, are still Python attributes: issue 12, item 9.)"""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from diagrams import DEFAULT_SIMULATOR_CONFIG, build_diagram, run_diagram, run_simulation

DURATION = 1.0  # s


@pytest.fixture(scope="module")
def separate() -> dict[str, np.ndarray]:
    """The reference: one diagram built and run once."""
    return run_simulation(load_assembly("prototype"), load_scenario("hover-wind"), duration=DURATION).log


def _assert_same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert set(a) == set(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_one_diagram_run_twice_gives_identical_logs(separate):
    ava = build_diagram(load_assembly("prototype"), load_scenario("hover-wind").with_duration(DURATION))
    first = run_diagram(ava).log
    second = run_diagram(ava).log
    assert len(first["t"]) == round(DURATION * 512)
    assert np.ptp(first["p0"][:, 2]) > 1e-3  # the wind moved it: the runs are not trivially equal
    _assert_same(first, second)
    _assert_same(first, separate)
    ava.close()


def test_two_contexts_advanced_in_alternation_give_the_separate_runs_logs(separate):
    ava = build_diagram(load_assembly("prototype"), load_scenario("hover-wind").with_duration(DURATION))
    sims = [Simulator(ava.diagram) for _ in range(2)]
    for sim in sims:
        ApplySimulatorConfig(DEFAULT_SIMULATOR_CONFIG, sim)
        sim.Initialize()
    for t in np.arange(1, 9) * (DURATION / 8):  # interleaved in slices of 1/8 s
        for sim in sims:
            sim.AdvanceTo(t)
    logs = [ava.recorder.log(sim.get_context()) for sim in sims]
    _assert_same(logs[0], separate)
    _assert_same(logs[1], separate)
    ava.close()
