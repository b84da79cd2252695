"""The project's plotting module: one matplotlib style for every figure.

Figures are built on ``matplotlib.figure.Figure`` with the Agg canvas, never through
``pyplot``: no backend is selected, no display is needed and no global figure state leaks
(safe in tests, scripts and notebooks alike). Matplotlib is imported inside the functions.

:func:`tracking_errors` is the single definition of the tracking errors that the plots
and the simulation summary report.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .errors import AvaInputError
from .metrics import log_array as _array
from .metrics import tracking_errors
from .reliability import loss_probability
from .rotations import rotmat_to_rpy
from .visualization import sub_rgba

__all__ = [
    "STYLE",
    "ACTUAL_COLOR",
    "REFERENCE_COLOR",
    "CONTROLLER_COLORS",
    "tracking_errors",
    "attitude_rpy_deg",
    "plot_tracking",
    "plot_error_comparison",
    "plot_sub_attitude",
    "plot_reliability",
    "plot_campaign",
]

STYLE: dict[str, Any] = {
    "figure.dpi": 100,
    "savefig.dpi": 120,
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "lines.linewidth": 1.4,
    "legend.fontsize": 8,
    "legend.frameon": False,
}
"""rcParams applied (as an ``rc_context``) to every figure of this module."""

ACTUAL_COLOR = "#1f4fd6"  # the measured / simulated quantity: solid
REFERENCE_COLOR = "#222222"  # the reference: dashed
_REF_STYLE = {"color": REFERENCE_COLOR, "linestyle": "--", "linewidth": 1.2}
_ACT_STYLE = {"color": ACTUAL_COLOR, "linestyle": "-"}


def _sub_colors(n: int) -> list[tuple[float, float, float]]:
    """The quadrotors' colours, the same as in the Meshcat view."""
    return [(c.r(), c.g(), c.b()) for c in (sub_rgba(i) for i in range(n))]


def _rpy(R: np.ndarray) -> np.ndarray:
    out = np.full((R.shape[0], 3), np.nan)
    ok = np.isfinite(R).all(axis=(1, 2))
    for k in np.flatnonzero(ok):
        out[k] = rotmat_to_rpy(R[k])
    if ok.any():
        out[ok] = np.unwrap(out[ok], axis=0)
    return out


def attitude_rpy_deg(log: dict) -> tuple[np.ndarray, np.ndarray]:
    """Roll, pitch, yaw (deg, [K,3]) of ``R0`` and of ``R0_ref``, unwrapped over time.

    Drake's convention R = Rz(yaw) Ry(pitch) Rx(roll). Each angle is unwrapped (no ±180 deg
    jumps), then the actual one is shifted by a whole number of turns so that it starts
    within 180 deg of the reference.
    """
    R0 = _array(log, "R0", (3, 3))
    R0_ref = _array(log, "R0_ref", (3, 3), R0.shape[0])
    act, ref = _rpy(R0), _rpy(R0_ref)
    both = np.flatnonzero(np.isfinite(act[:, 0]) & np.isfinite(ref[:, 0]))
    if both.size:
        k = both[0]
        act += 2 * np.pi * np.round((ref[k] - act[k]) / (2 * np.pi))
    return np.degrees(act), np.degrees(ref)


# --------------------------------------------------------------------------- figures


def _from_zero(ax, values: np.ndarray) -> None:
    """y from 0 to a margin above the largest finite value (a constant stays off the frame)."""
    v = values[np.isfinite(values)]
    top = float(v.max()) if v.size else 0.0
    ax.set_ylim(0.0, 1.15 * top if top > 0 else 1.0)


def _error_panel(ax, t: np.ndarray, err: np.ndarray, title: str, unit: str, color: Any = None) -> None:
    """An error trace (solid) from 0, titled and labelled, with its final / max / RMS in a corner."""
    ax.plot(t, err, color=ACTUAL_COLOR if color is None else color)
    ax.set_title(title)
    ax.set_ylabel(f"error ({unit})")
    _from_zero(ax, err)
    _summary(ax, err, unit, ".3g")


