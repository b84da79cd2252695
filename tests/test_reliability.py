"""Remark 8 generalised: loss-of-control probability with and without tolerated failures."""

from __future__ import annotations

import pytest
from conftest import ASSEMBLIES

from ava_app.cli import main
from ava_drake.params import load_assembly
from ava_drake.plotting import plot_reliability
from ava_drake.reliability import loss_probability, tolerated_failures


def test_remark8_numbers():
    assert loss_probability(3, 0.01) == pytest.approx(0.029701, abs=1e-12)  # the paper's 0.0297
    assert loss_probability(3, 0.02) == pytest.approx(0.058808, abs=1e-12)  # the paper's 0.0588 (DESIGN §3)
    assert loss_probability(1, 0.01) == pytest.approx(0.01)


def test_tolerating_one_failure():
    # n = 4 tolerating one: 1 - [(1-p)^4 + 4 p (1-p)^3] ~ 5.9e-4 at p = 0.01 (issue #7)
    expected = 1 - (0.99**4 + 4 * 0.01 * 0.99**3)
    assert loss_probability(4, 0.01, 1) == pytest.approx(expected, rel=1e-12)
    assert 5.8e-4 < loss_probability(4, 0.01, 1) < 6.0e-4
    assert loss_probability(4, 0.01, 1) < loss_probability(3, 0.01, 0) / 50


def test_which_failures_the_geometry_tolerates():
    """By rank alone (limits ignored) and by the control margin within thrust limits and joint cones."""
    expected = {  # name: (rank criterion, margin criterion)
        "prototype": (0, 0),  # 2 joints left: rank(N) = 5
        "quad4": (1, 0),  # square: the 40 N neighbours of a lost corner cannot carry 81.6 N, and its COM is on an edge
        # tetrahedron, planning with a 15 % torque reserve: 8.9 % of the weight to spare after any one loss
        "tetra4": (1, 1),
        # any 3 of 6 stay non-collinear; within the planned limits (20 % torque reserve) one loss leaves margins of
        # 2.0-4.8 % of the weight, below the 5 % asked, so by margin none is tolerated
        "hex6": (3, 0),
    }
    for name, (by_rank, by_margin) in expected.items():
        asm = load_assembly(name if name == "prototype" else str(ASSEMBLIES / f"{name}.yaml"))
        assert tolerated_failures(asm, "rank") == by_rank, name
        assert tolerated_failures(asm) == by_margin, name
    with pytest.raises(ValueError, match="criterion 'volume': choose 'margin' or 'rank'"):
        tolerated_failures(load_assembly("prototype"), "volume")


def test_bad_arguments():
    with pytest.raises(ValueError, match="p must be a probability"):
        loss_probability(3, 1.5)


def test_reliability_plot(tmp_path):
    p = plot_reliability({"n = 3, none tolerated": (3, 0), "n = 4, one tolerated": (4, 1)}, tmp_path / "fig16.png")
    assert p.stat().st_size > 20_000


def test_ava_faults_reports_margins_and_reliability(capsys, tmp_path):

    assert main(["faults", "--assembly", str(ASSEMBLIES / "tetra4.yaml"), "--plot", str(tmp_path / "r.png")]) == 0
    out = capsys.readouterr().out.splitlines()
    rows = [line.split() for line in out if line.strip().startswith("without")]
    assert len(rows) == 4 and all(0.085 < float(r[4]) < 0.095 for r in rows)  # measured 0.089 (15 % reserve)
    assert "tolerated failures: 1 (by rank alone: 1)" in out
    assert f"{loss_probability(4, 0.01, 1):.3g} tolerating 1" in out[-2]
    assert (tmp_path / "r.png").stat().st_size > 20_000
    assert main(["faults"]) == 0
    out = capsys.readouterr().out
    assert out.count("cannot hover") == 3 and "tolerated failures: 0" in out
    assert main(["faults", "--p", "2"]) == 2
    assert capsys.readouterr().err == "ava: error: --p 2.0: a probability must be in [0, 1]\n"
