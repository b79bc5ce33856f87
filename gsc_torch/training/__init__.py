"""Training the intent models with Lightning (imports :mod:`gsc_torch.models` + lightning).

* :class:`TrajectoryDataModule`: windows of your logs or the ETH/UCY preset, split (leave out,
  lists, time), full-batch shards per process.
* :class:`HumanIntentLightningModule`: the system around a :class:`~gsc_torch.models.HumanIntentModel`
  (mode initialisation + full-batch L-BFGS on the mixture NLL of the futures);
  :class:`~gsc_torch.training.robot_module.RobotIntentLightningModule` fits the robot belief.
* :class:`ExportHumanModel`: writes the plain checkpoint (``human_model.pt``) and its generated
  model card (:mod:`gsc_torch.training.card`) when a fit ends.
* :func:`main`: the ``gsc-train`` LightningCLI; :func:`train_human_model`: the same fit in-process.

Loading a trained model needs no Lightning: ``HumanIntentModel.from_checkpoint(path)``
(:mod:`gsc_torch.models.human_checkpoint`, where ``CheckpointError``, ``load_checkpoint`` and
``save_checkpoint`` live).
"""

from .checkpoint import ExportHumanModel
from .cli import HumanTrainingCLI, build_cli, main
from .datamodule import TrajectoryDataModule, WindowSet
from .module import HumanIntentLightningModule, constant_velocity, mixture_metrics, train_human_model

__all__ = [
    "ExportHumanModel",
    "HumanIntentLightningModule",
    "HumanTrainingCLI",
    "TrajectoryDataModule",
    "WindowSet",
    "build_cli",
    "constant_velocity",
    "train_human_model",
    "main",
    "mixture_metrics",
]
