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
        learn_noise_prior: learn the sensor's prior over the noise levels from the tracks seen so
            far (``HumanIntentModel(noise_prior=...)``): every ``prior_every`` updates the fully
            observed windows add their posterior over the levels (under ``model``'s own prior) to
            a running average, and the predictions use it (:attr:`noise_prior`). A new track, seen
            at two points, then inherits the sensor's noise instead of the uniform prior
            (``benchmarks/noise_robustness.py --causal-prior``). Each update predicts exactly as
            ``model.with_noise_prior(tracker.noise_prior)`` would (``model`` itself until the
            first full window).
        prior_every: updates between two contributions to the learned prior.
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
        learn_noise_prior: bool = False,
        prior_every: int = 10,
    ) -> None:
        if num_agents < 1:
            raise ValueError(f"num_agents must be >= 1, got {num_agents}")
        if prior_every < 1:
            raise ValueError(f"prior_every must be >= 1, got {prior_every}")
        #: the model the tracker was built with; :attr:`model` predicts (it carries the learned prior)
        self.base_model = model
        self.model = model
        self.learn_noise_prior, self.prior_every = bool(learn_noise_prior), int(prior_every)
        self._posterior_sum: torch.Tensor | None = None  # J_r, the summed posteriors of the windows pooled
        self._pooled = 0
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
        """Forget every agent's history (a learned noise prior, the sensor's, is kept: :meth:`reset_noise_prior`)."""
        self.buffer.fill_(float("nan"))
        self.steps = 0

    def reset_noise_prior(self) -> None:
        """Forget the learned noise prior (predict with the model's own prior again)."""
        self._posterior_sum, self._pooled, self.model = None, 0, self.base_model

    @property
    def noise_prior(self) -> torch.Tensor | None:
        """``(J_r,)`` the learned prior over the noise levels (``None`` until a full window was pooled)."""
        if self._posterior_sum is None:
            return None
        # a level no window supports would have weight 0 (an exact underflow); a prior weight must be positive
        return (self._posterior_sum / self._pooled).clamp_min(torch.finfo(torch.float64).tiny)

    @property
    def pooled_windows(self) -> int:
        """How many windows the learned noise prior pools."""
        return self._pooled

    def _pool(self) -> None:
        full = ~torch.isnan(self.buffer).any(-1).any(-1)
        if not bool(full.any()):
            return
        post = self.base_model.noise_posterior(self.buffer[full])  # under the model's own prior, not the learned one
        total = post.sum(0)
        self._posterior_sum = total if self._posterior_sum is None else self._posterior_sum + total
        self._pooled += int(full.sum())
        prior = self.noise_prior
        assert prior is not None
        if self.model is self.base_model:
            self.model = self.base_model.with_noise_prior(prior)  # the tracker's own copy
        else:
            self.model._set_noise_prior(prior)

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
        if self.learn_noise_prior and self.steps % self.prior_every == 0:
            self._pool()
        return self.model.predict(
            self.buffer.to(self.dtype), self.horizon, self.goals, goal_prior=self.goal_prior, scene=self.scene, validate_args=False
        )
