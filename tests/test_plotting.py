"""Tests of ava_drake.plotting: the tracking errors (numbers) and the tracking figure (a file)."""

from __future__ import annotations

import os
import re

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from ava_drake.errors import AvaInputError  # noqa: E402
from ava_drake.plotting import (  # noqa: E402
    REFERENCE_COLOR,
    attitude_rpy_deg,
    plot_error_comparison,
    plot_reliability,
    plot_sub_attitude,
    plot_tracking,
    tracking_errors,
)
from ava_drake.rotations import rpy_to_rotmat  # noqa: E402

POS_ERR = 0.1  # m
ATT_ERR_DEG = 10.0  # deg, about z


def synthetic_log(K: int = 400, n: int = 3) -> dict[str, np.ndarray]:
    """A reference that moves and turns (yaw crosses ±180 deg), and an actual motion a
    constant 0.1 m (along a fixed unit direction) and a constant 10 deg (about the body z)
    away from it."""
    t = np.linspace(0.0, 10.0, K)
    p0_ref = np.stack([np.cos(0.5 * t), np.sin(0.5 * t), 1.0 + 0.1 * t], axis=1)
    d = np.array([2.0, -1.0, 2.0]) / 3.0  # unit vector
    p0 = p0_ref + POS_ERR * d
    rpy_ref = np.stack([0.1 * np.sin(t), 0.05 * np.cos(0.7 * t), -2.0 + 0.8 * t], axis=1)  # yaw: -2 .. 6 rad
    R0_ref = np.array([rpy_to_rotmat(r) for r in rpy_ref])
    Rz = rpy_to_rotmat(np.array([0.0, 0.0, np.radians(ATT_ERR_DEG)]))
    R0 = R0_ref @ Rz  # R_ref^T R = Rz(10 deg)
    thrust = 20.0 + np.outer(np.sin(t), np.arange(1, n + 1))
    tilt = np.radians(5.0) * (1.0 + np.outer(np.cos(t), np.ones(n)))
    return {"t": t, "p0": p0, "p0_ref": p0_ref, "R0": R0, "R0_ref": R0_ref, "thrust": thrust, "tilt": tilt}


def test_tracking_errors_are_the_known_constants():
    log = synthetic_log()
    pos_err, att_err_deg = tracking_errors(log)
    assert pos_err.shape == att_err_deg.shape == (400,)
    np.testing.assert_allclose(pos_err, POS_ERR, rtol=0, atol=1e-9)
    np.testing.assert_allclose(att_err_deg, ATT_ERR_DEG, rtol=0, atol=1e-9)


def test_tracking_errors_zero_when_on_reference_and_nan_on_a_bad_sample():
    log = synthetic_log(K=50)
    log["p0"] = log["p0_ref"].copy()
    log["R0"] = log["R0_ref"].copy()
    log["R0"][7] = np.nan
    pos_err, att_err_deg = tracking_errors(log)
    np.testing.assert_array_equal(pos_err, 0.0)
    assert np.isnan(att_err_deg[7])
    # arccos of the trace loses precision near 0: about 1e-8 rad at worst
    np.testing.assert_allclose(np.delete(att_err_deg, 7), 0.0, rtol=0, atol=1e-5)


def test_attitude_is_unwrapped_and_aligned_with_the_reference():
    log = synthetic_log()
    rpy, rpy_ref = attitude_rpy_deg(log)
    # the yaw reference runs from -2 rad to 6 rad (through +180 deg) without jumps
    np.testing.assert_allclose(rpy_ref[:, 2], np.degrees(-2.0 + 0.8 * log["t"]), rtol=0, atol=1e-9)
    assert np.max(np.abs(np.diff(rpy[:, 2]))) < 2.0  # deg per sample; a wrap would be ~360
    # R = R_ref Rz(10 deg) with small roll/pitch: the actual yaw is about 10 deg above the reference
    np.testing.assert_allclose(rpy[:, 2] - rpy_ref[:, 2], ATT_ERR_DEG, atol=1.0)


def test_attitude_starting_across_the_wrap_is_shifted_to_the_reference():
    # reference at +179 deg, actual at -179 deg (2 deg apart across the wrap)
    K = 20
    t = np.linspace(0.0, 1.0, K)
    R_ref = np.array([rpy_to_rotmat(np.array([0.0, 0.0, np.radians(179.0)]))] * K)
    R = np.array([rpy_to_rotmat(np.array([0.0, 0.0, np.radians(-179.0)]))] * K)
    log = {"t": t, "p0": np.zeros((K, 3)), "p0_ref": np.zeros((K, 3)), "R0": R, "R0_ref": R_ref}
    rpy, rpy_ref = attitude_rpy_deg(log)
    np.testing.assert_allclose(rpy_ref[:, 2], 179.0, atol=1e-9)
    np.testing.assert_allclose(rpy[:, 2], 181.0, atol=1e-9)
    np.testing.assert_allclose(tracking_errors(log)[1], 2.0, atol=1e-9)


