"""`ava bench`: ring assemblies, ratios to the targets, the JSON it writes. No speed is asserted here:
the targets live in the benchmark (``ava_app.bench.TARGETS``), not in timed tests."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from ava_app.bench import TARGETS, ratio, scaling_exponent
from ava_drake.params import AssemblyError, load_assembly
from diagrams.bench import ring_assembly


@pytest.mark.parametrize("n", [3, 6, 12, 24])
def test_ring_assembly(n):
    base = load_assembly("prototype")
    a = ring_assembly(n)
    assert a.n == n and [s.node_id for s in a.subs] == list(range(1, n + 1))
    assert len({s.name for s in a.subs}) == n
    assert np.linalg.matrix_rank(a.N) == 6
    h = a.h_P
    r = np.linalg.norm(h, axis=1)
    np.testing.assert_allclose(r, r[0], rtol=1e-12)  # a ring
    np.testing.assert_allclose(h[:, 2], 0.0, atol=0)
    gaps = np.linalg.norm(h - np.roll(h, 1, axis=0), axis=1)
    assert gaps.min() >= 0.78 - 1e-9  # neighbours as far apart as on the prototype
    assert r[0] >= 0.45
    np.testing.assert_allclose(a.h_c, 0.0, atol=1e-12)  # symmetric: the AVA COM is the platform's centre
    assert a.payload_mass == pytest.approx(1.5 * n / 3)
    assert a.m_t == pytest.approx(1.5 * n / 3 + 1.58 * n)
    assert all(np.array_equal(s.inertia, base.subs[0].inertia) and s.mass == 1.58 for s in a.subs)
    assert a.px4.rate_period == base.px4.rate_period and a.tlc == base.tlc


@pytest.mark.parametrize("n", [2, 128, 3.5])
def test_ring_assembly_bad_n(n):
    with pytest.raises(AssemblyError, match="from 3 to 127"):
        ring_assembly(n)


def test_ratios_and_scaling_exponent():
    assert ratio("rtf_n3", 25.0) == (0.5, False)
    assert ratio("rtf_n3", 100.0) == (2.0, True)
    assert ratio("mpc_step_p99_ms", 1.5) == (0.5, True)
    assert ratio("mpc_step_p99_ms", 6.0) == (2.0, False)
    assert scaling_exponent([3, 6, 12, 24], [3.0, 6.0, 12.0, 24.0]) == pytest.approx(1.0)
    assert scaling_exponent([3, 6, 12, 24], [9.0, 36.0, 144.0, 576.0]) == pytest.approx(2.0)
    assert scaling_exponent([3, 6, 12, 24], [5.0 + 1e-3 * n for n in (3, 6, 12, 24)]) < 0.01


def _bench(args: list[str], cwd) -> subprocess.CompletedProcess:
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.run(
        [sys.executable, "-m", "ava_app.cli", "bench", *args], cwd=cwd, env=env, capture_output=True, text=True,
        timeout=300,
    )  # fmt: skip


def test_bench_cli_table_and_json(tmp_path):
    out = tmp_path / "b.json"
    proc = _bench(["--n", "3", "6", "--duration", "0.25", "--mpc-steps", "20", "--can-frames", "400", "--profile",
                   "--json", str(out), "--quiet"], tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    res = json.loads(out.read_text())
    figs = {f["name"]: f for f in res["figures"]}
    for name in ("rtf_n3", "floor_ratio_n3", "sil_rtf_n3", "cost_exponent", "tlc_step_median_ms", "mpc_step_median_ms",
                 "mpc_step_p99_ms",
                 "can_codec_frames_per_s", "can_setpoint_latency_p99_us", "can_telemetry_latency_p99_us"):  # fmt: skip
        f = figs[name]
        assert f["target"] == TARGETS[name][0]
        assert f["ratio"] == pytest.approx(f["value"] / f["target"], rel=1e-12)
        assert f["met"] == (f["value"] >= f["target"] if TARGETS[name][1] == "min" else f["value"] <= f["target"])
    assert "rtf_n6" in figs and figs["rtf_n6"]["target"] is None  # measured, no target of its own
    loop = res["closed_loop"]
    assert [c["n"] for c in loop] == [3, 6]
    for c in loop:
        assert c["sim_s"] == pytest.approx(0.25)
        assert c["rtf"] == pytest.approx(c["sim_s"] / c["wall_s"])
        assert c["cost_ms_per_sim_s_per_sub"] == pytest.approx(1e3 * c["wall_s"] / c["sim_s"] / c["n"])
        assert c["pos_rms_m"] < 0.25  # the runs flew (hover from a 0.245 m error)
    floor = {f["n"]: f for f in res["floor"]}
    assert set(floor) == {3, 6} and figs["floor_rtf_n3"]["value"] == floor[3]["rtf"]
    for f in floor.values():  # the callbacks alone, no work in them: the same clock, so cost x RTF = 1000
        assert f["cost_ms_per_sim_s"] * f["rtf"] == pytest.approx(1e3)
    # each RTF against the floor of the same run: n = 3 has issue #16's target (0.5), n = 6 none
    for c in loop:
        assert c["floor_ratio"] == c["rtf"] / floor[c["n"]]["rtf"]
    assert figs["floor_ratio_n3"]["value"] == loop[0]["floor_ratio"] and figs["floor_ratio_n3"]["target"] == 0.5
    assert figs["floor_ratio_n6"]["target"] is None
    assert 0.0 < loop[0]["floor_ratio"] < 1.0  # the loop with its work is slower than its bare callbacks
    # the CAN SIL at n = 3 over the virtual bus, with its target (3x real time)
    sil = res["sil"]
    assert sil["n"] == 3 and sil["sim_s"] == pytest.approx(0.25) and sil["rtf"] == sil["sim_s"] / sil["wall_s"]
    assert sil["pos_rms_m"] < 0.25  # it flew
    assert figs["sil_rtf_n3"]["value"] == sil["rtf"] and figs["sil_rtf_n3"]["target"] == 3.0
    e = scaling_exponent([3, 6], [c["cost_ms_per_sim_s"] for c in loop])
    assert figs["cost_exponent"]["value"] == pytest.approx(e)
    assert res["mpc"]["steps"] == 15 and res["mpc"]["fallbacks"] == 0
    assert set(res["can"]["codec_frames_per_s"]) == {"ATT_SETPOINT", "ATT_TELEM", "RATE_TELEM", "HEARTBEAT"}
    shares = [p["share"] for p in res["profile"]["per_file"]]
    assert 0.5 < sum(shares) <= 1.0 + 1e-9 and shares == sorted(shares, reverse=True)
    assert "real-time factor, n = 3" in proc.stdout and "where the time goes" in proc.stdout
    assert not math.isnan(figs["rtf_n3"]["value"])


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--n", "2"], "--n 2: an assembly needs 3 to 127 sub-aircraft"),
        (["--json", "out.txt"], "--json 'out.txt' must end in .json"),
        (["--duration", "0"], "argument --duration: '0' must be a finite number > 0"),
        (["--skip", "gpu"], "argument --skip: invalid choice: 'gpu'"),
    ],
)
def test_bench_bad_input(tmp_path, args, fragment):
    proc = _bench(args, tmp_path)
    assert "Traceback" not in proc.stderr and proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("ava: error:") and fragment in lines[0], proc.stderr
