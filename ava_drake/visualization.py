"""Meshcat visualisation of an AVA: the payload platform, the quadrotors and their thrusts.

:class:`MeshcatAssemblyVisualizer` is a Drake ``LeafSystem`` that draws the assembly from
primitives (no mesh files) and moves it by periodic publish events; every transform and
property it sets carries ``time_in_recording``, so a Meshcat recording captures the motion.
:func:`start_recording` and :func:`record_to_html` wrap Meshcat's recording into a single
self-contained HTML file.

The colours are saturated and distinct so that a screenshot can be searched by pixel:
:data:`PLATFORM_RGBA` (blue), :data:`SUB_RGBA` (one per quadrotor, by index, cycling when
``n`` exceeds the palette), :data:`THRUST_RGBA` (red) and :data:`GHOST_RGBA` (translucent grey).

The pose helpers :func:`platform_pose`, :func:`sub_aircraft_poses`,
:func:`reference_platform_pose` and :func:`setpoint_poses` are what the system draws with, and
:func:`camera_pose` and :func:`follow_target` are how it points the camera; they are pure functions.

**The camera.** At initialization the camera looks at the AVA COM from a three-quarter view:
:data:`CAMERA_ELEVATION` (30°) above the horizon, from the azimuth :data:`CAMERA_AZIMUTH` (-135°:
behind the assembly's -x/-y quadrant), at the distance at which the assembly's bounding sphere
(:func:`assembly_radius`) spans :data:`CAMERA_FILL` (half) of Meshcat's 75° vertical field of view.
While the simulation runs, the camera target follows the AVA COM through a first-order lag
(:func:`follow_target`, time constant :data:`FOLLOW_TIME_CONSTANT`, 0.5 s) and the camera keeps its
offset (``Meshcat.SetCameraPose`` at each publish). That is live only: Meshcat's orbit target takes
no ``time_in_recording`` and its viewer re-aims the camera at that target on every render (so
animating the camera rig ``/Cameras/default`` would move the camera but keep it turned to the
initial target), hence a recording replays with the last camera pose, framed on the final target.
"""

from __future__ import annotations

import math
import re
import weakref
from pathlib import Path

import numpy as np
from pydrake.geometry import Box, Cylinder, Meshcat, MeshcatCone, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem

from .params import Assembly
from .rotations import quat_from_two_vectors, quaternion_object
from .state import (
    PAYLOAD_STATE_SIZE,
    REF_P,
    REF_Q,
    REFERENCE_SIZE,
    SUB_Q,
    SUB_STATE_SIZE,
    P,
    Q,
)

__all__ = [
    "PLATFORM_RGBA",
    "SUB_RGBA",
    "THRUST_RGBA",
    "GHOST_RGBA",
    "THRUST_ARROW_LENGTH",
    "sub_rgba",
    "platform_pose",
    "sub_aircraft_poses",
    "reference_platform_pose",
    "thrust_scales",
    "setpoint_poses",
    "assembly_radius",
    "camera_pose",
    "follow_target",
    "CAMERA_ELEVATION",
    "CAMERA_AZIMUTH",
    "CAMERA_FOV",
    "CAMERA_FILL",
    "CAMERA_PATH",
    "FOLLOW_TIME_CONSTANT",
    "SETPOINT_ALPHA",
    "SETPOINT_AXIS_LENGTH",
    "GROUND_RGBA",
    "MeshcatAssemblyVisualizer",
    "start_recording",
    "record_to_html",
]

# --------------------------------------------------------------------------- colours

PLATFORM_RGBA = Rgba(0.1, 0.3, 0.9, 1.0)
"""The payload platform (hub, arms, joint balls): blue."""

