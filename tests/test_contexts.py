"""One built diagram, several runs: every system keeps what it changes in the run's Context (issue 12, item 9).

- The flight log and the controllers' statistics live in Drake ``VectorLogSink``s (per Context).
- The TLC's integrals, the MPC's plan, duals, OSQP iterate and rho live in discrete state; the OSQP
  workspace is a cache seeded from them at every solve.
- The bounded allocator is a pure function of its inputs (every solve starts from N⁺ u).
- The disturbance and noise seeds are numeric parameters, so one diagram flies every seed.

So a diagram simulated twice from fresh Contexts, or under two Contexts advanced in alternation, gives
the logs of separate runs, bit for bit, for the TLC, the MPC and the bounded allocator, on hover-wind
(disturbances and sensor noise on, so the runs are not trivially equal).
"""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from ava_app.compare import seeded
from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from diagrams import DEFAULT_SIMULATOR_CONFIG, build_diagram, run_diagram, run_simulation

DURATION = 1.0  # s
CASES = [("tlc", "pinv"), ("mpc", "pinv"), ("tlc", "bounded")]


@pytest.fixture(scope="module")
def separate() -> dict[tuple[str, str], dict[str, np.ndarray]]:
    """The reference: one diagram built and run once, per case."""
    asm, sc = load_assembly("prototype"), load_scenario("hover-wind")
    return {
        (c, a): run_simulation(asm, sc, c, duration=DURATION, allocator=a).log
        for c, a in CASES  # fmt: skip
    }


def _assert_same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert set(a) == set(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def _build(controller: str, allocator: str):  # noqa: ANN202
    sc = load_scenario("hover-wind").with_duration(DURATION)
    return build_diagram(load_assembly("prototype"), sc, controller, allocator=allocator)


@pytest.mark.parametrize(("controller", "allocator"), CASES)
def test_one_diagram_run_twice_gives_identical_logs(separate, controller, allocator):
    ava = _build(controller, allocator)
    first = run_diagram(ava)
    second = run_diagram(ava)
    assert len(first.log["t"]) == round(DURATION * 512)
    assert np.ptp(first.log["p0"][:, 2]) > 1e-3  # the wind moved it: the runs are not trivially equal
    _assert_same(first.log, second.log)
    _assert_same(first.log, separate[controller, allocator])
    # the statistics are per run too: the second run counts its own updates, not the sum of both
    assert first.controller_statistics.steps == second.controller_statistics.steps
    np.testing.assert_array_equal(first.controller_statistics.iterations, second.controller_statistics.iterations)
    ava.close()


@pytest.mark.parametrize(("controller", "allocator"), CASES)
def test_two_contexts_advanced_in_alternation_give_the_separate_runs_logs(separate, controller, allocator):
    ava = _build(controller, allocator)
    sims = [Simulator(ava.diagram) for _ in range(2)]
    for sim in sims:
        ApplySimulatorConfig(DEFAULT_SIMULATOR_CONFIG, sim)
        sim.Initialize()
    for t in np.arange(1, 9) * (DURATION / 8):  # interleaved in slices of 1/8 s
        for sim in sims:
            sim.AdvanceTo(t)
    logs = [ava.recorder.log(sim.get_context()) for sim in sims]
    _assert_same(logs[0], separate[controller, allocator])
    _assert_same(logs[1], separate[controller, allocator])
    if controller == "mpc":  # the MPC's memory is in each Context, and the two agree
        m0, m1 = (ava.controller.memory(sim.get_context()) for sim in sims)
        np.testing.assert_array_equal(m0.plan, m1.plan)
        np.testing.assert_array_equal(m0.start.y, m1.start.y)
        # the plan is real; the duals are those of the thrust rows active in DAQP's last solve (none in this
        # gentle hover: OSQP's sparse QP would also carry the dynamics rows' duals)
        assert np.abs(m0.plan[:, 2]).max() > 10.0  # N
    ava.close()


def test_one_diagram_flies_every_seed_through_its_context():
    """The seeds are Context parameters: a diagram built once, flown with seed 3 through ``new_context``,
    gives the log of a diagram built for the scenario with seed 3 (``ava_app.compare.seeded``), and a
    different log from seed 0."""
    sc = load_scenario("hover-wind").with_duration(0.5)  # disturbance seed 7, noise seed 11
    asm = load_assembly("prototype")
    ava = build_diagram(asm, sc)
    assert ava.sensor is not None and ava.plant.systems["disturbance"] is not None
    k = 3
    ctx = ava.new_context(sc.disturbance.seed + k, sc.noise.seed + k)
    reused = run_diagram(ava, context=ctx).log
    fresh = run_simulation(asm, seeded(sc, k)).log
    _assert_same(reused, fresh)
    base = run_diagram(ava).log  # the default Context: the scenario's own seeds
    assert np.abs(base["p0"] - reused["p0"]).max() > 1e-4  # measured 1.2e-3 m: the seed reached the plant
    ava.close()


def test_a_seed_must_be_a_whole_number():
    ava = build_diagram(load_assembly("prototype"), load_scenario("hover-wind").with_duration(0.1))
    with pytest.raises(ValueError, match=r"disturbance seed 1\.5: a seed must be a whole number >= 0"):
        ava.new_context(disturbance_seed=1.5)
    ava.close()
