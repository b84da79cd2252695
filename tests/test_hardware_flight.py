"""Two processes, as on the aircraft: ``ava can vehicle`` (the emulated PX4 nodes, the simulated assembly and the FMU
writing MAVLink into a pty) in one, ``ava fly`` (the central stack) in the other, joined only by a cross-process CAN
bus (``unixdgram``) and the pty. Both run on absolute deadlines in real time (RATE = 1), as on the aircraft: since
issue #16's compiled kernels the emulated vehicle (the simulated assembly with its motors and 512 Hz PX4 loops, three
Python nodes, the FMU's MAVLink) uses 21 % / 37 % of its period (p50 / p99) in a whole flight here, the central
11.8 % / 23.7 %; these four passed at 1 with both cores also kept busy by two other processes. (Before, the vehicle
needed about 1.25 s of CPU per simulated second and the tests ran at 1/4.) The tests run alone (marker ``realtime``,
after the rest). Every time below is simulated (diagram) time, here equal to wall time.

- a whole flight: pre-arm, arm, take off, track independent-6d, land, disarm; tracking within 1.5x the pure
  simulation's errors over the track phase;
- SIGKILL of the central process at 3 s of a short flight (flight-hover: at 1 m, the climb's end): every node in
  its failsafe by COM_OF_LOSS_T + 0.1 s, a descent at <= 1 m/s, a touchdown at <= 1 m/s, every node disarmed by its
  own land detection;
- the FMU going silent at 4 s of the short flight: the central cuts its setpoints after its FMU timeout (exit 3,
  the reason on stderr) and every node comes down the same way.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
from conftest import cached_run

from ava_app.vehicle import load_vehicle_log
from ava_drake.metrics import tracking_errors
from ava_drake.params import load_assembly
from ava_drake.rotations import quat_to_rotmat
from ava_drake.scenarios import load_scenario
from ava_drake.systems.faults import COM_OF_LOSS_T
from ava_drake.systems.ground import lowest_foot_height
from hardware_interface.ids import Mode

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

ASM = load_assembly("prototype")
PLAN = load_scenario("flight-independent-6d")
REST_Z = float(PLAN.initial_position[2])  # m, the COM at rest on the gear
PY = [sys.executable, "-m", "ava_app.cli"]
RATE = 1.0  # simulated s per wall s, both processes


class Vehicle:
    """``ava can vehicle`` in its own process on a private unixdgram channel."""

    def __init__(self, tmp: Path, duration: float = 90.0, scenario: str = "flight-independent-6d"):
        self.channel = f"hwf-{uuid.uuid4().hex[:8]}"
        self.fmu_file = tmp / "fmu_device"
        self.log = tmp / "vehicle.npz"
        self.proc = subprocess.Popen(
            [*PY, "can", "vehicle", "--channel", self.channel, "--duration", str(duration), "--scenario", scenario,
             "--fmu-device-file", str(self.fmu_file), "--log", str(self.log), "--realtime-rate", str(RATE),
             "--until-disarmed"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        deadline = time.monotonic() + 60.0
        while not self.fmu_file.exists():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"the vehicle did not start: {self.proc.communicate()[0]}")
            time.sleep(0.05)
        self.device = self.fmu_file.read_text()

    def fly_args(self, *extra: str) -> list[str]:
        return [
            *PY,
            "fly",
            "--interface",
            "unixdgram",
            "--channel",
            self.channel,
            "--fmu",
            self.device,
            "--realtime-rate",
            str(RATE),
            *extra,
        ]

    def finish(self, timeout: float):
        """Wait for the vehicle to stop by itself (every node disarmed again), at most ``timeout`` s of wall time."""
        try:
            out = self.proc.communicate(timeout=timeout)[0]
        except subprocess.TimeoutExpired:
            self.proc.send_signal(signal.SIGTERM)
            out = self.proc.communicate(timeout=60)[0]
        assert self.proc.returncode == 0, out
        run = load_vehicle_log(self.log)
        assert run.stopped_by == "every node disarmed", out
        return run


def _vehicle(tmp_path, scenario):
    v = Vehicle(tmp_path, scenario=scenario)
    yield v
    if v.proc.poll() is None:
        v.proc.kill()
        v.proc.communicate()


@pytest.fixture
def vehicle(tmp_path):
    yield from _vehicle(tmp_path, "flight-independent-6d")


@pytest.fixture
def hover_vehicle(tmp_path):
    """The short flight (flight-hover: 1 s on the ground, a 2 s climb to 1 m, 4 s of hover, the landing)."""
    yield from _vehicle(tmp_path, "flight-hover")


def _start_central(vehicle: Vehicle, *extra: str) -> tuple[subprocess.Popen, float]:
    """Start ``ava fly``; return it and the wall time (time.time()) its flight began (the 'pre-arm: OK' line)."""
    p = subprocess.Popen(vehicle.fly_args(*extra), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = p.stdout.readline()
    assert line.startswith("pre-arm: OK"), line + p.stderr.read()
    return p, time.time()


def _descent_after(run, t_from: float) -> tuple[float, float, float, float]:
    """From vehicle time ``t_from``: the largest downward COM speed before touchdown, the downward speed at
    touchdown (the first sample with a foot of the gear on the floor), its time, and the platform's tilt then (deg;
    in a failsafe nothing controls the platform's attitude: the nodes hold themselves level)."""
    t, x = run.t, run.payload_state
    after = np.flatnonzero(t >= t_from)
    feet = np.array([lowest_foot_height(ASM, x[k]) for k in after])
    down = after[feet <= 1e-3]
    assert down.size, f"never touched down after t = {t_from:.2f} s (lowest foot {feet.min():.3f} m)"
    k = int(down[0])
    tilt = float(np.degrees(np.arccos(np.clip(quat_to_rotmat(x[k, 3:7])[2, 2], -1.0, 1.0))))
    return float(-x[after[0] : k + 1, 9].min()), float(-x[k, 9]), float(t[k]), tilt


