"""``gsc-train``: the LightningCLI entry point for the human intent model.

Examples::

    gsc-train fit --config training/human_eth_ucy.yaml          # the shipped checkpoint
    gsc-train fit --config training/human_loo.yaml --data.test_scene=hotel
    gsc-train fit --config training/human_loo.yaml --print_config

The configuration is ``class_path`` / ``init_args`` YAML (jsonargparse); LightningCLI's
``SaveConfigCallback`` writes the resolved ``config.yaml`` into the run directory, next to the
exported ``human_model.pt`` (:class:`~gsc_torch.training.checkpoint.ExportHumanModel`).
``obs_len``, ``horizon`` and ``dt`` are set once, under ``data``, and linked into ``model``.
"""

from __future__ import annotations

import os
from typing import Any

from lightning.pytorch.cli import LightningArgumentParser, LightningCLI

from .datamodule import TrajectoryDataModule
from .module import HumanIntentLightningModule

__all__ = ["HumanTrainingCLI", "build_cli", "main"]


class HumanTrainingCLI(LightningCLI):
    """LightningCLI with the window layout linked from the data module into the model."""

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        parser.link_arguments("data.obs_len", "model.obs_len")
        parser.link_arguments("data.horizon", "model.horizon")
        parser.link_arguments("data.dt", "model.dt")


def build_cli(args: Any = None, run: bool = True) -> HumanTrainingCLI:
    """Build (and by default run) the CLI; ``args`` a list of strings or a dict (default ``sys.argv``)."""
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