SUB_RGBA: list[Rgba] = [
    Rgba(1.0, 0.5, 0.0, 1.0),  # orange
    Rgba(0.1, 0.8, 0.2, 1.0),  # green
    Rgba(0.9, 0.1, 0.8, 1.0),  # magenta
    Rgba(0.0, 0.85, 0.9, 1.0),  # cyan
    Rgba(0.95, 0.9, 0.0, 1.0),  # yellow
    Rgba(0.5, 0.1, 0.9, 1.0),  # violet
    Rgba(0.55, 0.3, 0.05, 1.0),  # brown
    Rgba(0.0, 0.5, 0.5, 1.0),  # teal
]
"""One colour per quadrotor, by index (:func:`sub_rgba` cycles beyond the palette)."""

THRUST_RGBA = Rgba(0.9, 0.0, 0.0, 1.0)
"""The thrust arrows: red."""

GHOST_RGBA = Rgba(0.6, 0.6, 0.6, 0.3)
"""The reference ("ghost") platform: translucent grey."""

GROUND_RGBA = Rgba(0.55, 0.55, 0.5, 0.4)
"""The ground plane (``ground_height``): translucent, unsaturated grey."""

SETPOINT_ALPHA = 0.35
"""Opacity of each quadrotor's commanded-attitude ghost (drawn in the quadrotor's own colour)."""

SETPOINT_AXIS_LENGTH = 0.6
"""m: the commanded thrust axis (+z of q_WB_d) drawn from each quadrotor's joint centre."""

THRUST_ARROW_LENGTH = 1.0
"""m: a thrust arrow's length at ``thrust_max`` (it scales linearly with T_i / thrust_max)."""

# --------------------------------------------------------------------------- geometry sizes (m)

_HUB_THICKNESS = 0.03
_ARM_WIDTH, _ARM_THICKNESS = 0.04, 0.02
_JOINT_RADIUS = 0.035
# F450-class quadrotor: 0.45 m motor-to-motor diagonal, 10-inch (0.254 m) rotors.
_QUAD_DIAGONAL = 0.45
_QUAD_ARM_WIDTH, _QUAD_ARM_THICKNESS = 0.025, 0.015
_ROTOR_RADIUS, _ROTOR_THICKNESS, _ROTOR_HEIGHT = 0.127, 0.008, 0.03
_QUAD_BODY = (0.14, 0.09, 0.05)  # longer along body x (forward)
_SHAFT_RADIUS = 0.012
_HEAD_HEIGHT, _HEAD_RADIUS = 0.06, 0.03
_MIN_SCALE = 1e-3  # a zero scale makes a singular matrix in three.js
_GHOST_GROW = 1.15  # the setpoint ghost's arms are this much larger than the quadrotor's (no z-fighting)
_GROUND_SIDE, _GROUND_THICKNESS = 20.0, 0.01

# --------------------------------------------------------------------------- the camera

CAMERA_PATH = "/Cameras/default"
"""Meshcat's camera rig (its child ``rotated/<object>`` is the three.js camera; ``SetCameraPose`` sets both)."""

CAMERA_ELEVATION = math.radians(30.0)
"""rad above the horizon: high enough to see the platform's plane and the tilt of each quadrotor."""

CAMERA_AZIMUTH = math.radians(-135.0)
"""rad, from world +x about +z, of the camera seen from the target: the -x/-y diagonal (a chase view)."""

CAMERA_FOV = math.radians(75.0)
"""rad: the vertical field of view of Meshcat's perspective camera (three.js, Meshcat's default)."""

CAMERA_FILL = 0.5
"""Fraction of the vertical field of view the assembly's bounding sphere spans at the initial distance."""

FOLLOW_TIME_CONSTANT = 0.5
"""s: the camera target's first-order lag behind the AVA COM. Far slower than the 32 Hz publishing and the
position-estimate noise, so the view does not shake; fast against the trajectories (a 1 m/s flight lags
0.5 m, the assembly stays in view)."""


def sub_rgba(i: int) -> Rgba:
    """The colour of quadrotor ``i`` (0-based), cycling through :data:`SUB_RGBA`."""
    return SUB_RGBA[i % len(SUB_RGBA)]


