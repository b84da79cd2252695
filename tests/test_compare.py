"""`ava compare`: the report's numbers are the runs' numbers, and the inputs are identical across controllers.

The comparison (6 closed-loop runs of 1.5 s) runs once per module, in this process, with a spy on each run;
its tests are marked slow.
"""

from __future__ import annotations

import contextlib
import csv
import io

import numpy as np
import pytest

import ava_app.compare as compare_mod
from ava_app.cli import main
from ava_app.compare import findings, seeded
from ava_drake.plotting import tracking_errors
from ava_drake.scenarios import load_scenario
from diagrams import load_log


def observed_inputs(ava, times: np.ndarray) -> dict[str, np.ndarray | None]:
    """What the run's own disturbance source and sensor output at ``times``: the disturbance wrench and the
    sub-aircraft disturbances [len(times), 6 + 3n], and the sensor's measured-minus-true position, velocity and
    rate [len(times), 9] for a fixed true state (None where the scenario has no disturbance or noise)."""
    out: dict[str, np.ndarray | None] = {"disturbance": None, "noise": None}
    dist = ava.plant.systems.get("disturbance")
    if dist is not None:
        ctx = dist.CreateDefaultContext()
        rows = []
        for t in times:
            ctx.SetTime(float(t))
            rows.append(
                np.concatenate(
                    [
                        dist.GetOutputPort("disturbance_wrench").Eval(ctx),
                        dist.GetOutputPort("sub_disturbance").Eval(ctx),
                    ]
                )
            )
        out["disturbance"] = np.array(rows)
    if ava.sensor is not None:
        ctx = ava.sensor.CreateDefaultContext()
        x = np.zeros(13)
        x[0:3], x[3] = [0.5, -0.2, 1.0], 1.0
        ava.sensor.GetInputPort("payload_state").FixValue(ctx, x)
        rows = []
        for t in times:
            ctx.SetTime(float(t))
            y = ava.sensor.GetOutputPort("payload_state_measured").Eval(ctx)
            rows.append(np.concatenate([y[0:3] - x[0:3], y[7:13] - x[7:13]]))
        out["noise"] = np.array(rows)
    return out


@pytest.fixture(scope="module")
def compare_dir(tmp_path_factory):
    """``ava compare`` in this process (as ``ava_app.cli.main``), with a spy on each run: the scenario's seeds
    and what its disturbance source and sensor produced."""
    out = tmp_path_factory.mktemp("compare")
    calls: list[dict] = []
    real = compare_mod.run_simulation

    def spy(assembly, scenario, controller, *args, **kwargs):
        r = real(assembly, scenario, controller, *args, **kwargs)
        calls.append(
            {
                "scenario": scenario.name,
                "controller": controller,
                "disturbance_seed": scenario.disturbance.seed,
                "noise_seed": scenario.noise.seed,
                **observed_inputs(r.ava, r.log["t"][::8]),
            }
        )
        return r

    stdout = io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(stdout):
        mp.setattr(compare_mod, "run_simulation", spy)
        rc = main(
            ["compare", "--scenarios", "hover", "hover-wind", "--seeds", "2", "--duration", "1.5", "--out", str(out),
             "--quiet"]
        )  # fmt: skip
    assert rc == 0
    return out, stdout.getvalue(), calls


@pytest.mark.slow
def test_report_files_and_one_row_per_run(compare_dir):
    out, stdout, _ = compare_dir
    rows = list(csv.DictReader((out / "results.csv").open()))
    # hover has no random element: one seed; hover-wind: two seeds; the three default controllers each
    assert [(r["scenario"], r["seed"], r["controller"]) for r in rows] == [
        ("hover", "0", "tlc"), ("hover", "0", "mpc"), ("hover", "0", "mpc-of"),
        ("hover-wind", "0", "tlc"), ("hover-wind", "0", "mpc"), ("hover-wind", "0", "mpc-of"),
        ("hover-wind", "1", "tlc"), ("hover-wind", "1", "mpc"), ("hover-wind", "1", "mpc-of"),
    ]  # fmt: skip
    for name in ("hover_tlc_tracking.png", "hover_mpc_tracking.png", "hover_mpc-of_tracking.png", "hover_errors.png",
                 "hover-wind_errors.png"):  # fmt: skip
        assert (out / "figures" / name).stat().st_size > 20_000
    report = (out / "report.md").read_text()
    assert "| pos RMS (m) |" in report and "| mpc / tlc | mpc-of / tlc |" in report
    assert "report:" in stdout and "9 runs, 0 stopped early" in stdout


