"""The floor (issue 13, item 5): a run that reaches it ends LANDED or CRASHED with its vertical speed, and its
log never goes below it."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import pytest

from ava_drake.params import load_assembly
from ava_drake.scenarios import ScenarioError, load_scenario
from diagrams import ExitStatus, run_simulation

ASM = load_assembly("prototype")


def test_all_motors_stopping_one_metre_up_is_a_crash_at_free_fall_speed():
    """Every quadrotor's motors stop at 0.5 s, 1 m up: free fall from rest, so the COM reaches the floor at
    about sqrt(2 g h) = 4.43 m/s (by hand; the platform also rotates, so the bound is loose)."""
    sc = load_scenario({"base": "hover", "initial": {"position": [0.0, 0.0, 1.0]},
                        "failures": [{"node": k, "time": 0.5} for k in (1, 2, 3)], "reallocate": False})  # fmt: skip
    r = run_simulation(ASM, sc, duration=3.0)
    assert r.status is ExitStatus.CRASHED, r.message
    z, v_z = r.log["p0"][:, 2], r.log["v0"][:, 2]
    assert z.min() > 0.0  # the log stops above the floor
    assert z[-1] < 0.05  # ... within one step of it (measured 2.0 mm)
    assert -v_z[-1] == pytest.approx(math.sqrt(2 * ASM.gravity * 1.0), rel=0.05)  # measured 4.43 m/s
    assert "vertical speed" in r.message and "limit 1 m/s" in r.message
    assert 0.9 < r.sim_time < 1.0  # 0.5 s + sqrt(2 h / g) = 0.95 s


def test_a_slow_descent_through_the_floor_is_a_landing():
    """Asked to hold 0.3 m below the floor from 0.3 m above it, the TLC descends at half a m/s and the run
    ends LANDED at the floor (measured: 0.50 m/s at 0.76 s)."""
    sc = load_scenario({"base": "hover", "initial": {"position": [0.0, 0.0, 0.3]},
                        "reference": {"position": {"center": [0.0, 0.0, -0.3]}}})  # fmt: skip
    r = run_simulation(ASM, sc, duration=10.0)
    assert r.status is ExitStatus.LANDED, r.message
    assert 0.0 < -r.log["v0"][-1, 2] <= 1.0
    assert r.log["p0"][:, 2].min() > 0.0


def test_starting_below_the_floor_is_refused_with_the_field_named():
    with pytest.raises(
        ScenarioError, match=r"field 'initial.position' = \[0.0, 0.0, -0.5\]: the AVA starts at or below"
    ):
        load_scenario({"base": "hover", "initial": {"position": [0.0, 0.0, -0.5]}})
    # a lower floor makes it legal
    sc = load_scenario(
        {"base": "hover", "initial": {"position": [0.0, 0.0, -0.5]}, "envelope": {"ground_height": -2.0}}
    )
    assert sc.envelope.ground_height == -2.0


def test_a_crash_exits_3_with_its_reason(tmp_path):
    path = tmp_path / "drop.yaml"
    path.write_text(
        "base: hover\nreallocate: false\nfailures:\n" + "".join(f"  - {{node: {k}, time: 0.2}}\n" for k in (1, 2, 3))
    )
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.run(
        [sys.executable, "-m", "ava_app.cli", "sim", "--scenario", str(path), "--duration", "3"],
        capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 3, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("ava: error:")]
    assert len(lines) == 1 and "faster than the scenario's landing speed" in lines[0]
    assert "Traceback" not in proc.stderr
