"""Tests of ava_drake.visualization.

Meshcat has no getter for transforms, so the recorded scene is read back from the HTML that
``record_to_html`` writes: ``StaticHtml`` embeds every command (set_object, set_transform,
set_property, set_animation) as base64 msgpack, decoded here by a minimal msgpack reader.
The pose helpers the system draws with are checked against hand-computed poses. The camera
is read back the same way: ``SetCameraPose`` leaves a ``set_property`` of the three.js camera's
position (Meshcat's y-up frame) and a ``set_target`` in the served scene, and the follow is the
animation track of the camera rig ``/Cameras/default``.
"""

from __future__ import annotations

import base64
import math
import re
import struct

import numpy as np
import pytest
from pydrake.geometry import Meshcat
from pydrake.math import RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from ava_drake.params import load_assembly
from ava_drake.rotations import quat_to_rotmat, rotmat_to_quat, rpy_to_rotmat
from ava_drake.scenarios import load_scenario
from ava_drake.state import PAYLOAD_STATE_SIZE, REFERENCE_SIZE, SUB_STATE_SIZE
from ava_drake.visualization import (
    CAMERA_AZIMUTH,
    CAMERA_ELEVATION,
    CAMERA_FILL,
    CAMERA_FOV,
    CAMERA_PATH,
    FOLLOW_TIME_CONSTANT,
    GHOST_RGBA,
    PLATFORM_RGBA,
    SETPOINT_ALPHA,
    SUB_RGBA,
    THRUST_RGBA,
    MeshcatAssemblyVisualizer,
    assembly_radius,
    camera_pose,
    follow_target,
    platform_pose,
    record_to_html,
    reference_platform_pose,
    setpoint_poses,
    start_recording,
    sub_aircraft_poses,
    sub_rgba,
    thrust_scales,
)
from diagrams import run_simulation
from diagrams.builder import build_diagram
from diagrams.can_plant import PayloadStateSource

TILT = math.radians(20.0)  # quadrotor 0 rolled about its body x
FPS = 32
T_END = 0.5


@pytest.fixture(scope="module")
def assembly():
    # The prototype is symmetric (h_c = 0); an off-centre added mass makes h_c != 0 so the
    # payload-origin offset p_WC - R_WP h_c is exercised.
    asm = load_assembly("prototype").with_added_mass(0.8, np.array([0.12, -0.05, 0.03]))
    assert np.linalg.norm(asm.h_c) > 0.01
    return asm


# --------------------------------------------------------------------------- a minimal msgpack reader


def _unpack(b: bytes, i: int = 0):
    c = b[i]
    i += 1
    if c <= 0x7F:
        return c, i
    if c >= 0xE0:
        return c - 0x100, i
    if 0x80 <= c <= 0x8F:
        return _map(b, i, c & 0x0F)
    if 0x90 <= c <= 0x9F:
        return _arr(b, i, c & 0x0F)
    if 0xA0 <= c <= 0xBF:
        n = c & 0x1F
        return b[i : i + n].decode(), i + n
    if c in (0xC0, 0xC2, 0xC3):
        return {0xC0: None, 0xC2: False, 0xC3: True}[c], i
    scalars = {0xCA: ">f", 0xCB: ">d", 0xCC: ">B", 0xCD: ">H", 0xCE: ">I", 0xCF: ">Q",
               0xD0: ">b", 0xD1: ">h", 0xD2: ">i", 0xD3: ">q"}  # fmt: skip
    if c in scalars:
        return struct.unpack_from(scalars[c], b, i)[0], i + struct.calcsize(scalars[c])
    sized = {0xC4: ">B", 0xC5: ">H", 0xC6: ">I", 0xD9: ">B", 0xDA: ">H", 0xDB: ">I", 0xDC: ">H",
             0xDD: ">I", 0xDE: ">H", 0xDF: ">I", 0xC7: ">B", 0xC8: ">H", 0xC9: ">I"}  # fmt: skip
    if c in sized:
        n = struct.unpack_from(sized[c], b, i)[0]
        i += struct.calcsize(sized[c])
        if c in (0xC4, 0xC5, 0xC6):
            return bytes(b[i : i + n]), i + n
        if c in (0xD9, 0xDA, 0xDB):
            return b[i : i + n].decode(), i + n
        if c in (0xDC, 0xDD):
            return _arr(b, i, n)
        if c in (0xDE, 0xDF):
            return _map(b, i, n)
        return ("ext", b[i], bytes(b[i + 1 : i + 1 + n])), i + 1 + n
    fixext = {0xD4: 1, 0xD5: 2, 0xD6: 4, 0xD7: 8, 0xD8: 16}
    if c in fixext:
        n = fixext[c]
        return ("ext", b[i], bytes(b[i + 1 : i + 1 + n])), i + 1 + n
    raise ValueError(f"msgpack byte 0x{c:02x} at {i - 1} not handled")


