"""Checkpoints from Lightning runs: export the plain human-model file and its card at the end of ``fit``.

The file format and the loaders live in :mod:`gsc_torch.models.human_checkpoint` (plain torch,
no Lightning needed to load); this module adds :class:`ExportHumanModel`,
the callback that writes ``human_model.pt`` into the run directory (or a given path) when a fit
ends, on rank 0 only, atomically, and beside it the generated model card ``human_model.md``
(:mod:`gsc_torch.training.card`: the data, the split, held-out metrics beside constant
velocity and a Kalman filter).
"""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
from lightning.pytorch.utilities.rank_zero import rank_zero_info

from ..io import atomic_write
from ..models.human_checkpoint import save_checkpoint

__all__ = ["ExportHumanModel"]


class ExportHumanModel(pl.Callback):
    """Write the fitted :class:`~gsc_torch.models.HumanIntentModel` when ``fit`` ends.

    Args:
        path: file to write; default ``<run dir>/<filename>`` where the run dir is
            ``trainer.log_dir`` (the logger's version folder, or ``default_root_dir``).
        filename: file name inside the run dir when ``path`` is not given.
        enabled: set ``False`` to write nothing (in-process helpers, tests).
        card: also write the model card (the checkpoint's path with ``.md``), with held-out
            metrics when the data module has a test split.

    After the fit, :attr:`last_path` is the file written (``None`` if none) and
    :attr:`last_card` the card (``None`` if none).
    """

    def __init__(self, path: str | None = None, filename: str = "human_model.pt", enabled: bool = True, card: bool = True) -> None:
        self.path = path
        self.filename = filename
        self.enabled = enabled
        self.card = card
        self.last_path: Path | None = None
        self.last_card: Path | None = None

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
        if self.card and dm is not None and hasattr(dm, "describe"):
            self.last_card = self.write_card(path, model, dm)
            rank_zero_info(f"wrote its model card to {self.last_card}")

    @staticmethod
    def write_card(path: Path, model: Any, dm: Any) -> Path:
        """Score ``model`` on the data module's held-out windows and write ``path.with_suffix('.md')``."""
        from .card import heldout_metrics, model_card

        data = dm.describe()
        test = getattr(dm, "test", None)
        metrics = None
        heldout = "no held-out windows"
        if test is not None and len(test) > 0:
            metrics = heldout_metrics(model, test.obs, test.fut, dm.train.obs, dm.train.fut)
            heldout = f"the {len(test):,} held-out windows ({', '.join(data.get('test_scenes', []))})"
        command = (
            " ".join(["gsc-train", *(shlex.quote(a) for a in sys.argv[1:])]) if Path(sys.argv[0]).name.startswith("gsc-train") else None
        )
        text = model_card(str(path), data, metrics, heldout=heldout, model=model, command=command)
        return atomic_write(path.with_suffix(".md"), text)
