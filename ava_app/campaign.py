"""Monte Carlo campaigns: many independent closed-loop runs in parallel on Dask ``distributed``.

``ava campaign --controllers tlc mpc --seeds N --scenario NAME... --uncertainty mass=0.8:1.2 ...``
plans one run per (scenario, seed, controller), sends them to a Dask cluster (a
``LocalCluster`` of one single-threaded worker process per core by default, or an existing
scheduler with ``--scheduler ADDRESS``), and collects one row of metrics per run
(:func:`ava_drake.compare.run_metrics`) into ``runs.csv``, with a summary table and a plot of the
error distributions per controller (:func:`ava_drake.plotting.plot_campaign`).

Determinism: a run is a pure function of its :class:`RunSpec`. Seed ``k`` offsets the scenario's
disturbance and noise seeds (as :func:`ava_app.compare.seeded`) and draws the model-uncertainty
sample from ``numpy.random.default_rng([UNCERTAINTY_SEED, k])``; both controllers of one seed fly
the same sample (a paired comparison). The seeds are Context parameters, so a worker builds one
diagram per (assembly, scenario, controller, model sample) and flies each seed in a fresh Context
of it; without model uncertainty every seed shares one diagram. Rerunning the same seeds gives
the same rows, bit for bit, except the wall-clock columns (:data:`TIMING_COLUMNS`).

A run that raises, or stops early (a diverged :class:`~ava_drake.simulation.ExitStatus`), is a
row with its ``status`` and ``reason``; the campaign goes on.
"""

from __future__ import annotations

import csv
import math
import os
import time
import traceback
from collections import OrderedDict
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ava_drake.errors import AvaInputError
from ava_drake.params import load_assembly
from ava_drake.scenarios import Scenario, load_scenario
from diagrams import AvaDiagram, build_diagram, run_diagram

from .compare import run_metrics

UNCERTAINTY_SEED = 0x5EED  # the first entry of every uncertainty sample's seed sequence
TIMING_COLUMNS = (
    "wall_time_s",
    "cpu_time_s",
    "compute_median_ms",
    "compute_p99_ms",
)  # wall-clock: differ between reruns
UNCERTAINTY_KEYS = {
    "mass": "payload mass the controller believes / truth, a range LO:HI (multiplies the scenario's)",
    "inertia": "payload inertia the controller believes / truth, a range LO:HI (multiplies the scenario's)",
    "com": "controller's COM error, m: each of x and y uniform in [-R, R] (added to the scenario's)",
    "added_mass": "mass on the platform the controller does not know, kg, a range LO:HI (at the platform COM)",
}


@dataclass(frozen=True)
class Uncertainty:
    """The uncertainty set: ranges sampled uniformly and independently per seed."""

    mass: tuple[float, float] = (1.0, 1.0)
    inertia: tuple[float, float] = (1.0, 1.0)
    com: float = 0.0  # m
    added_mass: tuple[float, float] = (0.0, 0.0)  # kg

    def sample(self, seed: int) -> dict[str, float]:
        """The sample of seed ``seed`` (a pure function of the seed)."""
        rng = np.random.default_rng([UNCERTAINTY_SEED, int(seed)])
        u = rng.uniform(size=5)
        return {
            "mass_scale": self.mass[0] + (self.mass[1] - self.mass[0]) * float(u[0]),
            "inertia_scale": self.inertia[0] + (self.inertia[1] - self.inertia[0]) * float(u[1]),
            "com_x_m": self.com * (2.0 * float(u[2]) - 1.0) + 0.0,  # + 0.0: no "-0.0" when com = 0
            "com_y_m": self.com * (2.0 * float(u[3]) - 1.0) + 0.0,
            "added_mass_kg": self.added_mass[0] + (self.added_mass[1] - self.added_mass[0]) * float(u[4]),
        }

    def describe(self) -> str:
        return (
            f"mass {self.mass[0]:g}:{self.mass[1]:g}, inertia {self.inertia[0]:g}:{self.inertia[1]:g}, "
            f"com ±{self.com:g} m, added_mass {self.added_mass[0]:g}:{self.added_mass[1]:g} kg"
        )


