"""Model-predictive payload controller: CasADi model from ``ava_drake.eom``, OSQP solver.

``MpcController`` has the TLC's ports, so ``build_diagram(..., controller="mpc")`` swaps it
in (registered in ``diagrams.builder.CONTROLLERS``). Settings: ``mpc/mpc.yaml``.
"""

from .config import MpcConfig, load_mpc_config
from .controller import MpcController, MpcMemory, MpcStepper
from .model import PayloadModel
from .qp import LtvMpcQp

__all__ = ["MpcController", "MpcMemory", "MpcStepper", "MpcConfig", "load_mpc_config", "PayloadModel", "LtvMpcQp"]
