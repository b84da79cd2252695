"""Monte Carlo campaigns on a loopback Dask LocalCluster: deterministic per seed, failures recorded, CLI errors."""

from __future__ import annotations

import csv
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from ava_app import campaign as campaign_module
from ava_app.campaign import (
    TIMING_COLUMNS,
    RunSpec,
    Uncertainty,
    apply_sample,
    default_cluster,
    deterministic,
    parse_uncertainty,
    plan,
    run_campaign,
    run_one,
    write_csv,
)
from ava_drake.errors import AvaInputError
from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario

UNC = Uncertainty(mass=(0.7, 1.3), inertia=(0.8, 1.2), com=0.03)
TIGHT = {"base": "hover", "name": "hover-tight", "envelope": {"max_position_error": 0.1}}  # starts 0.245 m off


@pytest.fixture(scope="module")
def client():
    from distributed import Client

    cluster = default_cluster(2)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def campaign(client):
    specs = plan("prototype", ["hover"], ["tlc", "mpc"], 2, UNC, duration=0.5)
    specs += plan("prototype", [TIGHT], ["tlc"], [0], UNC, duration=0.5)
    specs.append(RunSpec("prototype", "hover", "no-such-controller", 5, UNC, 0.5))
    return specs, run_campaign(specs, client)


def test_uncertainty_samples_are_per_seed_within_ranges():
    a, b = UNC.sample(0), UNC.sample(1)
    assert a == UNC.sample(0)  # a pure function of the seed
    assert a != b
    for s in (UNC.sample(k) for k in range(50)):
        assert 0.7 <= s["mass_scale"] <= 1.3 and 0.8 <= s["inertia_scale"] <= 1.2
        assert abs(s["com_x_m"]) <= 0.03 and abs(s["com_y_m"]) <= 0.03 and s["added_mass_kg"] == 0.0
    # the sample reaches the controller's model, composed with the scenario's own uncertainty
    sc = apply_sample(load_scenario("hover-uncertain"), a)
    asm = load_assembly("prototype")
    ctrl = sc.controller_assembly(asm)
    assert ctrl.payload_mass == pytest.approx(asm.payload_mass * 0.8 * a["mass_scale"], rel=1e-12)
    assert ctrl.payload_inertia[2, 2] == pytest.approx(asm.payload_inertia[2, 2] * 0.7 * a["inertia_scale"])
    np.testing.assert_allclose(sc.model_com_offset, [0.02 + a["com_x_m"], 0.015 + a["com_y_m"], 0.0])
    heavy = apply_sample(load_scenario("hover"), {**a, "added_mass_kg": 0.5})
    assert heavy.plant_assembly(asm).payload_mass == pytest.approx(2.0)


def test_plan_order_and_absolute_paths(tmp_path, monkeypatch):
    (tmp_path / "sc.yaml").write_text("base: hover\nname: mine\n")
    monkeypatch.chdir(tmp_path)
    specs = plan("prototype", ["sc.yaml", "hover"], ["tlc", "mpc"], 2)
    assert [(s.scenario_label, s.seed, s.controller) for s in specs[:4]] == [
        ("sc", 0, "tlc"), ("sc", 0, "mpc"), ("sc", 1, "tlc"), ("sc", 1, "mpc"),
    ]  # fmt: skip
    assert specs[0].scenario == str(tmp_path / "sc.yaml") and specs[4].scenario == "hover"
    assert specs[0].assembly == "prototype" and len(specs) == 8


def test_parse_uncertainty():
    u = parse_uncertainty(["mass=0.8:1.2", "com=0.02", "added_mass=0:1"])
    assert u == Uncertainty(mass=(0.8, 1.2), com=0.02, added_mass=(0.0, 1.0))
    assert parse_uncertainty(["inertia=0.9"]).inertia == (0.9, 0.9)
    for bad, frag in [
        (["mass=1.2:0.8"], "LO must not exceed HI"),
        (["mass=abc"], "give numbers as LO:HI"),
        (["mass=0:1"], "a scale must be > 0"),
        (["mass"], "expected KEY=VALUE"),
        (["spin=1"], "expected KEY=VALUE"),
        (["com=0.1:0.2"], "give one radius"),
        (["mass=1", "mass=2"], "given twice"),
    ]:
        with pytest.raises(AvaInputError, match=frag):
            parse_uncertainty(bad)


