"""The log file: ``save_log`` and ``load_log`` round-trip a run; a file that is not a log is refused by name."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ava_drake.errors import AvaInputError
from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from diagrams import load_log, run_simulation, save_log


def test_save_then_load_gives_back_every_array_and_record(tmp_path: Path):
    asm = load_assembly("prototype")
    r = run_simulation(asm, load_scenario("hover"), duration=0.05)
    path = save_log(tmp_path / "run.npz", r, {"note": "x"})
    f = load_log(path)
    assert set(f.arrays) == set(r.log)
    for k, v in r.log.items():
        np.testing.assert_array_equal(f[k], v)
    assert f.meta["status"] == "COMPLETE" and f.meta["controller"] == "tlc" and f.meta["note"] == "x"
    assert f.meta["summary"]["pos_rms_m"] == pytest.approx(r.summary["pos_rms_m"], rel=1e-15)
    assert f.params["payload_mass"] == asm.payload_mass  # kg, the plant's true model
    assert f.controller_params["payload_mass"] == asm.payload_mass


def test_a_file_that_is_not_a_log_is_refused_by_name(tmp_path: Path):
    with pytest.raises(AvaInputError, match=r"log '.*nope\.npz' does not exist"):
        load_log(tmp_path / "nope.npz")
    bad = tmp_path / "text.npz"
    bad.write_text("not a zip")
    with pytest.raises(AvaInputError, match=r"log '.*text\.npz' is not a \.npz file"):
        load_log(bad)
    other = tmp_path / "other.npz"
    np.savez(other, t=np.zeros(3))
    with pytest.raises(AvaInputError, match=r"lacks params, controller_params, meta: not written by save_log"):
        load_log(other)