def _summary(ax, values: np.ndarray, unit: str, fmt: str) -> None:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return
    text = f"final {v[-1]:{fmt}} {unit}\nmax {v.max():{fmt}} {unit}\nRMS {np.sqrt(np.mean(v**2)):{fmt}} {unit}"
    ax.text(
        0.98,
        0.95,
        text,
        transform=ax.transAxes,
        ha="right",
        va="top",
        fontsize=7.5,
        bbox={"boxstyle": "round,pad=0.3", "facecolor": "white", "alpha": 0.8, "edgecolor": "0.8"},
    )


def _output_path(path: str | Path) -> Path:
    """The figure's path (PNG when it has no suffix), with its folder created."""
    out = Path(path)
    if not out.suffix:
        out = out.with_suffix(".png")
    out.parent.mkdir(parents=True, exist_ok=True)
    return out


def plot_tracking(log: dict, path: str | Path, title: str = "") -> Path:
    """A Figure-5-like tracking figure of a run, written to ``path`` (format from the suffix; PNG if none).

    Rows: position x, y, z (m); attitude roll, pitch, yaw (deg); then the position error
    norm (m), the attitude error angle (deg) and, when the log has them, the thrust per
    quadrotor (``thrust`` [K,n], N) and the joint tilt from the platform normal (``tilt``
    [K,n], rad, drawn in deg). Reference dashed, actual solid. Returns the path written.
    """
    # matplotlib is heavy (0.34 s to import, measured): loaded only when a figure is drawn
    from matplotlib import rc_context
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    t = _array(log, "t", ())
    K = t.shape[0]
    p0 = _array(log, "p0", (3,), K)
    p0_ref = _array(log, "p0_ref", (3,), K)
    pos_err, att_err = tracking_errors(log)
    rpy, rpy_ref = attitude_rpy_deg(log)
    extra = [k for k in ("thrust", "tilt") if k in log]
    thrust = _array(log, "thrust", (None,), K) if "thrust" in log else None
    tilt = _array(log, "tilt", (None,), K) if "tilt" in log else None

    out = _output_path(path)

    with rc_context(STYLE):
        fig = Figure(figsize=(13.5, 9.0), layout="constrained")
        FigureCanvasAgg(fig)
        gs = fig.add_gridspec(3, 12)
        first = fig.add_subplot(gs[0, 0:4])
        top = [first] + [fig.add_subplot(gs[0, 4 * j : 4 * j + 4], sharex=first) for j in (1, 2)]
        mid = [fig.add_subplot(gs[1, 4 * j : 4 * j + 4], sharex=first) for j in range(3)]
        w = 12 // (2 + len(extra))
        bottom = [fig.add_subplot(gs[2, w * j : w * j + w], sharex=first) for j in range(2 + len(extra))]

        for j, (ax, name) in enumerate(zip(top, "xyz", strict=True)):
            ax.plot(t, p0_ref[:, j], **_REF_STYLE)
            ax.plot(t, p0[:, j], **_ACT_STYLE)
            ax.set_title(f"position {name}")
            ax.set_ylabel(f"{name} (m)")
        for j, (ax, name) in enumerate(zip(mid, ("roll", "pitch", "yaw"), strict=True)):
            ax.plot(t, rpy_ref[:, j], **_REF_STYLE)
            ax.plot(t, rpy[:, j], **_ACT_STYLE)
            ax.set_title(f"attitude {name}")
            ax.set_ylabel(f"{name} (deg)")
        handles = [Line2D([], [], **_REF_STYLE), Line2D([], [], **_ACT_STYLE)]
        top[0].legend(handles, ["reference", "actual"], loc="best")

        _error_panel(bottom[0], t, pos_err, r"position error $\|p - p_\mathrm{ref}\|$", "m")
        _error_panel(bottom[1], t, att_err, r"attitude error: angle of $R_\mathrm{ref}^\top R$", "deg")

        panels = iter(bottom[2:])
        for key, data in (("thrust", thrust), ("tilt", tilt)):
            if data is None:
                continue
            ax = next(panels)
            values = data if key == "thrust" else np.degrees(data)
            for i, c in enumerate(_sub_colors(data.shape[1])):
                ax.plot(t, values[:, i], color=c, label=f"sub {i + 1}")
            if key == "thrust":
                ax.set_title("thrust per sub-aircraft")
                ax.set_ylabel(r"$T_i$ (N)")
            else:
                ax.set_title("joint tilt from platform normal")
                ax.set_ylabel("tilt (deg)")
            if key == "tilt":
                _from_zero(ax, values)
            ax.legend(loc="best", ncol=max(1, data.shape[1] // 3))

        for ax in bottom:
            ax.set_xlabel("t (s)")
        if K:
            first.set_xlim(t[0], t[-1] if t[-1] > t[0] else t[0] + 1.0)
        fig.suptitle(title or "Payload tracking", fontsize=12)
        fig.savefig(out)
    return out


def plot_sub_attitude(log: dict, i: int, R_desired: np.ndarray, path: str | Path, title: str = "") -> Path:
    """One sub-aircraft's attitude tracking (the paper's Figure 11), written to ``path``.

    ``R_desired`` [K,3,3] is the attitude setpoint R_WB_d that sub-aircraft ``i`` (0-based) was
    sent at each log sample (e.g. from the allocator); the actual attitude is ``log["R_sub"][:, i]``.
    Panels: roll, pitch, yaw (deg; setpoint dashed, actual solid; Drake's R = Rz Ry Rx, unwrapped)
    and the angle between the desired and actual thrust axes R e3 (deg), the part of the attitude
    that moves the platform (a quadrotor's yaw is free on its ball joint). Returns the path written.
    """
    # matplotlib is heavy (0.34 s to import, measured): loaded only when a figure is drawn
    from matplotlib import rc_context
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    t = _array(log, "t", ())
    K = t.shape[0]
    R_sub = np.asarray(log.get("R_sub", np.empty((0,))), dtype=float)
    if R_sub.ndim != 4 or R_sub.shape[0] != K or R_sub.shape[2:] != (3, 3):
        raise AvaInputError(f"log: 'R_sub' has shape {R_sub.shape}; expected [{K}, n, 3, 3]")
    if not 0 <= i < R_sub.shape[1]:
        raise AvaInputError(f"sub-aircraft index {i}: the log has {R_sub.shape[1]} (0-based)")
    R_d = np.asarray(R_desired, dtype=float)
    if R_d.shape != (K, 3, 3):
        raise AvaInputError(f"R_desired has shape {R_d.shape}; expected [{K}, 3, 3]")
    R_a = R_sub[:, i]
    act, ref = _rpy(R_a), _rpy(R_d)
    both = np.flatnonzero(np.isfinite(act[:, 0]) & np.isfinite(ref[:, 0]))
    if both.size:
        act += 2 * np.pi * np.round((ref[both[0]] - act[both[0]]) / (2 * np.pi))
    axis_err = np.degrees(np.arccos(np.clip(np.einsum("ki,ki->k", R_a[:, :, 2], R_d[:, :, 2]), -1.0, 1.0)))
    color = _sub_colors(i + 1)[i]

    out = _output_path(path)
    with rc_context(STYLE):
        fig = Figure(figsize=(13.5, 3.6), layout="constrained")
        FigureCanvasAgg(fig)
        axes = fig.subplots(1, 4, sharex=True)
        for j, name in enumerate(("roll", "pitch", "yaw")):
            ax = axes[j]
            ax.plot(t, np.degrees(ref[:, j]), **_REF_STYLE)
            ax.plot(t, np.degrees(act[:, j]), color=color, linestyle="-")
            ax.set_title(f"sub {i + 1} {name}")
            ax.set_ylabel(f"{name} (deg)")
        handles = [Line2D([], [], **_REF_STYLE), Line2D([], [], color=color, linestyle="-")]
        axes[0].legend(handles, ["setpoint", "actual"], loc="best")
        _error_panel(axes[3], t, axis_err, r"thrust-axis error: angle of $R_d e_3$, $R e_3$", "deg", color)
        for ax in axes:
            ax.set_xlabel("t (s)")
        if K:
            axes[0].set_xlim(t[0], t[-1] if t[-1] > t[0] else t[0] + 1.0)
        fig.suptitle(title or f"Attitude tracking of sub-aircraft {i + 1} (PX4 law)", fontsize=12)
        fig.savefig(out)
    return out


CONTROLLER_COLORS = {"tlc": "#1f4fd6", "mpc": "#d65a1f"}  # one colour per controller in comparisons


def plot_error_comparison(logs: dict[str, dict], path: str | Path, title: str = "") -> Path:
    """Position and attitude tracking errors of several runs (e.g. TLC vs MPC) over time (Figures 14-15).

    ``logs`` maps a label (controller name) to a log. Panels: position error per axis and its
    norm (m), attitude error angle (deg). Returns the path written.
    """
    # matplotlib is heavy (0.34 s to import, measured): loaded only when a figure is drawn
    from matplotlib import rc_context
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    out = _output_path(path)
    with rc_context(STYLE):
        fig = Figure(figsize=(13.5, 6.0), layout="constrained")
        FigureCanvasAgg(fig)
        axes = fig.subplots(2, 3, sharex=True)
        for j, (label, log) in enumerate(logs.items()):
            color = CONTROLLER_COLORS.get(label, f"C{j}")
            t = _array(log, "t", ())
            K = t.shape[0]
            e = _array(log, "p0", (3,), K) - _array(log, "p0_ref", (3,), K)
            pos_err, att_err = tracking_errors(log)
            for a, name in enumerate("xyz"):
                axes.flat[a].plot(t, e[:, a], color=color, label=label)
                axes.flat[a].set_title(f"position error {name}")
                axes.flat[a].set_ylabel(f"$e_{name}$ (m)")
            axes.flat[3].plot(t, pos_err, color=color, label=label)
            axes.flat[4].plot(t, att_err, color=color, label=label)
            rpy, rpy_ref = attitude_rpy_deg(log)
            axes.flat[5].plot(t, rpy[:, 2] - rpy_ref[:, 2], color=color, label=label)
        axes.flat[3].set_title(r"position error $\|p - p_\mathrm{ref}\|$")
        axes.flat[3].set_ylabel("error (m)")
        axes.flat[4].set_title(r"attitude error: angle of $R_\mathrm{ref}^\top R$")
        axes.flat[4].set_ylabel("error (deg)")
        axes.flat[5].set_title("yaw error")
        axes.flat[5].set_ylabel("yaw − yaw_ref (deg)")
        for ax in axes[1]:
            ax.set_xlabel("t (s)")
        axes.flat[0].legend(loc="best")
        fig.suptitle(title or "Tracking errors", fontsize=12)
        fig.savefig(out)
    return out


def plot_reliability(curves: dict[str, tuple[int, int]], path: str | Path, p_max: float = 0.05) -> Path:
    """Figure 16 generalised: P(loss of control) against one autopilot's failure probability.

    ``curves`` maps a label to (n autopilots, failures tolerated). Returns the path written.
    """
    # matplotlib is heavy (0.34 s to import, measured): loaded only when a figure is drawn
    from matplotlib import rc_context
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    out = _output_path(path)
    p = np.linspace(0.0, p_max, 201)
    with rc_context(STYLE):
        fig = Figure(figsize=(7.0, 4.5), layout="constrained")
        FigureCanvasAgg(fig)
        ax = fig.subplots()
        ax.plot(p, p, color=REFERENCE_COLOR, linestyle="--", label="one autopilot")
        for j, (label, (n, k)) in enumerate(curves.items()):
            ax.plot(p, loss_probability(n, p, k), color=f"C{j}", label=label)
        ax.set_xlabel(r"$P(f_1)$: one autopilot fails")
        ax.set_ylabel("P(loss of control)")
        ax.set_title("Reliability of an assembly (Remark 8)")
        ax.legend(loc="best")
        fig.savefig(out)
    return out


def plot_campaign(rows: list[dict[str, Any]], path: str | Path, title: str = "") -> Path:
    """Distributions of the tracking errors of a Monte Carlo campaign, per scenario and controller.

    ``rows`` are :func:`ava_drake.campaign.run_one` rows (``scenario``, ``controller``, ``status``,
    ``pos_rms_m``, ``att_rms_deg``, ``pos_max_m``, ``att_max_deg``). Panels: one per metric, a box
    (quartiles, whiskers at 1.5 IQR) per (scenario, controller) over its completed runs, with every
    run drawn as a dot; failed runs are counted under each box. Returns the path written.
    """
    # matplotlib is heavy (0.34 s to import, measured): loaded only when a figure is drawn
    from matplotlib import rc_context
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    metrics = (
        ("pos_rms_m", "position error RMS (m)"),
        ("att_rms_deg", "attitude error RMS (deg)"),
        ("pos_max_m", "position error max (m)"),
        ("att_max_deg", "attitude error max (deg)"),
    )
    groups: list[tuple[str, str]] = []
    for r in rows:
        g = (str(r["scenario"]), str(r["controller"]))
        if g not in groups:
            groups.append(g)
    if not groups:
        raise AvaInputError("plot_campaign: no runs to plot")
    one_scenario = len({g[0] for g in groups}) == 1
    out = _output_path(path)
    rng = np.random.default_rng(0)  # the dots' horizontal jitter only
    with rc_context(STYLE):
        fig = Figure(figsize=(max(7.0, 2.0 + 1.3 * len(groups)) * 1.6, 6.5), layout="constrained")
        FigureCanvasAgg(fig)
        axes = fig.subplots(2, 2)
        labels = []
        for sc, c in groups:
            sel = [r for r in rows if (str(r["scenario"]), str(r["controller"])) == (sc, c)]
            failed = sum(1 for r in sel if r["status"] != "COMPLETE")
            name = c if one_scenario else f"{sc}\n{c}"
            labels.append(f"{name}\n{len(sel) - failed} ok, {failed} failed")
        for ax, (key, label) in zip(axes.flat, metrics, strict=True):
            for j, (sc, c) in enumerate(groups):
                v = np.array(
                    [
                        float(r[key])
                        for r in rows
                        if (str(r["scenario"]), str(r["controller"])) == (sc, c)
                        and r["status"] == "COMPLETE"
                        and key in r
                    ]
                )
                v = v[np.isfinite(v)]
                color = CONTROLLER_COLORS.get(c, f"C{j}")
                if v.size:
                    bp = ax.boxplot(v, positions=[j], widths=0.5, showfliers=False, patch_artist=True)
                    for box in bp["boxes"]:
                        box.set(facecolor=color, alpha=0.25, edgecolor=color)
                    for part in ("whiskers", "caps", "medians"):
                        for line in bp[part]:
                            line.set(color=color)
                    ax.plot(j + rng.uniform(-0.15, 0.15, v.size), v, "o", color=color, markersize=2.5, alpha=0.6)
            ax.set_xticks(range(len(groups)), labels)
            ax.set_xlim(-0.6, len(groups) - 0.4)
            ax.set_title(label)
            ax.set_ylabel("error " + label[label.index("(") :])
        fig.suptitle(title or f"Monte Carlo campaign: {len(rows)} runs", fontsize=12)
        fig.savefig(out)
    return out