def _failsafe_and_touchdown(run, t_event: float, within: float, what: str) -> None:
    """Every node in FAILSAFE within ``within`` s of ``t_event`` (vehicle time) and DISARMED at the end by its own
    land detection; the descent and the touchdown at <= 1 m/s."""
    for changes in run.mode_changes:
        t_fs = next(t for t, m in changes if m == "FAILSAFE")
        assert t_fs - t_event <= within, (t_fs, t_event, changes)
        assert changes[-1][1] == "DISARMED", changes
    assert np.all(run.node_modes[-1] == int(Mode.DISARMED))
    v_max, v_touch, t_touch, tilt = _descent_after(run, t_event)
    print(
        f"{what} at {t_event:.2f} s; touchdown at {t_touch:.2f} s: {v_touch:.3f} m/s down (fastest {v_max:.3f} "
        f"m/s), platform tilted {tilt:.2f} deg; modes {run.mode_changes}"
    )
    assert v_max <= 1.0 and v_touch <= 1.0, (v_max, v_touch)
    # Physical honesty: each node in its failsafe holds *itself* level; nothing holds the platform, whose attitude
    # drifts from where the cut found it (from the circle of flight-independent-6d it touched down tilted 46-48 deg,
    # on one foot). Printed above; asserted only not to tip past 60 deg.
    assert tilt < 60.0, tilt


