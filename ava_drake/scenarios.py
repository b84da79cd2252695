"""Scenarios: reference, initial state, plant changes, model uncertainty, disturbances, noise.

A scenario file (YAML) may start with ``base: NAME`` to inherit a built-in scenario.
Built-ins are in ``ava_drake/scenarios/``. Units: m, s, deg where the key says ``_deg``,
N, N·m, rad/s². Every problem raises :class:`ScenarioError` naming the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .config_io import Reader, resolve_config
from .errors import AvaInputError
from .params import Assembly
from .rotations import rotmat_to_quat, rpy_to_rotmat
from .state import payload_state
from .systems.disturbance import DisturbanceSpec
from .systems.sensor import NoiseSpec
from .trajectories import MAX_LANDING_SPEED, FlightPlan, SinusoidAxes, Trajectory

SCENARIO_DIR = Path(__file__).parent / "scenarios"


class ScenarioError(AvaInputError):
    """A scenario description is invalid; the message names the field and the fix."""


def builtin_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


@dataclass(frozen=True)
class Failure:
    """A sub-aircraft's motors stop (thrust and torque to zero) at ``time``; detected after ``detection_delay``."""

    node_id: int
    time: float  # s
    detection_delay: float = 0.1  # s, until the controller side knows (e.g. a lost heartbeat or telemetry)


@dataclass(frozen=True)
class Envelope:
    """Where a run counts as diverged (RotorPy-style exit conditions)."""

    max_position_error: float = 10.0  # m
    max_angular_rate: float = 20.0  # rad/s, payload
    max_sub_rate: float = 60.0  # rad/s, any sub-aircraft
    ground_height: float = 0.0  # m, world z of the floor: the AVA COM reaching it ends the run
    # m/s: a vertical speed at the floor up to this is a landing, above it a crash. Chosen (not measured):
    # above PX4's MPC_LAND_SPEED (0.7 m/s, its default landing descent) so that a PX4-style landing
    # counts as one; a landing gear of this class is not rated in the paper.
    max_landing_speed: float = 1.0
    # The floor pushes on the assembly's landing gear (ava_drake.systems.ground.GroundContact): the run no longer
    # ends at the floor; each touchdown is recorded (summary "touchdowns") and one faster than max_landing_speed
    # is a crash. Needs an assembly with payload.landing_gear (refused otherwise, when the plant is built).
    ground_contact: bool = False


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration: float  # s
    trajectory: Trajectory | FlightPlan
    initial_position: np.ndarray  # m, AVA COM, world
    initial_rpy: np.ndarray  # rad, payload attitude
    initial_velocity: np.ndarray  # m/s
    initial_angular_velocity: np.ndarray  # rad/s, F1
    added_mass: float = 0.0  # kg, on the platform, unknown to the controller
    added_mass_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m, F2
    added_inertia: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))  # kg·m², about its own COM
    joint_stops: bool = True  # the ball joints stop at their cone: a couple on quadrotor and platform (JointStops)
    model_mass_scale: float = 1.0  # controller's belief of payload mass / truth
    model_inertia_scale: float = 1.0  # controller's belief of payload inertia / truth
    model_com_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m, controller's COM error, F2
    disturbance: DisturbanceSpec = field(default_factory=DisturbanceSpec)
    noise: NoiseSpec = field(default_factory=NoiseSpec)
    envelope: Envelope = field(default_factory=Envelope)
    source: str = "<built>"
    failures: tuple[Failure, ...] = ()
    reallocate: bool = True  # remove a detected lost sub-aircraft from N and reallocate

    def plant_assembly(self, assembly: Assembly) -> Assembly:
        """The assembly as it really flies in this scenario (with any added mass)."""
        if self.added_mass > 0:
            return assembly.with_added_mass(self.added_mass, self.added_mass_offset, self.added_inertia)
        return assembly

    @property
    def uncertain(self) -> bool:
        """The controllers' model differs from the plant (added mass, mis-scaled model, COM error)."""
        return (
            self.added_mass > 0
            or self.model_mass_scale != 1.0
            or self.model_inertia_scale != 1.0
            or bool(np.any(self.model_com_offset))
        )

    def controller_assembly(self, assembly: Assembly) -> Assembly:
        """The assembly as the controller believes it (the nominal one, possibly mis-scaled)."""
        if self.model_mass_scale == 1.0 and self.model_inertia_scale == 1.0 and not np.any(self.model_com_offset):
            return assembly
        return assembly.scaled(self.model_mass_scale, self.model_inertia_scale, self.model_com_offset)

    def initial_payload_state(self) -> np.ndarray:
        q = rotmat_to_quat(rpy_to_rotmat(self.initial_rpy))
        return payload_state(self.initial_position, q, self.initial_velocity, self.initial_angular_velocity)

    def with_duration(self, duration: float) -> Scenario:
        if not (math.isfinite(duration) and duration > 0):
            raise ScenarioError(f"duration = {duration!r}: must be a finite number of seconds > 0")
        return replace(self, duration=float(duration))


