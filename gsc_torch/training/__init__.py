"""Training the human intent model with Lightning (imports :mod:`gsc_torch.models` + lightning).

* :class:`TrajectoryDataModule`: leave-one-scene-out ETH/UCY windows, full-batch shards per process.
* :class:`HumanIntentLightningModule`: mode initialisation + full-batch L-BFGS on the mixture NLL of the futures.
* :class:`ExportHumanModel`: writes the plain checkpoint (``human_model.pt``) when a fit ends.
* :func:`main`: the ``gsc-train`` LightningCLI.

Loading a trained model needs no Lightning: ``HumanIntentModel.from_checkpoint(path)``
(:mod:`gsc_torch.models.human_checkpoint`).
"""

from ..models.human_checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .checkpoint import ExportHumanModel
from .cli import HumanTrainingCLI, build_cli, main
from .datamodule import TrajectoryDataModule, WindowSet
from .module import HumanIntentLightningModule, constant_velocity, fit_human_model, mixture_metrics

__all__ = [
    "CheckpointError",
    "ExportHumanModel",
    "HumanIntentLightningModule",
    "HumanTrainingCLI",
    "TrajectoryDataModule",
    "WindowSet",
    "build_cli",
    "constant_velocity",
    "fit_human_model",
    "load_checkpoint",
    "main",
    "mixture_metrics",
    "save_checkpoint",
]
