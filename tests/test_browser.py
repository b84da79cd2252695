"""The Meshcat recording in a real browser: headless Chromium renders it, and the pixels show the assembly.

A short hover is simulated through ``run_simulation`` with a Meshcat recording (the path
``ava sim --html`` takes), the camera is pointed at the assembly's final position from 2 m
behind and 2 m above (grid and axes hidden, so the only saturated colours are the vehicle's),
and ``record_to_html`` writes the static page. Chromium (software WebGL: SwiftShader) loads it
with a virtual-time budget longer than the recording, so the animation has played to its last
frame when the screenshot is taken.

The screenshot is checked against a pinhole projection of the logged final pose with the
camera Meshcat uses (three.js perspective, 75° vertical field of view): the platform's blue
pixels sit at the projected platform centre (the image centre), each quadrotor's colour forms
a cluster at the projection of its joint, and the clusters are apart. The initial pose
projects about 40 px away from the final one, so the tolerances (15 px) also show that the
animation ran. Pixels are classified by hue: lighting shifts a rendered colour's hue by up to
about 25° (the green renders at ~105° instead of 129°), so each saturated pixel goes to the
nearest palette hue.

Chromium is the Debian package ``chromium`` (``.ci/run`` installs it when it can); without it
the tests skip and say so.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess

import numpy as np
import pytest

from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from ava_drake.visualization import (
    PLATFORM_RGBA,
    SUB_RGBA,
    THRUST_ARROW_LENGTH,
    THRUST_RGBA,
    record_to_html,
    start_recording,
)
from diagrams import run_simulation

WIDTH, HEIGHT = 800, 600  # px
FOV_DEG = 75.0  # three.js PerspectiveCamera in Meshcat's viewer: vertical field of view
CAMERA_OFFSET = np.array([0.0, -2.0, 2.0])  # m, from the assembly's final COM position
DURATION = 2.0  # s of hover (the recording)
TOL_PX = 15.0
MIN_PIXELS = 150


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "/usr/bin/chromium"):
        found = shutil.which(name)
        if found:
            return found
    return None


def _hue_deg(rgba) -> float:
    from matplotlib.colors import rgb_to_hsv

    return float(rgb_to_hsv(np.array([rgba.r(), rgba.g(), rgba.b()]))[0] * 360.0)


def _project(points: np.ndarray, camera: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Pixel (x right, y down) of world points for a camera at ``camera`` looking at ``target``, z up."""
    f = (target - camera) / np.linalg.norm(target - camera)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    k = 0.5 * HEIGHT / math.tan(math.radians(0.5 * FOV_DEG))
    d = np.atleast_2d(points) - camera
    depth = d @ f
    return np.stack([0.5 * WIDTH + k * (d @ r) / depth, 0.5 * HEIGHT - k * (d @ u) / depth], axis=1)


