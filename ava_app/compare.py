"""Controller comparison (the paper's Section 4.5): the same scenarios, seeds and uncertainty.

:func:`compare` flies every (scenario, seed) with each controller through the same builder,
so the runs differ only in the payload controller, and writes into ``out``:

- ``report.md``: a table per scenario (mean over seeds, and the spread when there are several)
  of RMS and max position error (m) and attitude error (deg), over the run and its steady
  part, thrust effort, joint-cone violations, controller compute time per step (median, p99)
  and MPC fallbacks; the MPC/TLC ratios; the figures;
- ``results.csv``: one row per run with the same figures;
- ``figures/``: per scenario (first seed), each controller's tracking profile (Figures 12-13)
  and both controllers' errors over time (Figures 14-15);
- ``logs/``: each run's log (``.npz``, as ``ava sim --log``).
"""

from __future__ import annotations

import csv
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ava_drake.errors import AvaInputError
from ava_drake.metrics import comparison_metrics
from ava_drake.params import Assembly
from ava_drake.plotting import plot_error_comparison, plot_tracking
from ava_drake.scenarios import Scenario, load_scenario
from diagrams import SimResult, run_simulation, save_log

DEFAULT_SCENARIOS = ("hover", "independent-6d", "hover-uncertain", "hover-uncertain-reverse")
METRICS = (
    ("pos_rms_m", "pos RMS (m)", ".4f"),
    ("pos_max_m", "pos max (m)", ".4f"),
    ("pos_rms_steady_m", "pos RMS steady (m)", ".4f"),
    ("att_rms_deg", "att RMS (deg)", ".3f"),
    ("att_max_deg", "att max (deg)", ".3f"),
    ("att_rms_steady_deg", "att RMS steady (deg)", ".3f"),
    ("thrust_mean_N", "mean ΣT (N)", ".2f"),
    ("thrust_dev_rms_N", "T_i RMS dev. (N)", ".3f"),
    ("cone_violations", "cone viol. (samples)", "d"),
    ("thrust_saturations", "thrust out of limits (samples)", "d"),
    ("compute_median_ms", "step median (ms)", ".3f"),
    ("compute_p99_ms", "step p99 (ms)", ".3f"),
    ("fallbacks", "QP fallbacks", "d"),
)


def seeded(scenario: Scenario, seed: int) -> Scenario:
    """The scenario with its disturbance and noise seeds offset by ``seed``."""
    return replace(
        scenario,
        disturbance=replace(scenario.disturbance, seed=scenario.disturbance.seed + seed),
        noise=replace(scenario.noise, seed=scenario.noise.seed + seed),
    )


def run_metrics(result: SimResult) -> dict[str, Any]:
    """The comparison's figures for one run (:func:`ava_drake.metrics.comparison_metrics` of its log)."""
    stats = result.controller_statistics
    return {
        "status": result.status.name,
        **comparison_metrics(result.log, result.summary, result.sim_time, stats.step_times, stats.fallbacks),
    }


def compare(
    assembly: Assembly,
    scenarios: list[str] | tuple[str, ...] = DEFAULT_SCENARIOS,
    seeds: int = 1,
    out: str | Path = "out/compare",
    controllers: tuple[str, ...] = ("tlc", "mpc", "mpc-of"),
    duration: float | None = None,
    progress: Callable[[str], None] | None = None,  # called after each run with its label
    write_logs: bool = True,
) -> list[dict[str, Any]]:
    """Run the comparison and write the report; returns one row (dict) per run."""
    if seeds < 1:
        raise AvaInputError(f"--seeds {seeds}: give at least 1 seed")
    out = Path(out)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    if write_logs:
        (out / "logs").mkdir(parents=True, exist_ok=True)
    loaded = [load_scenario(s) for s in scenarios]
    rows: list[dict[str, Any]] = []
    figures: dict[str, list[str]] = {}
    for sc in loaded:
        if duration is not None:
            sc = sc.with_duration(duration)
        random = sc.disturbance.active or sc.noise.active
        for seed in range(seeds if random else 1):
            scs = seeded(sc, seed)
            results: dict[str, SimResult] = {}
            for c in controllers:
                r = run_simulation(assembly, scs, c)
                if progress:
                    progress(f"{sc.name} seed {seed} {c}")
                results[c] = r
                row = {"scenario": sc.name, "seed": seed, "controller": c, **run_metrics(r)}
                rows.append(row)
                if write_logs:
                    save_log(out / "logs" / f"{sc.name}_seed{seed}_{c}.npz", r)
            if seed == 0:
                figs = []
                for c, r in results.items():
                    p = plot_tracking(r.log, out / "figures" / f"{sc.name}_{c}_tracking.png", f"{sc.name} / {c}")
                    figs.append(p.name)
                p = plot_error_comparison(
                    {c: r.log for c, r in results.items()},
                    out / "figures" / f"{sc.name}_errors.png",
                    f"{sc.name}: tracking errors",
                )
                figs.append(p.name)
                figures[sc.name] = figs
    _write_csv(out / "results.csv", rows)
    _write_report(out / "report.md", assembly, loaded, rows, figures, controllers, seeds)
    return rows


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def aggregate(rows: list[dict[str, Any]], scenario: str, controller: str) -> dict[str, tuple[float, float, int]]:
    """Mean, standard deviation and count over seeds of each metric."""
    sel = [r for r in rows if r["scenario"] == scenario and r["controller"] == controller]
    out = {}
    for key, _, _ in METRICS:
        v = np.array([r[key] for r in sel], dtype=float)
        out[key] = (float(v.mean()), float(v.std()), len(v))
    return out