# --------------------------------------------------------------------------- pose helpers


def _rotation(q: np.ndarray) -> RotationMatrix:
    return RotationMatrix(quaternion_object(q))


def platform_pose(assembly: Assembly, payload_state: np.ndarray) -> RigidTransform:
    """X_WP: the payload frame F2 (origin at the payload COM) in world.

    ``payload_state`` holds the AVA COM, so the origin is ``p_WC - R_WP h_c``.
    """
    x = np.asarray(payload_state, dtype=float)
    R_WP = _rotation(x[Q])
    return RigidTransform(R_WP, x[P] - R_WP.multiply(assembly.h_c))


def sub_aircraft_poses(assembly: Assembly, payload_state: np.ndarray, sub_states: np.ndarray) -> list[RigidTransform]:
    """X_WB_i of each quadrotor: at its joint centre ``p_WC + R_WP (h_i - h_c)``, attitude R_WB_i.

    ``sub_states`` is the 7n ``sub_states`` vector (or an [n, 7] array); only q_WB is read.
    """
    x = np.asarray(payload_state, dtype=float)
    subs = np.asarray(sub_states, dtype=float).reshape(assembly.n, SUB_STATE_SIZE)
    R_WP = _rotation(x[Q])
    p_joints = x[P] + (R_WP.matrix() @ assembly.l_P.T).T
    return [RigidTransform(_rotation(subs[i, SUB_Q]), p_joints[i]) for i in range(assembly.n)]


def reference_platform_pose(assembly: Assembly, reference: np.ndarray) -> RigidTransform:
    """The payload frame where the 19-vector ``reference`` wants it: ``p_d - R_d h_c``, attitude R_d."""
    r = np.asarray(reference, dtype=float)
    R_WD = _rotation(r[REF_Q])
    return RigidTransform(R_WD, r[REF_P] - R_WD.multiply(assembly.h_c))


def setpoint_poses(
    assembly: Assembly, payload_state: np.ndarray, attitude_setpoint: np.ndarray
) -> list[RigidTransform]:
    """The commanded pose of each quadrotor: at its joint centre (as :func:`sub_aircraft_poses`), attitude q_WB_d.

    ``attitude_setpoint`` is the 4n vector of commanded attitudes (w, x, y, z per quadrotor; world ENU,
    body FLU), the layout of the CAN bridge's ``attitude_command`` input; each is normalised.
    """
    x = np.asarray(payload_state, dtype=float)
    q_d = np.asarray(attitude_setpoint, dtype=float).reshape(assembly.n, 4)
    p_joints = x[P] + (_rotation(x[Q]).matrix() @ assembly.l_P.T).T
    return [RigidTransform(_rotation(q_d[i] / np.linalg.norm(q_d[i])), p_joints[i]) for i in range(assembly.n)]


def assembly_radius(assembly: Assembly) -> float:
    """m: the radius about the AVA COM of a sphere holding every joint centre and its quadrotor's rotors.

    ``max_i |h_i - h_c| + 0.225`` (half of the F450's 0.45 m diagonal; a quadrotor turns about its joint)."""
    return float(np.max(np.linalg.norm(assembly.l_P, axis=1)) + 0.5 * _QUAD_DIAGONAL)


def camera_pose(
    assembly: Assembly,
    p_target: np.ndarray,
    elevation: float = CAMERA_ELEVATION,
    azimuth: float = CAMERA_AZIMUTH,
) -> tuple[np.ndarray, np.ndarray]:
    """(p_WCam, p_WT), m, world ENU: where the visualizer puts the camera to look at ``p_target``.

    The camera sits ``d = assembly_radius / sin(CAMERA_FILL * CAMERA_FOV / 2)`` from the target (so the
    bounding sphere spans ``CAMERA_FILL`` of the vertical field of view) along the unit vector
    ``(cos(el) cos(az), cos(el) sin(az), sin(el))``; these are the arguments of ``Meshcat.SetCameraPose``.
    """
    target = np.asarray(p_target, dtype=float).copy()
    d = assembly_radius(assembly) / math.sin(0.5 * CAMERA_FILL * CAMERA_FOV)
    u = np.array(
        [math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth), math.sin(elevation)]
    )
    return target + d * u, target