@pytest.mark.slow
def test_report_numbers_are_recomputed_from_the_logs(compare_dir):
    out, _, _ = compare_dir
    rows = list(csv.DictReader((out / "results.csv").open()))
    for r in rows:
        log = load_log(out / "logs" / f"{r['scenario']}_seed{r['seed']}_{r['controller']}.npz").arrays
        e_p, e_R = tracking_errors(log)
        assert float(r["pos_rms_m"]) == pytest.approx(np.sqrt(np.mean(e_p**2)), rel=1e-12)
        assert float(r["att_max_deg"]) == pytest.approx(e_R.max(), rel=1e-12)
        assert float(r["thrust_mean_N"]) == pytest.approx(log["thrust"].sum(axis=1).mean(), rel=1e-12)
    # the table shows the mean over the two hover-wind seeds
    tlc = [float(r["pos_rms_m"]) for r in rows if r["scenario"] == "hover-wind" and r["controller"] == "tlc"]
    report = (out / "report.md").read_text()
    section = report.split("## hover-wind")[1]
    line = next(ln for ln in section.splitlines() if ln.startswith("| pos RMS (m) |"))
    assert line.split("|")[2].strip().startswith(f"{np.mean(tlc):.4f} ±")


@pytest.mark.slow
def test_both_controllers_see_identical_conditions(compare_dir):
    out, _, _ = compare_dir
    fa, fb = load_log(out / "logs" / "hover-wind_seed1_tlc.npz"), load_log(out / "logs" / "hover-wind_seed1_mpc.npz")
    a, b = fa.arrays, fb.arrays
    np.testing.assert_array_equal(a["t"], b["t"])
    np.testing.assert_array_equal(a["p0_ref"], b["p0_ref"])
    np.testing.assert_array_equal(a["p0"][0], b["p0"][0])  # same initial state
    assert fa.params == fb.params  # same plant
    # seeds move the disturbance and the noise, and nothing else
    s0, s1 = load_scenario("hover-wind"), seeded(load_scenario("hover-wind"), 1)
    assert s1.disturbance.seed == s0.disturbance.seed + 1 and s1.noise.seed == s0.noise.seed + 1
    assert s1.disturbance.force_bound == s0.disturbance.force_bound


def _call(calls: list[dict], scenario: str, controller: str, k: int) -> dict:
    """The k-th run of (scenario, controller) in call order (k = the seed index)."""
    return [c for c in calls if c["scenario"] == scenario and c["controller"] == controller][k]


@pytest.mark.slow
def test_both_controllers_of_a_seed_get_the_same_seeds_disturbance_and_noise(compare_dir):
    """hover-wind.yaml sets disturbance seed 7 and noise seed 11; seed index s offsets both by s. For each s the
    TLC's run and each MPC's get those seeds (in the run and in the log's meta) and their disturbance sources
    and sensors output the same signals, sample for sample."""
    out, _, calls = compare_dir
    assert len(calls) == 9
    for s in (0, 1):
        for mpc in ("mpc", "mpc-of"):
            a, b = _call(calls, "hover-wind", "tlc", s), _call(calls, "hover-wind", mpc, s)
            assert (
                (a["disturbance_seed"], a["noise_seed"]) == (b["disturbance_seed"], b["noise_seed"]) == (7 + s, 11 + s)
            )
            np.testing.assert_array_equal(a["disturbance"], b["disturbance"])
            np.testing.assert_array_equal(a["noise"], b["noise"])
            metas = [load_log(out / "logs" / f"hover-wind_seed{s}_{c}.npz").meta["scenario"] for c in ("tlc", mpc)]
            assert metas[0]["disturbance"] == metas[1]["disturbance"] and metas[0]["noise"] == metas[1]["noise"]
            assert metas[0]["disturbance"]["seed"] == 7 + s and metas[0]["noise"]["seed"] == 11 + s
    # hover has neither: one seed, no disturbance source, no sensor noise, for every controller
    for c in ("tlc", "mpc", "mpc-of"):
        h = _call(calls, "hover", c, 0)
        assert h["disturbance"] is None and h["noise"] is None


