"""The Swarmlink codec (:class:`Codec`) and the NED/FRD frame change at its boundary.

Every payload is 8 bytes, little-endian, in NED world / FRD body (PX4's frames). The codec's API
takes and returns ENU world / FLU body quantities (the project's, ``DESIGN.md`` §2) and converts with
the functions below, here and nowhere else (the hardware boundary). The IDs, message types and their
payloads are in :mod:`.ids`; the decoded messages in :mod:`.messages`.

Validation: encoding checks every value (finite, inside the DBC's range, thrust inside
[0, thrust_max]) *before* cantools sees it and raises :class:`OutOfRangeError` naming the field and
the value; decoding checks the frame (extended, data frame, DLC 8, known type, node in the assembly,
direction) and then every decoded value against the DBC's range. Everything raised is a
:class:`~.errors.ProtocolError` (an :class:`~ava_drake.errors.AvaError` and a ``ValueError``).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import can
import cantools
import numpy as np
from pydrake.math import RollPitchYaw, RotationMatrix

from ava_drake.params import Assembly
from ava_drake.rotations import R_FRD_FLU, R_NED_ENU

from .errors import (
    BadLengthError,
    ForeignNodeError,
    OutOfRangeError,
    ProtocolError,
    UnknownFrameError,
    WrongDirectionError,
)
from .ids import (
    CENTRAL_NODE_ID,
    DBC_PATH,
    DIRECTION,
    ID_MASK_29,
    NODE_MASK,
    PAYLOAD_LENGTH,
    PROTOCOL_VERSION,
    Direction,
    Health,
    Mode,
    MsgType,
    central_unique_id,
    frame_id,
    sil_unique_id,
)
from .link import RejectCounter
from .messages import ArmMode, AttTelem, Decoded, Heartbeat, RateTelem, Setpoint

__all__ = [
    "Codec",
    "Role",
    "enu_flu_to_ned_frd",
    "ned_frd_to_enu_flu",
    "flu_to_frd",
    "rpy_ned_frd_to_enu_flu",
    "enu_flu_to_rpy_ned_frd",
]

_TWO_PI = 2.0 * math.pi
_ORTHONORMAL_TOL = 1e-5  # max |RᵀR − I|; far below the wire's 1e-4 rad quantum

Role = Literal["any", "central", "node"]


# --------------------------------------------------------------------------- the hardware boundary (PX4 / CAN wire)

# ENU -> NED swaps x and y and negates z; FLU -> FRD negates y and z: ava_drake.rotations.R_NED_ENU, R_FRD_FLU


def enu_flu_to_ned_frd(R_ENU_FLU: np.ndarray) -> np.ndarray:
    """An attitude R (body FLU in world ENU) as PX4 sees it (body FRD in world NED)."""
    return R_NED_ENU @ R_ENU_FLU @ R_FRD_FLU.T


def ned_frd_to_enu_flu(R_NED_FRD: np.ndarray) -> np.ndarray:
    """The inverse of :func:`enu_flu_to_ned_frd`."""
    return R_NED_ENU.T @ R_NED_FRD @ R_FRD_FLU


def flu_to_frd(v: np.ndarray) -> np.ndarray:
    """A body vector (e.g. the angular velocity) from FLU to FRD; the map is its own inverse."""
    return R_FRD_FLU @ v


def rpy_ned_frd_to_enu_flu(rpy_NED_FRD: np.ndarray) -> np.ndarray:
    """R_ENU_FLU (body FLU in world ENU) of an attitude given as PX4 / the CAN wire give it: [roll, pitch,
    yaw] in rad of R_NED_FRD (Drake's ``Rz Ry Rx``).

    Equals ``ned_frd_to_enu_flu(rpy_to_rotmat(rpy))`` (tested) in closed form: about 1 µs instead of
    pydrake's ~10 µs, for the CAN codec's decode path.
    """
    r, p, y = rpy_NED_FRD
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    # Rows of R_NED_FRD = Rz(y) Ry(p) Rx(r); ENU <- NED swaps rows 0 and 1 and negates row 2,
    # FRD -> FLU negates columns 1 and 2.
    return np.array(
        [
            [sy * cp, -(sy * sp * sr + cy * cr), -(sy * sp * cr - cy * sr)],
            [cy * cp, -(cy * sp * sr - sy * cr), -(cy * sp * cr + sy * sr)],
            [sp, cp * sr, cp * cr],
        ]
    )


def enu_flu_to_rpy_ned_frd(R_ENU_FLU: np.ndarray) -> np.ndarray:
    """[roll, pitch, yaw] in rad of R_NED_FRD (Drake's ``Rz Ry Rx``, as PX4 / the CAN wire take an
    attitude) for an attitude R_ENU_FLU: ``rotmat_to_rpy(enu_flu_to_ned_frd(R))`` (tested) with the frame
    change done by permuting entries instead of two matrix products. Drake extracts the angles."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = np.asarray(R_ENU_FLU, dtype=float).tolist()
    # NED <- ENU swaps rows 0 and 1 and negates row 2; FLU -> FRD negates columns 1 and 2.
    R_NED_FRD = np.array([[a10, -a11, -a12], [a00, -a01, -a02], [-a20, a21, a22]])
    return RollPitchYaw(RotationMatrix(R_NED_FRD)).vector()


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


# --------------------------------------------------------------------------- value checks


def _float(msg: str, field: str, value: object, lo: float, hi: float, unit: str = "", why: str = "") -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise OutOfRangeError(f"{msg}: {field} = {value!r} is not a number") from None
    if not math.isfinite(v):
        raise OutOfRangeError(f"{msg}: {field} = {v!r} is not finite")
    if not lo <= v <= hi:
        u = f" {unit}" if unit else ""
        raise OutOfRangeError(f"{msg}: {field} = {v!r}{u} is outside [{lo:g}, {hi:g}]{u}{why}")
    return v


def _int(msg: str, field: str, value: object, lo: int, hi: int) -> int:
    if isinstance(value, bool):
        raise OutOfRangeError(f"{msg}: {field} = {value!r} is not an integer")
    try:
        v = operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        raise OutOfRangeError(f"{msg}: {field} = {value!r} is not an integer") from None
    if not lo <= v <= hi:
        raise OutOfRangeError(f"{msg}: {field} = {v} is outside [{lo}, {hi}]")
    return v


def _rotation(msg: str, field: str, R: object) -> list[list[float]]:
    """``R`` as nested lists after checking it is a finite 3x3 rotation (orthonormal, det +1)."""
    try:
        a = np.asarray(R, dtype=float)
    except (TypeError, ValueError):
        raise OutOfRangeError(f"{msg}: {field} is not a 3x3 matrix of numbers") from None
    if a.shape != (3, 3):
        raise OutOfRangeError(f"{msg}: {field} must be a 3x3 rotation matrix, got shape {a.shape}")
    rows = a.tolist()
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = rows
    # finite, max |RᵀR − I| and the determinant, on Python floats: a third of numpy's time
    err = max(
        abs(a00 * a00 + a10 * a10 + a20 * a20 - 1.0),
        abs(a01 * a01 + a11 * a11 + a21 * a21 - 1.0),
        abs(a02 * a02 + a12 * a12 + a22 * a22 - 1.0),
        abs(a00 * a01 + a10 * a11 + a20 * a21),
        abs(a00 * a02 + a10 * a12 + a20 * a22),
        abs(a01 * a02 + a11 * a12 + a21 * a22),
    )
    if not math.isfinite(a00 + a01 + a02 + a10 + a11 + a12 + a20 + a21 + a22):  # (max() skips NaNs)
        raise OutOfRangeError(f"{msg}: {field} is not finite: {rows}")
    if not err <= _ORTHONORMAL_TOL:
        raise OutOfRangeError(f"{msg}: {field} is not a rotation matrix (max |R^T R - I| = {err:.3g})")
    if a00 * (a11 * a22 - a12 * a21) - a01 * (a10 * a22 - a12 * a20) + a02 * (a10 * a21 - a11 * a20) < 0:
        raise OutOfRangeError(f"{msg}: {field} is not a rotation matrix (determinant -1: a reflection)")
    return rows


@dataclass(frozen=True)
class _Spec:
    """One message type's cantools object and DBC ranges, cached at Codec construction."""

    msg_type: MsgType
    db_msg: cantools.database.can.Message
    template_id: int
    ranges: dict[str, tuple[float, float]]  # signal -> (min, max), physical units
    checks: tuple[tuple[str, float, float], ...]  # decode-side (signal, lo - tol, hi + tol), tol = 1e-6 quantum


# --------------------------------------------------------------------------- the codec


class Codec:
    """Encodes and decodes Swarmlink frames for one assembly.

    ``role`` sets which direction :meth:`decode` accepts: ``"any"`` (the default: both, for a bus
    logger or one codec shared by a SIL's central and emulated nodes), ``"central"`` (the central
    computer: ATT_TELEM, RATE_TELEM and the quadrotors' HEARTBEATs; anything else raises
    :class:`WrongDirectionError`) or ``"node"`` (a quadrotor: ATT_SETPOINT, ARM_MODE and the
    central's HEARTBEAT). The encoders work in every role.
    """

    def __init__(self, assembly: Assembly, dbc_path: str | Path = DBC_PATH, *, role: Role = "any"):
        if role not in ("any", "central", "node"):
            raise ProtocolError(f"role = {role!r}: choose 'any', 'central' or 'node'")
        self.assembly = assembly
        self.role: Role = role
        self.dbc_path = Path(dbc_path)
        try:
            db = cantools.database.load_file(str(dbc_path))
        except (OSError, cantools.database.UnsupportedDatabaseFormatError) as e:
            raise ProtocolError(f"cannot load the Swarmlink DBC '{dbc_path}': {e}") from None
        if db.version != f"swarmlink {PROTOCOL_VERSION}":
            raise ProtocolError(
                f"{dbc_path}: VERSION {db.version!r} is not this codec's protocol, 'swarmlink {PROTOCOL_VERSION}'"
            )
        self._thrust_max: dict[int, float] = {s.node_id: float(s.thrust_max) for s in assembly.subs}
        self._node_list = ", ".join(str(n) for n in sorted(self._thrust_max))
        self._specs: dict[MsgType, _Spec] = {}
        for t in MsgType:
            fid = frame_id(t, 0)
            try:
                m = db.get_message_by_frame_id(fid)
            except KeyError:
                raise ProtocolError(f"{dbc_path}: no message with frame ID 0x{fid:08X} ({t.name})") from None
            if m.name != t.name or m.length != PAYLOAD_LENGTH or not m.is_extended_frame:
                raise ProtocolError(
                    f"{dbc_path}: frame 0x{fid:08X} must be the 8-byte extended message {t.name}, "
                    f"found {m.name} ({m.length} bytes, extended={m.is_extended_frame})"
                )
            ranges = {}
            checks = []
            for s in m.signals:
                if s.minimum is None or s.maximum is None:  # e.g. ARM_MODE.reserved: [0|0], must be 0
                    lo = hi = 0.0
                else:
                    lo, hi = float(s.minimum), float(s.maximum)
                ranges[s.name] = (lo, hi)
                tol = abs(float(s.scale)) * 1e-6
                checks.append((s.name, lo - tol, hi + tol))
            self._specs[t] = _Spec(t, m, fid, ranges, tuple(checks))
        self._db = db
        s = self._specs
        self._sp, self._arm, self._att, self._rate, self._hb = (
            s[MsgType.ATT_SETPOINT],
            s[MsgType.ARM_MODE],
            s[MsgType.ATT_TELEM],
            s[MsgType.RATE_TELEM],
            s[MsgType.HEARTBEAT],
        )
        builders: dict[MsgType, Callable[[int, dict], Decoded]] = {
            MsgType.ATT_SETPOINT: self._build_setpoint,
            MsgType.ARM_MODE: self._build_arm,
            MsgType.ATT_TELEM: self._build_att_telem,
            MsgType.RATE_TELEM: self._build_rate_telem,
            MsgType.HEARTBEAT: self._build_heartbeat,
        }
        self._by_template: dict[int, tuple[_Spec, Callable[[int, dict], Decoded]]] = {
            spec.template_id: (spec, builders[t]) for t, spec in self._specs.items()
        }

    # ----------------------------------------------------------------- helpers

    @property
    def node_ids(self) -> tuple[int, ...]:
        """The assembly's quadrotor node IDs."""
        return tuple(self._thrust_max)

    def cantools_message(self, msg_type: MsgType) -> cantools.database.can.Message:
        """The DBC's template message (node ID 0) of ``msg_type``."""
        return self._specs[MsgType(msg_type)].db_msg

    def _node(self, msg: str, node_id: object) -> int:
        """``node_id`` as an int if it is one of the assembly's quadrotors, else ForeignNodeError."""
        try:
            n = operator.index(node_id)  # type: ignore[arg-type]
        except TypeError:
            n = None
        if n is None or isinstance(node_id, bool) or n not in self._thrust_max:
            raise ForeignNodeError(
                f"{msg}: node_id = {node_id!r} is not in assembly '{self.assembly.name}' (nodes {self._node_list})"
            )
        return n

    def _frame(self, spec: _Spec, node_id: int, signals: dict) -> can.Message:
        # The encoders checked each value with a message naming the caller's field; this loop checks
        # every signal against the DBC's own range (the numbers cantools' strict mode checks, read from
        # the same file), so cantools' slower strict check is skipped. The tests show strict=True
        # accepts every payload produced here.
        for name, lo, hi in spec.checks:
            if not lo <= signals[name] <= hi:
                lo, hi = spec.ranges[name]
                raise OutOfRangeError(
                    f"{spec.msg_type.name}: signal {name} = {signals[name]!r} is outside [{lo:g}, {hi:g}] "
                    "(the DBC's range)"
                )
        data = spec.db_msg.encode(signals, strict=False)
        return can.Message(
            arbitration_id=spec.template_id | node_id, is_extended_id=True, dlc=PAYLOAD_LENGTH, data=data
        )

    def _wire_attitude(self, spec: _Spec, node_id: int, R: object, field: str, thrust_N: object, counter: object):
        name = spec.msg_type.name
        node_id = self._node(name, node_id)
        tmax = self._thrust_max[node_id]
        thrust = _float(name, "thrust_N", thrust_N, 0.0, tmax, "N", f" (node {node_id}'s thrust_max; clamp it first)")
        c = _int(name, "counter", counter, 0, 15)
        roll, pitch, yaw = enu_flu_to_rpy_ned_frd(_rotation(name, field, R)).tolist()
        if not math.isfinite(roll + pitch + yaw):  # cannot happen for a checked rotation; never send NaN
            raise OutOfRangeError(f"{name}: {field} gives roll, pitch, yaw = {roll!r}, {pitch!r}, {yaw!r}")
        if yaw >= math.pi:  # the wire carries yaw in [-pi, pi)
            yaw -= _TWO_PI
        return self._frame(
            spec, node_id, {"roll": roll, "pitch": pitch, "yaw": yaw, "thrust": thrust / tmax, "counter": c}
        )

    # ----------------------------------------------------------------- encoders

    def encode_setpoint(self, node_id: int, R_WB_d: np.ndarray, thrust_N: float, counter: int) -> can.Message:
        """ATT_SETPOINT for node ``node_id``.

        ``R_WB_d``: desired attitude, 3x3, body FLU in world ENU (sent as R_NED_FRD roll/pitch/yaw,
        1e-4 rad). ``thrust_N``: N along +z FLU, in [0, thrust_max] of that node (sent normalised,
        12 bits) — clamp before calling. ``counter``: 0..15.
        """
        return self._wire_attitude(self._sp, node_id, R_WB_d, "R_WB_d", thrust_N, counter)

    def encode_att_telem(self, node_id: int, R_WB: np.ndarray, thrust_N: float, counter: int) -> can.Message:
        """ATT_TELEM from node ``node_id``: measured ``R_WB`` (3x3, FLU in ENU), applied thrust (N), counter 0..15."""
        return self._wire_attitude(self._att, node_id, R_WB, "R_WB", thrust_N, counter)

    def encode_arm(self, node_id: int, mode: Mode | int, counter: int) -> can.Message:
        """ARM_MODE for node ``node_id``: ``mode`` DISARMED (0), ARMED (1) or OFFBOARD (2); ``counter`` 0..255."""
        node_id = self._node("ARM_MODE", node_id)
        m = _int("ARM_MODE", "mode", mode, 0, int(self._arm.ranges["mode"][1]))
        c = _int("ARM_MODE", "counter", counter, 0, 255)
        return self._frame(self._arm, node_id, {"mode": m, "counter": c, "reserved": 0})

    def encode_rate_telem(self, node_id: int, w_B: np.ndarray, health: Health | int, counter: int) -> can.Message:
        """RATE_TELEM from node ``node_id``: ``w_B`` rad/s in body FLU (sent FRD, 1e-3 rad/s, |.| <= 32.767),
        ``health`` 0..3, ``counter`` 0..255."""
        name = "RATE_TELEM"
        node_id = self._node(name, node_id)
        try:
            w = np.asarray(w_B, dtype=float)
        except (TypeError, ValueError):
            raise OutOfRangeError(f"{name}: w_B is not a 3-vector of numbers") from None
        if w.shape != (3,):
            raise OutOfRangeError(f"{name}: w_B must be a 3-vector (rad/s), got shape {w.shape}")
        for i, v in enumerate(w.tolist()):  # before the frame change (its matrix product turns inf into NaN)
            if not math.isfinite(v):
                raise OutOfRangeError(f"{name}: w_B[{i}] = {v!r} is not finite")
        lo, hi = self._rate.ranges["p"]
        p, q, r = (_float(name, f"w_B_FRD[{i}]", v, lo, hi, "rad/s") for i, v in enumerate(flu_to_frd(w).tolist()))
        h = _int(name, "health", health, 0, int(self._rate.ranges["health"][1]))
        c = _int(name, "counter", counter, 0, 255)
        return self._frame(self._rate, node_id, {"p": p, "q": q, "r": r, "health": h, "counter": c})

    def encode_heartbeat(
        self,
        node_id: int,
        uptime_s: int,
        health: Health | int,
        mode: Mode | int,
        unique_id: int | None = None,
        protocol_version: int = PROTOCOL_VERSION,
    ) -> can.Message:
        """HEARTBEAT of node ``node_id`` (or of the central: ``CENTRAL_NODE_ID`` = 0).

        ``uptime_s``: whole seconds since boot (0..2**24-1); ``health`` 0..3; ``mode`` 0..4; ``unique_id``:
        the sender's 32-bit unique ID, by default this computer's (:func:`~.ids.central_unique_id`) for
        node 0 and the emulated node's (:func:`~.ids.sil_unique_id`) for a quadrotor (the Python codec
        sends a quadrotor's heartbeat only when it emulates one); ``protocol_version`` 0..7, this one's by
        default (another only to test a receiver).
        """
        name = "HEARTBEAT"
        if isinstance(node_id, bool) or node_id != CENTRAL_NODE_ID:
            node_id = self._node(name, node_id)
        else:
            node_id = CENTRAL_NODE_ID
        if unique_id is None:
            unique_id = central_unique_id() if node_id == CENTRAL_NODE_ID else sil_unique_id(node_id)
        rg = self._hb.ranges
        u = _int(name, "uptime_s", uptime_s, 0, int(rg["uptime_s"][1]))
        h = _int(name, "health", health, 0, int(rg["health"][1]))
        m = _int(name, "mode", mode, 0, int(rg["mode"][1]))
        uid = _int(name, "unique_id", unique_id, 0, int(rg["unique_id"][1]))
        v = _int(name, "protocol_version", protocol_version, 0, int(rg["protocol_version"][1]))
        values = {"unique_id": uid, "uptime_s": u, "health": h, "mode": m, "protocol_version": v}
        return self._frame(self._hb, node_id, values)

    # ----------------------------------------------------------------- decoder

    def decode(self, msg: can.Message) -> Decoded:
        """Validate and decode one received frame (ENU/FLU quantities, thrust in N).

        Raises :class:`UnknownFrameError` (not an extended data frame, or an ID that is no Swarmlink
        message), :class:`BadLengthError` (DLC or data length != 8), :class:`ForeignNodeError` (node
        not in the assembly), :class:`WrongDirectionError` (for this codec's role) or
        :class:`OutOfRangeError` (a decoded value outside the DBC's range), in that order of checks.
        """
        aid = msg.arbitration_id
        if msg.is_error_frame or msg.is_remote_frame or not msg.is_extended_id:
            kind = "an error" if msg.is_error_frame else "a remote" if msg.is_remote_frame else "a standard 11-bit"
            raise UnknownFrameError(f"frame 0x{aid:X} is {kind} frame; Swarmlink uses extended data frames")
        entry = self._by_template.get(aid & ~NODE_MASK)
        if entry is None:
            if not 0 <= aid <= ID_MASK_29:
                raise UnknownFrameError(f"arbitration ID 0x{aid:X} is not a 29-bit ID")
            raise UnknownFrameError(
                f"frame 0x{aid:08X} (priority {aid >> 24}, type {(aid >> 8) & 0xFFFF}, bit 7 "
                f"{(aid >> 7) & 1}) is no Swarmlink message"
            )
        spec, build = entry
        data = msg.data
        if msg.dlc != PAYLOAD_LENGTH or len(data) != PAYLOAD_LENGTH:
            raise BadLengthError(
                f"{spec.msg_type.name} frame 0x{aid:08X}: DLC {msg.dlc} with {len(data)} data bytes, expected 8"
            )
        node = aid & NODE_MASK
        t = spec.msg_type
        if node not in self._thrust_max and not (t is MsgType.HEARTBEAT and node == CENTRAL_NODE_ID):
            raise ForeignNodeError(
                f"{t.name} frame 0x{aid:08X}: node {node} is not in assembly '{self.assembly.name}' "
                f"(nodes {self._node_list})"
            )
        if self.role != "any":
            from_central = DIRECTION[t] is Direction.CENTRAL_TO_NODE or node == CENTRAL_NODE_ID
            if from_central != (self.role == "node"):
                src = "the central" if from_central else f"node {node}"
                raise WrongDirectionError(f"{t.name} frame 0x{aid:08X} from {src} arrived at a '{self.role}' codec")
        values = spec.db_msg.decode(data, decode_choices=False)
        for name, lo, hi in spec.checks:
            v = values[name]
            if not lo <= v <= hi:
                lo, hi = spec.ranges[name]
                raise OutOfRangeError(
                    f"{t.name} frame 0x{aid:08X}: {name} = {v!r} decoded, outside [{lo:g}, {hi:g}] (the DBC's range)"
                )
        return build(node, values)

    def try_decode(self, msg: can.Message, rejects: RejectCounter) -> Decoded | None:
        """:meth:`decode`, but a :class:`ProtocolError` is counted in ``rejects`` and gives ``None``."""
        try:
            return self.decode(msg)
        except ProtocolError as e:
            rejects.add(e)
            return None

    # builders: wire values (already range-checked) -> ENU/FLU dataclasses

    @staticmethod
    def _R_from_wire(v: dict) -> np.ndarray:
        return _frozen(rpy_ned_frd_to_enu_flu((v["roll"], v["pitch"], v["yaw"])))

    def _build_setpoint(self, node: int, v: dict) -> Setpoint:
        return Setpoint(node, self._R_from_wire(v), v["thrust"] * self._thrust_max[node], v["counter"])

    def _build_att_telem(self, node: int, v: dict) -> AttTelem:
        return AttTelem(node, self._R_from_wire(v), v["thrust"] * self._thrust_max[node], v["counter"])

    def _build_arm(self, node: int, v: dict) -> ArmMode:
        return ArmMode(node, Mode(v["mode"]), v["counter"])

    def _build_rate_telem(self, node: int, v: dict) -> RateTelem:
        w = _frozen(flu_to_frd(np.array([v["p"], v["q"], v["r"]])))  # FRD -> FLU: the map is its own inverse
        return RateTelem(node, w, Health(v["health"]), v["counter"])

    def _build_heartbeat(self, node: int, v: dict) -> Heartbeat:
        return Heartbeat(
            node, v["uptime_s"], Health(v["health"]), Mode(v["mode"]), v["unique_id"], v["protocol_version"]
        )
