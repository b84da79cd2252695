"""The payload state from the FMU over MAVLink: :class:`FmuEstimator` (pure: ordering, validation, staleness)
and :class:`FmuStateSource` (the Drake system that reads a :class:`~.connection.MavlinkLink` into it).

**Streams.** ``stream="odometry"`` uses ``ODOMETRY`` (#331, ``time_usec``); ``stream="attitude_position"``
uses ``ATTITUDE_QUATERNION`` (#31) for q and ω and ``LOCAL_POSITION_NED`` (#32) for p and v (both
``time_boot_ms``), combined once each has arrived: the newest of each, and the estimate is as old as the older
of the two. ``ATTITUDE_QUATERNION.repr_offset_q`` is for display only and ignored. Messages of the other stream
are counted in ``ignored``.

**Ordering by the FMU's own clock.** Each message type keeps the newest timestamp it accepted; a message not
newer is dropped: ``duplicate`` (equal) or ``stale`` (older). A timestamp more than ``restart_gap`` (s) behind
the newest means the FMU's clock restarted (a reboot, or a wrong timestamp earlier): ``clock_resets`` counts it,
every stream's ordering and the clock offset start afresh, and the message is accepted. ``ODOMETRY``'s
``time_usec`` may be Unix time or time since boot: only differences matter here. ``time_boot_ms`` resolves
1 ms: two messages of one type less than 1 ms apart look like duplicates.

**Age.** The local clock is the diagram's time (on hardware the loop keeps it on the wall clock). A message
accepted in the update at local time ``t`` gives the offset sample ``t - t_fmu``; the offset is the smallest
sample seen (the least-delayed message), allowed to grow by ``clock_drift`` s/s so a slower FMU crystal is
followed. The estimate was valid at local time ``t_local = t_fmu + offset``; its age at time ``t`` is
``t - t_local`` (≥ 0; at most one update period plus the link's jitter while messages flow), and it is fresh
while the age is ≤ ``stale_after``.

**Refused messages** (counted in ``rejected`` by class name, never raised): NaN or infinite fields
(``NonFiniteFieldError``), a quaternion not of unit norm (``BadQuaternionError``), an unsupported
``ODOMETRY`` frame (``UnsupportedFrameError``), ``ODOMETRY.quality == -1`` (``EstimatorFailedError``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ava_drake.errors import AvaInputError
from ava_drake.params import Assembly
from ava_drake.state import PAYLOAD_STATE_SIZE, payload_state

from ..link import RejectCounter
from .connection import MavlinkLink
from .errors import EstimatorFailedError, FmuError
from .frames import FmuSample, attitude_to_enu, fmu_to_com, lever_arm, odometry_to_enu, position_to_enu

__all__ = ["StreamClock", "ClockOffset", "FmuEstimator", "FmuStateSource", "NO_ESTIMATE_STATE", "STREAMS"]

ODOMETRY, ATTITUDE, POSITION = "ODOMETRY", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED"
STREAMS = {"odometry": (ODOMETRY,), "attitude_position": (ATTITUDE, POSITION)}
ALL_STATE_TYPES = (ODOMETRY, ATTITUDE, POSITION)

# before the first message: at the world origin, level, facing east, at rest (and fresh = 0, age = +inf)
NO_ESTIMATE_STATE = payload_state(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3))


class StreamClock:
    """The newest accepted timestamp (s, FMU clock) of one message type: classifies the next one."""

    def __init__(self, restart_gap: float):
        self.restart_gap = restart_gap
        self.last: float | None = None

    def classify(self, t: float) -> str:
        """``"new"``, ``"duplicate"``, ``"stale"`` or ``"restart"`` (does not remember ``t``: see :meth:`accept`)."""
        if self.last is None or t > self.last:
            return "new"
        if t == self.last:
            return "duplicate"
        return "restart" if self.last - t > self.restart_gap else "stale"

    def accept(self, t: float) -> None:
        self.last = t

    def reset(self) -> None:
        self.last = None


class ClockOffset:
    """Local time minus FMU time (s): the smallest sample seen, allowed to grow by ``drift`` s per s."""

    def __init__(self, drift: float):
        self.drift = drift
        self.value: float | None = None
        self._t: float | None = None

    def update(self, t_local: float, t_fmu: float) -> float:
        sample = t_local - t_fmu
        if self.value is None or self._t is None:
            self.value = sample
        else:
            self.value = min(self.value + self.drift * max(t_local - self._t, 0.0), sample)
        self._t = t_local
        return self.value

    def reset(self) -> None:
        self.value = self._t = None


class FmuEstimator:
    """The newest valid payload state (the AVA's COM, ``ava_drake.state`` layout) from FMU messages.

    ``r_FC_P``: lever arm from the FMU to the AVA's COM (m, payload frame; :func:`~.frames.lever_arm`). Feed
    messages with :meth:`ingest`; read :attr:`state` (None before the first estimate), :attr:`t_local` (local
    time the estimate was valid), :attr:`t_fmu` (the FMU's timestamp of it, s), :meth:`age`.
    """

    def __init__(
        self,
        r_FC_P: Sequence[float],
        stream: str = "odometry",
        restart_gap: float = 1.0,
        clock_drift: float = 1e-3,
    ):
        if stream not in STREAMS:
            raise AvaInputError(f"stream = {stream!r}: must be one of {sorted(STREAMS)}")
        if not (restart_gap > 0 and math.isfinite(restart_gap)):
            raise AvaInputError(f"restart_gap = {restart_gap!r}: must be a finite number of seconds > 0")
        self.r_FC_P = np.asarray(r_FC_P, dtype=float)
        self.stream = stream
        self.types = STREAMS[stream]
        self.clocks = {name: StreamClock(restart_gap) for name in self.types}
        self.offset = ClockOffset(clock_drift)
        self.state: np.ndarray | None = None
        self.t_local = -math.inf
        self.t_fmu = math.nan
        self._att: tuple[np.ndarray, np.ndarray, float] | None = None  # q_WP, w_WP_P, t_fmu
        self._pos: tuple[np.ndarray, np.ndarray, float] | None = None  # p_WF_W, v_WF_W, t_fmu
        self.accepted = 0  # messages accepted
        self.estimates = 0  # estimates produced
        self.duplicate = 0
        self.stale = 0
        self.clock_resets = 0
        self.rejected = RejectCounter()
        self.ignored: dict[str, int] = {}

    def age(self, t: float) -> float:
        """Seconds since the newest estimate was valid (+inf before the first)."""
        return t - self.t_local if self.state is not None else math.inf

    def _order(self, name: str, t_fmu: float, t_recv: float) -> bool:
        verdict = self.clocks[name].classify(t_fmu)
        if verdict == "duplicate":
            self.duplicate += 1
            return False
        if verdict == "stale":
            self.stale += 1
            return False
        if verdict == "restart":
            self.clock_resets += 1
            for c in self.clocks.values():
                c.reset()
            self.offset.reset()
            self._att = self._pos = None
        self.clocks[name].accept(t_fmu)
        self.offset.update(t_recv, t_fmu)
        self.accepted += 1
        return True

    def _publish(self, sample: FmuSample, t_fmu: float) -> None:
        self.state = fmu_to_com(sample, self.r_FC_P)
        self.t_fmu = t_fmu
        self.t_local = t_fmu + (self.offset.value or 0.0)
        self.estimates += 1

    def ingest(self, msg: Any, t_recv: float) -> bool:
        """Take one pymavlink message received by local time ``t_recv`` (s); True if the estimate changed.
        Never raises on message content: refusals are counted."""
        name = msg.get_type()
        if name not in self.types:
            self.ignored[name] = self.ignored.get(name, 0) + 1
            return False
        try:
            if name == ODOMETRY:
                if getattr(msg, "quality", 0) == -1:
                    raise EstimatorFailedError("ODOMETRY quality = -1: the FMU's estimator reports failure")
                sample = odometry_to_enu(
                    msg.frame_id, msg.child_frame_id, (msg.x, msg.y, msg.z), msg.q,
                    (msg.vx, msg.vy, msg.vz), (msg.rollspeed, msg.pitchspeed, msg.yawspeed),
                )  # fmt: skip
                t_fmu = msg.time_usec * 1e-6
            elif name == ATTITUDE:
                q, w = attitude_to_enu((msg.q1, msg.q2, msg.q3, msg.q4), (msg.rollspeed, msg.pitchspeed, msg.yawspeed))
                t_fmu = msg.time_boot_ms * 1e-3
            else:
                p, v = position_to_enu((msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz))
                t_fmu = msg.time_boot_ms * 1e-3
        except FmuError as e:
            self.rejected.record(e)
            return False
        except Exception as e:  # noqa: BLE001 - a malformed message object: counted, never raised
            self.rejected.record(e)
            return False
        if not self._order(name, t_fmu, t_recv):
            return False
        if name == ODOMETRY:
            self._publish(sample, t_fmu)
            return True
        if name == ATTITUDE:
            self._att = (q, w, t_fmu)
        else:
            self._pos = (p, v, t_fmu)
        if self._att is None or self._pos is None:
            return False
        (q, w, ta), (p, v, tp) = self._att, self._pos
        self._publish(FmuSample(p, q, v, w), min(ta, tp))
        return True

    def stats(self) -> dict:
        return {
            "accepted": self.accepted,
            "estimates": self.estimates,
            "duplicate": self.duplicate,
            "stale": self.stale,
            "clock_resets": self.clock_resets,
            "rejected": dict(self.rejected.by_reason),
            "ignored": dict(self.ignored),
        }


# discrete state: payload_state (13), t_local (1, s; -inf before), t_fmu (1, s; NaN before), estimates (1)
_T_LOCAL, _T_FMU, _COUNT = PAYLOAD_STATE_SIZE, PAYLOAD_STATE_SIZE + 1, PAYLOAD_STATE_SIZE + 2


class FmuStateSource(LeafSystem):
    """The payload state from the central FMU over MAVLink (``ODOMETRY``, or ``ATTITUDE_QUATERNION`` +
    ``LOCAL_POSITION_NED``), converted to ENU/FLU and moved from the FMU to the AVA's COM.

    .. pydrake_system::

        name: FmuStateSource
        output_ports:
        - payload_state
        - estimate_status

    Every ``period`` (s) the update reads what the link has received (``link.poll()`` without a reader
    thread; never blocking), feeds it to an :class:`FmuEstimator` in arrival order, and holds the newest
    estimate. Stale, duplicate and refused messages never replace it (module docstring).

    Constructor: ``link`` (a :class:`~.connection.MavlinkLink`; the caller closes it), ``assembly`` (for
    ``h_c``, the AVA's COM in F2), ``fmu_position_P`` (m, the FMU's position in the payload frame F2, from the
    payload's COM), ``period`` (s, default 1/500), ``stream`` (``"odometry"`` or ``"attitude_position"``),
    ``stale_after`` (s, default 0.1), ``no_estimate_state`` (13, default :data:`NO_ESTIMATE_STATE`),
    ``restart_gap`` (s, 1.0), ``clock_drift`` (s/s, 1e-3).

    Input ports: none.

    Output ports:
      - ``payload_state`` (13): p_WC_W (m, ENU), q_WP (w, x, y, z), v_WC_W (m/s), w_WP_P (rad/s, FLU) of the
        AVA's COM (``ava_drake.state``); before the first estimate, ``no_estimate_state``. Sample-and-hold.
      - ``estimate_status`` (2): [0] age of the held estimate (s; +inf before the first), [1] fresh (1.0 while
        the age is ≤ ``stale_after``, else 0.0; 0.0 before the first). Depends on time.

    Statistics: :meth:`stats` (the estimator's counts; the link's are ``link.stats()``).
    """

    def __init__(
        self,
        link: MavlinkLink,
        assembly: Assembly,
        fmu_position_P: Sequence[float],
        *,
        period: float = 1.0 / 500.0,
        stream: str = "odometry",
        stale_after: float = 0.1,
        no_estimate_state: Sequence[float] | None = None,
        restart_gap: float = 1.0,
        clock_drift: float = 1e-3,
    ):
        super().__init__()
        if not (period > 0 and math.isfinite(period)):
            raise AvaInputError(f"period = {period!r}: must be a finite number of seconds > 0")
        if not (stale_after > 0 and math.isfinite(stale_after)):
            raise AvaInputError(f"stale_after = {stale_after!r}: must be a finite number of seconds > 0")
        x0 = np.asarray(NO_ESTIMATE_STATE if no_estimate_state is None else no_estimate_state, dtype=float)
        if x0.shape != (PAYLOAD_STATE_SIZE,) or not np.all(np.isfinite(x0)):
            raise AvaInputError(f"no_estimate_state: need {PAYLOAD_STATE_SIZE} finite numbers, got {x0!r}")
        self.link = link
        self.r_FC_P = lever_arm(assembly.h_c, fmu_position_P)
        self.estimator = FmuEstimator(self.r_FC_P, stream, restart_gap, clock_drift)
        self.stale_after = float(stale_after)
        self.period = float(period)
        self._inbox = link.subscribe(ALL_STATE_TYPES)  # the other stream's messages are counted as ignored
        self._xd = self.DeclareDiscreteState(BasicVector(np.concatenate([x0, [-math.inf, math.nan, 0.0]])))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "payload_state", PAYLOAD_STATE_SIZE, self._calc_state, prerequisites_of_calc={self.xd_ticket()}
        )
        self.DeclareVectorOutputPort(
            "estimate_status", 2, self._calc_status, prerequisites_of_calc={self.xd_ticket(), self.time_ticket()}
        )

    def _update(self, context, discrete_state) -> None:
        t = context.get_time()
        self.link.poll()
        est = self.estimator
        for m in self._inbox.drain():
            est.ingest(m, t)
        if est.state is not None:
            x = np.concatenate([est.state, [est.t_local, est.t_fmu, float(est.estimates)]])
            discrete_state.get_mutable_vector(self._xd).SetFromVector(x)

    def _calc_state(self, context, output) -> None:
        output.SetFromVector(context.get_discrete_state(self._xd).get_value()[:PAYLOAD_STATE_SIZE])

    def _calc_status(self, context, output) -> None:
        x = context.get_discrete_state(self._xd).get_value()
        if x[_COUNT] < 1:
            output.SetFromVector([math.inf, 0.0])
            return
        age = context.get_time() - x[_T_LOCAL]
        output.SetFromVector([age, 1.0 if age <= self.stale_after else 0.0])

    def stats(self) -> dict:
        return self.estimator.stats()
