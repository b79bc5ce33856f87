"""The command line the diagnosis scripts share (``calibration_diagnosis``, ``mean_diagnosis``,
``neighbour_signal``): the data root, the held-out scenes and the checkpoint of each."""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

SCENES = ("eth", "hotel", "univ", "zara1", "zara2")


def scene_parser(doc: str | None, threads: bool = True) -> argparse.ArgumentParser:
    """A parser described by the first paragraph of ``doc``, with ``--data-root``, ``--scenes``,
    ``--checkpoint`` (``{scene}`` is replaced; default the shipped leave-one-scene-out files) and,
    with ``threads``, ``--threads`` (torch threads, default 1)."""
    p = argparse.ArgumentParser(description=(doc or "").split("\n\n")[0])
    p.add_argument("--data-root", default=None, help="folder holding eth_ucy/ (default: $GSC_DATA_ROOT)")
    p.add_argument("--scenes", nargs="+", default=list(SCENES))
    p.add_argument("--checkpoint", default="checkpoints/human_loo_{scene}.pt", help="checkpoint per scene ({scene} is replaced)")
    if threads:
        p.add_argument("--threads", type=int, default=1)
    return p


def prepare(args: argparse.Namespace) -> Path | None:
    """Quiet the data loaders' worker warning, set ``--threads`` (where the parser has it) and
    resolve the data root (:func:`resolve_data_root`)."""
    import torch

    warnings.filterwarnings("ignore", message=r".*does not have many workers")
    if getattr(args, "threads", None):
        torch.set_num_threads(args.threads)
    return resolve_data_root(args.data_root)


def resolve_data_root(path: str | None) -> Path | None:
    """:func:`gsc_torch.data.data_root`, or ``None`` after printing why the data is missing."""
    from gsc_torch.data import data_root

    try:
        return data_root(path)
    except FileNotFoundError as e:  # its message names the variable and what is missing
        print(f"{e} (or pass --data-root)", file=sys.stderr)
        return None
