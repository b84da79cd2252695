"""Tests of the ``ava sim`` command and of ``ava``'s exit codes.

Bad input must end with exit code 2 and exactly one line on stderr, ``ava: error: ...``,
naming the field and the value, never a traceback. Those checks run ``ava_app.cli.main`` in
this process (the ``ava`` fixture: an exception escaping ``main`` fails the test, as a traceback
would); the runs, the Meshcat server, Ctrl-C and bare ``ava`` run as a subprocess
(``python -m ava_app.cli``). Closed-loop runs are marked slow.
"""

from __future__ import annotations

import base64
import os
import re
import signal
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ava_app import cli
from ava_app.cli import main
from ava_drake.scenarios import builtin_scenarios
from diagrams import load_log

REPO = Path(__file__).parents[1]


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.run(
        [sys.executable, "-m", "ava_app.cli", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.fixture
def ava(monkeypatch, capsys, tmp_path) -> Callable[[list[str]], subprocess.CompletedProcess]:
    """``ava ARGS`` in this process, from ``tmp_path``: its exit code, stdout and stderr."""

    monkeypatch.chdir(tmp_path)

    def run(args: list[str]) -> subprocess.CompletedProcess:
        capsys.readouterr()
        try:
            rc = main(args)
        except SystemExit as e:  # argparse's errors
            rc = e.code
        out = capsys.readouterr()
        return subprocess.CompletedProcess(args, rc, out.out, out.err)

    return run


def _assert_one_line_error(proc: subprocess.CompletedProcess, *fragments: str) -> str:
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    line = lines[0]
    assert line.startswith("ava: error:"), line
    for frag in fragments:
        assert frag in line, f"{frag!r} not in {line!r}"
    return line


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_unknown_assembly_name(ava, tmp_path):
    proc = ava(["sim", "--assembly", "no-such-assembly", "--quiet"])
    _assert_one_line_error(proc, "unknown assembly 'no-such-assembly'", "built-ins: prototype")


def test_bad_assembly_yaml_unknown_key(ava, tmp_path):
    p = _write(tmp_path, "unk.yaml", "base: prototype\npayload:\n  mas: 1.5\n")
    proc = ava(["sim", "--assembly", str(p), "--quiet"])
    _assert_one_line_error(proc, f"{p}: unknown key 'payload.mas'", "inertia, landing_gear, mass")


def test_bad_assembly_yaml_rank_deficient(ava, tmp_path):
    p = _write(
        tmp_path,
        "line.yaml",
        "base: prototype\nsub_aircraft:\n"
        "  - {position: [0.5, 0.0, 0.0]}\n  - {position: [0.0, 0.0, 0.0]}\n  - {position: [-0.5, 0.0, 0.0]}\n",
    )
    proc = ava(["sim", "--assembly", str(p), "--quiet"])
    _assert_one_line_error(proc, f"{p}: field 'sub_aircraft[*].position' gives rank(N) = 5 < 6 with n = 3")


def test_unknown_scenario(ava, tmp_path):
    proc = ava(["sim", "--scenario", "no-such-scenario", "--quiet"])
    _assert_one_line_error(proc, "unknown scenario 'no-such-scenario'", ", ".join(builtin_scenarios()))


@pytest.mark.parametrize("value", ["-1", "nan"])
def test_bad_duration(ava, tmp_path, value):
    proc = ava(["sim", "--duration", value, "--quiet"])
    _assert_one_line_error(proc, f"argument --duration: '{value}' must be a finite number > 0")


def test_log_wrong_suffix(ava, tmp_path):
    proc = ava(["sim", "--duration", "0.1", "--log", "out.txt", "--quiet"])
    _assert_one_line_error(proc, "--log 'out.txt' must end in .npz")
    assert not (tmp_path / "out.txt").exists()


def test_unknown_controller(ava, tmp_path):
    proc = ava(["sim", "--controller", "foo", "--quiet"])
    _assert_one_line_error(proc, "argument --controller: invalid choice: 'foo'", "'tlc'")


@pytest.mark.parametrize("value", ["soon", "-0.001", "inf"])
def test_bad_compute_delay(ava, tmp_path, value):
    proc = ava(["sim", "--controller", "mpc", "--compute-delay", value, "--quiet"])
    _assert_one_line_error(proc, f"argument --compute-delay: '{value}': give 'measured' or a delay in seconds >= 0")


def test_compute_delay_is_refused_for_the_tlc(ava, tmp_path):
    proc = ava(["sim", "--compute-delay", "0.005", "--quiet"])
    _assert_one_line_error(proc, "--compute-delay is for the MPCs (mpc, mpc-of), not the controller 'tlc'")


def test_sim_mpc_with_a_delay_past_its_period_counts_every_overrun(ava, tmp_path):
    """0.016 s >= the MPC's 1/64 s period: every periodic update of 0.5 s (t = 0, 1/64, .., 31/64) overruns and
    applies the previous plan's input; the initialisation update has no deadline. 33 steps, 32 overruns, and
    the run still completes (the previous plans hold it)."""
    proc = ava(["sim", "--controller", "mpc", "--duration", "0.5", "--compute-delay", "0.016", "--quiet"])
    assert proc.returncode == 0, proc.stderr
    s = _summary(proc.stdout)
    assert s["MPC steps / QP fallbacks / overruns"] == [33.0, 0.0, 32.0]
    median, p99 = s["MPC step median / p99 (ms)"]
    assert 0 < median <= p99
    # without the delay: the same steps, none overrun
    s0 = _summary(ava(["sim", "--controller", "mpc", "--duration", "0.5", "--quiet"]).stdout)
    assert s0["MPC steps / QP fallbacks / overruns"] == [33.0, 0.0, 0.0]


@pytest.mark.slow
def test_short_hover_run_writes_log_and_plot(tmp_path):
    log, plot = tmp_path / "X.npz", tmp_path / "Y.png"
    proc = _run(
        ["sim", "--scenario", "hover", "--duration", "0.5", "--log", str(log), "--plot", str(plot), "--quiet"],
        tmp_path,
    )
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 0, (proc.stdout, proc.stderr)
    assert "prototype / hover / tlc: completed 0.50 s" in proc.stdout
    assert f"log: {log}" in proc.stdout
    assert f"plot: {plot}" in proc.stdout
    assert plot.stat().st_size > 0
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    f = load_log(log)
    d = f.arrays
    K = d["t"].shape[0]
    assert abs(K - 256) <= 1  # 0.5 s at 1/512 s
    n = 3
    expected = {
        "t": (K,),
        "p0": (K, 3),
        "v0": (K, 3),
        "R0": (K, 3, 3),
        "w0": (K, 3),
        "R_sub": (K, n, 3, 3),
        "w_sub": (K, n, 3),
        "thrust": (K, n),
        "torque": (K, n, 3),
        "p0_ref": (K, 3),
        "R0_ref": (K, 3, 3),
        "thrust_command": (K, n),
        "motor_thrust": (K, n, 4),
        "allocation_saturated": (K, n),
        "stop_torque": (K, n, 3),
    }
    for key, shape in expected.items():
        assert key in d, key
        assert d[key].shape == shape, (key, d[key].shape)
    assert f.meta["controller"] == "tlc" and f.controller_params["payload_mass"] == 1.5
    np.testing.assert_allclose(np.diff(d["t"]), 1.0 / 512.0, rtol=0, atol=1e-12)
    assert d["t"][0] == 0.0

    params = f.params
    assert params["payload_mass"] == 1.5
    assert params["gravity"] == 9.81
    assert np.array(params["attach_points"]).shape == (3, 3)
    np.testing.assert_allclose(
        params["attach_points"], [[0.45, 0.0, 0.0], [-0.225, 0.389711, 0.0], [-0.225, -0.389711, 0.0]], rtol=0, atol=0
    )

    tmin = np.array(params["thrust_min"])
    tmax = np.array(params["thrust_max"])
    thrust, tcmd = d["thrust"], d["thrust_command"]
    assert np.all(thrust >= tmin[None, :])
    assert np.all(thrust <= tmax[None, :])
    # the log's thrust is what the four motors make, and it starts at the hover share m_t g / 3
    np.testing.assert_allclose(thrust, d["motor_thrust"].sum(axis=2), rtol=1e-12)
    np.testing.assert_allclose(thrust[0], 6.24 * 9.81 / 3, rtol=1e-12)
    # it follows the command through the rotor lag (12.5/25 ms) and one rate period: an RMS difference of
    # measured 0.150 N, against commands that span 1.65 N over the run
    lag = float(np.sqrt(np.mean((thrust - tcmd) ** 2)))
    assert lag < 0.3 and np.ptp(tcmd) > 1.0, (lag, np.ptp(tcmd))
    assert not d["allocation_saturated"].any()  # hover: PX4 never clips


# --------------------------------------------------------------------------- controller, allocator, HTML, Meshcat


def _summary(stdout: str) -> dict[str, list[float]]:
    """The summary table ``ava sim`` prints: {row label: its numbers}."""
    out = {}
    for line in stdout.splitlines():
        m = re.match(r"^\s+(\S.*?)\s{2,}([-\d., /]+)$", line)
        if m:
            out[m.group(1)] = [float(v) for v in re.findall(r"-?\d+(?:\.\d+)?", m.group(2))]
    return out


CONE6 = "base: prototype\nname: prototype-cone6\nsub_aircraft_defaults:\n  cone_half_angle_deg: 6.0\n"


@pytest.fixture(scope="module")
def sim_runs(tmp_path_factory) -> dict[str, tuple[subprocess.CompletedProcess, Path]]:
    """Three 1 s hover runs: the TLC with N+ on a prototype whose joint cones are only 6 deg (with an HTML
    recording), the same with ``--allocator bounded``, and the MPC on the prototype; each with its log.

    The 6 deg cone binds: from the hover's initial error (0.245 m, 10.7 deg) N+ would tilt the quadrotors up
    to 7.8 deg (the prototype's hover); N+ does not read the cone, so its quadrotors press their stops (the
    plant's joint stops, on by default)."""
    d = tmp_path_factory.mktemp("sim_runs")
    cone6 = _write(d, "cone6.yaml", CONE6)
    args = {
        "pinv": ["--assembly", str(cone6), "--html", str(d / "pinv.html")],
        "bounded": ["--assembly", str(cone6), "--allocator", "bounded"],
        "mpc": ["--controller", "mpc"],
    }
    out = {}
    for name, extra in args.items():
        log = d / f"{name}.npz"
        proc = _run(["sim", "--duration", "1", "--log", str(log), "--quiet", *extra], d)
        assert "Traceback" not in proc.stderr, proc.stderr
        assert proc.returncode == 0, (proc.stdout, proc.stderr)
        out[name] = (proc, log)
    return out


def _errors(log: dict) -> tuple[np.ndarray, np.ndarray]:
    """|p0 - p0_ref| (m) and the angle of R0_ref^T R0 (deg) from the log, by hand: 2 acos(|q_w|) of the
    relative rotation is acos((tr - 1) / 2)."""
    e_p = np.linalg.norm(log["p0"] - log["p0_ref"], axis=1)
    tr = np.einsum("kji,kji->k", log["R0_ref"], log["R0"])  # trace(R_ref^T R)
    return e_p, np.degrees(np.arccos(np.clip((tr - 1) / 2, -1, 1)))


@pytest.mark.slow
def test_sim_controller_mpc_flies_the_mpc(sim_runs):
    """The MPC run: its log says mpc, its wrench commands are not the TLC's (the same plant, state and
    reference at t = 0), and it brings the 0.245 m / 10.7 deg initial error down within 1 s."""
    proc, log_path = sim_runs["mpc"]
    assert "prototype / hover / mpc: completed 1.00 s" in proc.stdout
    f = load_log(log_path)
    log = f.arrays
    assert f.meta["controller"] == "mpc"
    s = _summary(proc.stdout)
    e_p, e_R = _errors(log)
    # the printed figures are the log's
    assert s["final error (m, deg)"][0] == pytest.approx(e_p[-1], abs=6e-5)
    assert s["final error (m, deg)"][1] == pytest.approx(e_R[-1], abs=6e-4)
    assert s["position error, RMS / max (m)"][0] == pytest.approx(np.sqrt(np.mean(e_p**2)), abs=6e-5)
    assert e_p[0] == pytest.approx(0.2449, abs=1e-4)  # hover.yaml: (0.2, -0.1, -0.1) m off
    assert e_p[-1] < 0.2  # measured 0.1375 m
    assert e_R[-1] < 4.4  # measured 2.19 deg (from 10.7)
    assert s["attitude error, RMS / max (deg)"][0] < 12.0  # measured 6.04 deg
    # not the TLC: the TLC (the N+ run, same plant) commands a different wrench from the first step
    tlc = load_log(sim_runs["pinv"][1]).arrays
    np.testing.assert_array_equal(tlc["p0"][0], log["p0"][0])
    dF = np.abs(tlc["wrench_command"][:, :3] - log["wrench_command"][:, :3]).max()
    assert dF > 1.0, dF  # measured 1.86 N (1.76 N at the first steps)


@pytest.mark.slow
def test_sim_allocator_bounded_keeps_the_quadrotors_in_their_cones(sim_runs):
    """With 6 deg cones N+ asks for tilts past them and its quadrotors press their stops (86 samples x
    sub-aircraft on a stop, at most 0.043 deg past it, peak couple 2.3 N·m); the bounded allocator (cones
    narrowed by its 2 deg margin, to 4 deg) keeps every tilt under 6 deg (measured max 3.8), and pays for it in
    the horizontal correction (final error 0.234 m against N+'s 0.071 m)."""
    (pinv, pinv_log), (bnd, bnd_log) = sim_runs["pinv"], sim_runs["bounded"]
    assert "prototype-cone6 / hover / tlc: completed 1.00 s" in bnd.stdout
    sp, sb = _summary(pinv.stdout), _summary(bnd.stdout)
    lp, lb = load_log(pinv_log).arrays, load_log(bnd_log).arrays
    cone = np.radians(6.0)
    # N+: the count printed is the count in its log, and it is large; the stops hold it at the cone
    assert sp["joint-cone violations (samples)"][0] == np.sum(lp["tilt"] > cone) > 40  # measured 86
    assert 6.0 < np.degrees(lp["tilt"].max()) < 6.5  # measured 6.043 deg (printed as 6.0)
    assert np.abs(lp["stop_torque"]).max() > 1.0  # N·m: the stop pushed back (measured peak 2.3)
    # bounded: none, and the tilt is used up to near the narrowed cone
    assert sb["joint-cone violations (samples)"][0] == 0
    assert np.degrees(lb["tilt"].max()) < 6.0
    assert 2.0 < sb["max tilt from platform normal (deg)"][0] < 5.0  # measured 3.8 deg
    assert np.all((lb["thrust_command"] >= 1.0) & (lb["thrust_command"] <= 40.0))
    assert sb["final error (m, deg)"][0] > 2 * sp["final error (m, deg)"][0]  # measured 0.234 vs 0.071 m


@pytest.mark.slow
def test_sim_html_is_a_meshcat_recording_of_the_run(sim_runs):
    """The HTML file embeds the scene (platform, ghost, each quadrotor's parts) and an animation at 32 frames/s
    whose platform track is the logged payload pose: frame k is t = k/32 s, log sample 16 k (at 512 Hz)."""
    import msgpack

    proc, log_path = sim_runs["pinv"]
    html_path = log_path.with_suffix(".html")
    assert f"html: {html_path}" in proc.stdout
    html = html_path.read_text()
    payloads = re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"', html)
    cmds = [msgpack.unpackb(base64.b64decode(p), strict_map_key=False) for p in payloads]
    objects = {c["path"] for c in cmds if c.get("type") == "set_object"}
    for sub in ("sub1", "sub2", "sub3"):
        assert {f"/ava/{sub}/body", f"/ava/{sub}/thrust/shaft"} | {f"/ava/{sub}/rotor{k}" for k in range(4)} <= objects
    for part in ("platform", "ghost"):
        assert {f"/ava/{part}/hub"} | {f"/ava/{part}/joint{i}" for i in range(3)} <= objects
    anim = [c for c in cmds if c.get("type") == "set_animation"]
    assert len(anim) == 1
    tracks = {(a["path"], tr["name"]): {k["time"]: k["value"] for k in tr["keys"]} for a in anim[0]["animations"]
              for tr in a["clip"]["tracks"]}  # fmt: skip
    pos = tracks[("/ava/platform", ".position")]
    assert sorted(pos) == list(range(33))  # 1 s at 32 frames/s, both ends
    log = load_log(log_path).arrays
    for k in range(32):  # the log's last sample is at 1 - 1/512 s
        np.testing.assert_allclose(pos[k], log["p0"][16 * k], rtol=0, atol=1e-9)  # h_c = 0: the COM
    np.testing.assert_allclose(pos[0], [0.2, -0.1, 0.9], atol=1e-12)  # hover.yaml's initial position
    # three.js quaternions are (x, y, z, w); the initial attitude is hover.yaml's rpy (3, -2, 10) deg
    q0 = Rotation.from_euler("xyz", [3.0, -2.0, 10.0], degrees=True).as_quat()
    np.testing.assert_allclose(tracks[("/ava/platform", ".quaternion")][0], q0, atol=1e-9)
    np.testing.assert_allclose(tracks[("/ava/ghost", ".position")][20], [0.0, 0.0, 1.0], atol=1e-12)  # reference


def _read_meshcat_url(proc: subprocess.Popen, timeout: float = 60.0) -> str:
    """The URL ``ava sim --meshcat`` prints first on stdout."""
    line = proc.stdout.readline()
    m = re.fullmatch(r"Meshcat: (http://(localhost|127\.0\.0\.1):\d+)/?\n", line)
    assert m, line
    return m.group(1)


def _popen(args: list[str], cwd: Path) -> subprocess.Popen:
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.Popen(
        [sys.executable, "-m", "ava_app.cli", *args], cwd=cwd, env=env, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
    )  # fmt: skip


@pytest.mark.slow
def test_sim_meshcat_serves_on_loopback_and_runs_at_real_time(tmp_path):
    """``--meshcat`` prints a loopback URL that serves the viewer while the run goes on, and paces the run at
    real time: 1.5 s simulated take at least about 1.5 s of wall time (Drake sleeps when ahead)."""
    proc = _popen(["sim", "--meshcat", "--duration", "1.5", "--quiet"], tmp_path)
    try:
        url = _read_meshcat_url(proc)
        with urllib.request.urlopen(url, timeout=10) as r:
            assert r.status == 200
            assert "meshcat" in r.read().decode(errors="replace").lower()
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert "Traceback" not in err, err
    assert proc.returncode == 0, (out, err)
    assert "prototype / hover / tlc: completed 1.50 s" in out
    sim_s, wall_s = _summary(out)["simulated / wall time (s)"]
    assert sim_s == 1.5
    assert wall_s >= 0.95 * sim_s  # measured 1.50 s
    assert _summary(out)["real-time factor"][0] <= 1.05  # measured 1.00


# --------------------------------------------------------------------------- exit codes


def test_bare_ava_prints_the_usage_and_exits_2(tmp_path):
    proc = _run([], tmp_path)
    assert proc.returncode == 2
    assert proc.stderr == ""
    assert proc.stdout.startswith("usage: ava [-h] COMMAND ...")
    commands = re.findall(r"^    (\w+)\s", proc.stdout, flags=re.M)
    assert commands == ["sim", "compare", "campaign", "bench", "faults", "can", "fly"]


def test_unwritable_log_is_one_line_naming_the_path_exit_2(ava, tmp_path):
    """A log path that is a directory, and one under a regular file: exit 2, one line naming the path."""
    (tmp_path / "taken.npz").mkdir()
    proc = ava(["sim", "--duration", "0.05", "--log", str(tmp_path / "taken.npz"), "--quiet"])
    _assert_one_line_error(proc, f"cannot write '{tmp_path / 'taken.npz'}'", "Is a directory")
    _write(tmp_path, "file", "")
    proc = ava(["sim", "--duration", "0.05", "--log", str(tmp_path / "file" / "sub" / "x.npz"), "--quiet"])
    _assert_one_line_error(proc, f"cannot write '{tmp_path / 'file' / 'sub' / 'x.npz'}'", "Not a directory")
    assert proc.stdout == ""  # refused before the run: no simulation is lost to the bad path


@pytest.mark.slow
def test_ctrl_c_during_a_run_is_one_line_exit_130(tmp_path):
    """SIGINT to a running ``ava sim`` (30 s at real time, interrupted after about 1 s): exit 130 within a few
    seconds, ``ava: interrupted`` on stderr (besides Drake's Meshcat log line), no traceback, no summary."""
    proc = _popen(["sim", "--meshcat", "--duration", "30", "--quiet"], tmp_path)
    try:
        _read_meshcat_url(proc)
        time.sleep(1.0)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
        elapsed = time.monotonic() - t0
    finally:
        proc.kill()
    assert "Traceback" not in err, err
    assert proc.returncode == 130, (out, err)
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("INFO:drake:")]
    assert lines == ["ava: interrupted"], err
    assert "completed" not in out and "position error" not in out
    assert elapsed < 5.0  # measured 0.27 s (a loaded machine may take longer)


@pytest.mark.parametrize("when", ["parsing", "pydrake import"])
def test_ctrl_c_before_the_run_starts_is_one_line_exit_130(monkeypatch, capsys, when):
    """A Ctrl-C while the parser imports its modules: a KeyboardInterrupt, or (inside pydrake's import) an
    ImportError caused by one. Both end as one line and 130; any other ImportError still propagates."""

    def interrupted() -> None:
        if when == "parsing":
            raise KeyboardInterrupt
        raise ImportError("initialization failed") from KeyboardInterrupt()

    monkeypatch.setattr(cli, "build_parser", interrupted)
    try:
        rc = cli.main(["sim"])
    except (KeyboardInterrupt, ImportError) as e:  # not to pytest: a KeyboardInterrupt would end the session
        pytest.fail(f"main() let {type(e).__name__} through")
    assert rc == 130
    assert capsys.readouterr().err == "ava: interrupted\n"

    def broken() -> None:
        raise ImportError("no module named pydrake")

    monkeypatch.setattr(cli, "build_parser", broken)
    with pytest.raises(ImportError, match="no module named pydrake"):
        cli.main(["sim"])


# --------------------------------------------------------------------------- help and exit codes

SUBCOMMANDS = ("sim", "compare", "campaign", "bench", "faults", "can", "fly")


def test_help_lists_every_subcommand_and_the_exit_codes(ava):
    proc = ava(["--help"])
    assert proc.returncode == 0, proc.stderr
    listed = tuple(re.findall(r"^ {4}([a-z]+) {2,}\S", proc.stdout, re.M))  # the COMMAND table's rows
    assert listed == SUBCOMMANDS, proc.stdout
    text = " ".join(proc.stdout.split())  # argparse wraps the epilog
    assert "exit codes: 0 done; 2 bad input" in text and "3 a run diverged, left its envelope" in text
    assert "reached the floor, LANDED or CRASHED" in text


@pytest.mark.parametrize(
    "words", [[c] for c in SUBCOMMANDS] + [["can", "busload"], ["can", "sil"], ["can", "dbc"]], ids=" ".join
)
def test_each_subcommand_help_works(ava, words):
    proc = ava([*words, "--help"])
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f"usage: ava {' '.join(words)}"), proc.stdout[:200]
    assert "--" in proc.stdout and proc.stderr == ""


def test_a_run_that_leaves_its_envelope_exits_3_with_one_line(ava, tmp_path):
    """large-attitude-error starts 0.99 m from its reference; an envelope of 0.1 m stops it at the first step:
    exit 3 (not 2: the input was valid), the reason on one line, the summary of what did run on stdout."""
    sc = _write(tmp_path, "tight.yaml", "base: large-attitude-error\nenvelope:\n  max_position_error: 0.1\n")
    proc = ava(["sim", "--scenario", str(sc), "--quiet"])
    assert proc.returncode == 3, (proc.stdout, proc.stderr)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("ava: error: run stopped at t = 0.00"), lines[0]
    assert "the position error exceeded the scenario's envelope (|e_p| = 0.99 m > 0.1 m)" in lines[0]
    assert "Traceback" not in proc.stderr
