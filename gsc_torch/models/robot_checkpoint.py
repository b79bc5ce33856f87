"""Plain-torch checkpoints of the fitted values of :class:`~gsc_torch.models.robot.RobotIntentModel`.

The file is a ``torch.save`` of a plain dict, loadable with ``torch.load(weights_only=True)``::

    {
        "format": "gsc_torch.robot_intent",
        "version": 1,
        "fitted": {"temperature": float, "lengthscale": float, "outputscale": float, "noise": float},
        "planner": {...},   # the planner settings the fit used (horizon, dt, max_speed, ...), for the record
        "meta": {...},      # free-form plain values (training scenes, problems, fit diagnostics)
    }

Only the four fitted scalars are applied on loading; the planner, ``prior_count`` and the
collision rule stay the caller's. Loading::

    from gsc_torch.models import RobotIntentModel
    robot = RobotIntentModel(planner, checkpoint="checkpoints/robot_eth_ucy.pt")
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from .human_checkpoint import CheckpointError, atomic_save

if TYPE_CHECKING:
    from .robot import RobotIntentModel

__all__ = ["ROBOT_FORMAT", "ROBOT_VERSION", "FITTED", "save_robot_checkpoint", "read_robot_checkpoint", "load_fitted"]

ROBOT_FORMAT = "gsc_torch.robot_intent"
ROBOT_VERSION = 1
#: The buffers a robot checkpoint holds (positive floats).
FITTED = ("temperature", "lengthscale", "outputscale", "noise")


def _planner_settings(model: "RobotIntentModel") -> dict[str, Any]:
    p = model.planner
    keys = ("horizon", "dt", "max_speed", "radius", "crowd_radius", "clearance", "num_candidates", "iterations", "max_classes")
    return {k: getattr(p, k) for k in keys if isinstance(getattr(p, k, None), (int, float))}


def save_robot_checkpoint(model: "RobotIntentModel", path: str | os.PathLike[str], meta: dict[str, Any] | None = None) -> Path:
    """Write the fitted values of ``model`` to ``path`` atomically; returns the path."""
    data = {
        "format": ROBOT_FORMAT,
        "version": ROBOT_VERSION,
        "fitted": {k: float(getattr(model, k)) for k in FITTED},
        "planner": _planner_settings(model),
        "meta": dict(meta or {}),
    }
    return atomic_save(data, path)


def _fail(path: Any, problem: str) -> CheckpointError:
    return CheckpointError(f"robot checkpoint {str(path)!r}: {problem}")


def read_robot_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The checked dict of a robot checkpoint.

    Raises:
        CheckpointError: the file is missing, unreadable, of another format or version, or its
            fitted values are missing or not positive finite numbers.
    """
    p = Path(path)
    if not p.is_file():
        raise _fail(path, "no such file")
    try:
        data = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:
        raise _fail(path, f"cannot be read: truncated, damaged or not a plain torch file ({type(e).__name__})") from None
    if not isinstance(data, dict):
        raise _fail(path, f"expected a dict, got {type(data).__name__}")
    if data.get("format") != ROBOT_FORMAT:
        raise _fail(path, f"format is {data.get('format')!r}, expected {ROBOT_FORMAT!r}")
    if data.get("version") != ROBOT_VERSION:
        raise _fail(path, f"unsupported version {data.get('version')!r} (this gsc_torch reads version {ROBOT_VERSION})")
    fitted = data.get("fitted")
    if not isinstance(fitted, dict):
        raise _fail(path, "missing key 'fitted'")
    for k in FITTED:
        v = fitted.get(k)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not (math.isfinite(v) and v > 0):
            raise _fail(path, f"fitted[{k!r}] must be a positive finite number, got {v!r}")
    return data


def load_fitted(model: "RobotIntentModel", path: str | os.PathLike[str]) -> "RobotIntentModel":
    """Set ``model``'s fitted buffers from the checkpoint at ``path`` (in place; returns it).

    The checkpoint's ``meta`` and ``planner`` settings go to ``model.checkpoint_meta``.
    """
    data = read_robot_checkpoint(path)
    for k in FITTED:
        getattr(model, k).fill_(float(data["fitted"][k]))
    model.checkpoint_meta = {**dict(data.get("meta", {})), "planner": dict(data.get("planner", {})), "path": str(path)}
    return model
