"""``gsc-eval``: run an evaluation from a YAML config (jsonargparse, LightningCLI conventions).

Usage::

    gsc-eval --config configs/fig5.yaml                 # the paper's Fig. 5, seconds, no data
    gsc-eval --config configs/crowd_all.yaml            # five ETH/UCY scenes (GSC_DATA_ROOT)
    gsc-eval --config configs/fig5.yaml --print_config  # the resolved config, then exit
    gsc-eval --config configs/crowd_all.yaml --run_dir runs/mine --chunk_size 512
    torchrun --nproc_per_node 2 -m gsc_torch.evaluation.cli --config configs/crowd_all.yaml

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


def _user_error(e: BaseException) -> str | None:
    """One line for an error the user can act on (None: a bug, show the traceback)."""
    import errno
    import json

    if isinstance(e, OSError):
        hint = {
            errno.ENOSPC: "free disk space, then rerun the same command to resume",
            errno.EROFS: "the file system is read-only: pass --run_dir on a writable disk",
            errno.EACCES: "permission denied: pass --run_dir in a folder you can write",
        }.get(e.errno or -1, "check the path")
        where = f" {e.filename!r}" if getattr(e, "filename", None) else ""
        return f"{type(e).__name__}{where}: {e.strerror or e}; {hint}"
    if isinstance(e, json.JSONDecodeError):
        return f"a JSON file could not be read ({e}); delete the run folder or pass --run_dir <another folder>"
    if isinstance(e, (ValueError, TypeError, KeyError, RuntimeError, LookupError)):
        return f"{e}"
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Parse, instantiate, set up, run. A user error (bad config value, missing data or checkpoint,
    a run folder in use or holding another run, a full or read-only disk) is one line on stderr and
    exit code 2; ``--debug`` (or ``GSC_DEBUG=1``) shows the traceback instead. Ctrl-C exits 130:
    rerun the same command to resume."""
    import os

    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args or os.environ.get("GSC_DEBUG", "") not in ("", "0")
    args = [a for a in args if a != "--debug"]
    try:
        ev = build_evaluation(args)
        out = ev.run()
    except KeyboardInterrupt:
        print("gsc-eval: interrupted; rerun the same command to resume (finished chunks are kept)", file=sys.stderr)
        return 130
    except SystemExit:
        raise
    except Exception as e:  # noqa: BLE001 - classified below; bugs re-raise
        msg = _user_error(e)
        if debug or msg is None:
            raise
        print(f"gsc-eval: error: {msg}", file=sys.stderr)
        return 2
    if out["summary"]:
        print(out["summary"])
        print(f"run folder: {ev.run_dir} (episodes.jsonl, summary.md, plots/: {', '.join(out['plots']) or 'none'})")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