def _arr(b, i, n):
    out = []
    for _ in range(n):
        v, i = _unpack(b, i)
        out.append(v)
    return out, i


def _map(b, i, n):
    out = {}
    for _ in range(n):
        k, i = _unpack(b, i)
        out[k], i = _unpack(b, i)
    return out, i


def html_commands(html: str) -> list[dict]:
    payloads = re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"', html)
    return [_unpack(base64.b64decode(p))[0] for p in payloads]


def animation_tracks(commands: list[dict]) -> dict[tuple[str, str], dict[int, object]]:
    """{(path, track name): {frame: value}} of the (last) set_animation command."""
    anims = [c for c in commands if c.get("type") == "set_animation"]
    assert anims, "no set_animation command in the HTML"
    out = {}
    for a in anims[-1]["animations"]:
        for track in a["clip"]["tracks"]:
            out[(a["path"], track["name"])] = {k["time"]: k["value"] for k in track["keys"]}
    return out


def colour_int(rgba) -> int:
    r, g, b = (int(255 * v) for v in (rgba.r(), rgba.g(), rgba.b()))  # Drake truncates
    return (r << 16) | (g << 8) | b


# --------------------------------------------------------------------------- a known, moving pose


def yaw_quat(psi: float) -> np.ndarray:
    return rotmat_to_quat(rpy_to_rotmat(np.array([0.0, 0.0, psi])))


def scene(t: float, n: int) -> dict[str, np.ndarray]:
    """Payload yawing at 0.6 rad/s from 30 deg and moving along x; quadrotor 0 rolled 20 deg,
    the others level but yawed with the payload; thrusts ramping; a fixed reference."""
    psi = math.radians(30.0) + 0.6 * t
    x = np.zeros(PAYLOAD_STATE_SIZE)
    x[0:3] = [0.2 * t, -0.1, 1.0]
    x[3:7] = yaw_quat(psi)
    subs = np.zeros((n, SUB_STATE_SIZE))
    subs[:, 0:4] = yaw_quat(psi)
    subs[0, 0:4] = rotmat_to_quat(rpy_to_rotmat(np.array([TILT, 0.0, psi])))
    thrust = 10.0 * (1.0 + np.arange(n)) + 4.0 * t
    ref = np.zeros(REFERENCE_SIZE)
    ref[0:3] = [0.5, 0.25, 1.5]
    ref[9:13] = yaw_quat(math.radians(-45.0))
    # commanded attitudes: quadrotor i pitched (i + 1) * 5 deg, yawed with the payload; scaled by 2 (not unit)
    q_d = np.array([2.0 * rotmat_to_quat(rpy_to_rotmat(np.array([0.0, math.radians(5.0 * (i + 1)), psi])))
                    for i in range(n)])  # fmt: skip
    return {"payload_state": x, "sub_states": subs.ravel(), "thrust": thrust, "reference": ref,
            "attitude_setpoint": q_d.ravel()}  # fmt: skip


class SceneSource(LeafSystem):
    """Outputs :func:`scene` (t) on four ports named like the visualizer's inputs."""

    def __init__(self, n: int):
        super().__init__()
        self.n = n
        sizes = {"payload_state": PAYLOAD_STATE_SIZE, "sub_states": SUB_STATE_SIZE * n, "thrust": n,
                 "reference": REFERENCE_SIZE, "attitude_setpoint": 4 * n}  # fmt: skip
        for name, size in sizes.items():
            self.DeclareVectorOutputPort(name, BasicVector(size), self._calc(name),
                                         prerequisites_of_calc={self.time_ticket()})  # fmt: skip

    def _calc(self, name):
        def calc(context, output):
            output.SetFromVector(scene(context.get_time(), self.n)[name])

        return calc


def run_recorded(assembly, tmp_path, connect_reference: bool = True, connect_setpoint: bool = True, **kwargs):
    meshcat = Meshcat()
    builder = DiagramBuilder()
    viz = builder.AddSystem(MeshcatAssemblyVisualizer(meshcat, assembly, period=1 / FPS, prefix="ava", **kwargs))
    src = builder.AddSystem(SceneSource(assembly.n))
    names = ("payload_state", "sub_states", "thrust") + (("reference",) if connect_reference else ())
    for name in names + (("attitude_setpoint",) if connect_setpoint else ()):
        builder.Connect(src.GetOutputPort(name), viz.GetInputPort(name))
    simulator = Simulator(builder.Build())
    start_recording(meshcat, fps=FPS)
    simulator.AdvanceTo(T_END)
    out = record_to_html(meshcat, tmp_path / "html" / "ava.html")
    return viz, out


