"""Reference trajectories for the payload: setpoints and independent 6-D motions.

Position and attitude vary independently (Figures 9-10): each position axis and each
roll/pitch/yaw angle is ``centre + s(t) · A sin(ω t + φ)``, where ``s`` is a quintic
ramp from 0 to 1 over ``ramp_time`` so that the motion starts from rest. A circle is
two axes 90° apart; a figure-eight is one axis at ω and another at 2ω. All derivatives
are analytic, so the TLC's feedforward (eqs. 17, 21, 25) is exact.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .errors import AvaInputError
from .rotations import rotmat_to_quat, rpy_rates_to_body_rates, rpy_to_quat_batch, rpy_to_rotmat
from .state import REFERENCE_SIZE

# The flat outputs of a reference at one time: p, v, a (m, m/s, m/s², world) and rpy, its first and second time
# derivatives (rad, rad/s, rad/s²) of R_WD. Every reference here is built from them.
Flat = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def reference_from_flat(flat: Flat) -> np.ndarray:
    """The 19-vector ``reference`` (``ava_drake.state``) of flat outputs."""
    p, v, a, rpy, drpy, ddrpy = flat
    w, alpha = rpy_rates_to_body_rates(rpy, drpy, ddrpy)
    out = np.empty(REFERENCE_SIZE)
    out[0:3], out[3:6], out[6:9] = p, v, a
    out[9:13] = rotmat_to_quat(rpy_to_rotmat(rpy))
    out[13:16], out[16:19] = w, alpha
    return out


def _ramp(t: float, T: float) -> tuple[float, float, float]:
    if T <= 0.0 or t >= T:
        return 1.0, 0.0, 0.0
    if t <= 0.0:
        return 0.0, 0.0, 0.0
    u = t / T
    s = u**3 * (10 - 15 * u + 6 * u * u)
    ds = 30 * u * u * (1 - u) ** 2 / T
    dds = 60 * u * (1 - 3 * u + 2 * u * u) / (T * T)
    return s, ds, dds


@dataclass(frozen=True)
class SinusoidAxes:
    """Three independent sinusoids about a centre (units of the quantity: m or rad)."""

    center: np.ndarray = field(default_factory=lambda: np.zeros(3))
    amplitude: np.ndarray = field(default_factory=lambda: np.zeros(3))
    omega: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rad/s
    phase: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rad

    def eval(self, t: float, ramp: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s, ds, dds = ramp
        arg = self.omega * t + self.phase
        g = self.amplitude * np.sin(arg)
        dg = self.amplitude * self.omega * np.cos(arg)
        ddg = -self.amplitude * self.omega**2 * np.sin(arg)
        f = self.center + s * g
        df = ds * g + s * dg
        ddf = dds * g + 2 * ds * dg + s * ddg
        return f, df, ddf


@dataclass(frozen=True)
class Trajectory:
    """A payload reference: position (m, world ENU) and roll-pitch-yaw (rad) of R_WD."""

    position_axes: SinusoidAxes
    rpy: SinusoidAxes
    ramp_time: float = 0.0  # s

    @property
    def constant(self) -> bool:
        """True when no axis moves (a setpoint): the reference never changes."""
        return not (np.any(self.position_axes.amplitude) or np.any(self.rpy.amplitude))

    def flat(self, t: float) -> Flat:
        """p, v, a (world) and rpy with its two derivatives at time t (s)."""
        ramp = _ramp(t, self.ramp_time)
        return (*self.position_axes.eval(t, ramp), *self.rpy.eval(t, ramp))

    def eval(self, t: float) -> np.ndarray:
        """The 19-vector ``reference`` (layout in ``ava_drake.state``) at time t (s)."""
        ramp = _ramp(t, self.ramp_time)
        p, v, a = self.position_axes.eval(t, ramp)
        rpy, drpy, ddrpy = self.rpy.eval(t, ramp)
        R = rpy_to_rotmat(rpy)
        w, alpha = rpy_rates_to_body_rates(rpy, drpy, ddrpy)
        out = np.empty(REFERENCE_SIZE)
        out[0:3], out[3:6], out[6:9] = p, v, a
        out[9:13] = rotmat_to_quat(R)
        out[13:16], out[16:19] = w, alpha
        return out

    def eval_many(self, ts: np.ndarray) -> np.ndarray:
        """[K, 19] references at the times ``ts`` (s), vectorised (the MPC's horizon preview)."""
        ts = np.asarray(ts, dtype=float)
        ramps = np.array([_ramp(t, self.ramp_time) for t in ts]).T  # [3, K]
        out = np.empty((len(ts), REFERENCE_SIZE))
        for ax, s in enumerate((self.position_axes, self.rpy)):
            arg = s.omega[:, None] * ts[None, :] + s.phase[:, None]
            g = s.amplitude[:, None] * np.sin(arg)
            dg = (s.amplitude * s.omega)[:, None] * np.cos(arg)
            ddg = -(s.amplitude * s.omega**2)[:, None] * np.sin(arg)
            f = s.center[:, None] + ramps[0] * g
            df = ramps[1] * g + ramps[0] * dg
            ddf = ramps[2] * g + 2 * ramps[1] * dg + ramps[0] * ddg
            if ax == 0:
                out[:, 0:3], out[:, 3:6], out[:, 6:9] = f.T, df.T, ddf.T
            else:
                out[:, 9:13] = rpy_to_quat_batch(f.T)
                w, alpha = rpy_rates_to_body_rates(f, df, ddf)
                out[:, 13:16], out[:, 16:19] = np.asarray(w).T, np.asarray(alpha).T
        return out

    def position(self, t: float) -> np.ndarray:
        """p_d at time t (m), without the attitude work."""
        return self.position_axes.eval(t, _ramp(t, self.ramp_time))[0]

    def rotation(self, t: float) -> np.ndarray:
        """R_WD at time t."""
        rpy, _, _ = self.rpy.eval(t, _ramp(t, self.ramp_time))
        return rpy_to_rotmat(rpy)


def setpoint(position: np.ndarray, rpy: np.ndarray | None = None) -> Trajectory:
    """A constant pose (m, rad)."""
    return Trajectory(
        SinusoidAxes(center=np.asarray(position, float)),
        SinusoidAxes(center=np.zeros(3) if rpy is None else np.asarray(rpy, float)),
    )


# ------------------------------------------------------------------------------------------ flight plan

MAX_LANDING_SPEED = 0.5  # m/s, the fastest descent a FlightPlan lands at (below PX4's MPC_LAND_SPEED, 0.7 m/s)


def _hermite5(T: float, start: tuple[np.ndarray, ...], end: tuple[np.ndarray, ...]) -> Callable[[float], tuple]:
    """The quintic on [0, T] matching value, first and second derivative at both ends (arrays per component)."""
    x0, v0, a0 = (np.asarray(z, float) for z in start)
    x1, v1, a1 = (np.asarray(z, float) for z in end)
    V0, V1, A0, A1, D = v0 * T, v1 * T, a0 * T * T, a1 * T * T, x1 - x0
    c = (
        x0,
        V0,
        A0 / 2,
        10 * D - 6 * V0 - 4 * V1 - (3 * A0 - A1) / 2,
        -15 * D + 8 * V0 + 7 * V1 + (3 * A0 - 2 * A1) / 2,
        6 * D - 3 * V0 - 3 * V1 - (A0 - A1) / 2,
    )

    def f(tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        u = min(max(tau / T, 0.0), 1.0)
        x = c[0] + u * (c[1] + u * (c[2] + u * (c[3] + u * (c[4] + u * c[5]))))
        dx = c[1] + u * (2 * c[2] + u * (3 * c[3] + u * (4 * c[4] + u * 5 * c[5])))
        ddx = 2 * c[2] + u * (6 * c[3] + u * (12 * c[4] + u * 20 * c[5]))
        return x, dx / T, ddx / (T * T)

    return f


def _smooth_descent(z0: float, z1: float, speed: float, blend: float) -> tuple[float, Callable[[float], tuple]]:
    """(duration, f(tau) -> (z, dz, ddz)): from rest at z0 down to rest at z1 (m), at most ``speed`` (m/s).

    The vertical speed rises along the quintic smoothstep S over ``blend`` s, holds, and falls along it again:
    v(τ) = −speed (S(τ/Tb) − S((τ − T + Tb)/Tb)), T = (z0 − z1)/speed + Tb; C2 in position (C3 in fact), with
    zero acceleration and jerk at both ends (a smooth start and a gentle end). A drop shorter than
    ``speed · blend`` shortens the blends so that the peak speed is still ``speed``."""
    D = z0 - z1
    if D <= 0.0:
        return 0.0, lambda tau: (z0, 0.0, 0.0)
    Tb = min(blend, D / speed)
    T = D / speed + Tb

    def S(u: float) -> tuple[float, float, float]:  # integral of the smoothstep, the smoothstep, its slope
        if u <= 0.0:
            return 0.0, 0.0, 0.0
        if u >= 1.0:
            return u - 0.5, 1.0, 0.0
        return u**4 * (2.5 - 3 * u + u * u), u**3 * (10 - 15 * u + 6 * u * u), 30 * u * u * (1 - u) ** 2

    def f(tau: float) -> tuple[float, float, float]:
        i1, s1, d1 = S(tau / Tb)
        i2, s2, d2 = S((tau - T + Tb) / Tb)
        return z0 - speed * Tb * (i1 - i2), -speed * (s1 - s2), -speed * (d1 - d2) / Tb

    return T, f


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass
class _Segment:
    name: str
    t0: float  # s, start (the segment's local time is t - t0)
    flat: Callable[[float], Flat]  # of the local time


class FlightPlan:
    """A whole flight around an inner reference: ground, climb, track, return, descend, landed.

    Phases (``phases``: name -> (t_start, t_end), s; ``landed`` ends at inf):

    - ``ground``: hold the rest pose (``rest_position``, level, ``rest_yaw``) for ``wait_time`` s (pre-arm and
      arming);
    - ``climb``: a quintic from the rest pose to the inner reference's state at its time 0 (position, velocity,
      acceleration and rpy with its rates), ``climb_time`` s;
    - ``track``: the inner reference, time-shifted (inner time = t − start of track), ``track_time`` s;
    - ``return``: a quintic from the inner reference's state at ``track_time`` to rest at the hover point
      (``landing_xy``, ``hover_height``), level at the rest yaw (the nearest equivalent angle), ``return_time`` s;
    - ``descend``: straight down to the rest height at ``landing_speed`` (<= 0.5 m/s), smooth start and end over
      ``descent_blend_time`` s each (``_smooth_descent``);
    - ``landed``: hold the rest pose at the landing spot.

    Every boundary matches position, velocity, acceleration, attitude, angular velocity and angular acceleration,
    so the reference is C2 in position and attitude (the TLC's and the MPC's feedforward stays finite). The rest
    height is the AVA COM's world z while it rests on its gear (the scenario states it). ``inner`` is any
    reference with a ``flat(t)`` method (a :class:`Trajectory`).

    Interface of every reference: ``eval(t)`` (19), ``eval_many(ts)`` [K, 19], ``position(t)``, ``rotation(t)``,
    ``flat(t)``, ``constant``.
    """

    constant = False

    def __init__(
        self,
        inner: Trajectory,
        rest_position: np.ndarray,
        rest_yaw: float = 0.0,
        *,
        wait_time: float = 2.0,
        climb_time: float = 4.0,
        track_time: float = 16.0,
        return_time: float = 5.0,
        hover_height: float = 1.0,
        landing_speed: float = MAX_LANDING_SPEED,
        descent_blend_time: float = 1.0,
        landing_xy: np.ndarray | None = None,
    ):
        rest = np.asarray(rest_position, dtype=float)
        for name, v in (("wait_time", wait_time), ("track_time", track_time), ("descent_blend_time",
                        descent_blend_time)):  # fmt: skip
            if not (math.isfinite(v) and v >= 0):
                raise AvaInputError(f"FlightPlan: {name} = {v!r} s must be a finite number >= 0")
        for name, v in (("climb_time", climb_time), ("return_time", return_time)):
            if not (math.isfinite(v) and v > 0):
                raise AvaInputError(f"FlightPlan: {name} = {v!r} s must be > 0 (a smooth move takes time)")
        if rest.shape != (3,) or not np.all(np.isfinite(rest)):
            raise AvaInputError(f"FlightPlan: rest_position = {rest_position!r} must be 3 finite numbers (m)")
        if not math.isfinite(hover_height) or hover_height <= rest[2]:
            raise AvaInputError(
                f"FlightPlan: hover_height = {hover_height!r} m must be above the rest height {rest[2]:g} m "
                "(the plan descends from it to land)"
            )
        _check_speed(landing_speed, "landing_speed")
        self.inner = inner
        self.rest_position = rest
        self.rest_yaw = float(rest_yaw)
        self.landing_speed = float(landing_speed)
        self.descent_blend_time = float(descent_blend_time)
        xy = rest[0:2] if landing_xy is None else np.asarray(landing_xy, dtype=float)
        zero = np.zeros(3)
        rest_rpy = np.array([0.0, 0.0, self.rest_yaw])
        t1 = float(wait_time)
        t2 = t1 + climb_time
        t3 = t2 + track_time
        t4 = t3 + return_time
        start = inner.flat(0.0)
        climb_p = _hermite5(climb_time, (rest, zero, zero), start[0:3])
        climb_r = _hermite5(climb_time, (rest_rpy, zero, zero), start[3:6])
        end = inner.flat(track_time)
        hover = np.array([xy[0], xy[1], hover_height])
        yaw_land = end[3][2] + _wrap(self.rest_yaw - end[3][2])
        land_rpy = np.array([0.0, 0.0, yaw_land])
        ret_p = _hermite5(return_time, end[0:3], (hover, zero, zero))
        ret_r = _hermite5(return_time, end[3:6], (land_rpy, zero, zero))
        self._segments: list[_Segment] = [
            _Segment("ground", 0.0, _hold(rest, rest_rpy)),
            _Segment("climb", t1, lambda tau: (*climb_p(tau), *climb_r(tau))),
            _Segment("track", t2, inner.flat),
            _Segment("return", t3, lambda tau: (*ret_p(tau), *ret_r(tau))),
        ]
        self.phases: dict[str, tuple[float, float]] = {
            "ground": (0.0, t1), "climb": (t1, t2), "track": (t2, t3), "return": (t3, t4),
        }  # fmt: skip
        self._append_descent(t4, hover, yaw_land, self.landing_speed)

    def _append_descent(self, t0: float, p0: np.ndarray, yaw: float, speed: float) -> None:
        T, fz = _smooth_descent(float(p0[2]), float(self.rest_position[2]), speed, self.descent_blend_time)
        rpy = np.array([0.0, 0.0, yaw])
        zero = np.zeros(3)
        x, y = float(p0[0]), float(p0[1])

        def descend(tau: float) -> Flat:
            z, dz, ddz = fz(tau)
            return np.array([x, y, z]), np.array([0.0, 0.0, dz]), np.array([0.0, 0.0, ddz]), rpy, zero, zero

        landed = np.array([x, y, self.rest_position[2] if T > 0.0 else float(p0[2])])  # at or below rest: stay
        self._segments += [_Segment("descend", t0, descend), _Segment("landed", t0 + T, _hold(landed, rpy))]
        self.phases["descend"] = (t0, t0 + T)
        self.phases["landed"] = (t0 + T, math.inf)
        self._starts = [s.t0 for s in self._segments]

    def land_from(self, t0: float, p0: np.ndarray, yaw0: float, speed: float = MAX_LANDING_SPEED) -> None:
        """Replace the plan from ``t0`` (s) on by a level descent at ``p0``'s xy and heading ``yaw0`` (rad) from
        ``p0``'s height to the rest height at ``speed`` (m/s, <= 0.5), then ``landed`` there.

        Mutates the plan (a supervisor calls it at run time, e.g. on a geofence breach): every system reading
        this object (the reference source, the MPC's preview) follows the new plan from then on. Outputs before
        ``t0`` are unchanged; the phase running at ``t0`` ends there, later phases are dropped, and ``descend``
        and ``landed`` are (re)defined. The new reference starts at rest at ``p0``: it is continuous at ``t0``
        only if the plan was at rest at ``p0``, level, heading ``yaw0`` (otherwise it steps to that pose, as a
        land command does)."""
        p0 = np.asarray(p0, dtype=float)
        if not (math.isfinite(t0) and t0 >= 0):
            raise AvaInputError(f"FlightPlan.land_from: t0 = {t0!r} s must be a finite time >= 0")
        if p0.shape != (3,) or not np.all(np.isfinite(p0)) or not math.isfinite(yaw0):
            raise AvaInputError(f"FlightPlan.land_from: p0 = {p0.tolist()} m and yaw0 = {yaw0!r} rad must be finite")
        _check_speed(speed, "speed")
        k = bisect.bisect_right(self._starts, t0)  # segments starting at or before t0 stay
        if k > 0 and self._segments[k - 1].t0 == t0:
            k -= 1  # a segment starting exactly at t0 would never run
        kept = self._segments[:k]
        names = {s.name for s in kept}
        self.phases = {n: (a, min(b, t0)) for n, (a, b) in self.phases.items() if n in names and a < t0}
        self._segments = kept
        self._append_descent(float(t0), p0, float(yaw0), float(speed))

    def _segment(self, t: float) -> _Segment:
        return self._segments[max(0, bisect.bisect_right(self._starts, t) - 1)]

    def flat(self, t: float) -> Flat:
        seg = self._segment(t)
        return tuple(np.asarray(z, dtype=float) for z in seg.flat(t - seg.t0))  # type: ignore[return-value]

    def eval(self, t: float) -> np.ndarray:
        """The 19-vector ``reference`` at time t (s)."""
        return reference_from_flat(self.flat(t))

    def eval_many(self, ts: np.ndarray) -> np.ndarray:
        """[K, 19] references at the times ``ts`` (s)."""
        return np.array([self.eval(float(t)) for t in np.asarray(ts, dtype=float)]).reshape(-1, REFERENCE_SIZE)

    def position(self, t: float) -> np.ndarray:
        """p_d at time t (m)."""
        return self.flat(t)[0]

    def rotation(self, t: float) -> np.ndarray:
        """R_WD at time t."""
        return rpy_to_rotmat(self.flat(t)[3])

    def phase_at(self, t: float) -> str:
        """The name of the phase running at time t (s)."""
        return self._segment(t).name


def _hold(p: np.ndarray, rpy: np.ndarray) -> Callable[[float], Flat]:
    zero = np.zeros(3)
    return lambda tau: (p, zero, zero, rpy, zero, zero)


def _check_speed(speed: float, name: str) -> None:
    if not (math.isfinite(speed) and 0 < speed <= MAX_LANDING_SPEED):
        raise AvaInputError(
            f"FlightPlan: {name} = {speed!r} m/s must be in (0, {MAX_LANDING_SPEED:g}] m/s: a landing descends no "
            "faster (PX4's MPC_LAND_SPEED is 0.7 m/s; the scenario's max_landing_speed is the crash limit)"
        )
