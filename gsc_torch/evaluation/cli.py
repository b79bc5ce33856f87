"""``gsc-eval``: run an evaluation from a YAML config (jsonargparse, LightningCLI conventions).

Usage::

    gsc-eval --config configs/fig5.yaml                 # the paper's Fig. 5, seconds, no data
    gsc-eval --config configs/crowd_all.yaml            # five ETH/UCY scenes (GSC_DATA_ROOT)
    gsc-eval --config configs/fig5.yaml --print_config  # the resolved config, then exit
    gsc-eval --config configs/crowd_eth.yaml --run_dir runs/mine --chunk_size 1024

Every key of :class:`~gsc_torch.evaluation.runner.Evaluation` is a config key / flag; scenarios,
arbiters and intent models are ``class_path`` / ``init_args`` blocks. The resolved config is
saved as ``<run_dir>/config.yaml``; rerunning with the same ``run_dir`` resumes.
"""

from __future__ import annotations

import sys
from typing import Sequence

from jsonargparse import ActionConfigFile, ArgumentParser

from .runner import Evaluation

__all__ = ["build_parser", "build_evaluation", "main"]


def build_parser() -> ArgumentParser:
    parser = ArgumentParser(
        prog="gsc-eval",
        description="Evaluate generalized shared control (GSC) against classical shared control (CSC).",
    )
    parser.add_argument("--config", action=ActionConfigFile, help="YAML config (see configs/)")
    parser.add_class_arguments(Evaluation, None, fail_untyped=True, sub_configs=True)
    return parser


def build_evaluation(argv: Sequence[str] | None = None) -> Evaluation:
    """Parse ``argv``, instantiate and set up the :class:`Evaluation` (data loaded, models built).

    Raises:
        SystemExit: a bad key or value (jsonargparse names it).
        ValueError, TypeError, FileNotFoundError, RuntimeError: a bad argument of a class, or a
            missing data folder / checkpoint.
    """
    import yaml

    parser = build_parser()
    cfg = parser.parse_args(argv)
    resolved = yaml.safe_load(parser.dump(cfg))
    resolved.pop("config", None)
    instantiate = getattr(parser, "instantiate", None) or parser.instantiate_classes  # renamed in 4.49
    init = instantiate(cfg)
    ev = Evaluation(**{k: v for k, v in init.items() if k != "config"})
    ev.config = resolved
    ev.setup()
    return ev


def main(argv: Sequence[str] | None = None) -> int:
    """Parse, instantiate, set up (config errors end here with a message), then run."""
    try:
        ev = build_evaluation(argv)
    except (ValueError, TypeError, FileNotFoundError, RuntimeError) as e:
        print(f"gsc-eval: error: {e}", file=sys.stderr)
        return 2
    out = ev.run()
    print(out["summary"])
    print(f"run folder: {ev.run_dir} (episodes.jsonl, summary.md, plots/: {', '.join(out['plots']) or 'none'})")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