# --------------------------------------------------------------------------- pure pose helpers


def test_sub_aircraft_poses_match_hand_computed_joint_centres(assembly):
    # payload yawed by exactly 90 deg: R_WP = [[0,-1,0],[1,0,0],[0,0,1]]
    R_WP = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    p_WC = np.array([1.0, 2.0, 3.0])
    x = np.zeros(PAYLOAD_STATE_SIZE)
    x[0:3] = p_WC
    x[3:7] = [math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)]
    subs = np.tile([1.0, 0, 0, 0, 0, 0, 0], assembly.n)
    subs[0:4] = [math.cos(TILT / 2), math.sin(TILT / 2), 0.0, 0.0]  # quadrotor 0 rolled 20 deg about world x
    R_tilt = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(TILT), -math.sin(TILT)], [0.0, math.sin(TILT), math.cos(TILT)]])

    poses = sub_aircraft_poses(assembly, x, subs)
    assert len(poses) == assembly.n == 3
    for i, X in enumerate(poses):
        expected = p_WC + R_WP @ (assembly.subs[i].h_P - assembly.h_c)
        np.testing.assert_allclose(X.translation(), expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(X.rotation().matrix(), R_tilt if i == 0 else np.eye(3), rtol=0, atol=1e-12)
    # quadrotor 0's thrust axis (body +z) in world
    np.testing.assert_allclose(poses[0].rotation().matrix()[:, 2], [0.0, -math.sin(TILT), math.cos(TILT)], atol=1e-12)
    # sub_states may also be given as [n, 7]
    again = sub_aircraft_poses(assembly, x, subs.reshape(assembly.n, SUB_STATE_SIZE))
    np.testing.assert_allclose(again[2].translation(), poses[2].translation(), rtol=0, atol=0)


def test_platform_pose_is_offset_from_the_com_and_carries_the_joints(assembly):
    R_WP = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    x = np.zeros(PAYLOAD_STATE_SIZE)
    x[0:3] = [1.0, 2.0, 3.0]
    x[3:7] = [math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)]
    X_WP = platform_pose(assembly, x)
    np.testing.assert_allclose(X_WP.translation(), x[0:3] - R_WP @ assembly.h_c, rtol=0, atol=1e-12)
    np.testing.assert_allclose(X_WP.rotation().matrix(), R_WP, rtol=0, atol=1e-12)
    # the platform's joint i (at h_i in F2) is where quadrotor i is drawn, for a general attitude
    x[3:7] = rotmat_to_quat(rpy_to_rotmat(np.array([0.3, -0.2, 2.5])))
    X_WP = platform_pose(assembly, x)
    subs = np.tile([1.0, 0, 0, 0, 0, 0, 0], assembly.n)
    for i, X in enumerate(sub_aircraft_poses(assembly, x, subs)):
        np.testing.assert_allclose(X_WP.multiply(assembly.subs[i].h_P), X.translation(), rtol=0, atol=1e-12)
    # and the AVA COM is at h_c in F2
    np.testing.assert_allclose(X_WP.multiply(assembly.h_c), x[0:3], rtol=0, atol=1e-12)


def test_reference_platform_pose(assembly):
    ref = scene(0.0, assembly.n)["reference"]
    R_d = quat_to_rotmat(ref[9:13])
    X = reference_platform_pose(assembly, ref)
    np.testing.assert_allclose(X.translation(), ref[0:3] - R_d @ assembly.h_c, rtol=0, atol=1e-12)
    np.testing.assert_allclose(X.rotation().matrix(), R_d, rtol=0, atol=1e-12)


def test_thrust_scales(assembly):
    T_max = assembly.subs[0].thrust_max
    s = thrust_scales(assembly, np.array([0.5 * T_max, 0.0, np.nan]))
    np.testing.assert_allclose(s, [0.5, 1e-3, 1e-3])  # zero and NaN draw a vanishing arrow
    assert thrust_scales(assembly, np.array([10 * T_max] * 3)).max() == 2.0


def test_palette_is_distinct_and_saturated():
    colours = [PLATFORM_RGBA, THRUST_RGBA, GHOST_RGBA, *SUB_RGBA]
    ints = [colour_int(c) for c in colours]
    assert len(set(ints)) == len(ints)
    for c in [PLATFORM_RGBA, THRUST_RGBA, *SUB_RGBA]:
        rgb = [c.r(), c.g(), c.b()]
        assert max(rgb) - min(rgb) >= 0.45 and c.a() == 1.0  # saturated, opaque
    assert GHOST_RGBA.a() < 0.5
    assert (SUB_RGBA[0].r(), SUB_RGBA[0].g(), SUB_RGBA[0].b()) == (1.0, 0.5, 0.0)  # orange
    assert sub_rgba(len(SUB_RGBA)) is SUB_RGBA[0]


