"""What the robot may know at an episode's ``t0``: destinations learned from a training split.

The information rule of the crowd evaluation: at ``t0`` a belief may use only what a real shared
controller has — the operator's past measurements, the crowd's past, the static scene, and what
a *training split* taught it. The robot's task-level knowledge is where people in this scene go:

* :func:`learn_destinations` — the scene's destinations as k-means centres of the first and last
  positions of the training tracks (where people enter the scene is where others leave it).
* :func:`fit_heading_concentration` — how well the current heading predicts which destination a
  walker is heading to: the concentration ``κ`` of ``p(d | heading) ∝ exp(κ cos θ_d)``, fitted by
  maximum likelihood on the training tracks (the destination a track ends nearest is its label).
* :func:`destination_log_weights` — that rule applied to the operator's past: ``log p(d)``, with
  destinations already reached excluded.
* :func:`sub_goal` — the point towards a destination that the planner can reach in one horizon.

:class:`DestinationPrior` holds one scene's learned destinations and ``κ``; the crowd scenarios
learn one per scene from the tracks that *ended* before the scene's evaluation period begins
(the ``destination_split`` of :class:`~gsc_torch.evaluation.scenarios.CrowdReplayScenario`), so
no position recorded after any episode's ``t0`` reaches a belief.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch

from ..models.planner import HomotopyPlanner

__all__ = [
    "DestinationPrior",
    "learn_destinations",
    "fit_heading_concentration",
    "destination_log_weights",
    "sub_goal",
    "recent_velocity",
    "LeaveOneSceneOutHumanModel",
    "LeaveOneSceneOutRobotModel",
]


@dataclass
class DestinationPrior:
    """A scene's learned destinations ``centres (K x 2)`` (metres), their training ``counts (K)``,
    and the heading concentration ``kappa``; ``tracks`` = training tracks used."""

    centres: torch.Tensor
    counts: torch.Tensor
    kappa: float
    tracks: int

    @property
    def num_destinations(self) -> int:
        return int(self.centres.shape[0])


def learn_destinations(
    tracks: Sequence[np.ndarray], *, num_destinations: int = 8, min_share: float = 0.03, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    """Cluster the first and last positions of ``tracks`` (each ``(n_i x 2)``) into destinations.

    Centres that attract less than ``min_share`` of the end points are dropped (stray starts
    and stops inside the scene). Returns ``(centres (K x 2), counts (K))`` in float64, ``K >= 1``
    when any track is given, ``K = 0`` otherwise.
    """
    from ..models import kmeans  # a generic k-means (torch)

    if num_destinations < 1:
        raise ValueError(f"num_destinations must be >= 1, got {num_destinations}")
    ends = [np.asarray(t, dtype=np.float64)[[0, -1]] for t in tracks if len(t) >= 2]
    if not ends:
        return torch.zeros(0, 2, dtype=torch.float64), torch.zeros(0, dtype=torch.int64)
    x = torch.as_tensor(np.concatenate(ends), dtype=torch.float64)
    if not torch.isfinite(x).all():
        raise ValueError("learn_destinations: track end points must be finite")
    k = min(num_destinations, x.shape[0])
    res = kmeans(x, k, generator=torch.Generator().manual_seed(seed))
    keep = res.counts >= max(1, math.ceil(min_share * x.shape[0]))
    if not bool(keep.any()):
        keep = res.counts == res.counts.max()
    order = torch.argsort(res.counts[keep], descending=True, stable=True)
    return res.centres[keep][order].clone(), res.counts[keep][order].clone()


def recent_velocity(history: torch.Tensor, dt: float, window: int) -> torch.Tensor:
    """``(B x 2)`` mean velocity over the last ``window`` steps of ``history (B x L x 2)``.

    Missing points (NaN) are skipped: the velocity is the displacement between the oldest and
    the newest finite point of the window over their time difference (zero if fewer than two).
    """
    h = history[:, -(window + 1) :]
    L = h.shape[1]
    ok = torch.isfinite(h).all(-1)  # B L
    idx = torch.arange(L, device=h.device).expand_as(ok)
    first = torch.where(ok, idx, torch.full_like(idx, L)).amin(-1).clamp(max=L - 1)
    last = torch.where(ok, idx, torch.full_like(idx, -1)).amax(-1).clamp(min=0)
    p0 = h.gather(1, first[:, None, None].expand(-1, 1, 2)).squeeze(1)
    p1 = h.gather(1, last[:, None, None].expand(-1, 1, 2)).squeeze(1)
    steps = (last - first).to(h.dtype)
    v = (p1 - p0) / (steps.clamp_min(1.0) * dt)[:, None]
    return torch.where((steps > 0)[:, None] & torch.isfinite(v), v, torch.zeros_like(v))


def destination_log_weights(
    position: torch.Tensor, velocity: torch.Tensor, centres: torch.Tensor, kappa: float, *, reached: float = 1.0
) -> torch.Tensor:
    """``(B x K)`` ``log p(d | heading)``: ``κ cos θ_d`` normalised over the destinations not reached.

    Args:
        position, velocity: ``(B x 2)`` where the walker is and how they have been moving.
        centres: ``(K x 2)`` destinations (or ``(B x K x 2)``).
        kappa: heading concentration (0 = every destination equally likely).
        reached: destinations within this distance (m) are excluded (``-inf``), unless all are.

    A walker standing still (zero velocity) has ``cos θ = 0`` for every destination: uniform.
    """
    c = centres if centres.dim() == 3 else centres.unsqueeze(0)
    to = c - position.unsqueeze(1)  # B K 2
    dist = to.norm(dim=-1)
    speed = velocity.norm(dim=-1, keepdim=True)
    cos = (to * velocity.unsqueeze(1)).sum(-1) / (dist * speed).clamp_min(1e-12)
    cos = torch.where((dist > 1e-9) & (speed > 1e-9), cos, torch.zeros_like(cos))
    logit = kappa * cos
    far = dist > reached
    far = far | ~far.any(-1, keepdim=True)
    logit = torch.where(far, logit, torch.full_like(logit, float("-inf")))
    return torch.log_softmax(logit, dim=-1)


def fit_heading_concentration(
    tracks: Sequence[np.ndarray],
    centres: torch.Tensor,
    *,
    dt: float,
    window: int = 4,
    every: int = 2,
    max_label_distance: float = 3.0,
    reached: float = 1.0,
    grid: Sequence[float] | None = None,
) -> float:
    """Maximum-likelihood ``κ`` of :func:`destination_log_weights` on training ``tracks``.

    Each track ``(n x 2)`` on the ``dt`` grid contributes its points ``window, window + every, ...``
    (heading from the previous ``window`` steps) labelled by the destination its last point is
    nearest to (tracks ending farther than ``max_label_distance`` from every destination are
    skipped). ``κ`` is the best of ``grid`` (default ``0, 0.25, ..., 12``); 0 with no data.
    """
    if centres.shape[0] < 2:
        return 0.0
    grid = list(grid) if grid is not None else [0.25 * i for i in range(49)]
    pos, vel, lab = [], [], []
    for t in tracks:
        t = np.asarray(t, dtype=np.float64)
        if len(t) <= window or not np.isfinite(t).all():
            continue
        d_end = np.linalg.norm(centres.numpy() - t[-1], axis=-1)
        j = int(d_end.argmin())
        if d_end[j] > max_label_distance:
            continue
        for k in range(window, len(t), every):
            pos.append(t[k])
            vel.append((t[k] - t[k - window]) / (window * dt))
            lab.append(j)
    if not pos:
        return 0.0
    P = torch.as_tensor(np.stack(pos))
    V = torch.as_tensor(np.stack(vel))
    y = torch.as_tensor(lab)
    best, best_ll = 0.0, -math.inf
    for kappa in grid:
        lw = destination_log_weights(P, V, centres, kappa, reached=reached)
        per = lw.gather(1, y[:, None]).squeeze(1)
        ll = float(per[torch.isfinite(per)].sum())  # a label already reached carries no information
        if ll > best_ll + 1e-9:
            best, best_ll = float(kappa), ll
    return best


def sub_goal(start: torch.Tensor, target: torch.Tensor, reach: torch.Tensor) -> torch.Tensor:
    """``(... x 2)`` the point at most ``reach (...)`` metres from ``start`` towards ``target``."""
    d = target - start
    n = d.norm(dim=-1, keepdim=True)
    scale = torch.minimum(n, reach.unsqueeze(-1)) / n.clamp_min(1e-12)
    return start + d * scale


class LeaveOneSceneOutHumanModel(torch.nn.Module):
    """One human model per scene, each trained without that scene (out of sample everywhere).

    ``predict(obs, horizon, scene=...)`` dispatches to the scene's model; the crowd scenarios call
    it per scene. Checkpoints load through :class:`~gsc_torch.evaluation.intent.HumanCheckpoint`.

    Args:
        paths: scene name -> checkpoint path (e.g. ``{zara1: checkpoints/human_loo_zara1.pt}``).
    """

    per_scene = True

    def __init__(self, paths: dict[str, str]) -> None:
        super().__init__()
        from .intent import HumanCheckpoint

        if not paths:
            raise ValueError("human_model.init_args.paths: give at least one scene -> checkpoint")
        self.paths = {str(k): str(v) for k, v in paths.items()}
        self.models = torch.nn.ModuleDict({k: HumanCheckpoint(v) for k, v in self.paths.items()})

    def predict(self, obs: torch.Tensor, horizon: int = 12, scene: str | None = None) -> Any:
        if scene is None or scene not in self.models:
            raise ValueError(f"LeaveOneSceneOutHumanModel: no model for scene {scene!r}; it has {sorted(self.models)}")
        model: Any = self.models[scene]
        return model.predict(obs, horizon=horizon)


class LeaveOneSceneOutRobotModel(torch.nn.Module):
    """One fitted robot model per scene, each fitted without that scene (out of sample everywhere).

    Every scene's :class:`~gsc_torch.models.RobotIntentModel` shares the ``planner`` and the
    settings below and takes its four fitted values (class temperature, kernel lengthscale,
    outputscale, noise) from the scene's robot checkpoint (``gsc-train`` with
    ``training/robot_loo.yaml``). ``forward(..., scene=...)`` dispatches to the scene's model; the
    crowd scenarios call it per scene.

    Args:
        planner: the :class:`~gsc_torch.models.HomotopyPlanner` every scene's model plans with.
        checkpoints: scene name -> robot checkpoint (``{zara1: checkpoints/robot_loo_zara1.pt}``).
        prior_count, collision, collision_penalty, condition_on_start: as
            :class:`~gsc_torch.models.RobotIntentModel`.
    """

    per_scene = True

    def __init__(
        self,
        planner: HomotopyPlanner,
        checkpoints: dict[str, str],
        prior_count: float = 16.0,
        collision: str = "prune",
        collision_penalty: float = 5.0,
        condition_on_start: bool = True,
    ) -> None:
        super().__init__()
        from ..models import RobotIntentModel
        from .intent import resolve_path

        if not checkpoints:
            raise ValueError("robot_model.init_args.checkpoints: give at least one scene -> robot checkpoint")
        self.checkpoints = {str(k): str(v) for k, v in checkpoints.items()}
        self.models = torch.nn.ModuleDict(
            {
                k: RobotIntentModel(
                    planner,
                    prior_count=prior_count,
                    collision=collision,  # type: ignore[arg-type]
                    collision_penalty=collision_penalty,
                    condition_on_start=condition_on_start,
                    checkpoint=resolve_path(v),
                )
                for k, v in self.checkpoints.items()
            }
        )

    def forward(
        self, start: torch.Tensor, goal: torch.Tensor, obstacles: Any = None, radii: Any = None, *, scene: str | None = None, **kwargs: Any
    ) -> Any:
        if scene is None or scene not in self.models:
            raise ValueError(f"LeaveOneSceneOutRobotModel: no robot model for scene {scene!r}; it has {sorted(self.models)}")
        return self.models[scene](start, goal, obstacles, radii, **kwargs)
