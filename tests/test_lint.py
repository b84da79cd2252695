"""ruff (lint and format) is part of the test suite, so CI fails on a lint or format error."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

from conftest import REPO


def test_ruff_check_is_clean():
    local = Path(sys.executable).with_name("ruff")  # the test environment's own ruff first
    ruff = str(local) if local.exists() else shutil.which("ruff")
    assert ruff, "ruff is not installed: pip install -e '.[test]'"
    r = subprocess.run(
        [ruff, "check", "ava_drake", "diagrams", "mpc", "hardware_interface", "tests", "benchmarks", "notebooks"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stdout + r.stderr


def test_ruff_format_is_clean():
    local = Path(sys.executable).with_name("ruff")
    ruff = str(local) if local.exists() else shutil.which("ruff")
    assert ruff, "ruff is not installed: pip install -e '.[test]'"
    r = subprocess.run([ruff, "format", "--check", "."], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, "run 'ruff format .':\n" + r.stdout + r.stderr