# --------------------------------------------------------------------------- the recorded scene


def test_recording_captures_the_moving_assembly(assembly, tmp_path):
    viz, out = run_recorded(assembly, tmp_path)
    assert out == tmp_path / "html" / "ava.html"
    html = out.read_text()
    assert len(html.encode()) > 100_000
    commands = html_commands(html)
    n = assembly.n

    # the geometry: each part under its path, in its colour
    objects = {c["path"]: c["object"] for c in commands if c.get("type") == "set_object"}
    assert viz.sub_paths == ["/ava/sub1", "/ava/sub2", "/ava/sub3"]
    for part in ("hub", "arm0", "arm1", "arm2", "joint0"):
        assert f"/ava/platform/{part}" in objects and f"/ava/ghost/{part}" in objects

    def colour(path):
        return objects[path]["materials"][0]["color"]

    assert colour("/ava/platform/hub") == colour("/ava/platform/arm1") == colour_int(PLATFORM_RGBA)
    ghost_material = objects["/ava/ghost/hub"]["materials"][0]
    assert ghost_material["transparent"] and ghost_material["opacity"] == pytest.approx(GHOST_RGBA.a())
    for i, path in enumerate(viz.sub_paths):
        parts = [f"{path}/{p}" for p in ("body", "arm0", "arm1", "rotor0", "rotor1", "rotor2", "rotor3")]
        assert {colour(p) for p in parts} == {colour_int(SUB_RGBA[i])}
        assert objects[f"{path}/rotor0"]["geometries"][0]["type"] == "CylinderGeometry"
        assert colour(f"{viz.thrust_paths[i]}/shaft") == colour_int(THRUST_RGBA)
    assert len({colour_int(SUB_RGBA[i]) for i in range(n)}) == n

    # the animation: one key per publish, frames 0..16, with the poses of scene(t)
    tracks = animation_tracks(commands)
    frames = list(range(round(T_END * FPS) + 1))
    for k in frames:
        t = k / FPS
        s = scene(t, n)
        X_WP = platform_pose(assembly, s["payload_state"])
        np.testing.assert_allclose(tracks[("/ava/platform", ".position")][k], X_WP.translation(), rtol=0, atol=1e-12)
        # three.js quaternions are (x, y, z, w); the payload yaws about z
        psi = math.radians(30.0) + 0.6 * t
        q = np.array(tracks[("/ava/platform", ".quaternion")][k])
        np.testing.assert_allclose(q * np.sign(q[3]), [0.0, 0.0, math.sin(psi / 2), math.cos(psi / 2)], atol=1e-12)
        R_WP = rpy_to_rotmat(np.array([0.0, 0.0, psi]))
        for i, path in enumerate(viz.sub_paths):
            expected = s["payload_state"][0:3] + R_WP @ (assembly.subs[i].h_P - assembly.h_c)
            np.testing.assert_allclose(tracks[(path, ".position")][k], expected, rtol=0, atol=1e-12)
            scale = tracks[(viz.thrust_paths[i], ".scale")][k]
            np.testing.assert_allclose(scale, [1.0, 1.0, s["thrust"][i] / assembly.subs[i].thrust_max], atol=1e-12)
        # quadrotor 0: thrust axis tilted 20 deg from the (vertical) platform normal
        x, y, z, w = tracks[(viz.sub_paths[0], ".quaternion")][k]
        e3 = quat_to_rotmat(np.array([w, x, y, z]))[:, 2]
        assert math.degrees(math.acos(e3[2])) == pytest.approx(20.0, abs=1e-9)
        assert tracks[("/ava/ghost", ".visible")][k] is True
    assert sorted(tracks[("/ava/platform", ".position")]) == frames
    X_ref = reference_platform_pose(assembly, scene(0.0, n)["reference"])
    np.testing.assert_allclose(tracks[("/ava/ghost", ".position")][0], X_ref.translation(), rtol=0, atol=1e-12)

    # the motion is really in the recording: the payload moved 0.1 m along x and turned 0.3 rad
    p_first, p_last = (np.array(tracks[(viz.sub_paths[1], ".position")][k]) for k in (0, frames[-1]))
    assert np.linalg.norm(p_last - p_first) > 0.1


def test_ghost_is_hidden_without_a_reference(assembly, tmp_path):
    viz, out = run_recorded(assembly, tmp_path, connect_reference=False)
    tracks = animation_tracks(html_commands(out.read_text()))
    visible = tracks[(viz.ghost_path, ".visible")]
    assert visible and all(v is False for v in visible.values())
    assert (viz.ghost_path, ".position") not in tracks