@pytest.mark.slow
def test_campaign_rows_metrics_and_failures(campaign):
    specs, rows = campaign
    assert [(r["scenario"], r["controller"], r["seed"]) for r in rows] == [
        ("hover", "tlc", 0), ("hover", "mpc", 0), ("hover", "tlc", 1), ("hover", "mpc", 1),
        ("hover-tight", "tlc", 0), ("hover", "no-such-controller", 5),
    ]  # fmt: skip
    ok = rows[:4]
    for r in ok:
        assert r["status"] == "COMPLETE" and r["reason"] == ""
        assert r["sim_time_s"] == pytest.approx(0.5)
        # 0.5 s of hover from a 0.245 m initial error: RMS below the initial error, above a tenth of it
        assert 0.02 < r["pos_rms_m"] < 0.245 and r["pos_max_m"] == pytest.approx(0.2449, abs=2e-3)
        assert 0.5 < r["att_rms_deg"] < 11.0
        assert r["cpu_time_s"] > 0 and r["wall_time_s"] > 0
    # both controllers of a seed fly the same sample; the seeds differ, and so do their results
    assert ok[0]["mass_scale"] == ok[1]["mass_scale"] != ok[2]["mass_scale"]
    assert ok[0]["pos_rms_m"] != ok[2]["pos_rms_m"]
    # the injected divergence: recorded with its reason, with metrics up to the stop
    tight = rows[4]
    assert tight["status"] == "POSITION_RUNAWAY"
    assert "exceeded the scenario's envelope" in tight["reason"] and "> 0.1 m" in tight["reason"]
    assert tight["sim_time_s"] < 0.01
    # an exception in a worker: a row with its reason, the campaign went on
    err = rows[5]
    assert err["status"] == "ERROR"
    assert "AvaInputError: unknown controller 'no-such-controller'" in err["reason"]
    assert math.isnan(err["sim_time_s"])


@pytest.mark.slow
def test_rerun_gives_identical_rows(campaign, client, tmp_path):
    specs, rows = campaign
    again = run_campaign(specs[:4], client)
    assert deterministic(again) == deterministic(rows[:4])
    assert set(TIMING_COLUMNS) <= set(rows[0])
    # and the CSV round-trips the floats exactly
    path = write_csv(tmp_path / "runs.csv", rows)
    back = list(csv.DictReader(path.open()))
    assert len(back) == len(rows)
    assert [float(b["pos_rms_m"]) for b in back[:4]] == [r["pos_rms_m"] for r in rows[:4]]
    assert back[5]["status"] == "ERROR" and back[5]["pos_rms_m"] == ""


def test_a_diagram_reused_across_seeds_gives_the_rows_of_fresh_ones():
    """Without model uncertainty, a worker builds one diagram per controller and flies every seed in a fresh
    Context of it (the seeds are Context parameters): the rows equal those of a diagram built per run."""
    specs = plan("prototype", ["hover-wind"], ["tlc", "mpc"], 3, None, duration=0.25)
    campaign_module._DIAGRAMS.clear()
    reused = [run_one(s) for s in specs]
    assert len(campaign_module._DIAGRAMS) == 2  # tlc and mpc, each shared by seeds 0, 1 and 2
    fresh = [run_one(s, reuse=False) for s in specs]
    assert all(r["status"] == "COMPLETE" for r in reused)
    assert deterministic(reused) == deterministic(fresh)
    # the seeds reached the plant: seed 0 and seed 1 of the TLC differ
    assert reused[0]["pos_rms_m"] != reused[2]["pos_rms_m"]
    campaign_module._DIAGRAMS.clear()


def _cli(args: list[str], cwd) -> subprocess.CompletedProcess:
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.run(
        [sys.executable, "-m", "ava_app.cli", "campaign", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--seeds", "0"], "argument --seeds: '0' must be at least 1"),
        (["--uncertainty", "mass=1.3:0.7"], "--uncertainty mass=1.3:0.7: LO must not exceed HI; write mass=0.7:1.3"),
        (["--uncertainty", "weight=1"], "--uncertainty 'weight=1': expected KEY=VALUE with KEY one of: mass"),
        (["--controllers", "pid"], "--controllers: unknown 'pid'; choose from mpc, mpc-of, tlc"),
        (["--scenario", "no-such"], "unknown scenario 'no-such'"),
        (["--scheduler", "tcp://127.0.0.1:1", "--workers", "2"], "drop --workers"),
    ],
)
def test_cli_bad_input_one_line_exit_2(tmp_path, args, fragment):
    proc = _cli([*args, "--quiet"], tmp_path)
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("ava: error:"), proc.stderr
    assert fragment in lines[0], lines[0]


@pytest.mark.slow
def test_cli_campaign_writes_table_and_plot(tmp_path):
    out = tmp_path / "c"
    proc = _cli(
        ["--seeds", "2", "--duration", "0.25", "--workers", "2", "--uncertainty", "mass=0.9:1.1", "--out", str(out),
         "--quiet"],
        tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader((out / "runs.csv").open()))
    assert [(r["controller"], r["seed"], r["status"]) for r in rows] == [
        ("tlc", "0", "COMPLETE"),
        ("tlc", "1", "COMPLETE"),
    ]
    assert all(0.9 <= float(r["mass_scale"]) <= 1.1 for r in rows)
    assert (out / "errors.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| hover | tlc | 2 | 2 | 0 |" in (out / "summary.md").read_text()
    assert "2 runs (0 failed) on 2 worker(s)" in proc.stdout