def follow_target(target: np.ndarray, p: np.ndarray, period: float, time_constant: float) -> np.ndarray:
    """One publish step of the camera target's first-order lag behind ``p`` (m), exact for ``p`` held over the step.

    ``target + (1 - exp(-period / time_constant)) (p - target)``; a ``time_constant`` of 0 jumps to ``p``.
    """
    target = np.asarray(target, dtype=float)
    a = 1.0 if time_constant <= 0.0 else -math.expm1(-period / time_constant)
    return target + a * (np.asarray(p, dtype=float) - target)


def thrust_scales(assembly: Assembly, thrust: np.ndarray) -> np.ndarray:
    """T_i / thrust_max_i, clipped to [1e-3, 2] (the arrows' z scale; 1 means ``THRUST_ARROW_LENGTH``)."""
    return _scales(np.asarray(thrust, dtype=float), assembly.thrust_max)


def _scales(thrust: np.ndarray, thrust_max: np.ndarray) -> np.ndarray:
    return np.clip(np.nan_to_num(thrust / thrust_max, nan=0.0), _MIN_SCALE, 2.0)


# --------------------------------------------------------------------------- the system


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]", "_", name)


class MeshcatAssemblyVisualizer(LeafSystem):
    """Draws an AVA in Meshcat: platform, quadrotors, thrust arrows, (optionally) the reference and setpoints.

    .. pydrake_system::

        name: MeshcatAssemblyVisualizer
        input_ports:
        - payload_state
        - sub_states
        - thrust
        - reference (optional)
        - attitude_setpoint (optional)

    Input ports:
      - ``payload_state`` (13): the AVA COM position (m, world ENU), payload attitude q_WP
        (w, x, y, z), velocities (unused); layout in ``ava_drake.state``. On hardware
        (``plant="can"``, ``sil=False``) this is the FMU's estimate. Required.
      - ``sub_states`` (7n): each quadrotor's ``sub_state``; only q_WB (body FLU, thrust
        along +z, world) is read. On hardware: the attitudes the nodes report over CAN. Required.
      - ``thrust`` (n): T_i, N; each arrow is ``THRUST_ARROW_LENGTH`` m long at the
        quadrotor's ``thrust_max``. Required.
      - ``reference`` (19): the desired payload motion; only p_d (m, world; the desired AVA
        COM) and q_WD are read. Optional: when connected, a translucent grey "ghost"
        platform shows the reference pose; when not, the ghost is hidden.
      - ``attitude_setpoint`` (4n): each quadrotor's commanded attitude q_WB_d (w, x, y, z;
        world ENU, body FLU; normalised here), the layout of the CAN bridge's ``attitude_command``.
        Optional: when connected, each quadrotor gets a translucent ghost in its own colour
        (:data:`SETPOINT_ALPHA`) with its commanded thrust axis (:data:`SETPOINT_AXIS_LENGTH` m
        along +z of q_WB_d), at its joint centre (:func:`setpoint_poses`), so the reported and the
        commanded attitude are seen side by side; when not, the ghosts are hidden.

    Output ports: none.

    State: discrete, 6: the camera target (m, world; the AVA COM through the first-order lag
    :func:`follow_target`) and the initial target. Updated at initialization (both set to the
    AVA COM) and every ``period`` s (the publish at t_k runs first and draws the step the update
    at t_k stores, so the drawn target at t_k is ``follow_target`` with the AVA COM at t_k); held
    while the payload state is non-finite, and when ``follow`` is False.

    Events: a publish at initialization (which first deletes ``/<prefix>``, creates the
    geometry once per simulation and, with ``camera``, sets the initial camera by
    ``Meshcat.SetCameraPose(*camera_pose(assembly, p_WC(0)))``), a periodic publish every
    ``period`` s and a forced publish (``ForcedPublish``; it draws on the geometry of the last
    initialization). Each publish sets transforms and properties with ``time_in_recording = t``
    (see :func:`start_recording`); with ``camera`` and ``follow`` it calls
    ``SetCameraPose(*camera_pose(assembly, target))``, so the camera keeps its offset from the
    lagging target. That is live only (Meshcat cannot record the orbit target): a recording
    replays with the last camera pose. A non-finite payload or quadrotor state is
    skipped (the last drawn pose stays) so that a diverging run still records up to its end.

    Arguments: ``camera`` (default True) sets the initial view; ``follow`` (default True) makes the
    target follow with time constant ``follow_time_constant`` (s, default :data:`FOLLOW_TIME_CONSTANT`;
    0 follows rigidly). While following, each publish puts the camera back at its offset (a user's
    orbit or zoom lasts one period); pass ``follow=False`` to orbit freely.
    ``ground_height`` (m, world z; None: no ground) draws a 20 m square translucent ground plane
    (:data:`GROUND_RGBA`) with its top face at that height.

    Meshcat paths (attributes): ``platform_path`` (payload frame F2, origin at the payload
    COM), ``sub_paths[i]`` (body frame of quadrotor i at its joint centre),
    ``thrust_paths[i]`` (child of ``sub_paths[i]``; its ``scale`` is [1, 1, T_i/thrust_max]),
    ``ghost_path``, ``setpoint_paths[i]`` (the commanded pose of quadrotor i),
    ``ground_path``.
    """

    def __init__(
        self,
        meshcat: Meshcat,
        assembly: Assembly,
        period: float = 1 / 32,
        prefix: str = "ava",
        *,
        camera: bool = True,
        follow: bool = True,
        follow_time_constant: float = FOLLOW_TIME_CONSTANT,
        ground_height: float | None = None,
    ):
        super().__init__()
        if not (isinstance(period, (int, float)) and math.isfinite(period) and period > 0):
            raise ValueError(f"period = {period!r}: must be a finite number of seconds > 0")
        if not (math.isfinite(follow_time_constant) and follow_time_constant >= 0):
            raise ValueError(f"follow_time_constant = {follow_time_constant!r}: must be a finite number of s >= 0")
        if ground_height is not None and not math.isfinite(ground_height):
            raise ValueError(f"ground_height = {ground_height!r}: must be finite (m) or None")
        self.meshcat = meshcat
        self.assembly = assembly
        self.period = float(period)
        self.camera = bool(camera)
        self.follow = bool(follow)
        self.follow_time_constant = float(follow_time_constant)
        self.ground_height = None if ground_height is None else float(ground_height)
        n = assembly.n
        self.n = n
        root = "/" + prefix.strip("/")
        self.prefix = root
        names = [_safe_name(s.name) for s in assembly.subs]
        if len(set(names)) != n or {"platform", "ghost", "setpoint", "ground"} & set(names):
            names = [f"sub{i}" for i in range(n)]
        self.platform_path = f"{root}/platform"
        self.ghost_path = f"{root}/ghost"
        self.ground_path = f"{root}/ground"
        self.sub_paths = [f"{root}/{name}" for name in names]
        self.setpoint_paths = [f"{root}/setpoint/{name}" for name in names]
        self.thrust_paths = [f"{p}/thrust" for p in self.sub_paths]
        self._head_paths = [f"{p}/thrust_head" for p in self.sub_paths]
        self._R_head = RotationMatrix.MakeXRotation(math.pi)  # the cone's apex points along +z
        self._thrust_max = assembly.thrust_max

        self._payload_port = self.DeclareVectorInputPort("payload_state", PAYLOAD_STATE_SIZE)
        self._sub_port = self.DeclareVectorInputPort("sub_states", SUB_STATE_SIZE * n)
        self._thrust_port = self.DeclareVectorInputPort("thrust", n)
        self._reference_port = self.DeclareVectorInputPort("reference", REFERENCE_SIZE)
        self._setpoint_port = self.DeclareVectorInputPort("attitude_setpoint", 4 * n)
        self._target = self.DeclareDiscreteState(6)  # camera target, initial target (m, world)
        self.DeclareInitializationDiscreteUpdateEvent(self._init_target)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update_target)
        self.DeclareInitializationPublishEvent(self._initialize)
        self.DeclarePeriodicPublishEvent(self.period, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)

    # ------------------------------------------------------------------ the camera target

    def camera_target(self, context) -> np.ndarray:
        """m, world: the camera target after the last periodic update (the AVA COM through the lag).

        A publish at t_k comes before the update due at t_k, so it draws ``follow_target`` of this and
        the AVA COM at t_k: after ``AdvanceTo(t_k)`` this is the target drawn at t_(k-1)."""
        return context.get_discrete_state(self._target).get_value()[0:3].copy()

    def _com(self, context) -> np.ndarray | None:
        p = self._payload_port.Eval(context)[P]
        return p if np.all(np.isfinite(p)) else None

    def _init_target(self, context, discrete_state) -> None:
        p = self._com(context)
        if p is not None:
            discrete_state.get_mutable_vector(self._target).SetFromVector(np.concatenate([p, p]))

    def _update_target(self, context, discrete_state) -> None:
        p = self._com(context)
        if p is None or not self.follow:
            return
        xd = context.get_discrete_state(self._target).get_value()
        target = follow_target(xd[0:3], p, self.period, self.follow_time_constant)
        discrete_state.get_mutable_vector(self._target).SetFromVector(np.concatenate([target, xd[3:6]]))

    # ------------------------------------------------------------------ geometry (once)

    def _add_platform(self, path: str, rgba: Rgba) -> None:
        mc = self.meshcat
        h_P = self.assembly.h_P  # joint centres from the payload COM = the F2 origin
        reach = np.linalg.norm(h_P, axis=1)
        hub_radius = float(np.clip(0.25 * reach[reach > 1e-6].min(), 0.05, 0.15)) if np.any(reach > 1e-6) else 0.1
        mc.SetObject(f"{path}/hub", Cylinder(hub_radius, _HUB_THICKNESS), rgba)
        for i, h in enumerate(h_P):
            mc.SetObject(f"{path}/joint{i}", Sphere(_JOINT_RADIUS), rgba)
            mc.SetTransform(f"{path}/joint{i}", RigidTransform(h))
            if reach[i] < 1e-6:
                continue
            R = _rotation(quat_from_two_vectors(np.array([1.0, 0.0, 0.0]), h))
            mc.SetObject(f"{path}/arm{i}", Box(float(reach[i]), _ARM_WIDTH, _ARM_THICKNESS), rgba)
            mc.SetTransform(f"{path}/arm{i}", RigidTransform(R, 0.5 * h))

    def _add_quadrotor(self, i: int) -> None:
        mc, path, rgba = self.meshcat, self.sub_paths[i], sub_rgba(i)
        mc.SetObject(f"{path}/body", Box(*_QUAD_BODY), rgba)
        r = 0.5 * _QUAD_DIAGONAL / math.sqrt(2.0)  # motor offset along body x and y
        for k, yaw in enumerate((math.pi / 4, -math.pi / 4)):
            mc.SetObject(f"{path}/arm{k}", Box(_QUAD_DIAGONAL, _QUAD_ARM_WIDTH, _QUAD_ARM_THICKNESS), rgba)
            mc.SetTransform(f"{path}/arm{k}", RigidTransform(RotationMatrix.MakeZRotation(yaw), np.zeros(3)))
        for k, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, -1), (-1, 1))):
            mc.SetObject(f"{path}/rotor{k}", Cylinder(_ROTOR_RADIUS, _ROTOR_THICKNESS), rgba)
            mc.SetTransform(f"{path}/rotor{k}", RigidTransform(np.array([sx * r, sy * r, _ROTOR_HEIGHT])))
        # The arrow: a unit-length shaft with its base at the origin, scaled along z by its parent.
        shaft = f"{self.thrust_paths[i]}/shaft"
        mc.SetObject(shaft, Cylinder(_SHAFT_RADIUS, THRUST_ARROW_LENGTH), THRUST_RGBA)
        mc.SetTransform(shaft, RigidTransform(np.array([0.0, 0.0, 0.5 * THRUST_ARROW_LENGTH])))
        mc.SetObject(self._head_paths[i], MeshcatCone(_HEAD_HEIGHT, _HEAD_RADIUS, _HEAD_RADIUS), THRUST_RGBA)

    def _add_setpoint_ghost(self, i: int) -> None:
        mc, path, c = self.meshcat, self.setpoint_paths[i], sub_rgba(i)
        rgba = Rgba(c.r(), c.g(), c.b(), SETPOINT_ALPHA)
        g = _GHOST_GROW
        for k, yaw in enumerate((math.pi / 4, -math.pi / 4)):
            arm = Box(g * _QUAD_DIAGONAL, g * _QUAD_ARM_WIDTH, g * _QUAD_ARM_THICKNESS)
            mc.SetObject(f"{path}/arm{k}", arm, rgba)
            mc.SetTransform(f"{path}/arm{k}", RigidTransform(RotationMatrix.MakeZRotation(yaw), np.zeros(3)))
        mc.SetObject(f"{path}/axis", Cylinder(0.5 * _SHAFT_RADIUS, SETPOINT_AXIS_LENGTH), rgba)
        mc.SetTransform(f"{path}/axis", RigidTransform(np.array([0.0, 0.0, 0.5 * SETPOINT_AXIS_LENGTH])))

    def _create_geometry(self) -> None:
        mc = self.meshcat
        mc.Delete(self.prefix)
        self._add_platform(self.platform_path, PLATFORM_RGBA)
        self._add_platform(self.ghost_path, GHOST_RGBA)
        for i in range(self.n):
            self._add_quadrotor(i)
            self._add_setpoint_ghost(i)
        if self.ground_height is not None:
            mc.SetObject(self.ground_path, Box(_GROUND_SIDE, _GROUND_SIDE, _GROUND_THICKNESS), GROUND_RGBA)
            p = np.array([0.0, 0.0, self.ground_height - 0.5 * _GROUND_THICKNESS])
            mc.SetTransform(self.ground_path, RigidTransform(p))

    # ------------------------------------------------------------------ events

    def _initialize(self, context) -> None:
        self._create_geometry()
        if self.camera and self._com(context) is not None:
            self.meshcat.SetCameraPose(*camera_pose(self.assembly, self.camera_target(context)))
        self._publish(context)

    def _publish(self, context) -> None:
        mc, t = self.meshcat, context.get_time()
        x = self._payload_port.Eval(context)
        subs = self._sub_port.Eval(context).reshape(self.n, SUB_STATE_SIZE)
        scales = _scales(self._thrust_port.Eval(context), self._thrust_max)
        finite_payload = bool(np.all(np.isfinite(x)) and np.linalg.norm(x[Q]) > 1e-12)
        if finite_payload:
            mc.SetTransform(self.platform_path, platform_pose(self.assembly, x), time_in_recording=t)
            q = subs[:, SUB_Q]
            ok = np.all(np.isfinite(q), axis=1) & (np.linalg.norm(q, axis=1) > 1e-12)
            subs = subs.copy()
            subs[~ok, SUB_Q] = (1.0, 0.0, 0.0, 0.0)  # drawn nowhere: skipped below
            for i, X_WB in enumerate(sub_aircraft_poses(self.assembly, x, subs)):
                if ok[i]:
                    mc.SetTransform(self.sub_paths[i], X_WB, time_in_recording=t)
        for i in range(self.n):
            s = float(scales[i])
            mc.SetProperty(self.thrust_paths[i], "scale", [1.0, 1.0, s], time_in_recording=t)
            p_head = np.array([0.0, 0.0, s * THRUST_ARROW_LENGTH + _HEAD_HEIGHT])
            mc.SetTransform(self._head_paths[i], RigidTransform(self._R_head, p_head), time_in_recording=t)
        connected = self._reference_port.HasValue(context)
        mc.SetProperty(self.ghost_path, "visible", connected, time_in_recording=t)
        if connected:
            ref = self._reference_port.Eval(context)
            if np.all(np.isfinite(ref)) and np.linalg.norm(ref[REF_Q]) > 1e-12:
                mc.SetTransform(self.ghost_path, reference_platform_pose(self.assembly, ref), time_in_recording=t)
        self._publish_setpoints(context, x if finite_payload else None, t)
        if self.camera and self.follow and finite_payload:
            # Drake publishes at t_k before it runs the discrete update due at t_k, so the state holds the
            # target of t_(k-1): draw the step the update at t_k is about to store. SetCameraPose is live only
            # (Meshcat cannot animate the orbit target, and its viewer re-aims the camera at that target on
            # every render), so a recording keeps the last pose: framed on the target at the end.
            target = follow_target(self.camera_target(context), x[P], self.period, self.follow_time_constant)
            mc.SetCameraPose(*camera_pose(self.assembly, target))

    def _publish_setpoints(self, context, x: np.ndarray | None, t: float) -> None:
        mc = self.meshcat
        connected = self._setpoint_port.HasValue(context)
        for path in self.setpoint_paths:
            mc.SetProperty(path, "visible", connected, time_in_recording=t)
        if not connected or x is None:
            return
        q_d = self._setpoint_port.Eval(context).reshape(self.n, 4)
        ok = np.all(np.isfinite(q_d), axis=1) & (np.linalg.norm(q_d, axis=1) > 1e-12)
        q_d = np.where(ok[:, None], q_d, np.array([1.0, 0.0, 0.0, 0.0]))  # drawn nowhere: skipped below
        for i, X in enumerate(setpoint_poses(self.assembly, x, q_d)):
            if ok[i]:
                mc.SetTransform(self.setpoint_paths[i], X, time_in_recording=t)