def _fmt(mean: float, std: float, n: int, fmt: str) -> str:
    if fmt == "d":
        return f"{mean:.0f}" if n == 1 or std == 0 else f"{mean:.1f} ± {std:.1f}"
    return f"{mean:{fmt}}" if n == 1 else f"{mean:{fmt}} ± {std:{fmt}}"


_HEADER = " ".join(
    """Seeds offset the disturbance and noise seeds; a scenario with neither runs once. Every controller
    flies the same plant, initial state, reference, disturbance and noise, and commands the same allocator.
    'steady' is from 10 s (or half of a shorter run). Mean ± standard deviation over seeds.""".split()
)

# Where each side's numbers come from (none was tuned on an uncertainty scenario)
TUNING = (
    "- **tlc**: the paper's gains (`ava_drake/assemblies/prototype.yaml`: ω_1..ω_4, the PD-spectral "
    "placement of Section 3), with integral limits sized from the load and COM error they must hold "
    "(the arithmetic is in that file).",
    "- **mpc**: weights derived from the TLC's loop bandwidths (`mpc/mpc.yaml`: position loop at "
    "1.5 rad/s, attitude loop at 4.5 rad/s, ζ = 1, an LQR argument written out there), checked on "
    "independent-6d (nominal).",
    "- **mpc-of**: the same weights; its disturbance estimate's bandwidth (`disturbance_bandwidth` in "
    "`mpc/mpc.yaml`) chosen on hover (nominal).",
)


def findings(stats: dict[str, dict[str, tuple[float, float, int]]], uncertain: bool) -> list[str]:
    """Per MPC beside the TLC: its error ratios to the TLC's and whether the paper's finding holds."""
    lines = []
    for c in [c for c in stats if c != "tlc"]:
        if "tlc" not in stats:
            break
        r = {k: stats[c][k][0] / stats["tlc"][k][0] if stats["tlc"][k][0] > 0 else float("nan") for k in RATIO_KEYS}
        larger = r["pos_rms_m"] > 1.05 and r["att_rms_deg"] > 1.05
        smaller = r["pos_rms_m"] < 0.95 and r["att_rms_deg"] < 0.95
        verdict = "larger than" if larger else "smaller than" if smaller else "mixed relative to"
        text = (
            f"**{c}**: RMS position error {r['pos_rms_m']:.2f}× and RMS attitude error {r['att_rms_deg']:.2f}× "
            f"the TLC's over the run ({r['pos_rms_steady_m']:.2f}× and {r['att_rms_steady_deg']:.2f}× steady): "
            f"its errors are **{verdict}** the TLC's here."
        )
        if uncertain:
            held = "holds" if larger else "does not hold"
            text += (
                " The paper's finding (the MPC's errors are larger under modelling uncertainty)"
                f" **{held}** against {c}."
            )
        else:
            within = max(r["pos_rms_m"], r["att_rms_deg"]) <= 1.25
            text += f" Nominal competence (both within 1.25× of the TLC): **{'yes' if within else 'no'}**."
        lines += [text, ""]
    return lines


RATIO_KEYS = ("pos_rms_m", "att_rms_deg", "pos_rms_steady_m", "att_rms_steady_deg")


def _write_report(
    path: Path,
    assembly: Assembly,
    scenarios: list[Scenario],
    rows: list[dict[str, Any]],
    figures: dict[str, list[str]],
    controllers: tuple[str, ...],
    seeds: int,
) -> None:
    lines = [
        "# TLC vs MPC (the paper's Section 4.5)",
        "",
        f"Assembly `{assembly.name}` (n = {assembly.n}); controllers {', '.join(controllers)}; "
        f"up to {seeds} seed(s) per scenario. " + _HEADER,
        "",
        "Where each controller's numbers come from (nothing was tuned on the uncertainty scenarios):",
        "",
        *TUNING,
        "",
    ]
    others = [c for c in controllers if c != "tlc"] if "tlc" in controllers else []
    for sc in scenarios:
        lines += [f"## {sc.name}", "", sc.description, ""]
        stats = {c: aggregate(rows, sc.name, c) for c in controllers}
        lines.append("| metric | " + " | ".join(controllers) + " |" + "".join(f" {c} / tlc |" for c in others))
        lines.append("|---" * (len(controllers) + 1 + len(others)) + "|")
        for key, label, fmt in METRICS:
            cells = [_fmt(*stats[c][key], fmt) for c in controllers]
            ratios = ""
            for c in others:
                a, b = stats[c][key][0], stats["tlc"][key][0]
                ratios += f" {a / b:.2f} |" if fmt != "d" and b > 0 else " — |"
            lines.append(f"| {label} | " + " | ".join(cells) + " |" + ratios)
        statuses = {
            c: sorted({r["status"] for r in rows if r["scenario"] == sc.name and r["controller"] == c})
            for c in controllers
        }
        lines += ["", "Run status: " + "; ".join(f"{c}: {', '.join(s)}" for c, s in statuses.items()), ""]
        lines += findings(stats, sc.uncertain)
        for fig in figures.get(sc.name, []):
            lines.append(f"![{fig}](figures/{fig})")
        lines.append("")
    path.write_text("\n".join(lines))
