"""Plain-torch checkpoints of :class:`~gsc_torch.models.human.HumanIntentModel` (no Lightning).

Version 2 holds the noise-adaptive GP mixture (intention offsets, kick variances, weight head);
version-1 files (the speed-binned model) are refused with a :class:`CheckpointError`.

The file is a ``torch.save`` of a plain dict, loadable with ``torch.load(weights_only=True)``::

    {
        "format": "gsc_torch.human_intent",
        "version": 2,
        "config": {...},                     # constructor arguments, plain values
        "state": {name: tensor, ...},        # the model's state_dict: learned tensors only
        "scene_goals": {scene: {"goals": (G x 2), "log_prior": (G,)}},
        "meta": {...},                       # free-form plain values (training scenes, ...)
    }

Only learned parameters are stored (mode offsets, kick variances, the weight head, the fixed
noise-level grid, goal statistics and per-scene goals if any): never any recording. Loading::

    from gsc_torch.models import HumanIntentModel
    model = HumanIntentModel.from_checkpoint("checkpoints/human_eth_ucy.pt")
    mixture = model.predict(obs)
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from ..io import atomic_write
from .human import HumanIntentModel

__all__ = [
    "CheckpointError",
    "atomic_save",
    "save_checkpoint",
    "load_checkpoint",
    "checkpoint_dict",
    "model_from_dict",
    "FORMAT",
    "VERSION",
]

FORMAT = "gsc_torch.human_intent"
VERSION = 2


class CheckpointError(ValueError):
    """A model checkpoint (human or robot) is unreadable, corrupt or incompatible (names the path and why)."""


def checkpoint_dict(model: HumanIntentModel, meta: dict[str, Any] | None = None) -> dict[str, Any]:
    """The plain dict stored by :func:`save_checkpoint` (tensors detached, cloned, on CPU)."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "config": model.config(),
        "state": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "scene_goals": {
            s: {"goals": g.detach().cpu().clone(), "log_prior": lp.detach().cpu().clone()} for s, (g, lp) in model.scene_goals.items()
        },
        "meta": dict(meta or {}),
    }


def save_checkpoint(model: HumanIntentModel, path: str | os.PathLike[str], meta: dict[str, Any] | None = None) -> Path:
    """Write ``model`` to ``path`` atomically and durably (:func:`atomic_save`).

    Returns the path written.
    """
    return atomic_save(checkpoint_dict(model, meta), path)


def atomic_save(data: Any, path: str | os.PathLike[str]) -> Path:
    """``torch.save(data)`` to ``path`` atomically and durably (:func:`gsc_torch.io.atomic_write`:
    temporary file in the same folder, fsync, ``os.replace``, folder fsync): a reader never sees a
    half-written file. The folder is created if needed. Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, lambda fh: torch.save(data, fh))


def _fail(path: Any, problem: str) -> CheckpointError:
    return CheckpointError(f"checkpoint {str(path)!r}: {problem}")


def model_from_dict(data: Any, path: Any = "<dict>", map_location: str | torch.device = "cpu") -> HumanIntentModel:
    """Rebuild a model from a checkpoint dict, checking format, version, keys and shapes."""
    if not isinstance(data, dict):
        raise _fail(path, f"expected a dict, got {type(data).__name__}")
    for key in ("format", "version", "config", "state"):
        if key not in data:
            raise _fail(path, f"missing key {key!r}")
    if data["format"] != FORMAT:
        raise _fail(path, f"format is {data['format']!r}, expected {FORMAT!r}")
    if data["version"] != VERSION:
        raise _fail(path, f"unsupported version {data['version']!r} (this gsc_torch reads version {VERSION})")
    cfg, state = data["config"], data["state"]
    if not isinstance(cfg, dict) or not isinstance(state, dict):
        raise _fail(path, "'config' and 'state' must be dicts")
    if "pred_len" in cfg and "horizon" not in cfg:  # files written before 0.3 named the horizon pred_len
        cfg = {("horizon" if k == "pred_len" else k): v for k, v in cfg.items()}
    try:
        # files written before the standing regime existed have no "stationary" key: they have no regime
        model = HumanIntentModel(**{"stationary": False, **cfg})
    except (TypeError, ValueError) as e:
        raise _fail(path, f"invalid config: {e}") from None
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing:
        raise _fail(path, f"missing key(s) in 'state': {missing}")
    if unexpected:
        raise _fail(path, f"unexpected key(s) in 'state': {unexpected}")
    for k, ref in expected.items():
        v = state[k]
        if not isinstance(v, torch.Tensor):
            raise _fail(path, f"state[{k!r}] is a {type(v).__name__}, expected a tensor")
        if v.shape != ref.shape:
            raise _fail(path, f"shape mismatch for {k!r}: checkpoint {tuple(v.shape)}, model {tuple(ref.shape)}")
        if v.dtype != ref.dtype:
            raise _fail(path, f"dtype mismatch for {k!r}: checkpoint {v.dtype}, model {ref.dtype}")
        bound = k.endswith(("lower_bound", "upper_bound"))  # a constraint's bound may be infinite
        if v.is_floating_point() and (bool(torch.isnan(v).any()) or (not bound and not bool(torch.isfinite(v).all()))):
            raise _fail(path, f"tensor {k!r} holds NaN or inf (a diverged fit or a damaged file)")
    model.load_state_dict(state, strict=True)
    goals = data.get("scene_goals", {})
    if not isinstance(goals, dict):
        raise _fail(path, "'scene_goals' must be a dict")
    for scene, entry in goals.items():
        if not isinstance(entry, dict) or "goals" not in entry or "log_prior" not in entry:
            raise _fail(path, f"scene_goals[{scene!r}] must hold 'goals' and 'log_prior'")
        g, lp = entry["goals"], entry["log_prior"]
        if (
            not (isinstance(g, torch.Tensor) and isinstance(lp, torch.Tensor))
            or g.dim() != 2
            or g.shape[-1] != 2
            or lp.shape != g.shape[:1]
        ):
            raise _fail(path, f"scene_goals[{scene!r}] has bad shapes (goals must be (G x 2), log_prior (G,))")
        if not bool(torch.isfinite(g).all()) or bool(torch.isnan(lp).any()):
            raise _fail(path, f"scene_goals[{scene!r}] holds NaN or inf")
        model.scene_goals[str(scene)] = (g.to(torch.float64), lp.to(torch.float64))
    model.checkpoint_meta = dict(data.get("meta", {}))
    # no .eval(): the model has no train/eval-dependent layers, and gpytorch constraints share
    # one transform module between all kernels, so eval() here would flip it for every model
    return model.to(map_location)


def load_checkpoint(path: str | os.PathLike[str], map_location: str | torch.device = "cpu") -> HumanIntentModel:
    """Load a :class:`HumanIntentModel` written by :func:`save_checkpoint`.

    Uses ``torch.load(weights_only=True)``: the file can only hold tensors and plain values.

    Raises:
        CheckpointError: the file is missing, truncated / not a torch file, or holds a dict of
            another format, version, missing keys or mismatched shapes.
    """
    p = Path(path)
    if not p.is_file():
        raise _fail(path, "no such file")
    try:
        data = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated zip, pickle refused by weights_only, garbage
        import pickle

        if isinstance(e, pickle.UnpicklingError):
            problem = (
                "holds Python objects other than tensors and plain values; gsc_torch reads only such plain "
                "checkpoints (write one with gsc-train or save_checkpoint)"
            )
        else:
            problem = f"cannot be read: truncated, damaged or not a torch file ({type(e).__name__})"
        raise _fail(path, problem) from None
    return model_from_dict(data, path, map_location)
