"""Online use of :class:`~gsc_torch.models.human.HumanIntentModel`: one measurement per agent and step."""

from __future__ import annotations

import torch

from ...mixture import GaussianMixture
from .model import HumanIntentModel

__all__ = ["HumanIntentTracker"]


class HumanIntentTracker:
    """Per-agent sliding window of the last ``window`` positions, predicted with the model's own conditioning.

    Each :meth:`update` appends one measurement per agent (``NaN`` = none this step) and returns
    :meth:`HumanIntentModel.predict` of the current window: the same numbers as batch prediction,
    by construction. The per-level GP solves of a fully observed window depend only on the window
    length and the horizon, so the model caches them (``HumanIntentModel._solves``) and a
    steady-state update is a few small matrix products; windows with missing rows take the
    model's masked path. The returned mixture skips :class:`~gsc_torch.GaussianMixture`'s
    parameter checks (its covariances are positive definite by construction; the measurements
    are checked here).

    Args:
        model: a fitted :class:`HumanIntentModel` (used without gradients).
        num_agents: ``B``.
        window: observation window (default ``model.obs_len``).
        horizon: ``T`` (default ``model.horizon``).
        goals, goal_prior, scene: as in :meth:`HumanIntentModel.predict`.
        dtype: dtype of the returned mixtures.
    """

    def __init__(
        self,
        model: HumanIntentModel,
        num_agents: int = 1,
        window: int | None = None,
        horizon: int | None = None,
        goals: torch.Tensor | None = None,
        goal_prior: torch.Tensor | None = None,
        scene: str | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        if num_agents < 1:
            raise ValueError(f"num_agents must be >= 1, got {num_agents}")
        self.model = model
        self.window = model.obs_len if window is None else int(window)
        self.horizon = model.horizon if horizon is None else int(horizon)
        if self.window < 1 or self.horizon < 1:
            raise ValueError(f"window and horizon must be >= 1, got {self.window}, {self.horizon}")
        self.dtype = dtype
        self.goals, self.goal_prior, self.scene = goals, goal_prior, scene
        model._resolve_goals(goals, goal_prior, scene)  # fail early on a bad goal set / unknown scene
        self.buffer = torch.full((num_agents, self.window, 2), float("nan"), dtype=torch.float64, device=model.level_q.device)
        self.steps = 0

    def reset(self) -> None:
        """Forget every agent's history."""
        self.buffer.fill_(float("nan"))
        self.steps = 0

    @torch.no_grad()
    def update(self, xy: torch.Tensor) -> GaussianMixture:
        """Append ``xy (B x 2)`` (``NaN`` row = no measurement this step) and predict.

        Raises:
            ValueError: ``xy`` holds ``inf``, or an agent has not been observed yet.
        """
        xy = torch.as_tensor(xy)
        if not xy.is_floating_point():
            raise ValueError(f"xy must be a floating-point tensor (NaN marks a missing measurement), got {xy.dtype}")
        xy = xy.to(torch.float64).reshape(self.buffer.shape[0], 2)
        if bool(torch.isinf(xy).any()):
            raise ValueError(f"xy contains inf for agent {int(torch.isinf(xy).any(-1).nonzero()[0, 0])}; use NaN for no measurement")
        self.buffer = torch.cat([self.buffer[:, 1:], xy[:, None]], 1)
        self.steps += 1
        return self.model.predict(
            self.buffer.to(self.dtype), self.horizon, self.goals, goal_prior=self.goal_prior, scene=self.scene, validate_args=False
        )
