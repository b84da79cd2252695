"""The SIL over the real FMU path: plant → MAVLink v2 ODOMETRY → pty → ``FmuStateSource`` (``fmu="mavlink"``)."""

from __future__ import annotations

import numpy as np
import pytest

from ava_drake.errors import AvaInputError
from ava_drake.metrics import tracking_errors
from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from diagrams import ExitStatus
from diagrams.run import run_simulation


@pytest.mark.slow
def test_the_sil_over_mavlink_flies_as_the_stand_in_within_float32():
    """independent-6d for 5 s over the CAN SIL, the FMU's state once sampled directly and once through real
    MAVLink frames on a pty: both complete and the position errors differ by at most 1e-5 m (measured 1.2e-6 m:
    ODOMETRY carries float32), while the errors themselves are 1.8 cm RMS."""
    asm, sc = load_assembly("prototype"), load_scenario("independent-6d")
    runs = {
        f: run_simulation(asm, sc, plant="can", duration=5.0, plant_options={"fmu": f}) for f in ("standin", "mavlink")
    }
    assert all(r.status is ExitStatus.COMPLETE for r in runs.values())
    (e_s, R_s), (e_m, R_m) = (tracking_errors(runs[f].log) for f in ("standin", "mavlink"))
    assert np.abs(e_s - e_m).max() < 1e-5 and np.abs(R_s - R_m).max() < 1e-3
    assert 0.01 < np.sqrt(np.mean(e_m**2)) < 0.03
    fmu = runs["mavlink"].ava.diagram.GetSubsystemByName("fmu_state_source")
    stats = fmu.stats()
    assert stats["accepted"] > 0.9 * 5.0 * 512 and not stats["rejected"], stats


def test_an_unknown_fmu_option_is_refused():

    with pytest.raises(AvaInputError, match=r"fmu 'serial': choose 'standin' or 'mavlink'"):
        run_simulation(load_assembly("prototype"), load_scenario("hover"), plant="can", duration=0.1,
                       plant_options={"fmu": "serial"})  # fmt: skip
