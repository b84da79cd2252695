"""Diagrams: one builder wires the paper's Figure 3 for any controller and plant, and runs it.

- ``builder``: ``build_diagram`` and the registries ``CONTROLLERS``, ``PLANTS``;
- ``plants``: ``PlantPorts`` and the simulated plant; ``can_plant``: ``plant="can"`` (SIL, or hardware);
- ``run``: the run loop (``run_simulation``, ``run_diagram``, ``ExitStatus``, ``SimResult``);
- ``logfile``: ``save_log`` / ``load_log``;
- ``bench``: the closed loop's speed figures (``ava bench``).
"""

from .builder import CONTROLLERS, MPC_CONTROLLERS, PLANTS, AvaDiagram, build_diagram
from .logfile import LogFile, load_log, save_log
from .plants import PlantPorts
from .run import (
    DEFAULT_SIMULATOR_CONFIG,
    ExitStatus,
    SimResult,
    raise_if_diverged,
    run_diagram,
    run_simulation,
    simulator_config,
)

__all__ = [
    "build_diagram",
    "AvaDiagram",
    "PlantPorts",
    "CONTROLLERS",
    "MPC_CONTROLLERS",
    "PLANTS",
    "run_simulation",
    "run_diagram",
    "raise_if_diverged",
    "simulator_config",
    "DEFAULT_SIMULATOR_CONFIG",
    "ExitStatus",
    "SimResult",
    "save_log",
    "load_log",
    "LogFile",
]