def test_plot_tracking_writes_a_png(tmp_path):
    import matplotlib.image

    out = plot_tracking(synthetic_log(), tmp_path / "figs" / "tracking.png", title="synthetic: 0.1 m, 10 deg")
    assert out == tmp_path / "figs" / "tracking.png"
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 10_000
    img = matplotlib.image.imread(out)
    assert img.shape[0] >= 800 and img.shape[1] >= 1200  # 13.5 x 9 in at 120 dpi


def test_plot_tracking_without_optional_panels_and_without_suffix(tmp_path):
    log = synthetic_log(K=60)
    del log["thrust"], log["tilt"]
    out = plot_tracking(log, tmp_path / "minimal")
    assert out.suffix == ".png" and out.stat().st_size > 10_000


def test_bad_logs_name_the_key():
    log = synthetic_log(K=10)
    del log["R0_ref"]
    with pytest.raises(AvaInputError, match="R0_ref"):
        tracking_errors(log)
    log = synthetic_log(K=10)
    log["p0_ref"] = log["p0_ref"][:5]
    with pytest.raises(AvaInputError, match=r"p0_ref.*shape \(5, 3\)"):
        tracking_errors(log)


# --------------------------------------------------------------------------- Figure 11 and the shared style


def _with_subs(log: dict[str, np.ndarray], n: int = 3) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Adds R_sub: each quadrotor the setpoint tilted 4 deg about its body x (so the thrust axis is 4 deg off)."""
    K = len(log["t"])
    R_d = np.array([rpy_to_rotmat(np.array([0.0, 0.0, 0.3 * tk])) for tk in log["t"]])
    tilt = rpy_to_rotmat(np.array([np.radians(4.0), 0.0, 0.0]))
    log = dict(log, R_sub=np.repeat((R_d @ tilt)[:, None], n, axis=1))
    assert log["R_sub"].shape == (K, n, 3, 3)
    return log, R_d


def test_plot_sub_attitude_writes_a_png_and_checks_shapes(tmp_path):
    log, R_d = _with_subs(synthetic_log(K=120))
    out = plot_sub_attitude(log, 1, R_d, tmp_path / "fig11.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
    with pytest.raises(AvaInputError, match="sub-aircraft index 3"):
        plot_sub_attitude(log, 3, R_d, tmp_path / "x.png")
    with pytest.raises(AvaInputError, match=r"R_desired has shape \(5, 3, 3\)"):
        plot_sub_attitude(log, 0, R_d[:5], tmp_path / "x.png")


@pytest.fixture
def unsaved_figures(monkeypatch):
    """Every figure the plotting module would save, kept and not rendered (the data checks need no pixels)."""
    from matplotlib.figure import Figure

    figures = []
    monkeypatch.setattr(Figure, "savefig", lambda self, *args, **kwargs: figures.append(self))
    return figures


def test_every_figure_shares_one_style_units_dashed_reference_solid_actual(tmp_path, unsaved_figures):
    """The project's figures: every axis labelled with a unit, references dashed in one colour, data solid."""
    from matplotlib import colors

    log, R_d = _with_subs(synthetic_log(K=120))
    plot_tracking(log, tmp_path / "a.png")
    plot_sub_attitude(log, 0, R_d, tmp_path / "b.png")
    plot_error_comparison({"tlc": log, "mpc": synthetic_log(K=120)}, tmp_path / "c.png")
    plot_reliability({"n = 3": (3, 0)}, tmp_path / "d.png")
    assert len(unsaved_figures) == 4
    ref = colors.to_rgba(REFERENCE_COLOR)
    for fig in unsaved_figures:
        axes = [ax for ax in fig.axes if ax.lines]
        assert axes
        for ax in axes:
            assert re.search(r"\(.+\)", ax.get_ylabel()), ax.get_ylabel()  # "(unit)", or P(...) for a probability
            for line in ax.lines:
                style = line.get_linestyle()
                if colors.to_rgba(line.get_color()) == ref:
                    assert style == "--", (ax.get_title(), style)  # the reference: dashed
                else:
                    assert style == "-", (ax.get_title(), style)  # the actual quantity: solid
        bottom = [ax for ax in axes if ax.get_xlabel()]
        assert bottom and all(ax.get_xlabel() in ("t (s)", r"$P(f_1)$: one autopilot fails") for ax in bottom)
    # the tracking figure draws a dashed reference in each of its six profile panels
    dashed = [ax for ax in unsaved_figures[0].axes if any(line.get_linestyle() == "--" for line in ax.lines)]
    assert len(dashed) == 6


