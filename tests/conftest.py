"""Shared test setup: headless plotting, repository paths, cached closed-loop runs."""

from __future__ import annotations

import functools
import os
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

import pytest  # noqa: E402

from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from diagrams import run_simulation

REPO = Path(__file__).resolve().parents[1]
ASSEMBLIES = REPO / "configs" / "assemblies"


@functools.cache
def cached_run(assembly: str, scenario: str, duration: float | None = None, controller: str = "tlc"):
    """One closed-loop run per (assembly, scenario, duration, controller) per test process."""

    asm_spec = str(ASSEMBLIES / assembly) if assembly.endswith(".yaml") else assembly
    return run_simulation(load_assembly(asm_spec), load_scenario(scenario), controller, duration=duration)


@pytest.fixture
def repo() -> Path:
    return REPO