def test_a_nonfinite_state_is_skipped_not_raised(assembly, tmp_path):
    meshcat = Meshcat()
    builder = DiagramBuilder()
    viz = builder.AddSystem(MeshcatAssemblyVisualizer(meshcat, assembly, prefix="bad"))
    x = np.full(PAYLOAD_STATE_SIZE, np.nan)
    for name, value in (("payload_state", x), ("sub_states", np.zeros(SUB_STATE_SIZE * assembly.n)),
                        ("thrust", np.full(assembly.n, np.nan))):  # fmt: skip
        builder.Connect(builder.AddSystem(ConstantVectorSource(value)).get_output_port(), viz.GetInputPort(name))
    simulator = Simulator(builder.Build())
    start_recording(meshcat)
    simulator.AdvanceTo(0.1)
    tracks = animation_tracks(html_commands(record_to_html(meshcat, tmp_path / "bad.html").read_text()))
    assert (viz.platform_path, ".position") not in tracks
    assert tracks[(viz.thrust_paths[0], ".scale")][0] == [1.0, 1.0, 1e-3]


def test_port_contract(assembly):
    viz = MeshcatAssemblyVisualizer(Meshcat(), assembly)
    sizes = {viz.get_input_port(i).get_name(): viz.get_input_port(i).size() for i in range(viz.num_input_ports())}
    n = assembly.n
    assert sizes == {"payload_state": 13, "sub_states": 7 * n, "thrust": n, "reference": 19, "attitude_setpoint": 4 * n}
    assert viz.num_output_ports() == 0
    with pytest.raises(ValueError, match="period"):
        MeshcatAssemblyVisualizer(Meshcat(), assembly, period=0.0)
    with pytest.raises(ValueError, match="follow_time_constant"):
        MeshcatAssemblyVisualizer(Meshcat(), assembly, follow_time_constant=-1.0)
    with pytest.raises(ValueError, match="ground_height"):
        MeshcatAssemblyVisualizer(Meshcat(), assembly, ground_height=math.nan)


def test_record_to_html_needs_a_started_recording(tmp_path):
    with pytest.raises(RuntimeError, match="start_recording"):
        record_to_html(Meshcat(), tmp_path / "x.html")
    assert not (tmp_path / "x.html").exists()


# --------------------------------------------------------------------------- the camera


def y_up(p) -> list[float]:
    """Drake's z-up world point in Meshcat's three.js y-up frame (x, z, -y)."""
    return [p[0], p[2], -p[1]]


def test_camera_pose_is_a_three_quarter_view_sized_to_the_assembly(assembly):
    # the bounding sphere: the farthest joint centre from the AVA COM plus half the F450's 0.45 m diagonal
    R = max(np.linalg.norm(s.h_P - assembly.h_c) for s in assembly.subs) + 0.225
    assert assembly_radius(assembly) == pytest.approx(R, abs=1e-12)
    target = np.array([1.0, -2.0, 3.0])
    camera, t = camera_pose(assembly, target)
    np.testing.assert_array_equal(t, target)
    d = camera - target
    # 30 deg above the horizon, from the -x/-y diagonal, at R / sin(0.5 * 0.5 * 75 deg) = 3.11 R
    assert (CAMERA_ELEVATION, CAMERA_AZIMUTH, CAMERA_FOV, CAMERA_FILL) == pytest.approx(
        (math.radians(30.0), math.radians(-135.0), math.radians(75.0), 0.5)
    )
    assert np.linalg.norm(d) == pytest.approx(R / math.sin(math.radians(18.75)), abs=1e-12)
    assert math.degrees(math.asin(d[2] / np.linalg.norm(d))) == pytest.approx(30.0, abs=1e-9)
    assert math.degrees(math.atan2(d[1], d[0])) == pytest.approx(-135.0, abs=1e-9)
    # so the assembly's sphere subtends half of the 75 deg vertical field of view
    assert 2.0 * math.degrees(math.asin(R / np.linalg.norm(d))) == pytest.approx(37.5, abs=1e-9)
    # the prototype: 3.11 x 0.7-ish m, a little over 2 m away
    proto = load_assembly("prototype")
    assert 1.5 < np.linalg.norm(camera_pose(proto, np.zeros(3))[0]) < 3.5


def test_follow_target_is_the_exact_first_order_step():
    a = 1.0 - math.exp(-(1 / 32) / 0.5)
    np.testing.assert_allclose(
        follow_target(np.zeros(3), np.array([2.0, 0.0, -1.0]), 1 / 32, 0.5), a * np.array([2.0, 0.0, -1.0]),
        rtol=0, atol=1e-15,
    )  # fmt: skip
    np.testing.assert_array_equal(follow_target(np.zeros(3), np.ones(3), 0.1, 0.0), np.ones(3))  # rigid