def test_a_whole_hardware_flight_arms_takes_off_tracks_lands_and_disarms(vehicle, tmp_path):
    log = tmp_path / "flight.npz"
    central = subprocess.run(vehicle.fly_args("--log", str(log)), capture_output=True, text=True, timeout=300)
    run = vehicle.finish(timeout=30)
    assert central.returncode == 0, central.stdout + central.stderr
    assert "DONE" in central.stdout and "DISARMING  landed: disarming" in central.stdout, central.stdout
    # the vehicle: up to the circle, back down softly, every node disarmed at the end
    assert run.payload_state[:, 2].max() > 1.3
    t_up = float(run.t[np.argmax(run.payload_state[:, 2] > REST_Z + 0.05)])
    _, v_touch, t_touch, tilt = _descent_after(run, t_up + 25.0)  # the plan's descent, 4 + 16 + 5 s after leaving
    print(f"touchdown at {t_touch:.2f} s: {v_touch:.3f} m/s down, platform tilted {tilt:.2f} deg")
    assert v_touch <= 0.5, v_touch  # the plan lands at 0.5 m/s
    assert np.all(run.node_modes[-1] == int(Mode.DISARMED))
    for changes in run.mode_changes:
        modes = [m for _, m in changes]
        # a HOLD is a node that missed 3 setpoint periods (11.7 ms) and took the next one: an OS stall of either
        # process (measured: 1 per flight per node, back in 8-23 ms); never a failsafe
        holds = [t for t, m in changes if m == "HOLD"]
        print(f"node modes: {changes}")
        assert "FAILSAFE" not in modes and len(holds) <= 3, changes
        assert [m for m in modes if m != "HOLD"] == ["ARMED"] + ["OFFBOARD"] * (1 + len(holds)) + ["DISARMED"], changes
    # tracking over the plan's track phase, from the central's log (the FMU's estimate), against the pure sim
    with np.load(log) as f:
        flight = {k: f[k] for k in ("t", "p0", "p0_ref", "R0", "R0_ref")}
    pure = cached_run("prototype", "flight-independent-6d")
    t0, t1 = PLAN.trajectory.phases["track"]

    def track_rms(lg):
        sel = (lg["t"] >= t0) & (lg["t"] <= t1)
        ep, eR = tracking_errors({k: lg[k][sel] for k in ("p0", "p0_ref", "R0", "R0_ref")})
        return float(np.sqrt(np.mean(ep**2))), float(np.sqrt(np.mean(eR**2)))

    (ep, eR), (ep0, eR0) = track_rms(flight), track_rms(pure.log)
    print(f"track phase RMS: hardware mode {ep:.4f} m / {eR:.3f} deg; pure simulation {ep0:.4f} m / {eR0:.3f} deg")
    assert ep <= 1.5 * ep0 and eR <= 1.5 * eR0, (ep, eR, ep0, eR0)
    assert f"timing at {256 * RATE:g} Hz of wall time" in central.stdout and "lateness p50/p99/max" in central.stdout


def test_sigkill_of_the_central_puts_every_node_into_its_failsafe_on_time_and_down_softly(hover_vehicle):
    vehicle = hover_vehicle
    central, t_start = _start_central(vehicle, "--scenario", "flight-hover")
    # 3 s into the flight: the end of the climb, at 1 m
    time.sleep(max(0.0, t_start + 3.0 / RATE - time.time()))
    os.kill(central.pid, signal.SIGKILL)
    t_kill = time.time()
    central.communicate()
    run = vehicle.finish(timeout=(1.0 + 1.0 / 0.7 + 1.0 + 10.0) / RATE)  # COM_OF_LOSS_T, descent, land detection
    t_kill_v = (t_kill - run.wall_start) * RATE  # on the vehicle's clock
    assert run.payload_state[run.t <= t_kill_v, 2][-1] > 0.8  # it was flying when the central died
    _failsafe_and_touchdown(run, t_kill_v, COM_OF_LOSS_T + 0.1, "central killed")


def test_the_fmu_going_silent_cuts_the_setpoints_and_every_node_comes_down(hover_vehicle):
    vehicle = hover_vehicle
    central, t_start = _start_central(vehicle, "--scenario", "flight-hover")
    time.sleep(max(0.0, t_start + 4.0 / RATE - time.time()))  # hovering at 1 m
    vehicle.proc.send_signal(signal.SIGUSR1)  # the FMU stops writing
    t_silent = time.time()
    out, err = central.communicate(timeout=120)
    run = vehicle.finish(timeout=30)
    assert central.returncode == 3, out + err
    assert "CUT: FMU estimate lost for 0.2 s: setpoints cut, every node fails safe" in err, err
    t_v = (t_silent - run.wall_start) * RATE
    # the central notices within its 0.2 s timeout (+ the estimate's 0.1 s staleness), then COM_OF_LOSS_T
    _failsafe_and_touchdown(run, t_v, 0.1 + 0.2 + COM_OF_LOSS_T + 0.1, "FMU silent")