@pytest.mark.slow
def test_different_seeds_get_different_disturbance_and_noise(compare_dir):
    """Seeds 0 and 1 of hover-wind: the disturbance signals differ (the force is bounded by 6 N and half of it
    is a bias of random direction, so two seeds' forces differ by a good part of that: measured max |delta f|
    5.93 N over the 1.5 s, sampled every 1/64 s), and the position noise samples (sigma 0.01 m each) are
    independent: their difference has an RMS of about sqrt(2) * 0.01 = 0.0141 m (measured 0.0141 m)."""
    _, _, calls = compare_dir
    a, b = _call(calls, "hover-wind", "tlc", 0), _call(calls, "hover-wind", "tlc", 1)
    df = np.linalg.norm(a["disturbance"][:, 0:3] - b["disturbance"][:, 0:3], axis=1)
    assert df.max() > 3.0
    dn = a["noise"][:, 0:3] - b["noise"][:, 0:3]
    assert 0.007 < float(np.sqrt(np.mean(dn**2))) < 0.028
    # the signals are there at all: |force| up to its 6 N bound (measured max 3.65 N), position noise RMS near
    # its sigma 0.01 m (measured 0.0101 m over 96 samples)
    f = np.linalg.norm(a["disturbance"][:, 0:3], axis=1)
    assert 1.8 < f.max() <= 6.0 + 1e-9
    assert 0.005 < float(np.sqrt(np.mean(a["noise"][:, 0:3] ** 2))) < 0.02


def test_bad_compare_input_is_one_line_exit_2(tmp_path, capsys):
    """Bad input ends as one line and exit 2 before any run (``ava_app.cli.main`` in this process: an exception
    escaping it fails the test, as a traceback would); nothing is written to ``--out``."""

    for args, fragment in (
        (["--controllers", "tlc", "pid"], "--controllers: unknown 'pid'"),
        (["--scenarios", "hover", "nope"], "unknown scenario 'nope'"),
        (["--seeds", "0"], "--seeds 0: give at least 1"),
    ):
        capsys.readouterr()
        assert main(["compare", *args, "--out", str(tmp_path / "o"), "--quiet"]) == 2
        err = capsys.readouterr().err
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("ava: error:") and fragment in lines[0], err
        assert not (tmp_path / "o").exists()


def _stats(pos: float, att: float) -> dict[str, tuple[float, float, int]]:
    """aggregate()'s shape: (mean, std, n) per metric; steady errors set to the run's."""
    return {
        "pos_rms_m": (pos, 0.0, 1),
        "att_rms_deg": (att, 0.0, 1),
        "pos_rms_steady_m": (pos, 0.0, 1),
        "att_rms_steady_deg": (att, 0.0, 1),
    }


def test_the_findings_say_against_which_mpc_the_papers_finding_holds():
    """Under uncertainty: an MPC with both errors > 1.05x the TLC's upholds the paper's finding, one within 1.5x
    of it on position and better on attitude does not; on a nominal case the verdict is competence (1.25x)."""
    stats = {"tlc": _stats(0.1, 1.0), "mpc": _stats(0.6, 3.0), "mpc-of": _stats(0.12, 0.9)}
    plain, of = [ln for ln in findings(stats, uncertain=True) if ln]
    assert plain.startswith("**mpc**: RMS position error 6.00× and RMS attitude error 3.00×")
    assert "its errors are **larger than** the TLC's here." in plain
    assert plain.endswith("**holds** against mpc.")
    assert "its errors are **mixed relative to** the TLC's here." in of
    assert of.endswith("**does not hold** against mpc-of.")
    nominal = [ln for ln in findings({"tlc": _stats(0.1, 1.0), "mpc-of": _stats(0.13, 0.9)}, uncertain=False) if ln]
    assert nominal == [
        "**mpc-of**: RMS position error 1.30× and RMS attitude error 0.90× the TLC's over the run (1.30× and 0.90× "
        "steady): its errors are **mixed relative to** the TLC's here. Nominal competence (both within 1.25× of "
        "the TLC): **no**."
    ]
