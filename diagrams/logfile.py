"""The log file: ``save_log`` writes a run's ``.npz``, ``load_log`` reads one back.

Arrays as in README "The log" (``t``, ``p0``, ``R0``, ``thrust``, ...), plus three JSON strings: ``params``
(the plant's true model), ``controller_params`` (the controller's copy) and ``meta`` (controller, plant,
scenario, status, message, summary). Tests and tools read logs through :func:`load_log`, not by hand.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ava_drake.errors import AvaInputError
from ava_drake.scenarios import scenario_summary

from .run import SimResult

JSON_KEYS = ("params", "controller_params", "meta")


@dataclass(frozen=True)
class LogFile:
    """A log read back: the arrays, and the three JSON records decoded."""

    arrays: dict[str, np.ndarray]
    params: dict[str, Any]
    controller_params: dict[str, Any]
    meta: dict[str, Any]

    def __getitem__(self, key: str) -> np.ndarray:
        return self.arrays[key]


def save_log(path: str | Path, result: SimResult, extra: dict[str, Any] | None = None) -> Path:
    """Write the log ``.npz`` (array names in the README's "The log")."""
    ava = result.ava
    path = Path(path)
    if path.suffix != ".npz":
        raise AvaInputError(f"log file '{path}' must end in .npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "controller": ava.controller_name,
        "plant": ava.plant_name,
        "scenario": scenario_summary(ava.scenario),
        "status": result.status.name,
        "message": result.message,
        "summary": result.summary,
        **(extra or {}),
    }
    np.savez_compressed(
        path,
        **result.log,
        params=np.array(json.dumps(ava.plant_assembly.params_dict())),
        controller_params=np.array(json.dumps(ava.controller_assembly.params_dict())),
        meta=np.array(json.dumps(meta)),
    )
    return path


def load_log(path: str | Path) -> LogFile:
    """Read a log written by :func:`save_log`; a clear error if it is not one."""
    path = Path(path)
    if not path.is_file():
        raise AvaInputError(f"log '{path}' does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        raise AvaInputError(f"log '{path}' is not a .npz file ({e})") from None
    missing = [k for k in (*JSON_KEYS, "t") if k not in data]
    if missing:
        raise AvaInputError(f"log '{path}' lacks {', '.join(missing)}: not written by save_log")
    records = {k: json.loads(str(data.pop(k))) for k in JSON_KEYS}
    return LogFile(data, **records)