def _axes(r: Reader, key: str, scale: float) -> SinusoidAxes:
    if not r.has(key):
        r.raw(key, None)
        return SinusoidAxes()
    c = r.child(key)
    center = c.array("center", (3,), [0, 0, 0]) * scale
    amp = c.array("amplitude", (3,), [0, 0, 0]) * scale
    period = c.array("period", (3,), [0, 0, 0])
    phase = np.radians(c.array("phase_deg", (3,), [0, 0, 0]))
    c.finish()
    if np.any(period < 0):
        raise c.err("period", period.tolist(), "periods must be >= 0 s (0 = constant)")
    if np.any((amp != 0) & (period == 0)):
        raise c.err("period", period.tolist(), "an axis with a non-zero amplitude needs a period > 0 s")
    omega = np.where(period > 0, 2 * np.pi / np.where(period > 0, period, 1.0), 0.0)
    return SinusoidAxes(center, amp, omega, phase)


def _flag(r: Reader, key: str, default: bool) -> bool:
    v = r.raw(key, default)
    if not isinstance(v, bool):
        raise r.err(key, v, "must be true or false")
    return v


def _sinusoid_reference(ref: Reader, source: str) -> Trajectory:
    """A reference section's sinusoids (``position``, ``attitude_rpy_deg``, ``ramp_time``)."""
    pos = _axes(ref, "position", 1.0)
    att = _axes(ref, "attitude_rpy_deg", math.pi / 180)
    ramp = ref.number("ramp_time", 0.0, nonneg=True, unit="s")
    if abs(att.center[1]) + abs(att.amplitude[1]) >= np.radians(89.0):
        raise ScenarioError(
            f"{source}: field '{ref._name('attitude_rpy_deg')}': the pitch reference must stay within +-89 deg"
        )
    return Trajectory(pos, att, ramp)


