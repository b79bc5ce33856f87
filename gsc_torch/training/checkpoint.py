"""Checkpoints from Lightning runs: export the plain human-model file at the end of ``fit``.

The file format and the loaders live in :mod:`gsc_torch.models.human_checkpoint` (plain torch,
no Lightning needed to load); this module re-exports them and adds :class:`ExportHumanModel`,
the callback that writes ``human_model.pt`` into the run directory (or a given path) when a fit
ends, on rank 0 only, atomically.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning.pytorch as pl
from lightning.pytorch.utilities.rank_zero import rank_zero_info

from ..models.human_checkpoint import (
    FORMAT,
    VERSION,
    CheckpointError,
    checkpoint_dict,
    load_checkpoint,
    model_from_dict,
    save_checkpoint,
)

__all__ = [
    "ExportHumanModel",
    "CheckpointError",
    "save_checkpoint",
    "load_checkpoint",
    "checkpoint_dict",
    "model_from_dict",
    "FORMAT",
    "VERSION",
]


class ExportHumanModel(pl.Callback):
    """Write the fitted :class:`~gsc_torch.models.HumanIntentModel` when ``fit`` ends.

    Args:
        path: file to write; default ``<run dir>/<filename>`` where the run dir is
            ``trainer.log_dir`` (the logger's version folder, or ``default_root_dir``).
        filename: file name inside the run dir when ``path`` is not given.
        enabled: set ``False`` to write nothing (in-process helpers, tests).

    After the fit, :attr:`last_path` is the file written (``None`` if none).
    """

    def __init__(self, path: str | None = None, filename: str = "human_model.pt", enabled: bool = True) -> None:
        self.path = path
        self.filename = filename
        self.enabled = enabled
        self.last_path: Path | None = None

    def target(self, trainer: pl.Trainer) -> Path:
        if self.path is not None:
            return Path(self.path)
        run_dir = trainer.log_dir or trainer.default_root_dir
        return Path(run_dir) / self.filename

    def on_fit_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        model = getattr(pl_module, "model", None)
        if not self.enabled or model is None:
            return
        path = self.target(trainer)  # on every rank: trainer.log_dir is a collective under DDP
        if not trainer.is_global_zero:
            return
        meta: dict[str, Any] = {"trained_epochs": int(trainer.current_epoch), "world_size": int(trainer.world_size)}
        dm = getattr(trainer, "datamodule", None)
        if dm is not None and hasattr(dm, "describe"):
            meta.update(dm.describe())
        hp = getattr(pl_module, "hparams", None)
        if hp is not None:
            meta["hparams"] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dict(hp).items()}
        save_checkpoint(model, path, meta=meta)
        self.last_path = path
        rank_zero_info(f"exported human model to {path}")