def served_camera(commands: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """(camera position, target), m, Drake's z-up world, as the served scene holds them."""
    position = [
        c for c in commands if c.get("type") == "set_property" and c["path"] == f"{CAMERA_PATH}/rotated/<object>"
    ]
    assert position and position[-1]["property"] == "position"
    target = [c for c in commands if c.get("type") == "set_target"]
    assert target

    def z_up(v):
        return np.array([v[0], -v[2], v[1]])

    return z_up(position[-1]["value"]), z_up(target[-1]["value"])


def test_initial_camera_is_in_the_served_scene(assembly, tmp_path):
    _, out = run_recorded(assembly, tmp_path, follow=False)
    p0 = scene(0.0, assembly.n)["payload_state"][0:3]  # the AVA COM at t = 0
    camera, target = served_camera(html_commands(out.read_text()))
    expected_camera, expected_target = camera_pose(assembly, p0)
    np.testing.assert_allclose(target, expected_target, rtol=0, atol=1e-12)
    np.testing.assert_allclose(camera, expected_camera, rtol=0, atol=1e-12)
    d = camera - target
    assert math.degrees(math.asin(d[2] / np.linalg.norm(d))) == pytest.approx(30.0, abs=1e-9)
    assert np.linalg.norm(d) == pytest.approx(assembly_radius(assembly) / math.sin(math.radians(18.75)), abs=1e-12)


def test_followed_camera_lags_a_ramp_by_the_first_order_law(assembly, tmp_path):
    _, out = run_recorded(assembly, tmp_path)  # the recording keeps the last pose: that of t = 0.5 s
    p0 = scene(0.0, assembly.n)["payload_state"][0:3]
    target = p0.copy()
    for k in range(round(T_END * FPS) + 1):
        target = follow_target(target, scene(k / FPS, assembly.n)["payload_state"][0:3], 1 / FPS, FOLLOW_TIME_CONSTANT)
    camera, served = served_camera(html_commands(out.read_text()))
    np.testing.assert_allclose(served, target, rtol=0, atol=1e-12)
    np.testing.assert_allclose(camera, camera_pose(assembly, target)[0], rtol=0, atol=1e-12)  # the same offset
    # a ramp at v = 0.2 m/s: the lag tends to v tau = 0.1 m; after 0.5 s = one tau it is 0.1 (1 - 1/e) = 0.063 m
    lag = p0[0] + 0.2 * T_END - served[0]
    assert lag == pytest.approx(0.1 * (1.0 - math.exp(-1.0)), rel=0.05)  # sampled at 32 Hz: 0.061 m


class StepSource(LeafSystem):
    """The payload of :func:`scene` at t = 0, jumping 2 m along +x at ``t_step`` (and staying)."""

    def __init__(self, n: int, t_step: float):
        super().__init__()
        self.n, self.t_step = n, t_step
        for name, size in (("payload_state", PAYLOAD_STATE_SIZE), ("sub_states", SUB_STATE_SIZE * n), ("thrust", n)):
            self.DeclareVectorOutputPort(name, BasicVector(size), self._calc(name),
                                         prerequisites_of_calc={self.time_ticket()})  # fmt: skip

    def _calc(self, name):
        def calc(context, output):
            v = scene(0.0, self.n)[name].copy()
            if name == "payload_state" and context.get_time() >= self.t_step:
                v[0] += 2.0
            output.SetFromVector(v)

        return calc


@pytest.mark.parametrize("follow", [True, False])
def test_a_2m_step_moves_the_target_by_the_first_order_law(assembly, follow):
    meshcat = Meshcat()
    builder = DiagramBuilder()
    viz = builder.AddSystem(MeshcatAssemblyVisualizer(meshcat, assembly, period=1 / FPS, follow=follow))
    src = builder.AddSystem(StepSource(assembly.n, t_step=0.24))  # between the publishes 7 (0.219 s) and 8 (0.25 s)
    for name in ("payload_state", "sub_states", "thrust"):
        builder.Connect(src.GetOutputPort(name), viz.GetInputPort(name))
    simulator = Simulator(builder.Build())
    p0 = scene(0.0, assembly.n)["payload_state"][0:3]
    simulator.Initialize()
    for k in (0, 7, 8, 9, 16, 32):  # publishes before, at and after the jump (StaticHtml costs 0.5 s a call)
        t = k / FPS
        simulator.AdvanceTo(t)
        camera, target = served_camera(html_commands(meshcat.StaticHtml()))
        # the sampled position jumps at publish 8; from then on 2 (1 - exp(-(t - t_7) / tau))
        moved = 0.0 if k < 8 or not follow else 2.0 * (1.0 - math.exp(-(t - 7 / FPS) / FOLLOW_TIME_CONSTANT))
        np.testing.assert_allclose(target, p0 + [moved, 0.0, 0.0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(camera, camera_pose(assembly, target)[0], rtol=0, atol=1e-9)
    if follow:  # after 25 periods (0.78 s = 1.56 tau) 79 % of the step
        assert target[0] - p0[0] == pytest.approx(2.0 * (1.0 - math.exp(-25 / 32 / 0.5)), abs=1e-12)
    # the state holds the last update's target: the one drawn at 31/32 s (AdvanceTo(1.0) ends on the publish)
    drawn_31 = 2.0 * (1.0 - math.exp(-24 / 32 / 0.5)) if follow else 0.0
    np.testing.assert_allclose(viz.camera_target(viz.GetMyContextFromRoot(simulator.get_context())),
                               p0 + [drawn_31, 0.0, 0.0], rtol=0, atol=1e-12)  # fmt: skip


def test_camera_false_leaves_the_camera_alone(assembly, tmp_path):
    _, out = run_recorded(assembly, tmp_path, camera=False)
    commands = html_commands(out.read_text())
    assert not [c for c in commands if c.get("type") == "set_target"]
    assert not [c for c in commands if str(c.get("path", "")).startswith(CAMERA_PATH)]


# --------------------------------------------------------------------------- setpoints and ground


def test_setpoint_poses_are_the_commanded_attitudes_at_the_joint_centres(assembly):
    s = scene(0.3, assembly.n)
    x, q_d = s["payload_state"], s["attitude_setpoint"].reshape(assembly.n, 4)
    R_WP = quat_to_rotmat(x[3:7])
    poses = setpoint_poses(assembly, x, s["attitude_setpoint"])
    for i, X in enumerate(poses):
        np.testing.assert_allclose(X.translation(), x[0:3] + R_WP @ (assembly.subs[i].h_P - assembly.h_c),
                                   rtol=0, atol=1e-12)  # fmt: skip
        np.testing.assert_allclose(X.rotation().matrix(), quat_to_rotmat(q_d[i] / 2.0), rtol=0, atol=1e-12)
        # the commanded thrust axis: pitched 5 (i + 1) deg from the vertical
        assert math.degrees(math.acos(X.rotation().matrix()[2, 2])) == pytest.approx(5.0 * (i + 1), abs=1e-9)
        # at the reported quadrotor's position
        np.testing.assert_allclose(X.translation(), sub_aircraft_poses(assembly, x, s["sub_states"])[i].translation(),
                                   rtol=0, atol=1e-12)  # fmt: skip


def test_recorded_setpoint_ghosts_follow_the_command(assembly, tmp_path):
    viz, out = run_recorded(assembly, tmp_path)
    commands = html_commands(out.read_text())
    objects = {c["path"]: c["object"] for c in commands if c.get("type") == "set_object"}
    tracks = animation_tracks(commands)
    assert viz.setpoint_paths == ["/ava/setpoint/sub1", "/ava/setpoint/sub2", "/ava/setpoint/sub3"]
    for i, path in enumerate(viz.setpoint_paths):
        material = objects[f"{path}/axis"]["materials"][0]
        assert material["color"] == colour_int(SUB_RGBA[i])
        assert material["transparent"] and material["opacity"] == pytest.approx(SETPOINT_ALPHA)
        for k in range(round(T_END * FPS) + 1):
            s = scene(k / FPS, assembly.n)
            X = setpoint_poses(assembly, s["payload_state"], s["attitude_setpoint"])[i]
            np.testing.assert_allclose(tracks[(path, ".position")][k], X.translation(), rtol=0, atol=1e-12)
            xq, yq, zq, wq = tracks[(path, ".quaternion")][k]
            R = RotationMatrix(quat_to_rotmat(np.array([wq, xq, yq, zq]))).matrix()
            np.testing.assert_allclose(R, X.rotation().matrix(), rtol=0, atol=1e-12)
            assert tracks[(path, ".visible")][k] is True


def test_setpoint_ghosts_hidden_without_a_command_and_the_ground_plane(assembly, tmp_path):
    viz, out = run_recorded(assembly, tmp_path, connect_setpoint=False, ground_height=-0.5)
    commands = html_commands(out.read_text())
    tracks = animation_tracks(commands)
    for path in viz.setpoint_paths:
        assert all(v is False for v in tracks[(path, ".visible")].values())
        assert (path, ".position") not in tracks
    ground = [c for c in commands if c.get("type") == "set_transform" and c["path"] == viz.ground_path]
    assert ground[-1]["matrix"][12:15] == pytest.approx([0.0, 0.0, -0.5 - 0.005], abs=1e-12)  # top face at -0.5 m
    assert viz.ground_path + "" in {c["path"] for c in commands if c.get("type") == "set_object"}
    # without ground_height there is no ground
    viz2, out2 = run_recorded(assembly, tmp_path / "b")
    assert viz2.ground_path not in {c["path"] for c in html_commands(out2.read_text()) if c.get("type") == "set_object"}


# --------------------------------------------------------------------------- in the diagrams


class FrozenFmu(PayloadStateSource):
    """A payload-state source whose FMU never speaks (the state stays the initial one)."""

    def read(self):
        return None


def test_hardware_mode_draws_the_fmu_estimate_reported_attitudes_and_the_setpoints(request):
    """plant="can", sil=False on a virtual bus with no nodes: the ground station's view."""
    asm = load_assembly("prototype")
    sc = load_scenario("hover")
    meshcat = Meshcat()
    ava = build_diagram(
        asm, sc, plant="can", meshcat=meshcat,
        plant_options={"sil": False, "interface": "virtual", "channel": f"viz-{request.node.name}",
                       "state_source": FrozenFmu(1 / 256, sc.initial_payload_state())},
    )  # fmt: skip
    try:
        diagram, viz = ava.diagram, ava.visualizer
        assert ava.plant.true_payload_state is None  # so the visualizer reads the FMU's estimate
        context = diagram.CreateDefaultContext()
        vctx = viz.GetMyContextFromRoot(context)
        bridge = ava.plant.systems["bridge"]
        bctx = bridge.GetMyContextFromRoot(context)
        src = diagram.GetSubsystemByName("payload_state_source")
        np.testing.assert_array_equal(
            viz.GetInputPort("payload_state").Eval(vctx), src.GetOutputPort("payload_state").Eval(
                src.GetMyContextFromRoot(context))
        )  # fmt: skip
        np.testing.assert_array_equal(
            viz.GetInputPort("sub_states").Eval(vctx), bridge.GetOutputPort("sub_states").Eval(bctx)
        )
        # the setpoint ghosts draw exactly what the bridge sends: its attitude_command input
        q_cmd = bridge.GetInputPort("attitude_command").Eval(bctx)
        np.testing.assert_array_equal(viz.GetInputPort("attitude_setpoint").Eval(vctx), q_cmd)
        simulator = Simulator(diagram, context)
        simulator.AdvanceTo(0.1)
        x = viz.GetInputPort("payload_state").Eval(vctx)
        q_cmd = bridge.GetInputPort("attitude_command").Eval(bctx)
        for X, q in zip(setpoint_poses(asm, x, q_cmd), q_cmd.reshape(asm.n, 4), strict=True):
            np.testing.assert_allclose(X.rotation().matrix(), quat_to_rotmat(q / np.linalg.norm(q)), atol=1e-12)
        np.testing.assert_allclose(viz.camera_target(vctx), sc.initial_payload_state()[0:3], atol=1e-12)
    finally:
        ava.close()


@pytest.mark.slow  # a SIL run on the virtual bus (about 3 s)
def test_can_sil_run_publishes_the_setpoint_ghosts(tmp_path):
    asm = load_assembly("prototype")
    meshcat = Meshcat()
    start_recording(meshcat, fps=FPS)
    result = run_simulation(asm, load_scenario("hover"), "tlc", "can", duration=0.25, meshcat=meshcat)
    assert result.ok, result.message
    tracks = animation_tracks(html_commands(record_to_html(meshcat, tmp_path / "sil.html").read_text()))
    frames = list(range(round(0.25 * FPS) + 1))
    for i in range(asm.n):
        path = f"/ava/setpoint/{asm.subs[i].name}"
        assert sorted(tracks[(path, ".quaternion")]) == frames and all(tracks[(path, ".visible")].values())
        # hovering: each command is within a few degrees of its quadrotor's drawn attitude
        angles = []
        for k in frames:
            qs, qd = (np.array(tracks[(p, ".quaternion")][k]) for p in (f"/ava/{asm.subs[i].name}", path))
            angles.append(2.0 * math.degrees(math.acos(min(1.0, abs(float(qs @ qd))))))
        print(f"sub {i}: setpoint vs reported attitude, max {max(angles):.2f} deg, last {angles[-1]:.2f} deg")
        # measured: 2.5, 8.3, 9.4 deg in the start's transient; the quadrotors' headings are 120 deg apart, so
        # a ghost drawn with another quadrotor's command would be off by far more
        assert 0.0 < max(angles) < 15.0
    assert (CAMERA_PATH, ".position") not in tracks  # the camera is not animated (Meshcat cannot record it)