def _flight_plan(ref: Reader, source: str) -> FlightPlan:
    """``reference.flight_plan`` (:class:`~ava_drake.trajectories.FlightPlan`): ``inner`` is a built-in scenario's
    name (or a scenario file) whose reference is tracked, or a reference mapping of its own."""
    extra = sorted(set(ref.data) - {"flight_plan"})
    if extra:
        raise ref.err(extra[0], ref.data[extra[0]], "a reference with a flight_plan takes nothing else; put the "
                      "tracked motion in flight_plan.inner")  # fmt: skip
    fp = ref.child("flight_plan")
    inner_spec = fp.raw("inner")
    if isinstance(inner_spec, dict):
        ir = fp.child("inner")
        inner = _sinusoid_reference(ir, source)
        ir.finish()
    elif isinstance(inner_spec, str):
        inner_sc = load_scenario(inner_spec)
        if not isinstance(inner_sc.trajectory, Trajectory):
            raise fp.err("inner", inner_spec, "names a scenario whose reference is itself a flight plan; name one "
                         "with a plain reference (e.g. independent-6d)")  # fmt: skip
        inner = inner_sc.trajectory
    else:
        raise fp.err("inner", inner_spec, "must name a scenario (e.g. independent-6d) or be a reference mapping "
                     "(position, attitude_rpy_deg, ramp_time)")  # fmt: skip
    rest = fp.array("rest_position", (3,), unit="m, the AVA COM at rest on its gear, world")
    kw = {
        "rest_yaw": math.radians(fp.number("rest_yaw_deg", 0.0, unit="deg")),
        "wait_time": fp.number("wait_time", 2.0, nonneg=True, unit="s"),
        "climb_time": fp.number("climb_time", 4.0, positive=True, unit="s"),
        "track_time": fp.number("track_time", positive=True, unit="s"),
        "return_time": fp.number("return_time", 5.0, positive=True, unit="s"),
        "hover_height": fp.number("hover_height", unit="m, world z of the hover point above the landing spot"),
        "landing_speed": fp.number("landing_speed", MAX_LANDING_SPEED, positive=True, unit="m/s"),
        "descent_blend_time": fp.number("descent_blend_time", 1.0, nonneg=True, unit="s"),
    }
    landing_xy = fp.array("landing_xy", (2,), rest[0:2].tolist(), unit="m, world")
    if kw["landing_speed"] > MAX_LANDING_SPEED:
        raise fp.err("landing_speed", kw["landing_speed"], f"must be at most {MAX_LANDING_SPEED:g} m/s")
    if kw["hover_height"] <= rest[2]:
        raise fp.err("hover_height", kw["hover_height"], f"must be above rest_position's height {rest[2]:g} m")
    fp.finish()
    return FlightPlan(inner, rest, landing_xy=landing_xy, **kw)


def _seed(r: Reader) -> int:
    v = r.number("seed", 0, nonneg=True)
    if v != int(v):
        raise r.err("seed", v, "a seed must be a whole number >= 0")
    return int(v)


