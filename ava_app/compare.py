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

DEFAULT_SCENARIOS = ("hover", "independent-6d", "hover-uncertain")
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
    controllers: tuple[str, ...] = ("tlc", "mpc"),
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
    """Seeds offset the disturbance and noise seeds; a scenario with neither runs once. Both controllers
    fly the same plant, initial state, reference, disturbance and noise, and command the same allocator.
    'steady' is from 10 s (or half of a shorter run). Mean ± standard deviation over seeds.""".split()
)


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
    ]
    for sc in scenarios:
        lines += [f"## {sc.name}", "", sc.description, ""]
        stats = {c: aggregate(rows, sc.name, c) for c in controllers}
        lines.append(
            "| metric | " + " | ".join(controllers) + (" | MPC / TLC |" if {"tlc", "mpc"} <= set(controllers) else " |")
        )
        lines.append("|---" * (len(controllers) + 1 + ({"tlc", "mpc"} <= set(controllers))) + "|")
        for key, label, fmt in METRICS:
            cells = [_fmt(*stats[c][key], fmt) for c in controllers]
            ratio = ""
            if {"tlc", "mpc"} <= set(controllers) and fmt != "d":
                a, b = stats["mpc"][key][0], stats["tlc"][key][0]
                ratio = f"{a / b:.2f}" if b > 0 else "—"
            extra = f" {ratio} |" if {"tlc", "mpc"} <= set(controllers) else ""
            lines.append(f"| {label} | " + " | ".join(cells) + " |" + extra)
        statuses = {
            c: sorted({r["status"] for r in rows if r["scenario"] == sc.name and r["controller"] == c})
            for c in controllers
        }
        lines += ["", "Run status: " + "; ".join(f"{c}: {', '.join(s)}" for c, s in statuses.items()), ""]
        if {"tlc", "mpc"} <= set(controllers):
            rp = stats["mpc"]["pos_rms_m"][0] / stats["tlc"]["pos_rms_m"][0]
            ra = stats["mpc"]["att_rms_deg"][0] / stats["tlc"]["att_rms_deg"][0]
            verdict = (
                "larger than"
                if rp > 1.05 and ra > 1.05
                else "smaller than"
                if rp < 0.95 and ra < 0.95
                else "mixed relative to"
            )
            lines += [
                f"Over the whole run the MPC's RMS position error is {rp:.2f}× and its RMS attitude error {ra:.2f}× "
                f"the TLC's: the MPC's errors are **{verdict}** the TLC's here.",
                "",
            ]
        for fig in figures.get(sc.name, []):
            lines.append(f"![{fig}](figures/{fig})")
        lines.append("")
    path.write_text("\n".join(lines))
