"""Assembly description: one YAML format, validated, with the quantities of eqs. (1)-(5).

An assembly file names the payload platform, the sub-aircraft (joint centre ``h_i`` in
the payload frame F2, mass, inertia, thrust limits, joint cone), the sub-aircraft
attitude-loop gains and rates (PX4's law, ``../shared/DESIGN.md`` §5) and the TLC's
bandwidths. ``base: NAME`` inherits every field not given from a built-in assembly
(lists replace, mappings merge). Built-ins live in ``ava_drake/assemblies/``; the
paper's prototype is ``prototype``.

Every problem raises :class:`AssemblyError` naming the field, the value and what to do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .config_io import Reader, deep_merge, parse_period, resolve_config
from .errors import AssemblyError
from .limits import control_margin
from .mixer import AIRMODES, QuadX
from .rotations import hat as _hat

__all__ = [
    "AssemblyError",
    "SubAircraft",
    "Px4Gains",
    "TlcGains",
    "LandingGear",
    "Assembly",
    "load_assembly",
    "builtin_assemblies",
    "parse_period",
]

ASSEMBLY_DIR = Path(__file__).parent / "assemblies"


def builtin_assemblies() -> list[str]:
    """Names of the built-in assemblies."""
    return sorted(p.stem for p in ASSEMBLY_DIR.glob("*.yaml"))


STOP_FREQUENCY = 343.0  # rad/s, a joint stop's default sqrt(k / J_xx): 0.67 rad per 1/512 s step


@dataclass(frozen=True)
class SubAircraft:
    """One sub-aircraft (quadrotor) and its joint."""

    name: str
    node_id: int  # CAN node ID (1..127)
    h_P: np.ndarray  # m, joint centre (= the quadrotor's COM) in F2, from the payload COM
    mass: float  # kg
    inertia: np.ndarray  # kg·m², about its COM, body frame (FLU)
    thrust_min: float  # N
    thrust_max: float  # N
    cone_half_angle: float  # rad, joint range from the platform normal
    heading: float  # rad, yaw of this quadrotor relative to the payload's heading (Remark 4)
    stop_stiffness: float  # N·m/rad, the joint stop's spring (ava_drake.systems.joint_stops)
    stop_damping: float  # N·m·s/rad, the joint stop's damper
    motors: QuadX  # its four motors: thrust_max/4 and thrust_min/4 each (N), arm (m), yaw moment coefficient (m)
    motor_time_constant_up: float  # s, the rotor speed's first-order lag while speeding up
    motor_time_constant_down: float  # s, ... while slowing down
    motor_thrust_curve: float  # the motors' true thrust curve factor f: rel_thrust = f x² + (1 − f) x
    torque_reserve: float  # fraction of PX4's full roll/pitch torque kept free at the planned thrust limits
    # What the paper's reduction (Remark 1) leaves out; only plant="multibody" models them:
    joint_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m, joint centre from the COM, body FLU
    joint_damping: float = 0.0  # N·m·s/rad, viscous friction of the ball joint (relative rotation)
    unique_id: int | None = None  # the node's 32-bit Swarmlink unique ID (HEARTBEAT), if the file pins it

    @property
    def torque_scale(self) -> np.ndarray:
        """N·m per unit of PX4's normalised roll, pitch, yaw torque (unsaturated; from the motors' geometry)."""
        return self.motors.unit_torque()

    @property
    def planned_thrust_max(self) -> float:
        """N: the highest thrust the payload allocators plan, leaving ``torque_reserve`` of full roll torque to PX4.

        With airmode off each motor of a quad-X moves by ±ρ/√2 of its full thrust for a normalised roll torque ρ,
        so the collective may reach 1 − ρ/√2 of ``thrust_max``."""
        return self.thrust_max * (1.0 - self.torque_reserve / math.sqrt(2.0))

    @property
    def planned_thrust_min(self) -> float:
        """N: the lowest planned thrust, idle plus the same reserve."""
        return self.thrust_max * (self.motors.lower + self.torque_reserve / math.sqrt(2.0))


@dataclass(frozen=True)
class Px4Gains:
    """PX4 mc_att_control + mc_rate_control parameters (``DESIGN.md`` §5)."""

    rate_period: float  # s, rate loop (PX4: each gyro sample, 400 Hz default)
    attitude_period: float  # s, attitude loop (PX4: each attitude estimate, ≈250 Hz)
    attitude_p: np.ndarray  # 1/s, MC_ROLL_P, MC_PITCH_P, MC_YAW_P
    yaw_weight: float  # MC_YAW_WEIGHT
    rate_limit: np.ndarray  # rad/s, MC_ROLLRATE_MAX, MC_PITCHRATE_MAX, MC_YAWRATE_MAX
    rate_p: np.ndarray  # normalised torque per rad/s
    rate_i: np.ndarray  # normalised torque per rad
    rate_d: np.ndarray  # normalised torque per rad/s²
    rate_ff: np.ndarray  # normalised torque per rad/s
    integrator_limit: np.ndarray  # normalised torque
    dterm_cutoff_hz: float  # Hz, IMU_DGYRO_CUTOFF: 2nd-order Butterworth on the derivative of the measured rate
    gyro_cutoff_hz: float  # Hz, IMU_GYRO_CUTOFF: 2nd-order Butterworth on the measured rate
    thr_mdl_fac: float  # THR_MDL_FAC: the thrust curve PX4 inverts (0: linear)
    airmode: int  # MC_AIRMODE: 0 disabled, 1 roll/pitch, 2 roll/pitch/yaw (ava_drake.mixer)


@dataclass(frozen=True)
class TlcGains:
    """TLC bandwidths ("PD-spectral", ``DESIGN.md`` §4) and limits."""

    period: float  # s
    omega_att_outer: float  # rad/s, ω₁
    zeta_att_outer: float  # ζ₁
    omega_att_inner: float  # rad/s, ω₂ (K₂ = M_t ω₂)
    omega_pos: float  # rad/s, ω₃
    zeta_pos: float  # ζ₃
    omega_pos_integral: float  # rad/s, position integral pole (0 disables)
    attitude_integral_limit: float  # rad·s, per axis, |∫e_R|
    position_integral_limit: float  # m·s, per axis, |∫e_p|
    angular_rate_limit: float  # rad/s, |ω_0d| per axis

    @property
    def K_P1(self) -> float:
        return 2.0 * self.zeta_att_outer * self.omega_att_outer

    @property
    def K_I1(self) -> float:
        return self.omega_att_outer**2


@dataclass(frozen=True)
class LandingGear:
    """The platform's landing gear: point feet on the floor's penalty springs (``ava_drake.systems.ground``).

    Each foot is a point of the platform; on the floor it feels a normal force ``k d − c ḋ`` (clamped >= 0, d the
    penetration) and a regularised Coulomb friction of at most ``μ N`` against its sliding velocity. The feet are
    rigid parts of the platform: their mass is in the payload's.
    """

    feet_P: np.ndarray  # m, [k, 3] foot points in F2, from the payload COM (as SubAircraft.h_P)
    stiffness: float  # N/m, per foot
    damping: float  # N·s/m, per foot
    friction: float  # Coulomb coefficient μ (dimensionless)
    slip_speed: float  # m/s, regularising velocity: below it friction grows linearly with the sliding speed

    @property
    def n_feet(self) -> int:
        return len(self.feet_P)


@dataclass(frozen=True)
class Assembly:
    """A validated assembly and the derived quantities of eqs. (1)-(5)."""

    name: str
    gravity: float  # m/s²
    payload_mass: float  # kg, m_0
    payload_inertia: np.ndarray  # kg·m², M_0, about the payload COM, F2
    subs: tuple[SubAircraft, ...]
    px4: Px4Gains
    tlc: TlcGains
    source: str = "<built>"
    fmu_position_P: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m, the FMU in F2, from the payload COM
    landing_gear: LandingGear | None = None  # the platform's feet (payload.landing_gear); None: it has none
    # derived (filled by __post_init__)
    m_t: float = field(init=False)  # kg
    h_c: np.ndarray = field(init=False)  # m, AVA COM in F2
    l_P: np.ndarray = field(init=False)  # m, [n,3] joint centres from the AVA COM
    M_t: np.ndarray = field(init=False)  # kg·m², about the AVA COM
    M_t_inv: np.ndarray = field(init=False)
    N: np.ndarray = field(init=False)  # [6, 3n], eq. (5)
    N_pinv: np.ndarray = field(init=False)  # [3n, 6], eq. (26)

    def __post_init__(self) -> None:
        n = len(self.subs)
        m = np.array([s.mass for s in self.subs])
        h = np.array([s.h_P for s in self.subs]).reshape(n, 3)
        m_t = self.payload_mass + float(m.sum())
        h_c = (m[:, None] * h).sum(axis=0) / m_t
        l_P = h - h_c
        # M_t = M_0 − Σ m_i ĥ_i (ĥ_i − ĥ_c): the inertia about the AVA COM of the payload
        # plus point masses m_i at h_i (DESIGN.md §2).
        M_t = self.payload_inertia.copy()
        for i in range(n):
            M_t = M_t - m[i] * _hat(h[i]) @ (_hat(h[i]) - _hat(h_c))
        M_t = 0.5 * (M_t + M_t.T)
        N = np.zeros((6, 3 * n))
        for i in range(n):
            N[0:3, 3 * i : 3 * i + 3] = np.eye(3)
            N[3:6, 3 * i : 3 * i + 3] = _hat(l_P[i])
        object.__setattr__(self, "m_t", m_t)
        object.__setattr__(self, "h_c", h_c)
        object.__setattr__(self, "l_P", l_P)
        object.__setattr__(self, "M_t", M_t)
        object.__setattr__(self, "M_t_inv", np.linalg.inv(M_t))
        object.__setattr__(self, "N", N)
        object.__setattr__(self, "N_pinv", np.linalg.pinv(N))

    @property
    def n(self) -> int:
        return len(self.subs)

    @property
    def h_P(self) -> np.ndarray:
        """[n, 3] joint centres in F2 (m), from the payload COM."""
        return np.array([s.h_P for s in self.subs])

    @property
    def thrust_max(self) -> np.ndarray:
        return np.array([s.thrust_max for s in self.subs])

    @property
    def thrust_min(self) -> np.ndarray:
        return np.array([s.thrust_min for s in self.subs])

    @property
    def planned_thrust_max(self) -> np.ndarray:
        """N: what the payload allocators plan against (``SubAircraft.planned_thrust_max``)."""
        return np.array([s.planned_thrust_max for s in self.subs])

    @property
    def planned_thrust_min(self) -> np.ndarray:
        return np.array([s.planned_thrust_min for s in self.subs])

    def with_added_mass(
        self, mass: float, offset_P: np.ndarray | None = None, inertia: np.ndarray | None = None
    ) -> Assembly:
        """A copy with a rigid mass added to the platform (kg; offset in F2 from the payload COM, m).

        The payload COM moves to the combined COM; ``h_i`` are re-expressed from it.
        """
        if not math.isfinite(mass) or mass < 0:
            raise AssemblyError(f"added mass {mass} kg must be a finite number >= 0")
        r = np.zeros(3) if offset_P is None else np.asarray(offset_P, dtype=float)
        I_e = np.zeros((3, 3)) if inertia is None else np.asarray(inertia, dtype=float)
        m0 = self.payload_mass + mass
        c = mass * r / m0  # new payload COM in old F2
        # parallel-axis: both parts about the new COM
        M0 = self.payload_inertia + self.payload_mass * _parallel(-c) + I_e + mass * _parallel(r - c)
        subs = tuple(replace(s, h_P=s.h_P - c) for s in self.subs)
        return replace(
            self, payload_mass=m0, payload_inertia=M0, subs=subs, name=f"{self.name}+{mass:g}kg",
            landing_gear=_shift_gear(self.landing_gear, c),
        )  # fmt: skip

    def scaled(
        self, mass_scale: float = 1.0, inertia_scale: float = 1.0, com_offset_P: np.ndarray | None = None
    ) -> Assembly:
        """A copy as a controller might believe it: payload mass/inertia scaled, COM misplaced (m)."""
        c = np.zeros(3) if com_offset_P is None else np.asarray(com_offset_P, dtype=float)
        subs = tuple(replace(s, h_P=s.h_P - c) for s in self.subs)
        return replace(
            self,
            payload_mass=self.payload_mass * mass_scale,
            payload_inertia=self.payload_inertia * inertia_scale,
            subs=subs,
            landing_gear=_shift_gear(self.landing_gear, c),
        )

    def params_dict(self) -> dict[str, Any]:
        """The plant's true parameters, in the log's ``params`` JSON layout."""
        return {
            "name": self.name,
            "payload_mass": self.payload_mass,
            "payload_inertia": self.payload_inertia.tolist(),
            "attach_points": self.h_P.tolist(),
            "sub_masses": [s.mass for s in self.subs],
            "sub_inertias": [s.inertia.tolist() for s in self.subs],
            "gravity": self.gravity,
            "thrust_min": self.thrust_min.tolist(),
            "thrust_max": self.thrust_max.tolist(),
            "planned_thrust_min": self.planned_thrust_min.tolist(),
            "planned_thrust_max": self.planned_thrust_max.tolist(),
            "cone_half_angle_deg": [math.degrees(s.cone_half_angle) for s in self.subs],
            "joint_stop_stiffness": [s.stop_stiffness for s in self.subs],
            "joint_stop_damping": [s.stop_damping for s in self.subs],
            "joint_offset": [s.joint_offset.tolist() for s in self.subs],
            "joint_damping": [s.joint_damping for s in self.subs],
            "node_ids": [s.node_id for s in self.subs],
            "sub_names": [s.name for s in self.subs],
        }


def _shift_gear(gear: LandingGear | None, c: np.ndarray) -> LandingGear | None:
    """The gear with its feet re-expressed from a payload COM moved by c (m, F2)."""
    return None if gear is None else replace(gear, feet_P=gear.feet_P - c)


def _parallel(r: np.ndarray) -> np.ndarray:
    """Inertia of a unit point mass at r about the origin: |r|² I − r rᵀ."""
    return float(r @ r) * np.eye(3) - np.outer(r, r)


def load_assembly(spec: str | Path | dict = "prototype") -> Assembly:
    """Load and validate an assembly: a built-in name, a YAML path, or a mapping."""
    data, source = resolve_config(spec, "assembly", ASSEMBLY_DIR, AssemblyError)
    return _build(data, source)


def _build(data: dict, source: str) -> Assembly:
    r = Reader(data, "", source)
    name = str(r.raw("name", Path(source).stem))
    r.raw("description", "")
    gravity = r.number("gravity", 9.81, positive=True, unit="m/s^2")

    pl = r.child("payload")
    payload_mass = pl.number("mass", positive=True, unit="kg")
    payload_inertia = pl.inertia("inertia")
    fmu_position = pl.array("fmu_position", (3,), [0.0, 0.0, 0.0], unit="m, the FMU in the payload frame")
    # read only when given, so that an unknown-key error's list of allowed keys reads as it did before the gear
    gear = _landing_gear(pl) if pl.has("landing_gear") and pl.raw("landing_gear") is not None else None
    pl.finish()

    defaults = r.raw("sub_aircraft_defaults", {})
    if not isinstance(defaults, dict):
        raise AssemblyError(f"{source}: field 'sub_aircraft_defaults' must be a mapping")
    subs_raw = r.raw("sub_aircraft")
    if not isinstance(subs_raw, list) or not subs_raw:
        raise AssemblyError(f"{source}: field 'sub_aircraft' must be a non-empty list of sub-aircraft")
    subs: list[SubAircraft] = []
    for i, sd in enumerate(subs_raw):
        if not isinstance(sd, dict):
            raise AssemblyError(f"{source}: field 'sub_aircraft[{i}]' must be a mapping, got {type(sd).__name__}")
        merged = deep_merge(defaults, sd)
        s = Reader(merged, f"sub_aircraft[{i}]", source)
        sub_name = str(s.raw("name", f"sub{i + 1}"))
        node_id = s.raw("node_id", i + 1)
        if isinstance(node_id, bool) or not isinstance(node_id, int) or not 1 <= node_id <= 127:
            raise s.err("node_id", node_id, "must be an integer node ID from 1 to 127")
        h = s.array("position", (3,), unit="m, joint centre in the payload frame")
        mass = s.number("mass", positive=True, unit="kg")
        inertia = s.inertia("inertia")
        tmin = s.number("thrust_min", nonneg=True, unit="N")
        tmax = s.number("thrust_max", positive=True, unit="N")
        if tmax <= tmin:
            raise s.err("thrust_max", tmax, f"must exceed thrust_min = {tmin} N")
        cone = s.number("cone_half_angle_deg", positive=True, unit="deg")
        if cone > 180:
            raise s.err("cone_half_angle_deg", cone, "must be at most 180 deg")
        heading = s.number("heading_deg", 0.0, unit="deg")
        if "torque_scale" in merged:
            raise s.err(
                "torque_scale",
                merged["torque_scale"],
                "is derived from the motors now (PX4's mix of arm_length and yaw_moment_coefficient); remove it",
            )
        arm = s.number("arm_length", positive=True, unit="m")
        km = s.number("yaw_moment_coefficient", positive=True, unit="m")
        if tmin >= tmax / 2:
            raise s.err("thrust_min", tmin, f"idle must be below half of thrust_max = {tmax} N")
        motors = QuadX(tmax / 4.0, tmin / 4.0, arm, km)
        tau_up = s.number("motor_time_constant_up", positive=True, unit="s")
        tau_down = s.number("motor_time_constant_down", positive=True, unit="s")
        curve = s.number("motor_thrust_curve", 0.0, nonneg=True)
        if curve > 1:
            raise s.err("motor_thrust_curve", curve, "must be in [0, 1]")
        reserve = s.number("torque_reserve", nonneg=True)
        if motors.lower + math.sqrt(2.0) * reserve >= 1.0:
            raise s.err("torque_reserve", reserve, "leaves no thrust range to plan in; give a value below 0.5")
        # unless the file says otherwise: the prototype's stop frequency, sqrt(k / J_xx) = 343 rad/s (see
        # assemblies/prototype.yaml), damped at ζ = 0.7 on the quadrotor's roll inertia
        k_default = float(inertia[0, 0]) * STOP_FREQUENCY**2
        k_stop = s.number("joint_stop_stiffness", k_default, positive=True, unit="N m/rad")
        c_default = 2.0 * 0.7 * math.sqrt(k_stop * float(inertia[0, 0]))
        c_stop = s.number("joint_stop_damping", c_default, nonneg=True, unit="N m s/rad")
        joint_offset = s.array("joint_offset", (3,), [0.0, 0.0, 0.0], unit="m, joint from COM, body")
        joint_damping = s.number("joint_damping", 0.0, nonneg=True, unit="N m s/rad")
        unique_id = s.raw("unique_id", None)
        if unique_id is not None and (
            isinstance(unique_id, bool) or not isinstance(unique_id, int) or not 0 <= unique_id <= 0xFFFFFFFF
        ):
            raise s.err(
                "unique_id",
                unique_id,
                "must be the node's 32-bit unique ID as its HEARTBEAT reports it: an integer 0..0xFFFFFFFF "
                "(HEARTBEAT bytes 0-3, little-endian; e.g. 0x53494C01), or leave it out",
            )
        s.finish()
        subs.append(
            SubAircraft(
                sub_name,
                node_id,
                h,
                mass,
                inertia,
                tmin,
                tmax,
                math.radians(cone),
                math.radians(heading),
                k_stop,
                c_stop,
                motors,
                tau_up,
                tau_down,
                curve,
                reserve,
                joint_offset,
                joint_damping,
                unique_id,
            )  # fmt: skip
        )
    ids = [s.node_id for s in subs]
    if len(set(ids)) != len(ids):
        raise AssemblyError(f"{source}: field 'sub_aircraft[*].node_id' = {ids}: node IDs must be unique")
    uids = [s.unique_id for s in subs if s.unique_id is not None]
    if len(set(uids)) != len(uids):
        raise AssemblyError(
            f"{source}: field 'sub_aircraft[*].unique_id' = {[f'0x{u:08X}' for u in uids]}: unique IDs must differ "
            "(one board per sub-aircraft; a unique_id in sub_aircraft_defaults gives every sub the same one)"
        )
    names = [s.name for s in subs]
    if len(set(names)) != len(names):
        raise AssemblyError(f"{source}: field 'sub_aircraft[*].name' = {names}: names must be unique")

    a = r.child("attitude_controller")
    rate_period = a.period("rate_period")
    att_period = a.period("attitude_period")
    ratio = att_period / rate_period
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise a.err("attitude_period", att_period, f"must be a whole multiple of rate_period = {rate_period} s")
    px4 = Px4Gains(
        rate_period=rate_period,
        attitude_period=att_period,
        attitude_p=a.array("attitude_p", (3,), unit="1/s"),
        yaw_weight=a.number("yaw_weight", nonneg=True),
        rate_limit=np.radians(a.array("rate_limit_deg_s", (3,), unit="deg/s")),
        rate_p=a.array("rate_p", (3,)),
        rate_i=a.array("rate_i", (3,)),
        rate_d=a.array("rate_d", (3,)),
        rate_ff=a.array("rate_ff", (3,), [0.0, 0.0, 0.0]),
        integrator_limit=a.array("integrator_limit", (3,)),
        dterm_cutoff_hz=a.number("dterm_cutoff_hz", positive=True, unit="Hz"),
        gyro_cutoff_hz=a.number("gyro_cutoff_hz", positive=True, unit="Hz"),
        thr_mdl_fac=a.number("thr_mdl_fac", 0.0, nonneg=True),
        airmode=_airmode(a),
    )
    if px4.thr_mdl_fac > 1:
        raise a.err("thr_mdl_fac", px4.thr_mdl_fac, "must be in [0, 1] (THR_MDL_FAC)")
    nyquist = 0.5 / px4.rate_period
    for key in ("dterm_cutoff_hz", "gyro_cutoff_hz"):
        if getattr(px4, key) >= nyquist:
            raise a.err(key, getattr(px4, key), f"must be below the rate loop's Nyquist frequency {nyquist:g} Hz")
    if px4.yaw_weight > 1:
        raise a.err("yaw_weight", px4.yaw_weight, "must be in [0, 1]")
    if np.any(px4.rate_limit <= 0):
        raise a.err("rate_limit_deg_s", np.degrees(px4.rate_limit).tolist(), "every entry must be > 0")
    a.finish()

    t = r.child("tlc")
    tlc = TlcGains(
        period=t.period("period"),
        omega_att_outer=t.number("omega_att_outer", positive=True, unit="rad/s"),
        zeta_att_outer=t.number("zeta_att_outer", positive=True),
        omega_att_inner=t.number("omega_att_inner", positive=True, unit="rad/s"),
        omega_pos=t.number("omega_pos", positive=True, unit="rad/s"),
        zeta_pos=t.number("zeta_pos", positive=True),
        omega_pos_integral=t.number("omega_pos_integral", nonneg=True, unit="rad/s"),
        attitude_integral_limit=t.number("attitude_integral_limit", positive=True, unit="rad s"),
        position_integral_limit=t.number("position_integral_limit", positive=True, unit="m s"),
        angular_rate_limit=t.number("angular_rate_limit", positive=True, unit="rad/s"),
    )
    t.finish()
    r.finish()

    asm = Assembly(name, gravity, payload_mass, payload_inertia, tuple(subs), px4, tlc, source, fmu_position, gear)
    rank = int(np.linalg.matrix_rank(asm.N, tol=1e-9 * max(1.0, float(np.abs(asm.N).max()))))
    if rank < 6:
        raise AssemblyError(
            f"{source}: field 'sub_aircraft[*].position' gives rank(N) = {rank} < 6 with n = {asm.n}: the assembly "
            "is not fully actuated; it needs at least 3 sub-aircraft whose joint centres are not collinear"
        )
    _require_hover_margin(asm, source)
    return asm


def _landing_gear(pl: Reader) -> LandingGear:
    """``payload.landing_gear``: feet (m, F2 from the payload COM), stiffness (N/m) and damping (N s/m) per foot,
    friction coefficient, slip speed (m/s). ``landing_gear: null`` removes an inherited gear."""
    g = pl.child("landing_gear")
    feet_raw = g.raw("feet")
    try:
        feet = np.array(feet_raw, dtype=float)
    except (ValueError, TypeError):
        raise g.err("feet", feet_raw, "must be a list of [x, y, z] foot points (m, payload frame)") from None
    if feet.ndim != 2 or feet.shape[1] != 3 or len(feet) < 3:
        raise g.err(
            "feet", feet_raw, "must be a list of at least 3 [x, y, z] foot points (m, payload frame, from the "
            "payload COM): fewer cannot hold the platform up",
        )  # fmt: skip
    if not np.all(np.isfinite(feet)):
        raise g.err("feet", feet_raw, "must be finite (NaN and inf are not allowed)")
    xy = feet[:, 0:2] - feet[:, 0:2].mean(axis=0)
    if np.linalg.matrix_rank(xy, tol=1e-6) < 2:
        raise g.err("feet", feet_raw, "the feet are collinear seen from above: the platform would tip over; "
                    "spread them around the COM")  # fmt: skip
    gear = LandingGear(
        feet_P=feet,
        stiffness=g.number("stiffness", positive=True, unit="N/m per foot"),
        damping=g.number("damping", nonneg=True, unit="N s/m per foot"),
        friction=g.number("friction", nonneg=True, unit="Coulomb coefficient"),
        slip_speed=g.number("slip_speed", positive=True, unit="m/s"),
    )
    g.finish()
    return gear


def _airmode(a: Reader) -> int:
    mode = a.raw("airmode", "disabled")
    if mode not in AIRMODES:
        raise a.err("airmode", mode, f"must be one of {', '.join(AIRMODES)} (MC_AIRMODE 0, 1, 2)")
    return AIRMODES[mode]


HOVER_THRUST_RATIO = 1.1  # the sub-aircraft's summed thrust limits must exceed the weight by 10 %
_HOVER_MARGINS: dict[bytes, float] = {}


def _require_hover_margin(asm: Assembly, source: str) -> None:
    """Refuse an assembly that cannot hover with margin: its summed thrust limits below 1.1 × its weight, or the
    hover wrench out of reach of thrusts inside every limit and cone (a negative control margin at hover)."""
    weight = asm.m_t * asm.gravity
    total = float(asm.planned_thrust_max.sum())
    if total < HOVER_THRUST_RATIO * weight:
        raise AssemblyError(
            f"{source}: the planned thrust limits (thrust_max less the torque reserve) sum to {total:.1f} N, below "
            f"{HOVER_THRUST_RATIO:g} x the weight {weight:.1f} N (m_t = {asm.m_t:.2f} kg): the assembly cannot hover "
            "with margin; give stronger sub-aircraft or a lighter payload"
        )
    key = np.concatenate(
        [
            asm.N.ravel(),
            asm.planned_thrust_min,
            asm.planned_thrust_max,
            [s.cone_half_angle for s in asm.subs],
            [asm.m_t, asm.gravity],
        ]
    ).tobytes()
    if key not in _HOVER_MARGINS:  # 12 linear programs (about 25 ms): once per distinct geometry and limits
        _HOVER_MARGINS[key] = float(np.min(control_margin(asm)))
    margin = _HOVER_MARGINS[key]
    if margin < 0.0:
        where = "unreachable" if not math.isfinite(margin) else f"{margin:.3f}"
        raise AssemblyError(
            f"{source}: the hover wrench is out of reach of thrusts inside every limit and joint cone (control "
            f"margin at hover {where}; ava_drake.limits.control_margin): the assembly cannot hover; move the joints "
            "so that the COM lies inside them, or widen the cones"
        )
