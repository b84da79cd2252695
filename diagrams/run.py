"""The run loop: simulator settings, exit conditions, the run's result.

Default simulator settings (``DEFAULT_SIMULATOR_CONFIG``, Drake's own ``SimulatorConfig`` applied with
``ApplySimulatorConfig``): RK3 in fixed-step mode with steps of 1/512 s (the prototype's PX4 rate-loop
period). The plant's inputs are zero-order holds that change only at discrete events, where the simulator
stops anyway, so every step integrates a smooth ODE. Measured: against an error-controlled RK5 at accuracy
1e-10 the open-loop plant differs by at most 3.7e-8 over 2 s (``tests/test_multibody_check.py``); in closed
loop (independent-6d, 4 s) RK3 fixed and error-controlled RK3 at 1e-8 give the same trajectory to 4e-10, at
the same cost — the step is bounded by the 512 Hz events, not by the error control.
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import Context, EventStatus

from ava_drake.errors import AvaInputError, SimulationDiverged
from ava_drake.jit import kernel
from ava_drake.metrics import summarize_run
from ava_drake.params import Assembly
from ava_drake.scenarios import Scenario
from ava_drake.systems.statistics import ControllerStatistics

from .builder import AvaDiagram, build_diagram

DEFAULT_SIMULATOR_CONFIG = SimulatorConfig(
    integration_scheme="runge_kutta3",
    max_step_size=1.0 / 512.0,  # s, the prototype's PX4 rate-loop period
    accuracy=1e-8,  # unused in fixed-step mode; the error-controlled variant's target
    use_error_control=False,  # fixed steps
    target_realtime_rate=0.0,  # as fast as possible
)


_CONFIG_FIELDS = (
    "integration_scheme",
    "max_step_size",
    "accuracy",
    "use_error_control",
    "start_time",
    "target_realtime_rate",
    "publish_every_time_step",
)


def simulator_config(realtime_rate: float = 0.0, **changes: object) -> SimulatorConfig:
    """``DEFAULT_SIMULATOR_CONFIG`` with ``target_realtime_rate`` and any other SimulatorConfig field changed."""
    unknown = set(changes) - set(_CONFIG_FIELDS)
    if unknown:
        raise AvaInputError(f"unknown simulator setting(s) {sorted(unknown)}; SimulatorConfig has {_CONFIG_FIELDS}")
    fields = {k: getattr(DEFAULT_SIMULATOR_CONFIG, k) for k in _CONFIG_FIELDS}
    fields.update(changes, target_realtime_rate=realtime_rate)
    return SimulatorConfig(**fields)


class ExitStatus(enum.Enum):
    """Why a run ended (after RotorPy's ExitStatus)."""

    COMPLETE = "completed the requested duration"
    NONFINITE_STATE = "the state became NaN or infinite"
    POSITION_RUNAWAY = "the position error exceeded the scenario's envelope"
    ANGULAR_RATE_RUNAWAY = "the payload angular rate exceeded the scenario's envelope"
    SUB_RATE_RUNAWAY = "a sub-aircraft's angular rate exceeded the scenario's envelope"
    LANDED = "the AVA reached the floor at or below the scenario's landing speed"  # only without ground contact
    CRASHED = "the AVA hit the floor faster than the scenario's landing speed"


@dataclass
class SimResult:
    """One run: its log (README, "The log"), summary (:func:`ava_drake.metrics.summarize_run` plus timing),
    why it ended, the diagram it ran and its controller's statistics (read from the run's Context)."""

    log: dict[str, np.ndarray]
    summary: dict[str, object]
    status: ExitStatus
    message: str
    wall_time: float  # s
    sim_time: float  # s
    ava: AvaDiagram
    controller_statistics: ControllerStatistics  # steps, fallbacks, per-update times (from the run's Context)
    allocation_fallbacks: int | None = None  # logged samples where the bounded allocator used N⁺ (None: pinv)
    can: dict[str, object] | None = None  # the CAN bus statistics of a SIL run (ava_app.sil.run_sil)

    @property
    def ok(self) -> bool:
        return self.status is ExitStatus.COMPLETE


AIRBORNE_CLEARANCE = 0.02  # m: with ground contact the AVA is airborne once its lowest foot is this far up (a hop
# of a few mm while the controller takes the weight off the gear, or bouncing on it, is not a flight)


_OK, _NONFINITE_PAYLOAD, _POSITION, _ANGULAR_RATE, _NONFINITE_SUB, _SUB_RATE = range(6)


@kernel
def envelope_check(
    x: np.ndarray, p_d: np.ndarray, subs: np.ndarray, max_pos: float, max_w: float, max_sub: float
) -> tuple[int, int, float]:
    """The envelope at one step, compiled: (code, sub-aircraft index, value) for ``payload_state`` x (13), the
    reference (its first 3 entries, p_d in m) and ``sub_states`` (7n, or empty), in the order the monitor
    reports: a non-finite payload state, |e_p| > max_pos (m), |w_0| > max_w (rad/s), then per sub-aircraft a
    non-finite state or |w_i| > max_sub (rad/s). ``_OK`` (0) when none."""
    for j in range(x.shape[0]):
        if not math.isfinite(x[j]):
            return _NONFINITE_PAYLOAD, -1, math.nan
    e = math.sqrt((x[0] - p_d[0]) ** 2 + (x[1] - p_d[1]) ** 2 + (x[2] - p_d[2]) ** 2)
    if e > max_pos:
        return _POSITION, -1, e
    w = math.sqrt(x[10] ** 2 + x[11] ** 2 + x[12] ** 2)
    if w > max_w:
        return _ANGULAR_RATE, -1, w
    n = subs.shape[0] // 7
    for i in range(n):
        for j in range(7 * i, 7 * i + 7):
            if not math.isfinite(subs[j]):
                return _NONFINITE_SUB, i, math.nan
    for i in range(n):
        ws = math.sqrt(subs[7 * i + 4] ** 2 + subs[7 * i + 5] ** 2 + subs[7 * i + 6] ** 2)
        if ws > max_sub:
            return _SUB_RATE, i, ws
    return _OK, -1, 0.0


class _Monitor:
    """Checks the envelope at every simulator step; stops the run with a reason.

    Without ground contact the AVA COM reaching the floor ends the run (LANDED / CRASHED by its vertical speed).
    With it (``envelope.ground_contact``) the gear stands on the floor: a touchdown (the first foot reaching the
    floor after the lowest foot was more than ``AIRBORNE_CLEARANCE`` up, a hysteresis against chatter while
    resting) records its time and the COM's vertical speed, both interpolated linearly between the last step
    above and the first at or below the floor, in ``touchdowns``; one faster than ``max_landing_speed`` ends the
    run CRASHED, as does the COM itself reaching the floor (the platform over or through its gear).

    Called once per integration step, so it keeps the subsystem contexts it reads (they live as
    long as the root context) and reads the reference from the reference system's output port,
    whose cached value the recorder and the controller share at that time.
    """

    def __init__(self, ava: AvaDiagram):
        self.ava = ava
        env = ava.scenario.envelope
        self.max_pos, self.max_w, self.max_sub = env.max_position_error, env.max_angular_rate, env.max_sub_rate
        self.ground, self.max_landing = env.ground_height, env.max_landing_speed
        self.payload = ava.plant.systems.get("payload")
        self.subs = ava.plant.systems.get("sub_dynamics", [])
        self.traj = ava.scenario.trajectory
        self.contact = ava.plant.systems.get("ground_contact") if env.ground_contact else None
        self.touchdowns: list[dict[str, float]] = []
        self._airborne = False
        self._last: tuple[float, float, float] | None = None  # t (s), lowest foot's height (m), v_z (m/s)
        reference = getattr(ava, "reference", None)
        self._ref_port = reference.GetOutputPort("reference") if reference is not None else None
        self._root = None
        self._no_subs = np.zeros(0)
        self._limits = (float(self.max_pos), float(self.max_w), float(self.max_sub))  # m, rad/s, rad/s
        envelope_check(np.zeros(13), np.zeros(19), np.zeros(7), 1.0, 1.0, 1.0)  # load the kernel now
        self.status = ExitStatus.COMPLETE
        self.message = ""

    def _bind(self, root: Context) -> None:
        self._root = root
        self._payload_ctx = self.payload.GetMyContextFromRoot(root)
        self._sub_ctxs = [s.GetMyContextFromRoot(root) for s in self.subs]
        self._ref_ctx = self.ava.reference.GetMyContextFromRoot(root) if self._ref_port is not None else None
        # the sim plant's payload reads every sub-aircraft state through one input (a C++ multiplexer)
        port = self.payload.GetInputPort("sub_states") if self.payload.HasInputPort("sub_states") else None
        self._subs_port = port if port is not None and self.subs and port.HasValue(self._payload_ctx) else None

    def _stop(self, root: Context, status: ExitStatus, detail: str) -> EventStatus:
        t = root.get_time()
        self.status = status
        self.message = f"run stopped at t = {t:.3f} s: {status.value} ({detail})"
        return EventStatus.ReachedTermination(self.ava.diagram, self.message)

    def _ground(self, root: Context, x: list[float]) -> EventStatus | None:
        """Touchdowns on the gear; the COM at the floor is a crash."""
        t = root.get_time()
        if x[2] <= self.ground:
            return self._stop(
                root, ExitStatus.CRASHED, f"the COM reached the floor, vertical speed {-x[9]:.2f} m/s down: the "
                "platform is over or through its gear",
            )  # fmt: skip
        low = min(self.contact.foot_heights(x)) - self.ground
        last, self._last = self._last, (t, low, x[9])
        if low > AIRBORNE_CLEARANCE:
            self._airborne = True
        elif low <= 0.0 and self._airborne:
            self._airborne = False
            t_td, v_z = t, x[9]
            if last is not None and last[1] > 0.0:  # interpolate to the crossing
                f = last[1] / (last[1] - low)
                t_td, v_z = last[0] + f * (t - last[0]), last[2] + f * (x[9] - last[2])
            self.touchdowns.append({"t": t_td, "v_down": -v_z})
            if -v_z > self.max_landing:
                return self._stop(
                    root, ExitStatus.CRASHED, f"touchdown at t = {t_td:.3f} s, vertical speed {-v_z:.2f} m/s down, "
                    f"limit {self.max_landing:g} m/s",
                )  # fmt: skip
        return None

    def __call__(self, root: Context) -> EventStatus:
        if self.payload is None:
            return EventStatus.Succeeded()
        if root is not self._root:
            self._bind(root)
        xa = self._payload_ctx.get_continuous_state_vector().CopyToVector()
        if self._ref_port is not None:
            p_d = self._ref_port.Eval(self._ref_ctx)
        else:
            p_d = self.traj.position(root.get_time())
        subs = self._subs_port.Eval(self._payload_ctx) if self._subs_port is not None else self._no_subs
        # one compiled pass over the payload and every sub-aircraft (envelope_check); the floor in Python first
        code, index, value = envelope_check(xa, p_d, subs, self._limits[0], self._limits[1], self._limits[2])
        if code == _NONFINITE_PAYLOAD:
            return self._stop(root, ExitStatus.NONFINITE_STATE, "payload state")
        x = xa.tolist()
        if self.contact is not None:
            stop = self._ground(root, x)
            if stop is not None:
                return stop
        elif x[2] <= self.ground:  # the floor: the first step at or below it ends the run
            v_z = x[9]
            status = ExitStatus.LANDED if -v_z <= self.max_landing else ExitStatus.CRASHED
            return self._stop(root, status, f"vertical speed {-v_z:.2f} m/s down, limit {self.max_landing:g} m/s")
        if code == _POSITION:
            return self._stop(root, ExitStatus.POSITION_RUNAWAY, f"|e_p| = {value:.2f} m > {self.max_pos:g} m")
        if code == _ANGULAR_RATE:
            return self._stop(
                root, ExitStatus.ANGULAR_RATE_RUNAWAY, f"|w_0| = {value:.2f} rad/s > {self.max_w:g} rad/s"
            )
        if code == _NONFINITE_SUB:
            return self._stop(root, ExitStatus.NONFINITE_STATE, f"sub-aircraft {index + 1} state")
        if code == _SUB_RATE:
            detail = f"sub-aircraft {index + 1}: |w| = {value:.1f} rad/s > {self.max_sub:g}"
            return self._stop(root, ExitStatus.SUB_RATE_RUNAWAY, detail)
        if self._subs_port is not None:
            return EventStatus.Succeeded()
        for i, ctx in enumerate(self._sub_ctxs):
            xs = ctx.get_continuous_state_vector().CopyToVector().tolist()
            if not all(map(math.isfinite, xs)):
                return self._stop(root, ExitStatus.NONFINITE_STATE, f"sub-aircraft {i + 1} state")
            ws = math.sqrt(xs[4] ** 2 + xs[5] ** 2 + xs[6] ** 2)
            if ws > self.max_sub:
                return self._stop(
                    root, ExitStatus.SUB_RATE_RUNAWAY, f"sub-aircraft {i + 1}: |w| = {ws:.1f} rad/s > {self.max_sub:g}"
                )
        return EventStatus.Succeeded()


def run_simulation(
    assembly: Assembly,
    scenario: Scenario,
    controller: str = "tlc",
    plant: str = "sim",
    *,
    duration: float | None = None,
    meshcat: Meshcat | None = None,
    realtime_rate: float = 0.0,
    config: SimulatorConfig | None = None,
    progress: Callable[[float, float], None] | None = None,
    chunk: float = 0.5,
    plant_options: dict | None = None,
    allocator: str = "pinv",
    controller_options: dict | None = None,
) -> SimResult:
    """Build and run the closed loop; never raises for a diverging run (see ``status``).

    ``config`` replaces ``DEFAULT_SIMULATOR_CONFIG`` (its ``target_realtime_rate`` is then ``config``'s own);
    otherwise ``realtime_rate`` sets the pace (0: as fast as possible, 1: real time, for ``--meshcat``).
    """
    if duration is not None:
        scenario = scenario.with_duration(duration)
    ava = build_diagram(
        assembly,
        scenario,
        controller,
        plant,
        meshcat,
        plant_options=plant_options,
        allocator=allocator,
        controller_options=controller_options,
    )
    try:
        return run_diagram(ava, config or simulator_config(realtime_rate), progress, chunk)
    finally:
        ava.close()


def run_diagram(
    ava: AvaDiagram,
    config: SimulatorConfig = DEFAULT_SIMULATOR_CONFIG,
    progress: Callable[[float, float], None] | None = None,
    chunk: float = 0.5,
    context: Context | None = None,
) -> SimResult:
    """Simulate a built diagram over its scenario's duration, checking the envelope at every step.

    ``context``: the root Context to fly (``ava.new_context(...)``, other seeds, say); a fresh default one
    when None. Each run keeps everything it changes in its Context, so a diagram runs any number of times."""
    scenario = ava.scenario
    sim = Simulator(ava.diagram) if context is None else Simulator(ava.diagram, context)
    ApplySimulatorConfig(config, sim)
    monitor = _Monitor(ava)
    sim.set_monitor(monitor)
    T = scenario.duration
    wall0 = time.perf_counter()
    sim.Initialize()
    t = 0.0
    while t < T - 1e-12:
        t_next = min(T, t + chunk)
        status = sim.AdvanceTo(t_next)
        t = sim.get_context().get_time()
        if progress is not None:
            progress(t, T)
        if monitor.status is not ExitStatus.COMPLETE or status.reason() != status.reason().kReachedBoundaryTime:
            break
    wall = time.perf_counter() - wall0
    log = ava.recorder.log(sim.get_context()) if ava.recorder is not None else {}
    if log and monitor.status in (ExitStatus.LANDED, ExitStatus.CRASHED):
        # the run stopped on the first step at or below the floor: the log ends at the last sample above it
        above = log["p0"][:, 2] > scenario.envelope.ground_height
        keep = int(np.argmin(above)) if not above.all() else len(above)
        log = {k: (v[:keep] if isinstance(v, np.ndarray) and v.shape[:1] == above.shape else v) for k, v in log.items()}
    summary: dict[str, object] = dict(summarize_run(log, ava.plant_assembly, scenario.failures)) if log else {}
    summary.update({"wall_time_s": wall, "sim_time_s": t, "realtime_factor": t / wall if wall > 0 else math.inf})
    summary["status"] = monitor.status.name
    if monitor.contact is not None:
        summary["touchdowns"] = list(monitor.touchdowns)  # [{t (s), v_down (m/s, COM)}] (_Monitor)
    msg = monitor.message or f"completed {t:.2f} s"
    root = sim.get_context()
    stats = ava.controller_statistics(root)
    return SimResult(log, summary, monitor.status, msg, wall, t, ava, stats, ava.allocation_fallbacks(root))


def raise_if_diverged(result: SimResult) -> SimResult:
    """Raise :class:`SimulationDiverged` if the run stopped early."""
    if not result.ok:
        raise SimulationDiverged(result.status, result.message, result.sim_time)
    return result
