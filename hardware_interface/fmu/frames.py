"""The FMU link's one frame change: MAVLink's NED world / FRD body to the project's ENU world / FLU body
(DESIGN.md §2), and the lever arm from the FMU to the AVA's centre of mass. Pure functions, no I/O.

Conventions (as MAVROS): ENU→NED swaps x and y and negates z; FLU→FRD negates y and z. Both maps are their own
inverse, so each function here also converts back. With ``T = R_ENU_NED`` and ``B = R_FRD_FLU``::

    p_E = T p_N                        (positions, world velocities)
    w_L = B w_F                        (body rates: p, -q, -r)
    R_EL = T R_NF B                    (attitude; in roll-pitch-yaw: (φ, θ, ψ)_NED/FRD -> (φ, -θ, π/2 - ψ)_ENU/FLU)

MAVLink quaternions are (w, x, y, z) and rotate body vectors into the world (``R_NF``), like the project's.

**ODOMETRY frames** (``frame_id`` is the pose's frame, ``child_frame_id`` the velocity's):

- pose: ``MAV_FRAME_LOCAL_NED`` (1), and the earlier NED odometry frames 14 (MOCAP_NED), 16 (VISION_NED) and
  18 (ESTIM_NED, PX4 before v1.14) — all NED earth-fixed;
- velocity: ``MAV_FRAME_BODY_FRD`` (12) or the deprecated ``MAV_FRAME_BODY_NED`` (8, "body FRD when used with
  velocities") — rotated into the world with the message's own attitude; or one of the NED world frames above
  (PX4 v1.14+ sends ``LOCAL_NED`` when its EKF's velocity is in NED);
- anything else (``LOCAL_FRD``'s arbitrary heading, ENU/FLU frames, global frames) is refused with
  :class:`~.errors.UnsupportedFrameError`, whose message names the frame.

The angular rates ``rollspeed, pitchspeed, yawspeed`` are body FRD rates in every message used here.

**Lever arm.** The FMU sits at ``p_PF`` (m) in the payload frame F2; the AVA's COM is at ``h_c`` (F2,
``Assembly.h_c``); ``r = h_c - p_PF`` points from the FMU to the COM in the payload frame (F1 and F2 are
parallel). The FMU's attitude is the payload's (PX4's ``SENS_BOARD_ROT`` aligns its axes); then::

    p_WC = p_WF + R_WP r,      v_WC = v_WF + R_WP (w_WP_P × r)        (v_C = v_F + ω × r)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from ava_drake.rotations import R_FRD_FLU, R_NED_ENU, cross3, quat_to_rotmat, rotmat_to_quat
from ava_drake.state import payload_state

from .errors import BadQuaternionError, NonFiniteFieldError, UnsupportedFrameError

__all__ = [
    "R_ENU_NED",
    "R_FRD_FLU",
    "NED_WORLD_FRAMES",
    "BODY_FRD_FRAMES",
    "QUATERNION_NORM_TOLERANCE",
    "ned_to_enu",
    "enu_to_ned",
    "frd_to_flu",
    "flu_to_frd",
    "quat_ned_frd_to_enu_flu",
    "quat_enu_flu_to_ned_frd",
    "frame_name",
    "checked_finite",
    "checked_quaternion",
    "FmuSample",
    "odometry_to_enu",
    "attitude_to_enu",
    "position_to_enu",
    "lever_arm",
    "fmu_to_com",
    "com_to_fmu",
]

R_ENU_NED = R_NED_ENU  # its own inverse (ava_drake.rotations defines both matrices once)

# ODOMETRY pose frames that are NED earth-fixed: LOCAL_NED and the former MOCAP/VISION/ESTIM_NED (now "reserved")
NED_WORLD_FRAMES = frozenset({mavlink2.MAV_FRAME_LOCAL_NED, 14, 16, 18})
# velocity frames that mean "body FRD": BODY_FRD, and the deprecated BODY_NED (FRD for velocities, per MAVLink)
BODY_FRD_FRAMES = frozenset({mavlink2.MAV_FRAME_BODY_FRD, mavlink2.MAV_FRAME_BODY_NED})

QUATERNION_NORM_TOLERANCE = 1e-3  # |‖q‖ - 1| above this is not a float32-rounded unit quaternion: refused


def ned_to_enu(v: Sequence[float]) -> np.ndarray:
    """A world vector (position m, velocity m/s) from NED to ENU: ``(y, x, -z)``."""
    x, y, z = v
    return np.array([float(y), float(x), -float(z)])


enu_to_ned = ned_to_enu  # the swap is its own inverse


def frd_to_flu(v: Sequence[float]) -> np.ndarray:
    """A body vector (angular rate rad/s, velocity m/s) from FRD to FLU: ``(x, -y, -z)``."""
    x, y, z = v
    return np.array([float(x), -float(y), -float(z)])


flu_to_frd = frd_to_flu


def _swap_attitude(q: Sequence[float]) -> np.ndarray:
    R = R_ENU_NED @ quat_to_rotmat(np.asarray(q, dtype=float)) @ R_FRD_FLU
    return rotmat_to_quat(R)


def quat_ned_frd_to_enu_flu(q_NF: Sequence[float]) -> np.ndarray:
    """``q_EL`` (w, x, y, z, w >= 0) of ``R_EL = T R_NF B`` from the FMU's ``q_NF`` (normalised first)."""
    return _swap_attitude(q_NF)