def test_tracking_figure_draws_the_logs_numbers(tmp_path, unsaved_figures):
    """The tracking figure's traces are the log's data: each position panel the reference (dashed) and the
    actual (solid) coordinate; the error panels the constant 0.1 m and 10 deg of the synthetic log, with their
    final / max / RMS printed (all equal for a constant); the tilt panel in degrees, 5 (1 + cos t) deg, from 0 to
    10 deg; the thrust panel each quadrotor's thrust; error and tilt panels start at y = 0."""
    log = synthetic_log(K=200)
    plot_tracking(log, tmp_path / "a.png")
    (fig,) = unsaved_figures
    by_title = {ax.get_title(): ax for ax in fig.axes}
    for j, name in enumerate("xyz"):
        ref, act = by_title[f"position {name}"].lines
        assert ref.get_linestyle() == "--" and act.get_linestyle() == "-"
        np.testing.assert_array_equal(ref.get_ydata(), log["p0_ref"][:, j])
        np.testing.assert_array_equal(act.get_ydata(), log["p0"][:, j])
        np.testing.assert_array_equal(act.get_xdata(), log["t"])
    pos = next(ax for title, ax in by_title.items() if title.startswith("position error"))
    att = next(ax for title, ax in by_title.items() if title.startswith("attitude error"))
    np.testing.assert_allclose(pos.lines[0].get_ydata(), POS_ERR, rtol=0, atol=1e-9)
    np.testing.assert_allclose(att.lines[0].get_ydata(), ATT_ERR_DEG, rtol=0, atol=1e-9)
    assert pos.texts[0].get_text() == "final 0.1 m\nmax 0.1 m\nRMS 0.1 m"
    assert att.texts[0].get_text() == "final 10 deg\nmax 10 deg\nRMS 10 deg"
    assert pos.get_ylim() == pytest.approx((0.0, 0.115))  # from 0 to 1.15 x the largest error
    tilt = by_title["joint tilt from platform normal"]
    for i, line in enumerate(tilt.lines):
        np.testing.assert_allclose(line.get_ydata(), 5.0 * (1.0 + np.cos(log["t"])), rtol=1e-12)
        assert line.get_label() == f"sub {i + 1}"
    assert max(line.get_ydata().max() for line in tilt.lines) == pytest.approx(10.0)
    assert tilt.get_ylim() == pytest.approx((0.0, 11.5))
    thrust = by_title["thrust per sub-aircraft"]
    assert len(thrust.lines) == 3
    for i, line in enumerate(thrust.lines):
        np.testing.assert_array_equal(line.get_ydata(), log["thrust"][:, i])


def test_comparison_sub_attitude_and_reliability_figures_draw_the_numbers(tmp_path, unsaved_figures):
    """Figures 14-15: each controller's per-axis error is 0.1 m along (2, -1, 2)/3 = (0.0667, -0.0333, 0.0667) m,
    norm 0.1 m, angle 10 deg, for the offset log, and 0 for a log on its reference. Figure 11: each quadrotor
    is its setpoint tilted 4 deg about body x, so its thrust axis is 4 deg off. Figure 16: n = 3 with no failure
    tolerated loses control with P = 1 - (1 - p)^3, 0.029701 at p = 0.01 (DESIGN.md, Remark 8)."""
    off = synthetic_log(K=120)
    on = dict(off, p0=off["p0_ref"].copy(), R0=off["R0_ref"].copy())
    plot_error_comparison({"tlc": off, "mpc": on}, tmp_path / "c.png")
    log, R_d = _with_subs(synthetic_log(K=120))
    plot_sub_attitude(log, 2, R_d, tmp_path / "b.png")
    plot_reliability({"n = 3": (3, 0)}, tmp_path / "d.png")
    comparison, sub, reliability = unsaved_figures
    titled = {ax.get_title(): ax for ax in comparison.axes}
    for name, value in zip("xyz", np.array([2.0, -1.0, 2.0]) / 3.0 * POS_ERR, strict=True):
        tlc, mpc = titled[f"position error {name}"].lines
        assert (tlc.get_label(), mpc.get_label()) == ("tlc", "mpc")
        np.testing.assert_allclose(tlc.get_ydata(), value, rtol=0, atol=1e-12)
        np.testing.assert_allclose(mpc.get_ydata(), 0.0, rtol=0, atol=1e-12)
    norm = next(ax for title, ax in titled.items() if title.startswith("position error $"))
    angle = next(ax for title, ax in titled.items() if title.startswith("attitude error"))
    np.testing.assert_allclose(norm.lines[0].get_ydata(), POS_ERR, atol=1e-12)
    np.testing.assert_allclose(angle.lines[0].get_ydata(), ATT_ERR_DEG, atol=1e-9)
    np.testing.assert_allclose(angle.lines[1].get_ydata(), 0.0, atol=1e-5)  # arccos near 1: ~1e-8 rad
    axis_err = next(ax for ax in sub.axes if ax.get_title().startswith("thrust-axis error"))
    np.testing.assert_allclose(axis_err.lines[0].get_ydata(), 4.0, atol=1e-9)
    assert sub.axes[0].get_title() == "sub 3 roll"
    ax = reliability.axes[0]
    one, n3 = ax.lines
    np.testing.assert_allclose(one.get_ydata(), one.get_xdata(), atol=0)
    p = n3.get_xdata()
    assert p[40] == pytest.approx(0.01, abs=1e-15)
    assert n3.get_ydata()[40] == pytest.approx(0.029701, abs=1e-12)
    np.testing.assert_allclose(n3.get_ydata(), 1.0 - (1.0 - p) ** 3, rtol=1e-12, atol=1e-15)
