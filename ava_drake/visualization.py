"""Meshcat visualisation of an AVA: the payload platform, the quadrotors and their thrusts.

:class:`MeshcatAssemblyVisualizer` is a Drake ``LeafSystem`` that draws the assembly from
primitives (no mesh files) and moves it by periodic publish events; every transform and
property it sets carries ``time_in_recording``, so a Meshcat recording captures the motion.
:func:`start_recording` and :func:`record_to_html` wrap Meshcat's recording into a single
self-contained HTML file.

The colours are saturated and distinct so that a screenshot can be searched by pixel:
:data:`PLATFORM_RGBA` (blue), :data:`SUB_RGBA` (one per quadrotor, by index, cycling when
``n`` exceeds the palette), :data:`THRUST_RGBA` (red) and :data:`GHOST_RGBA` (translucent grey).

The pose helpers :func:`platform_pose`, :func:`sub_aircraft_poses` and
:func:`reference_platform_pose` are what the system draws with; they are pure functions.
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


def thrust_scales(assembly: Assembly, thrust: np.ndarray) -> np.ndarray:
    """T_i / thrust_max_i, clipped to [1e-3, 2] (the arrows' z scale; 1 means ``THRUST_ARROW_LENGTH``)."""
    return _scales(np.asarray(thrust, dtype=float), assembly.thrust_max)


def _scales(thrust: np.ndarray, thrust_max: np.ndarray) -> np.ndarray:
    return np.clip(np.nan_to_num(thrust / thrust_max, nan=0.0), _MIN_SCALE, 2.0)


# --------------------------------------------------------------------------- the system


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]", "_", name)


class MeshcatAssemblyVisualizer(LeafSystem):
    """Draws an AVA in Meshcat: platform, quadrotors, thrust arrows and (optionally) the reference.

    .. pydrake_system::

        name: MeshcatAssemblyVisualizer
        input_ports:
        - payload_state
        - sub_states
        - thrust
        - reference (optional)

    Input ports:
      - ``payload_state`` (13): the AVA COM position (m, world ENU), payload attitude q_WP
        (w, x, y, z), velocities (unused); layout in ``ava_drake.state``. Required.
      - ``sub_states`` (7n): each quadrotor's ``sub_state``; only q_WB (body FLU, thrust
        along +z, world) is read. Required.
      - ``thrust`` (n): T_i, N; each arrow is ``THRUST_ARROW_LENGTH`` m long at the
        quadrotor's ``thrust_max``. Required.
      - ``reference`` (19): the desired payload motion; only p_d (m, world; the desired AVA
        COM) and q_WD are read. Optional: when connected, a translucent grey "ghost"
        platform shows the reference pose; when not, the ghost is hidden.

    Output ports: none.

    Events: a publish at initialization (which first deletes ``/<prefix>`` and creates the
    geometry, once per simulation), a periodic publish every ``period`` s and a forced
    publish (``ForcedPublish``; it draws on the geometry of the last initialization). Each publish
    sets transforms and properties with ``time_in_recording = t`` (see
    :func:`start_recording`). A non-finite payload or quadrotor state is skipped (the last
    drawn pose stays) so that a diverging run still records up to its end.

    Meshcat paths (attributes): ``platform_path`` (payload frame F2, origin at the payload
    COM), ``sub_paths[i]`` (body frame of quadrotor i at its joint centre),
    ``thrust_paths[i]`` (child of ``sub_paths[i]``; its ``scale`` is [1, 1, T_i/thrust_max]),
    ``ghost_path``.
    """

    def __init__(self, meshcat: Meshcat, assembly: Assembly, period: float = 1 / 32, prefix: str = "ava"):
        super().__init__()
        if not (isinstance(period, (int, float)) and math.isfinite(period) and period > 0):
            raise ValueError(f"period = {period!r}: must be a finite number of seconds > 0")
        self.meshcat = meshcat
        self.assembly = assembly
        self.period = float(period)
        n = assembly.n
        self.n = n
        root = "/" + prefix.strip("/")
        self.prefix = root
        names = [_safe_name(s.name) for s in assembly.subs]
        if len(set(names)) != n or {"platform", "ghost"} & set(names):
            names = [f"sub{i}" for i in range(n)]
        self.platform_path = f"{root}/platform"
        self.ghost_path = f"{root}/ghost"
        self.sub_paths = [f"{root}/{name}" for name in names]
        self.thrust_paths = [f"{p}/thrust" for p in self.sub_paths]
        self._head_paths = [f"{p}/thrust_head" for p in self.sub_paths]
        self._R_head = RotationMatrix.MakeXRotation(math.pi)  # the cone's apex points along +z
        self._thrust_max = assembly.thrust_max

        self._payload_port = self.DeclareVectorInputPort("payload_state", PAYLOAD_STATE_SIZE)
        self._sub_port = self.DeclareVectorInputPort("sub_states", SUB_STATE_SIZE * n)
        self._thrust_port = self.DeclareVectorInputPort("thrust", n)
        self._reference_port = self.DeclareVectorInputPort("reference", REFERENCE_SIZE)
        self.DeclareInitializationPublishEvent(self._initialize)
        self.DeclarePeriodicPublishEvent(self.period, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)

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

    def _create_geometry(self) -> None:
        self.meshcat.Delete(self.prefix)
        self._add_platform(self.platform_path, PLATFORM_RGBA)
        self._add_platform(self.ghost_path, GHOST_RGBA)
        for i in range(self.n):
            self._add_quadrotor(i)

    # ------------------------------------------------------------------ events

    def _initialize(self, context) -> None:
        self._create_geometry()
        self._publish(context)

    def _publish(self, context) -> None:
        mc, t = self.meshcat, context.get_time()
        x = self._payload_port.Eval(context)
        subs = self._sub_port.Eval(context).reshape(self.n, SUB_STATE_SIZE)
        scales = _scales(self._thrust_port.Eval(context), self._thrust_max)
        if np.all(np.isfinite(x)) and np.linalg.norm(x[Q]) > 1e-12:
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