def quat_enu_flu_to_ned_frd(q_EL: Sequence[float]) -> np.ndarray:
    """The inverse of :func:`quat_ned_frd_to_enu_flu` (the same formula: T and B are involutions)."""
    return _swap_attitude(q_EL)


def frame_name(frame: int) -> str:
    """``MAV_FRAME`` name of a frame id (``"MAV_FRAME_LOCAL_ENU"``), for error messages."""
    entry = mavlink2.enums["MAV_FRAME"].get(int(frame))
    return f"{entry.name} ({int(frame)})" if entry is not None else f"MAV_FRAME {int(frame)} (unknown)"


def checked_finite(what: str, values: Sequence[float]) -> list[float]:
    """The values as floats; :class:`NonFiniteFieldError` naming ``what`` if any is NaN or infinite."""
    out = [float(v) for v in values]
    if not all(math.isfinite(v) for v in out):
        raise NonFiniteFieldError(f"{what} = {out}: NaN or infinite (MAVLink's 'unknown'); the message is refused")
    return out


def checked_quaternion(what: str, q: Sequence[float]) -> np.ndarray:
    """``q`` normalised; :class:`NonFiniteFieldError` or :class:`BadQuaternionError` if it is not a unit
    quaternion to :data:`QUATERNION_NORM_TOLERANCE` (float32 rounding leaves ~1e-7)."""
    w, x, y, z = checked_finite(what, q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if abs(n - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise BadQuaternionError(f"{what} = {[w, x, y, z]}: norm {n:.6g}, not a unit quaternion")
    return np.array([w / n, x / n, y / n, z / n])


@dataclass(frozen=True)
class FmuSample:
    """The FMU's estimate of its own point F, converted to ENU world / FLU body (payload frame)."""

    p_WF_W: np.ndarray  # m, world ENU
    q_WP: np.ndarray  # (w, x, y, z), R_WP
    v_WF_W: np.ndarray  # m/s, world ENU
    w_WP_P: np.ndarray  # rad/s, payload frame FLU


def attitude_to_enu(q_NF: Sequence[float], rates_FRD: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """``(q_WP, w_WP_P)`` in ENU/FLU from an FMU attitude ``q_NF`` (w, x, y, z) and body FRD rates (rad/s), as
    in ``ATTITUDE_QUATERNION`` (q1..q4, rollspeed, pitchspeed, yawspeed). Raises :class:`~.errors.FmuError`."""
    q = checked_quaternion("attitude quaternion", q_NF)
    w = checked_finite("body rates", rates_FRD)
    return quat_ned_frd_to_enu_flu(q), frd_to_flu(w)


def position_to_enu(p_NED: Sequence[float], v_NED: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """``(p_WF_W, v_WF_W)`` in ENU from ``LOCAL_POSITION_NED``'s position (m) and velocity (m/s)."""
    return ned_to_enu(checked_finite("position", p_NED)), ned_to_enu(checked_finite("velocity", v_NED))


def odometry_to_enu(
    frame_id: int,
    child_frame_id: int,
    p: Sequence[float],
    q: Sequence[float],
    v: Sequence[float],
    rates_FRD: Sequence[float],
) -> FmuSample:
    """An ``ODOMETRY`` message's pose and twist in ENU/FLU (see the module docstring for the frames accepted).

    ``p`` (m) in ``frame_id``; ``q`` (w, x, y, z) the body-FRD-to-``frame_id`` rotation; ``v`` (m/s) in
    ``child_frame_id``; ``rates_FRD`` (rad/s) body rates. Raises :class:`~.errors.UnsupportedFrameError` for a
    frame it does not convert, :class:`~.errors.NonFiniteFieldError` / :class:`~.errors.BadQuaternionError`.
    """
    if frame_id not in NED_WORLD_FRAMES:
        raise UnsupportedFrameError(
            f"ODOMETRY frame_id = {frame_name(frame_id)}: the pose must be in an NED earth-fixed frame "
            "(MAV_FRAME_LOCAL_NED); set the FMU's estimator to NED (PX4: EKF2 with a heading reference)"
        )
    body_velocity = child_frame_id in BODY_FRD_FRAMES
    if not body_velocity and child_frame_id not in NED_WORLD_FRAMES:
        raise UnsupportedFrameError(
            f"ODOMETRY child_frame_id = {frame_name(child_frame_id)}: the velocity must be in MAV_FRAME_BODY_FRD "
            "or MAV_FRAME_LOCAL_NED"
        )
    q_NF = checked_quaternion("ODOMETRY q", q)
    p_N = checked_finite("ODOMETRY position", p)
    v_in = checked_finite("ODOMETRY velocity", v)
    w_F = checked_finite("ODOMETRY body rates", rates_FRD)
    v_N = quat_to_rotmat(q_NF) @ np.array(v_in) if body_velocity else np.array(v_in)
    return FmuSample(ned_to_enu(p_N), quat_ned_frd_to_enu_flu(q_NF), ned_to_enu(v_N), frd_to_flu(w_F))


def lever_arm(h_c: Sequence[float], fmu_position_P: Sequence[float]) -> np.ndarray:
    """``r = h_c - p_PF`` (m, payload frame): from the FMU at ``fmu_position_P`` to the AVA's COM at ``h_c``
    (both in F2, from the payload's COM; ``Assembly.h_c``)."""
    r = np.asarray(h_c, dtype=float) - np.asarray(fmu_position_P, dtype=float)
    if r.shape != (3,) or not np.all(np.isfinite(r)):
        raise ValueError(f"lever arm from h_c = {h_c!r} and fmu_position_P = {fmu_position_P!r}: need finite 3-vectors")
    return r


def fmu_to_com(sample: FmuSample, r_FC_P: np.ndarray) -> np.ndarray:
    """The ``payload_state`` (13, ``ava_drake.state``) of the AVA's COM from the FMU's estimate of its own point:
    ``p_WC = p_WF + R_WP r``, ``v_WC = v_WF + R_WP (w × r)``; attitude and rates are shared by the rigid body."""
    R = quat_to_rotmat(sample.q_WP)
    p = sample.p_WF_W + R @ r_FC_P
    v = sample.v_WF_W + R @ cross3(sample.w_WP_P, r_FC_P)
    return payload_state(p, sample.q_WP, v, sample.w_WP_P)


def com_to_fmu(x: np.ndarray, r_FC_P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of :func:`fmu_to_com` for position and velocity: ``(p_WF_W, v_WF_W)`` from a
    ``payload_state`` (the encoder's side: what an FMU at that point would measure)."""
    x = np.asarray(x, dtype=float)
    R = quat_to_rotmat(x[3:7])
    return x[0:3] - R @ r_FC_P, x[7:10] - R @ cross3(x[10:13], r_FC_P)
