"""The pilot's sticks over the FMU link as a reference: :class:`PilotReferenceSource`.

**Sticks.** Four normalised axes in [-1, 1]: *forward* (pitch stick forward +), *right* (roll stick right +),
*up* (throttle: centre 0 holds the height, full up +1), *yaw right* (yaw stick right +, clockwise seen from
above). From

- ``MANUAL_CONTROL`` (#69), as PX4 streams it: ``x`` = forward·1000, ``y`` = right·1000, ``r`` = yaw right·1000
  (PX4 sends its yaw stick, positive clockwise; the MAVLink text calls +1000 counter-clockwise — PX4 is the
  FMU here), ``z`` = throttle in [0, 1000] with 500 the centre (``manual_z="unipolar"``, PX4's and QGC's
  convention) or in [-1000, 1000] (``"bipolar"``). An axis at INT16_MAX (invalid) or outside its range refuses
  the message. It carries no timestamp: arrival order is its order.
- ``RC_CHANNELS`` (#65): channel numbers ``rc_map = (roll, pitch, throttle, yaw)`` (default 1, 2, 3, 4: AETR,
  PX4's RC_MAP_* defaults), each ``(raw - trim) / (max - trim)`` above trim and ``(raw - trim) / (trim - min)``
  below (``rc_range = (min, trim, max)``, default 1000, 1500, 2000 µs), clamped to [-1, 1], negated for the
  channels in ``rc_reverse``. A channel above ``chancount``, at 0 or UINT16_MAX (unused), or outside
  [800, 2200] µs refuses the message (``chancount = 0`` is PX4's "no RC"). Ordered by ``time_boot_ms``:
  duplicates and older messages are dropped.

**Deadband.** ``|s| < deadband`` (default 0.05) gives 0; beyond it the axis is rescaled to stay continuous:
``sign(s) (|s| - deadband) / (1 - deadband)``.

**Mapping** (PX4's Position mode, in the setpoint's heading): with ψ the setpoint's yaw (ENU, from east),
forward = (cos ψ, sin ψ, 0) and right = (sin ψ, -cos ψ, 0);
``v_d = max_speed_xy (forward·f + right·r) + max_speed_z up·e3`` (m/s), ``ψ̇_d = -max_yaw_rate · yaw_right``
(rad/s). The update at ``t_k`` sets the command from the newest sticks; between updates the setpoint moves
with it: ``p_d(t) = p_k + v_k (t - t_k)``, ``ψ_d(t) = ψ_k + ψ̇_k (t - t_k)`` (wrapped to (-π, π]), so the
reference is continuous, and ``p_{k+1} = p_d(t_{k+1})``. ``p_d`` stays within ``hold_position ± leash`` (m per
axis, default 5, 5, 2); an axis at its limit has v_d = 0 from the next update on.

**Staleness.** Until the first valid pilot message, and once the newest is older than ``stale_after`` (s,
default 0.5 = PX4's COM_RC_LOSS_T), the sticks count as centred: the setpoint holds where it is (v_d = 0,
ψ̇_d = 0) and ``pilot_status[1]`` is 0. Input resuming moves it on from there. Acting on the loss (land,
return) is the supervisor's job.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ava_drake.errors import AvaInputError
from ava_drake.state import REF_A, REF_ALPHA, REF_P, REF_Q, REF_V, REF_W, REFERENCE_SIZE

from ..link import RejectCounter
from .connection import MavlinkLink
from .errors import BadPilotInputError
from .source import StreamClock

__all__ = ["Sticks", "manual_control_sticks", "rc_channels_sticks", "apply_deadband", "PilotReferenceSource"]

INT16_MAX = 32767
UINT16_MAX = 65535
RC_VALID_US = (800, 2200)


@dataclass(frozen=True)
class Sticks:
    """Normalised stick positions in [-1, 1] (see the module docstring for the signs)."""

    forward: float
    right: float
    up: float
    yaw_right: float


def _axis(name: str, value: int, lo: int, hi: int) -> int:
    if value == INT16_MAX:
        raise BadPilotInputError(f"MANUAL_CONTROL {name} = INT16_MAX: the axis is marked invalid")
    if not lo <= value <= hi:
        raise BadPilotInputError(f"MANUAL_CONTROL {name} = {value}: outside [{lo}, {hi}]")
    return value


def manual_control_sticks(msg: Any, manual_z: str = "unipolar") -> Sticks:
    """:class:`Sticks` of a ``MANUAL_CONTROL`` message (raises :class:`BadPilotInputError`)."""
    x = _axis("x", msg.x, -1000, 1000)
    y = _axis("y", msg.y, -1000, 1000)
    r = _axis("r", msg.r, -1000, 1000)
    if manual_z == "unipolar":
        up = (_axis("z", msg.z, 0, 1000) - 500) / 500.0
    else:
        up = _axis("z", msg.z, -1000, 1000) / 1000.0
    return Sticks(x / 1000.0, y / 1000.0, up, r / 1000.0)


def _rc(msg: Any, channel: int, rng: tuple[float, float, float], reverse: bool) -> float:
    if channel > msg.chancount:
        raise BadPilotInputError(f"RC_CHANNELS channel {channel}: only {msg.chancount} channels received")
    raw = getattr(msg, f"chan{channel}_raw")
    if raw in (0, UINT16_MAX) or not RC_VALID_US[0] <= raw <= RC_VALID_US[1]:
        raise BadPilotInputError(f"RC_CHANNELS chan{channel}_raw = {raw}: unused or outside {list(RC_VALID_US)} µs")
    lo, trim, hi = rng
    s = (raw - trim) / (hi - trim) if raw >= trim else (raw - trim) / (trim - lo)
    s = min(max(s, -1.0), 1.0)
    return -s if reverse else s


def rc_channels_sticks(
    msg: Any,
    rc_map: Sequence[int] = (1, 2, 3, 4),
    rc_range: Sequence[float] = (1000.0, 1500.0, 2000.0),
    rc_reverse: Sequence[int] = (),
) -> Sticks:
    """:class:`Sticks` of an ``RC_CHANNELS`` message; ``rc_map`` = channels of (roll, pitch, throttle, yaw)."""
    roll, pitch, throttle, yaw = rc_map
    rng = (float(rc_range[0]), float(rc_range[1]), float(rc_range[2]))
    rev = set(rc_reverse)
    return Sticks(
        forward=_rc(msg, pitch, rng, pitch in rev),
        right=_rc(msg, roll, rng, roll in rev),
        up=_rc(msg, throttle, rng, throttle in rev),
        yaw_right=_rc(msg, yaw, rng, yaw in rev),
    )


def apply_deadband(s: float, deadband: float) -> float:
    """0 inside ``|s| < deadband``; outside, rescaled linearly so ±1 stays ±1."""
    a = abs(s)
    if a < deadband:
        return 0.0
    return math.copysign(min((a - deadband) / (1.0 - deadband), 1.0), s)


def _wrap(a: float) -> float:
    """An angle wrapped to (-π, π]."""
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


# discrete state: p_d (3), yaw (1), v_d (3), yaw_rate (1), t_prev (1), t_input (1), sticks (4)
_P, _YAW, _V, _YR, _TPREV, _TIN, _S = slice(0, 3), 3, slice(4, 7), 7, 8, 9, slice(10, 14)
_N = 14


class PilotReferenceSource(LeafSystem):
    """The pilot's sticks (``MANUAL_CONTROL`` or ``RC_CHANNELS`` from the FMU link) moving a position and
    yaw setpoint around a hold point: a reference with the port of ``ReferenceSource``.

    .. pydrake_system::

        name: PilotReferenceSource
        output_ports:
        - reference
        - pilot_status

    Mapping, deadband, limits and staleness: the module docstring. Every ``period`` (s) the update reads the
    link (never blocking), takes the newest valid sticks, and moves the setpoint.

    Constructor: ``link`` (a :class:`~.connection.MavlinkLink`), ``hold_position`` (m, ENU; where the setpoint
    starts and the centre of the leash), ``hold_yaw`` (rad, ENU from east), ``message`` (``"manual_control"``
    or ``"rc_channels"``), ``period`` (s, 1/50), ``max_speed_xy`` (m/s, 1.0), ``max_speed_z`` (m/s, 0.5),
    ``max_yaw_rate`` (rad/s, 45°/s), ``deadband`` (0.05), ``stale_after`` (s, 0.5), ``leash`` (m per axis,
    (5, 5, 2)), ``manual_z``, ``rc_map``, ``rc_range``, ``rc_reverse``.

    Input ports: none.

    Output ports:
      - ``reference`` (19): p_d (m), v_d (m/s), a_d = 0 (m/s²), world ENU; q_WD = yaw ψ_d about +z
        (w, x, y, z); w_WD_D = (0, 0, ψ̇_d) (rad/s); alpha_WD_D = 0 (``ava_drake.state`` REF_*). p_d and ψ_d
        move on with the held command between updates (depends on time).
      - ``pilot_status`` (2): [0] age of the newest valid pilot message (s, local clock; +inf before the
        first), [1] fresh (1.0 while the age is ≤ ``stale_after``). Depends on time.

    Statistics: :meth:`stats` (accepted, duplicate, stale, rejected by reason, ignored by type).
    """

    def __init__(
        self,
        link: MavlinkLink,
        hold_position: Sequence[float],
        hold_yaw: float = 0.0,
        *,
        message: str = "manual_control",
        period: float = 1.0 / 50.0,
        max_speed_xy: float = 1.0,
        max_speed_z: float = 0.5,
        max_yaw_rate: float = math.radians(45.0),
        deadband: float = 0.05,
        stale_after: float = 0.5,
        leash: Sequence[float] = (5.0, 5.0, 2.0),
        manual_z: str = "unipolar",
        rc_map: Sequence[int] = (1, 2, 3, 4),
        rc_range: Sequence[float] = (1000.0, 1500.0, 2000.0),
        rc_reverse: Sequence[int] = (),
        restart_gap: float = 1.0,
    ):
        super().__init__()
        names = {"manual_control": "MANUAL_CONTROL", "rc_channels": "RC_CHANNELS"}
        if message not in names:
            raise AvaInputError(f"message = {message!r}: must be 'manual_control' or 'rc_channels'")
        if manual_z not in ("unipolar", "bipolar"):
            raise AvaInputError(f"manual_z = {manual_z!r}: must be 'unipolar' (0..1000) or 'bipolar' (-1000..1000)")
        for name, v in (("period", period), ("stale_after", stale_after)):
            if not (v > 0 and math.isfinite(v)):
                raise AvaInputError(f"{name} = {v!r}: must be a finite number of seconds > 0")
        for name, v in (("max_speed_xy", max_speed_xy), ("max_speed_z", max_speed_z), ("max_yaw_rate", max_yaw_rate)):
            if not (v >= 0 and math.isfinite(v)):
                raise AvaInputError(f"{name} = {v!r}: must be finite and >= 0")
        if not 0 <= deadband < 1:
            raise AvaInputError(f"deadband = {deadband!r}: must be in [0, 1)")
        hold = np.asarray(hold_position, dtype=float)
        self._leash = np.asarray(leash, dtype=float)
        if hold.shape != (3,) or not np.all(np.isfinite(hold)):
            raise AvaInputError(f"hold_position = {hold_position!r}: need 3 finite numbers (m, ENU)")
        if self._leash.shape != (3,) or not np.all(self._leash >= 0):
            raise AvaInputError(f"leash = {leash!r}: need 3 numbers >= 0 (m)")
        lo, trim, hi = (float(v) for v in rc_range)
        if not lo < trim < hi:
            raise AvaInputError(f"rc_range = {rc_range!r}: need min < trim < max (µs)")
        if len(rc_map) != 4 or not all(1 <= int(c) <= 18 for c in rc_map):
            raise AvaInputError(f"rc_map = {rc_map!r}: need 4 channel numbers in 1..18 (roll, pitch, throttle, yaw)")
        self.link = link
        self.message = names[message]
        self.hold_position = hold
        self.hold_yaw = _wrap(float(hold_yaw))
        self.period = float(period)
        self.max_speed_xy = float(max_speed_xy)
        self.max_speed_z = float(max_speed_z)
        self.max_yaw_rate = float(max_yaw_rate)
        self.deadband = float(deadband)
        self.stale_after = float(stale_after)
        self.manual_z = manual_z
        self.rc_map = tuple(int(c) for c in rc_map)
        self.rc_range = (lo, trim, hi)
        self.rc_reverse = tuple(int(c) for c in rc_reverse)
        self.clock = StreamClock(restart_gap)
        self.accepted = 0
        self.duplicate = 0
        self.stale = 0
        self.clock_resets = 0
        self.rejected = RejectCounter()
        self.ignored: dict[str, int] = {}
        self._inbox = link.subscribe(names.values())
        x0 = np.zeros(_N)
        x0[_P] = hold
        x0[_YAW] = self.hold_yaw
        x0[_TPREV] = math.nan
        x0[_TIN] = -math.inf
        self._xd = self.DeclareDiscreteState(BasicVector(x0))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "reference", REFERENCE_SIZE, self._calc_ref, prerequisites_of_calc={self.xd_ticket(), self.time_ticket()}
        )
        self.DeclareVectorOutputPort(
            "pilot_status", 2, self._calc_status, prerequisites_of_calc={self.xd_ticket(), self.time_ticket()}
        )

    # ------------------------------------------------------------------ input

    def sticks_of(self, msg: Any) -> Sticks:
        """The raw sticks of one pilot message (raises :class:`BadPilotInputError`)."""
        if msg.get_type() == "MANUAL_CONTROL":
            return manual_control_sticks(msg, self.manual_z)
        return rc_channels_sticks(msg, self.rc_map, self.rc_range, self.rc_reverse)

    def _take(self, msg: Any) -> Sticks | None:
        name = msg.get_type()
        if name != self.message:
            self.ignored[name] = self.ignored.get(name, 0) + 1
            return None
        try:
            s = self.sticks_of(msg)
        except BadPilotInputError as e:
            self.rejected.record(e)
            return None
        except Exception as e:  # noqa: BLE001 - a malformed message object: counted, never raised
            self.rejected.record(e)
            return None
        if name == "RC_CHANNELS":
            t = msg.time_boot_ms * 1e-3
            verdict = self.clock.classify(t)
            if verdict == "duplicate":
                self.duplicate += 1
                return None
            if verdict == "stale":
                self.stale += 1
                return None
            if verdict == "restart":
                self.clock_resets += 1
            self.clock.accept(t)
        self.accepted += 1
        return s

    def velocity_command(self, s: Sticks, yaw: float) -> tuple[np.ndarray, float]:
        """``(v_d (m/s, ENU), ψ̇_d (rad/s))`` for sticks ``s`` (deadband applied here) at setpoint yaw ``yaw``."""
        db = self.deadband
        f, r = apply_deadband(s.forward, db), apply_deadband(s.right, db)
        u, y = apply_deadband(s.up, db), apply_deadband(s.yaw_right, db)
        c, sn = math.cos(yaw), math.sin(yaw)
        v = np.array([self.max_speed_xy * (f * c + r * sn), self.max_speed_xy * (f * sn - r * c), self.max_speed_z * u])
        return v, -self.max_yaw_rate * y

    # ------------------------------------------------------------------ the periodic step

    def _update(self, context, discrete_state) -> None:
        t = context.get_time()
        x = context.get_discrete_state(self._xd).get_value().copy()
        self.link.poll()
        for m in self._inbox.drain():
            s = self._take(m)
            if s is not None:
                x[_S] = (s.forward, s.right, s.up, s.yaw_right)
                x[_TIN] = t
        # move the setpoint by the command held since the previous update
        dt = 0.0 if math.isnan(x[_TPREV]) else max(t - x[_TPREV], 0.0)
        lo, hi = self.hold_position - self._leash, self.hold_position + self._leash
        x[_P], x[_YAW] = self._advance(x, dt)
        x[_TPREV] = t
        if t - x[_TIN] <= self.stale_after:
            v, yr = self.velocity_command(Sticks(*x[_S]), x[_YAW])
            # an axis pinned at its leash does not push further (and says so: v_d = 0)
            v[(x[_P] >= hi) & (v > 0)] = 0.0
            v[(x[_P] <= lo) & (v < 0)] = 0.0
        else:
            v, yr = np.zeros(3), 0.0
        x[_V] = v
        x[_YR] = yr
        discrete_state.get_mutable_vector(self._xd).SetFromVector(x)

    # ------------------------------------------------------------------ outputs

    def _advance(self, x: np.ndarray, dt: float) -> tuple[np.ndarray, float]:
        """The setpoint ``dt`` (s) after the update that left the discrete state ``x``."""
        p = np.clip(x[_P] + x[_V] * dt, self.hold_position - self._leash, self.hold_position + self._leash)
        return p, _wrap(x[_YAW] + x[_YR] * dt)

    def _calc_ref(self, context, output) -> None:
        x = context.get_discrete_state(self._xd).get_value()
        dt = 0.0 if math.isnan(x[_TPREV]) else max(context.get_time() - x[_TPREV], 0.0)
        p, yaw = self._advance(x, dt)
        ref = np.zeros(REFERENCE_SIZE)
        ref[REF_P] = p
        ref[REF_V] = x[_V]
        ref[REF_A] = 0.0
        h = 0.5 * yaw
        ref[REF_Q] = (math.cos(h), 0.0, 0.0, math.sin(h))
        ref[REF_W] = (0.0, 0.0, x[_YR])
        ref[REF_ALPHA] = 0.0
        output.SetFromVector(ref)

    def _calc_status(self, context, output) -> None:
        x = context.get_discrete_state(self._xd).get_value()
        age = context.get_time() - x[_TIN]  # +inf before the first message
        output.SetFromVector([age, 1.0 if age <= self.stale_after else 0.0])

    def stats(self) -> dict:
        return {
            "accepted": self.accepted,
            "duplicate": self.duplicate,
            "stale": self.stale,
            "clock_resets": self.clock_resets,
            "rejected": dict(self.rejected.by_reason),
            "ignored": dict(self.ignored),
        }