def _range(key: str, text: str, positive: bool) -> tuple[float, float]:
    parts = text.split(":")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise AvaInputError(f"--uncertainty {key}={text}: give numbers as LO:HI (e.g. {key}=0.8:1.2)") from None
    if len(vals) == 1:
        vals = vals * 2
    if len(vals) != 2 or not all(math.isfinite(v) for v in vals):
        raise AvaInputError(f"--uncertainty {key}={text}: give a finite range LO:HI (e.g. {key}=0.8:1.2)")
    lo, hi = vals
    if lo > hi:
        raise AvaInputError(f"--uncertainty {key}={text}: LO must not exceed HI; write {key}={hi:g}:{lo:g}")
    if positive and lo <= 0:
        raise AvaInputError(f"--uncertainty {key}={text}: a scale must be > 0")
    if not positive and lo < 0:
        raise AvaInputError(f"--uncertainty {key}={text}: must be >= 0")
    return lo, hi


def parse_uncertainty(items: Iterable[str]) -> Uncertainty:
    """``["mass=0.8:1.2", "inertia=0.7:1.3", "com=0.03", "added_mass=0:1"]`` → :class:`Uncertainty`."""
    kw: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in UNCERTAINTY_KEYS:
            allowed = "; ".join(f"{k}: {v}" for k, v in UNCERTAINTY_KEYS.items())
            raise AvaInputError(f"--uncertainty '{item}': expected KEY=VALUE with KEY one of: {allowed}")
        if key in kw:
            raise AvaInputError(f"--uncertainty: '{key}' is given twice")
        if key == "com":
            lo, hi = _range(key, value, positive=False)
            if lo != hi:
                raise AvaInputError(f"--uncertainty com={value}: give one radius in m (e.g. com=0.03)")
            kw[key] = lo
        else:
            kw[key] = _range(key, value, positive=key in ("mass", "inertia"))
    return Uncertainty(**kw)


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign; everything a worker needs (picklable specs, loaded in the worker)."""

    assembly: Any  # built-in name, YAML path (str) or mapping
    scenario: Any  # built-in name, YAML path (str) or mapping
    controller: str
    seed: int
    uncertainty: Uncertainty
    duration: float | None = None  # s; the scenario's when None

    @property
    def scenario_label(self) -> str:
        if isinstance(self.scenario, dict):
            return str(self.scenario.get("name", "<dict>"))
        return Path(str(self.scenario)).stem


def apply_sample(scenario: Any, sample: dict[str, float]) -> Any:
    """The scenario with one uncertainty sample applied (controller model and unknown added mass)."""
    # The sampled mass sits at the payload COM and joins the scenario's own added block (if any) at
    # their combined COM; the parallel-axis inertia of that combination is neglected.
    added = scenario.added_mass + sample["added_mass_kg"]
    offset = scenario.added_mass_offset
    if added > 0:
        offset = scenario.added_mass * scenario.added_mass_offset / added
    return replace(
        scenario,
        model_mass_scale=scenario.model_mass_scale * sample["mass_scale"],
        model_inertia_scale=scenario.model_inertia_scale * sample["inertia_scale"],
        model_com_offset=scenario.model_com_offset + np.array([sample["com_x_m"], sample["com_y_m"], 0.0]),
        added_mass=added,
        added_mass_offset=offset,
    )


DIAGRAM_CACHE_SIZE = 4  # built diagrams a worker keeps (one per assembly, scenario, controller, model sample)
_DIAGRAMS: OrderedDict[tuple, tuple[AvaDiagram, Scenario]] = OrderedDict()


def _diagram_key(spec: RunSpec, sample: dict[str, float]) -> tuple:
    """What a built diagram depends on: everything of the spec but the seed, and the model sample (which
    changes the assemblies; the seeds only change Context parameters)."""
    return (repr(spec.assembly), repr(spec.scenario), spec.controller, spec.duration, tuple(sorted(sample.items())))


def _diagram_for(spec: RunSpec, sample: dict[str, float], reuse: bool) -> tuple[AvaDiagram, Scenario]:
    """The diagram of ``spec`` without its seed (built, or this worker's from an earlier seed) and its scenario."""
    key = _diagram_key(spec, sample)
    if reuse and key in _DIAGRAMS:
        _DIAGRAMS.move_to_end(key)
        return _DIAGRAMS[key]
    sc = load_scenario(spec.scenario)
    if spec.duration is not None:
        sc = sc.with_duration(spec.duration)
    sc = apply_sample(sc, sample)
    built = (build_diagram(load_assembly(spec.assembly), sc, spec.controller), sc)
    if reuse:
        _DIAGRAMS[key] = built
        while len(_DIAGRAMS) > DIAGRAM_CACHE_SIZE:
            _, (old, _) = _DIAGRAMS.popitem(last=False)
            _release(old)
    return built


def run_one(spec: RunSpec, reuse: bool = True) -> dict[str, Any]:
    """Fly one run; never raises: an exception or an early stop is a row with its reason.

    ``reuse``: fly the seed in a fresh Context of this worker's diagram for the same assembly, scenario,
    controller and model sample (built by an earlier seed), rather than building one; the row is the same
    (tests/test_campaign.py), the build is saved."""

    sample = spec.uncertainty.sample(spec.seed)
    row: dict[str, Any] = {
        "scenario": spec.scenario_label,
        "controller": spec.controller,
        "seed": spec.seed,
        **sample,
        "status": "ERROR",
        "reason": "",
        "sim_time_s": math.nan,
        "wall_time_s": math.nan,
        "cpu_time_s": math.nan,
    }
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        ava, sc = _diagram_for(spec, sample, reuse)
        # seed k offsets the scenario's disturbance and noise seeds (ava_app.compare.seeded), in the Context
        context = ava.new_context(sc.disturbance.seed + spec.seed, sc.noise.seed + spec.seed)
        result = run_diagram(ava, context=context)
        row["sim_time_s"] = result.sim_time
        row["status"] = result.status.name
        row["reason"] = "" if result.ok else result.message
        if result.log:
            row.update({k: v for k, v in run_metrics(result).items() if k != "status"})
        result.log.clear()
        if not reuse:
            _release(ava)
    except Exception as e:  # noqa: BLE001 (a failed run is a row, not the end of the campaign)
        where = traceback.extract_tb(e.__traceback__)[-1]
        row["status"] = "ERROR"
        row["reason"] = f"{type(e).__name__}: {e} ({Path(where.filename).name}:{where.lineno})"
    row["wall_time_s"] = time.perf_counter() - t0
    row["cpu_time_s"] = time.process_time() - c0
    return row


def _release(ava: AvaDiagram) -> None:
    """Drop what a diagram no longer used holds. A pydrake diagram of Python systems is kept alive from C++
    (pybind keep-alive), so without this every built diagram's controller stayed in the worker (measured
    before the reuse: 8 MB per MPC run of 0.5 s, 2.5 MB with this)."""
    ava.close()
    for system in (ava.controller, ava.allocator, ava.recorder):
        if system is not None:
            vars(system).clear()
    vars(ava).clear()


def plan(
    assembly: Any,
    scenarios: Iterable[Any],
    controllers: Iterable[str],
    seeds: int | Iterable[int],
    uncertainty: Uncertainty | None = None,
    duration: float | None = None,
) -> list[RunSpec]:
    """One :class:`RunSpec` per (scenario, seed, controller), in that order."""
    seed_list = list(range(seeds)) if isinstance(seeds, int) else [int(s) for s in seeds]
    unc = uncertainty or Uncertainty()
    assembly = _absolute(assembly)
    return [
        RunSpec(assembly, _absolute(sc), c, s, unc, duration)
        for sc in scenarios
        for s in seed_list
        for c in controllers
    ]


def _absolute(spec: Any) -> Any:
    """A spec naming an existing file, as an absolute path (workers need not share our working directory)."""
    if isinstance(spec, str | Path) and Path(spec).is_file():
        return str(Path(spec).resolve())
    return spec


def default_cluster(workers: int | None = None) -> Any:
    """A LocalCluster on loopback only: one process per core (or ``workers``), one thread each."""
    # Dask: 0.32 s to import (measured), so only when a campaign asks for a cluster
    from distributed import LocalCluster

    n = workers or os.cpu_count() or 1
    return LocalCluster(
        n_workers=n,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address="127.0.0.1:0",  # its HTTP server (health, metrics) on loopback, any free port
        silence_logs=40,  # logging.ERROR
    )


def run_campaign(
    specs: list[RunSpec],
    client: Any = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict[str, Any]]:
    """Run ``specs`` on ``client`` (a ``distributed.Client``; in this process when None).

    Returns one row per spec, in the order of ``specs``; ``progress(done, total)`` after each.
    """
    rows: list[dict[str, Any] | None] = [None] * len(specs)
    if client is None:
        for k, s in enumerate(specs):
            rows[k] = run_one(s)
            if progress:
                progress(k + 1, len(specs))
        return rows  # type: ignore[return-value]
    from distributed import as_completed  # Dask (0.32 s to import), only when a client was given

    futures = client.map(run_one, specs, pure=False)
    index = {f.key: k for k, f in enumerate(futures)}
    done = 0
    for fut in as_completed(futures):
        k = index[fut.key]
        try:
            rows[k] = fut.result()
        except Exception as e:  # noqa: BLE001 (a worker lost mid-run, say)
            rows[k] = {
                "scenario": specs[k].scenario_label,
                "controller": specs[k].controller,
                "seed": specs[k].seed,
                **specs[k].uncertainty.sample(specs[k].seed),
                "status": "ERROR",
                "reason": f"{type(e).__name__}: {e}",
            }
        done += 1
        if progress:
            progress(done, len(specs))
    return rows  # type: ignore[return-value]


def deterministic(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows without their wall-clock columns: what must be identical when a campaign is rerun."""
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def write_csv(path: str | Path, rows: list[dict[str, Any]]) -> Path:
    """One row per run; floats written with ``repr`` (exact round trip); columns are the union, in order."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, restval="")
        w.writeheader()
        w.writerows(rows)
    return path


SUMMARY_METRICS = (("pos_rms_m", "pos RMS (m)", ".4f"), ("att_rms_deg", "att RMS (deg)", ".3f"),
                   ("pos_max_m", "pos max (m)", ".4f"), ("att_max_deg", "att max (deg)", ".3f"))  # fmt: skip


def summarize_campaign(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (scenario, controller): runs, completed, failed, and median / p90 / max of the error metrics."""
    out = []
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["controller"]), []).append(r)
    for (sc, c), rs in groups.items():
        ok = [r for r in rs if r["status"] == "COMPLETE"]
        entry: dict[str, Any] = {"scenario": sc, "controller": c, "runs": len(rs), "completed": len(ok)}
        entry["failed"] = len(rs) - len(ok)
        for key, _, _ in SUMMARY_METRICS:
            v = np.array([r[key] for r in ok if key in r], dtype=float)
            v = v[np.isfinite(v)]
            entry[key] = (
                (float(np.median(v)), float(np.percentile(v, 90)), float(v.max())) if v.size else (math.nan,) * 3
            )
        out.append(entry)
    return out


def format_summary(summary: list[dict[str, Any]]) -> str:
    """The summary as a Markdown table (median / p90 / max over the completed runs)."""
    head = "| scenario | controller | runs | completed | failed | " + " | ".join(
        f"{label} median / p90 / max" for _, label, _ in SUMMARY_METRICS
    )
    lines = [head + " |", "|---" * (5 + len(SUMMARY_METRICS)) + "|"]
    for e in summary:
        cells = [" / ".join(f"{x:{fmt}}" for x in e[key]) for key, _, fmt in SUMMARY_METRICS]
        lines.append(
            f"| {e['scenario']} | {e['controller']} | {e['runs']} | {e['completed']} | {e['failed']} | "
            + " | ".join(cells)
            + " |"
        )
    return "\n".join(lines)