# --------------------------------------------------------------------------- recording

_RECORDING: weakref.WeakSet[Meshcat] = weakref.WeakSet()


def start_recording(meshcat: Meshcat, fps: float = 32) -> None:
    """Start a Meshcat recording at ``fps`` frames per second (replacing any earlier one).

    Call it before the simulation's first publish; :func:`record_to_html` needs it.
    """
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps = {fps!r}: must be a finite number of frames per second > 0")
    meshcat.StartRecording(frames_per_second=float(fps))
    _RECORDING.add(meshcat)


def record_to_html(meshcat: Meshcat, path: str | Path) -> Path:
    """Stop the recording, publish it to ``meshcat`` and write ``meshcat.StaticHtml()`` to ``path``.

    The file is self-contained (about 2 MB of viewer code plus the scene and animation) and
    plays the animation when opened. Raises RuntimeError when no recording was started on
    this ``meshcat`` with :func:`start_recording` (Meshcat offers no way to ask whether
    ``StartRecording`` was called directly).
    """
    if meshcat not in _RECORDING:
        raise RuntimeError(
            "record_to_html: no recording was started on this Meshcat; call "
            "ava_drake.visualization.start_recording(meshcat) before simulating"
        )
    meshcat.StopRecording()
    meshcat.PublishRecording()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(meshcat.StaticHtml(), encoding="utf-8")
    return out