pytestmark = pytest.mark.slow  # renders the recording in headless Chromium


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """(screenshot RGB [H,W,3] in 0..1, expected pixel of platform and of each joint, initial ones too)."""
    chromium = _chromium()
    if chromium is None:
        pytest.skip("chromium is not installed (Debian package 'chromium', /usr/bin/chromium); .ci/run installs it")
    import matplotlib.image
    from pydrake.geometry import Meshcat

    out = tmp_path_factory.mktemp("browser")
    asm = load_assembly("prototype")
    meshcat = Meshcat()
    start_recording(meshcat)
    result = run_simulation(asm, load_scenario("hover"), duration=DURATION, meshcat=meshcat)
    assert result.ok, result.message
    log = result.log
    meshcat.SetProperty("/Grid", "visible", False)
    meshcat.SetProperty("/Axes", "visible", False)
    target = log["p0"][-1]
    camera = target + CAMERA_OFFSET
    meshcat.SetCameraPose(camera, target)
    html = record_to_html(meshcat, out / "hover.html")
    png = out / "hover.png"
    cmd = [
        chromium,
        "--headless=new",
        "--no-sandbox",  # CI containers run as root
        "--use-angle=swiftshader",  # software WebGL: no GPU on CI
        "--enable-unsafe-swiftshader",
        "--hide-scrollbars",
        "--mute-audio",
        f"--user-data-dir={out / 'profile'}",
        f"--window-size={WIDTH},{HEIGHT}",
        "--virtual-time-budget=10000",  # ms: the scene loads and the 2 s animation plays to its end
        f"--screenshot={png}",
        html.resolve().as_uri(),
    ]
    env = dict(os.environ, HOME=str(out))
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180, env=env)
    assert png.exists(), f"chromium wrote no screenshot (exit {proc.returncode}):\n{proc.stderr[-3000:]}"
    if os.environ.get("AVA_KEEP_SCREENSHOT"):
        shutil.copy(png, os.environ["AVA_KEEP_SCREENSHOT"])
    img = matplotlib.image.imread(png)[..., :3]
    assert img.shape == (HEIGHT, WIDTH, 3)

    def expected(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p, R = log["p0"][k], log["R0"][k]
        joints = p + (R @ asm.l_P.T).T
        # each thrust arrow's midpoint: along the quadrotor's R e3, THRUST_ARROW_LENGTH * T / T_max long
        length = THRUST_ARROW_LENGTH * log["thrust"][k] / asm.thrust_max
        mids = joints + 0.5 * length[:, None] * log["R_sub"][k][:, :, 2]
        return _project(p, camera, target)[0], _project(joints, camera, target), _project(mids, camera, target)

    return img, expected(-1), expected(0), asm.n


def _masks(img: np.ndarray, n: int) -> dict[str, np.ndarray]:
    """Saturated pixels assigned to the nearest palette hue (platform, each quadrotor, thrust arrows)."""
    from matplotlib.colors import rgb_to_hsv

    hsv = rgb_to_hsv(np.clip(img, 0.0, 1.0))
    hue, sat, val = hsv[..., 0] * 360.0, hsv[..., 1], hsv[..., 2]
    palette = {"platform": PLATFORM_RGBA, **{f"sub{i}": SUB_RGBA[i] for i in range(n)}, "thrust": THRUST_RGBA}
    names = list(palette)
    hues = np.array([_hue_deg(c) for c in palette.values()])
    gap = np.abs((hue[..., None] - hues + 180.0) % 360.0 - 180.0)  # [H, W, colours], deg
    nearest = np.argmin(gap, axis=-1)
    vivid = (sat > 0.4) & (val > 0.25) & (np.min(gap, axis=-1) < 25.0)
    return {name: vivid & (nearest == j) for j, name in enumerate(names)}


def _centroid(mask: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(mask)
    return np.array([xs.mean(), ys.mean()])


def test_palette_hues_are_far_enough_apart_to_classify_by_hue():
    hues = [_hue_deg(c) for c in (PLATFORM_RGBA, *SUB_RGBA[:3], THRUST_RGBA)]
    gaps = [abs((a - b + 180.0) % 360.0 - 180.0) for j, a in enumerate(hues) for b in hues[j + 1 :]]
    assert min(gaps) >= 30.0  # > the 25 deg a rendered colour may drift


def test_platform_is_drawn_at_the_image_centre_where_the_camera_looks(rendered):
    img, (hub, _, _), (hub0, _, _), n = rendered
    mask = _masks(img, n)["platform"]
    assert mask.sum() >= MIN_PIXELS, f"only {mask.sum()} platform-blue pixels"
    c = _centroid(mask)
    assert np.linalg.norm(hub - [WIDTH / 2, HEIGHT / 2]) < 1e-6  # the camera targets the final COM
    assert np.linalg.norm(c - hub) < TOL_PX, (c, hub)
    assert np.linalg.norm(hub0 - hub) > 2 * TOL_PX  # the first frame would be elsewhere: the animation ran


def test_each_quadrotor_is_a_separate_cluster_at_its_joint(rendered):
    img, (_, joints, _), _, n = rendered
    masks = _masks(img, n)
    centroids = []
    for i in range(n):
        m = masks[f"sub{i}"]
        assert m.sum() >= MIN_PIXELS, f"quadrotor {i + 1}: only {m.sum()} pixels of its colour"
        c = _centroid(m)
        assert np.linalg.norm(c - joints[i]) < TOL_PX, (i, c, joints[i])
        ys, xs = np.nonzero(m)
        spread = np.hypot(xs - c[0], ys - c[1])
        assert np.percentile(spread, 90) < 80.0  # one compact cluster (a rotor disc is ~40 px across here)
        centroids.append(c)
    for a in range(n):
        for b in range(a + 1, n):
            assert np.linalg.norm(centroids[a] - centroids[b]) > 60.0, (a, b, centroids)


def test_thrust_arrows_are_drawn_along_each_quadrotors_thrust(rendered):
    img, (_, joints, mids), _, n = rendered
    m = _masks(img, n)["thrust"]
    assert m.sum() >= MIN_PIXELS / 3, f"only {m.sum()} thrust-red pixels"
    ys, xs = np.nonzero(m)
    for i in range(n):
        assert mids[i, 1] < joints[i, 1] - 20.0  # hover: the arrow points up, so its middle is above the joint
        nearest = np.min(np.hypot(xs - mids[i, 0], ys - mids[i, 1]))
        assert nearest < 6.0, (i, mids[i], nearest)  # red where the arrow's midpoint projects


def test_screenshot_is_mostly_background(rendered):
    img, _, _, n = rendered
    vivid = np.any(np.stack(list(_masks(img, n).values())), axis=0)
    assert 0.005 < vivid.mean() < 0.2  # the vehicle, not a blank page nor a page of colour
