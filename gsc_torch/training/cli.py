"""``gsc-train``: the LightningCLI entry point for the human intent model.

Examples::

    gsc-train fit --config training/human_eth_ucy.yaml          # the shipped checkpoint
    gsc-train fit --config training/human_loo.yaml --data.test_scene=hotel
    gsc-train fit --config training/human_loo.yaml --print_config
    gsc-train fit --config training/robot_loo.yaml --data.test_scene=hotel   # the robot belief

The training system is the human one (:class:`HumanIntentLightningModule`) unless a recipe names
another under ``model: class_path:`` (:class:`~gsc_torch.training.robot_module.RobotIntentLightningModule`:
:class:`RobotTrainingCLI`, subclass mode; the recipe gives the planner's ``horizon`` and ``dt``
and the module checks them against the data module's).

The configuration is ``class_path`` / ``init_args`` YAML (jsonargparse); LightningCLI's
``SaveConfigCallback`` writes the resolved ``config.yaml`` into the run directory, next to the
exported ``human_model.pt`` (:class:`~gsc_torch.training.checkpoint.ExportHumanModel`).
``obs_len``, ``horizon`` and ``dt`` are set once, under ``data``, and linked into the human model
(``model.model``, a :class:`~gsc_torch.models.HumanIntentModel` inside the training module).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import yaml
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI

from .datamodule import TrajectoryDataModule
from .module import HumanIntentLightningModule

__all__ = ["HumanTrainingCLI", "RobotTrainingCLI", "build_cli", "main"]


class HumanTrainingCLI(LightningCLI):
    """LightningCLI with the window layout linked from the data module into the model."""

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        for key in ("obs_len", "horizon", "dt"):
            parser.link_arguments(f"data.{key}", f"model.model.init_args.{key}")


class RobotTrainingCLI(LightningCLI):
    """LightningCLI for :class:`~gsc_torch.training.robot_module.RobotIntentLightningModule` (subclass mode)."""


def _recipe_model_class(args: Any) -> str | None:
    """The ``model: class_path:`` named by the ``--config`` files in ``args`` (the last one wins), if any."""
    argv = list(sys.argv[1:] if args is None else args) if not isinstance(args, dict) else []
    paths = [a.split("=", 1)[1] for a in argv if isinstance(a, str) and a.startswith("--config=")]
    paths += [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--config"]
    found = None
    for p in paths:
        try:
            cfg = yaml.safe_load(Path(p).read_text())
        except (OSError, yaml.YAMLError):
            continue  # LightningCLI reports it
        model = cfg.get("model") if isinstance(cfg, dict) else None
        if isinstance(model, dict) and isinstance(model.get("class_path"), str):
            found = model["class_path"]
    return found


def build_cli(args: Any = None, run: bool = True) -> LightningCLI:
    """Build (and by default run) the CLI; ``args`` a list of strings or a dict (default ``sys.argv``)."""
    model_class = _recipe_model_class(args)
    if model_class is not None and model_class.rsplit(".", 1)[-1] == "RobotIntentLightningModule":
        from .robot_module import RobotIntentLightningModule

        return RobotTrainingCLI(
            RobotIntentLightningModule,
            TrajectoryDataModule,
            subclass_mode_model=True,
            seed_everything_default=0,
            save_config_kwargs={"overwrite": True},
            args=args,
            run=run,
        )
    return HumanTrainingCLI(
        HumanIntentLightningModule,
        TrajectoryDataModule,
        seed_everything_default=0,
        save_config_kwargs={"overwrite": True},
        args=args,
        run=run,
    )


def main(args: Any = None) -> None:
    """The ``gsc-train`` console script (returns ``None`` so the exit status is 0 on success).

    LightningCLI 2.6 calls jsonargparse APIs that jsonargparse >= 4.49 deprecates; those notices
    concern Lightning's code, not the user's config, so they are off unless
    ``JSONARGPARSE_DEPRECATION_WARNINGS`` is set.
    """
    os.environ.setdefault("JSONARGPARSE_DEPRECATION_WARNINGS", "off")
    build_cli(args)


if __name__ == "__main__":  # pragma: no cover
    main()
