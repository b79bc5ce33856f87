"""Learned belief models: the human and robot GP mixtures (Eq. III.1) the arbiters consume.

This layer imports the core (:mod:`gsc_torch`) and gpytorch; nothing in the core imports it.
"""

import warnings

# gpytorch (1.15) decorates functions with torch.jit.script at import time, which torch 2.13
# deprecates with a DeprecationWarning; silence exactly that notice, once, for every model module.
with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message=r".*torch\.jit\.script.*deprecated", category=DeprecationWarning)
    import gpytorch  # noqa: F401

__all__: list[str] = []

# --- robot model (planner + robot intent) -------------------------------------------------
from .planner import HomotopyPlanner, PlannerOutput, homotopy_signature, winding_angles  # noqa: E402
from .robot import RobotIntentModel, rbf_time_covariance  # noqa: E402

__all__ += [
    "HomotopyPlanner",
    "PlannerOutput",
    "RobotIntentModel",
    "homotopy_signature",
    "rbf_time_covariance",
    "winding_angles",
]
# --- end robot model ----------------------------------------------------------------------

# --- human model (intent GP mixture + plain checkpoints) -----------------------------------
from .human import HumanFrame, HumanIntentModel, HumanIntentTracker  # noqa: E402
from .human_checkpoint import CheckpointError, load_checkpoint, save_checkpoint  # noqa: E402
from .human_kalman import IntegratedWienerKernel, KalmanFilterCV, integrated_wiener_covariance  # noqa: E402
from .human_kmeans import KMeansResult, kmeans  # noqa: E402

__all__ += [
    "CheckpointError",
    "HumanFrame",
    "HumanIntentModel",
    "HumanIntentTracker",
    "IntegratedWienerKernel",
    "KalmanFilterCV",
    "KMeansResult",
    "integrated_wiener_covariance",
    "kmeans",
    "load_checkpoint",
    "save_checkpoint",
]
# --- end human model ----------------------------------------------------------------------