def load_scenario(spec: str | Path | dict = "hover") -> Scenario:
    """Load and validate a scenario: a built-in name, a YAML path, or a mapping."""
    data, source = resolve_config(spec, "scenario", SCENARIO_DIR, ScenarioError, ("name", "description"))
    r = Reader(data, "", source, ScenarioError)
    name = str(r.raw("name", Path(source).stem))
    description = str(r.raw("description", ""))
    duration = r.number("duration", positive=True, unit="s")

    ref = r.child("reference")
    traj: Trajectory | FlightPlan
    if ref.has("flight_plan"):
        traj = _flight_plan(ref, source)
    else:
        traj = _sinusoid_reference(ref, source)
    ref.finish()
    start = traj.flat(0.0)

    ini = r.child("initial", {})
    p0 = ini.array("position", (3,), start[0].tolist(), unit="m")
    rpy0 = np.radians(ini.array("rpy_deg", (3,), np.degrees(start[3]).tolist(), unit="deg"))
    v0 = ini.array("velocity", (3,), [0, 0, 0], unit="m/s")
    w0 = ini.array("angular_velocity", (3,), [0, 0, 0], unit="rad/s")
    ini.finish()

    pl = r.child("plant", {})
    added = pl.number("added_mass", 0.0, nonneg=True, unit="kg")
    added_off = pl.array("added_mass_offset", (3,), [0, 0, 0], unit="m")
    added_I = pl.inertia("added_inertia") if pl.has("added_inertia") else np.zeros((3, 3))
    stops = pl.raw("joint_stops", True)
    if not isinstance(stops, bool):
        raise pl.err("joint_stops", stops, "must be true or false")
    pl.finish()

    cm = r.child("controller_model", {})
    ms = cm.number("payload_mass_scale", 1.0, positive=True)
    is_ = cm.number("payload_inertia_scale", 1.0, positive=True)
    com = cm.array("com_offset", (3,), [0, 0, 0], unit="m")
    cm.finish()

    d = r.child("disturbance", {})
    dist = DisturbanceSpec(
        force_bound=d.number("force_bound", 0.0, nonneg=True, unit="N"),
        torque_bound=d.number("torque_bound", 0.0, nonneg=True, unit="N m"),
        sub_bound=d.number("sub_bound", 0.0, nonneg=True, unit="rad/s^2"),
        bias_fraction=d.number("bias_fraction", 0.5, nonneg=True),
        seed=_seed(d),
    )
    if dist.bias_fraction > 1:
        raise d.err("bias_fraction", dist.bias_fraction, "must be in [0, 1]")
    d.finish()

    nz = r.child("noise", {})
    noise = NoiseSpec(
        position=nz.number("position", 0.0, nonneg=True, unit="m"),
        velocity=nz.number("velocity", 0.0, nonneg=True, unit="m/s"),
        attitude=math.radians(nz.number("attitude_deg", 0.0, nonneg=True, unit="deg")),
        angular_velocity=nz.number("angular_velocity", 0.0, nonneg=True, unit="rad/s"),
        period=nz.period("period", "1/128"),
        seed=_seed(nz),
    )
    nz.finish()

    fails = []
    for k, fd in enumerate(r.raw("failures", []) or []):
        fr = Reader(fd, f"failures[{k}]", source, ScenarioError)
        node = fr.number("node", positive=True)
        if node != int(node):
            raise fr.err("node", node, "a node ID is a whole number")
        fails.append(Failure(int(node), fr.number("time", nonneg=True, unit="s"),
                             fr.number("detection_delay", 0.1, nonneg=True, unit="s")))  # fmt: skip
        fr.finish()
    reallocate = r.raw("reallocate", True)
    if not isinstance(reallocate, bool):
        raise ScenarioError(f"{source}: field 'reallocate' = {reallocate!r}: must be true or false")
    e = r.child("envelope", {})
    env = Envelope(
        max_position_error=e.number("max_position_error", 10.0, positive=True, unit="m"),
        max_angular_rate=e.number("max_angular_rate", 20.0, positive=True, unit="rad/s"),
        max_sub_rate=e.number("max_sub_rate", 60.0, positive=True, unit="rad/s"),
        ground_height=e.number("ground_height", 0.0, unit="m"),
        max_landing_speed=e.number("max_landing_speed", 1.0, nonneg=True, unit="m/s"),
        ground_contact=_flag(e, "ground_contact", False),
    )
    e.finish()
    # with ground contact the feet, not the COM, must start on or above the floor: the plant checks them
    # (diagrams.plants.check_feet_above_floor), for it knows the assembly's gear
    if not env.ground_contact and p0[2] <= env.ground_height:
        raise ScenarioError(
            f"{source}: field 'initial.position' = {p0.tolist()}: the AVA starts at or below the floor "
            f"(envelope.ground_height = {env.ground_height:g} m); start above it or lower the floor"
        )
    r.finish()
    return Scenario(
        name=name,
        description=description,
        duration=duration,
        trajectory=traj,
        initial_position=p0,
        initial_rpy=rpy0,
        initial_velocity=v0,
        initial_angular_velocity=w0,
        added_mass=added,
        added_mass_offset=added_off,
        added_inertia=added_I,
        joint_stops=stops,
        model_mass_scale=ms,
        model_inertia_scale=is_,
        model_com_offset=com,
        disturbance=dist,
        noise=noise,
        envelope=env,
        source=source,
        failures=tuple(fails),
        reallocate=reallocate,
    )


def scenario_summary(s: Scenario) -> dict[str, Any]:
    """A JSON-able description of the scenario for the log."""
    return {
        "name": s.name,
        "duration": s.duration,
        "initial_position": s.initial_position.tolist(),
        "initial_rpy_deg": np.degrees(s.initial_rpy).tolist(),
        "added_mass": s.added_mass,
        "model_mass_scale": s.model_mass_scale,
        "model_inertia_scale": s.model_inertia_scale,
        "model_com_offset": s.model_com_offset.tolist(),
        "disturbance": {
            "force_bound": s.disturbance.force_bound,
            "torque_bound": s.disturbance.torque_bound,
            "sub_bound": s.disturbance.sub_bound,
            "seed": s.disturbance.seed,
        },
        "noise": {
            "position": s.noise.position,
            "velocity": s.noise.velocity,
            "attitude_rad": s.noise.attitude,
            "angular_velocity": s.noise.angular_velocity,
            "seed": s.noise.seed,
        },
    }
