r"""The robot's belief over its own future trajectory: one GP mode per homotopy class.

:class:`RobotIntentModel` runs a :class:`~gsc_torch.models.planner.HomotopyPlanner` and turns
each homotopy class it finds into a component of the robot mixture of Eq. III.1,

.. math::
    p(f^R \mid z^R_{1:t}) = \sum_j w^R_j\, \mathcal{N}(f^R \mid \mu^R_j, \Sigma^R_j),

* **intent** :math:`\mu^R_j`: the class's best path (future waypoints ``T x 2``);
* **flexibility** :math:`\Sigma^R_j` (Def. 2), per channel ``T x T``: a GPyTorch kernel prior over
  time, ``ScaleKernel(RBFKernel)`` conditioned on the known current position (the variance grows
  from ~0 at the first waypoint), plus ``noise · I``, shrunk towards by the empirical spread of
  the planner's solutions in the class,
  :math:`\Sigma_j = (1 - \alpha_j) K + \alpha_j S_j`, :math:`\alpha_j = n_j / (n_j + \kappa)`
  (``n_j`` members, ``κ = prior_count``);
* **preference** :math:`w^R_j = \mathrm{softmax}(-\mathrm{cost}_j / \tau)`; classes whose best path
  collides are pruned (``-inf``; unless every class of the problem collides) or down-weighted,
  padded classes get ``-inf``.

The hyper-parameters are buffers (float64 scalars), so a model checkpoints with
``torch.save(model.state_dict())`` and loads with ``torch.load(..., weights_only=True)``;
:meth:`RobotIntentModel.fit_kernel` learns the kernel's lengthscale, outputscale and noise from
real trajectories by maximising GPyTorch's exact marginal likelihood.
"""

from __future__ import annotations

import math
import os
import warnings
from typing import Any, Literal

import torch

with warnings.catch_warnings():
    # gpytorch / linear_operator decorate helpers with torch.jit.script, deprecated in recent torch;
    # silence exactly that import-time notice (the package runs its tests with -W error)
    warnings.filterwarnings("ignore", message=r".*torch\.jit\.script.*deprecated", category=DeprecationWarning)
    import gpytorch
from torch import nn

from ..mixture import GaussianMixture
from .fitting import minimize, scatter_nll
from .planner import HomotopyPlanner, PlannerOutput, homotopy_signature

__all__ = ["RobotIntentModel", "rbf_time_covariance"]

CollisionRule = Literal["prune", "downweight"]


def _kernel(lengthscale: float, outputscale: float) -> gpytorch.kernels.ScaleKernel:
    k = gpytorch.kernels.ScaleKernel(gpytorch.kernels.RBFKernel()).to(torch.float64)
    k.base_kernel.lengthscale = lengthscale
    k.outputscale = outputscale
    return k


def rbf_time_covariance(
    times: torch.Tensor,
    lengthscale: float,
    outputscale: float,
    noise: float = 0.0,
    *,
    condition_on_start: bool = False,
) -> torch.Tensor:
    """``(T x T)`` float64 covariance of ``ScaleKernel(RBFKernel)`` at ``times (T)``, plus ``noise · I``.

    With ``condition_on_start`` the GP is conditioned on a noise-free observation at ``t = 0`` (the
    robot's known current position): ``K_tt - K_t0 K_0t / K_00``.
    """
    t = times.to(torch.float64).reshape(-1)
    if condition_on_start:
        t = torch.cat([t.new_zeros(1), t])
    with torch.no_grad():
        K = _kernel(lengthscale, outputscale)(t[:, None]).to_dense()
    if condition_on_start:
        K = K[1:, 1:] - K[1:, :1] @ K[:1, 1:] / K[0, 0]
    K = 0.5 * (K + K.T)
    return K + noise * torch.eye(K.shape[-1], dtype=K.dtype)


class RobotIntentModel(nn.Module):
    r"""Homotopy classes of a multimodal planner as the robot's GP mixture.

    Args:
        planner: the :class:`HomotopyPlanner` (default settings if None); its ``horizon`` and
            ``dt`` set the mixture's time grid.
        temperature: ``τ`` of ``softmax(-cost / τ)`` (costs are dimensionless).
        lengthscale: RBF lengthscale over time, seconds (default ``4 dt``).
        outputscale: kernel variance, world units squared.
        noise: white noise added to the diagonal, world units squared.
        prior_count: ``κ``, the pseudo-count of the kernel prior against the class's ``n``
            planner samples.
        collision: ``"prune"`` (colliding classes get ``-inf`` unless all classes of a problem
            collide) or ``"downweight"`` (their logit drops by ``collision_penalty``).
        collision_penalty: the log-weight penalty of ``"downweight"``.
        condition_on_start: condition the kernel prior on the known current position.
        checkpoint: a robot checkpoint (``gsc-train`` with ``training/robot_*.yaml``): its fitted
            ``temperature``, ``lengthscale``, ``outputscale`` and ``noise`` replace the four
            arguments above (:func:`gsc_torch.models.robot_checkpoint.load_fitted`).

    Example:
        >>> import torch
        >>> model = RobotIntentModel(HomotopyPlanner(horizon=12, dt=0.4, max_speed=1.5))
        >>> gm = model(torch.zeros(1, 2), torch.tensor([[5.0, 0.0]]),
        ...            torch.tensor([[[2.5, 0.0]]]), radii=torch.tensor([[0.5]]))
        >>> gm.batch_shape, gm.event_size, int(gm.num_active)
        (torch.Size([1]), 24, 2)
    """

    temperature: torch.Tensor
    lengthscale: torch.Tensor
    outputscale: torch.Tensor
    noise: torch.Tensor
    prior_count: torch.Tensor
    collision_penalty: torch.Tensor

    def __init__(
        self,
        planner: HomotopyPlanner | None = None,
        temperature: float = 0.05,
        lengthscale: float | None = None,
        outputscale: float = 0.1,
        noise: float = 1e-4,
        prior_count: float = 16.0,
        collision: CollisionRule = "prune",
        collision_penalty: float = 5.0,
        condition_on_start: bool = True,
        checkpoint: str | os.PathLike[str] | None = None,
    ) -> None:
        super().__init__()
        self.planner = planner if planner is not None else HomotopyPlanner()
        if lengthscale is None:
            lengthscale = 4.0 * self.planner.dt
        for name, v in (("temperature", temperature), ("lengthscale", lengthscale), ("outputscale", outputscale)):
            if not v > 0:
                raise ValueError(f"{name} must be > 0, got {v}")
        for name, v in (("noise", noise), ("prior_count", prior_count), ("collision_penalty", collision_penalty)):
            if not v >= 0:
                raise ValueError(f"{name} must be >= 0, got {v}")
        if collision not in ("prune", "downweight"):
            raise ValueError(f"collision must be 'prune' or 'downweight', got {collision!r}")
        self.collision = collision
        self.condition_on_start = bool(condition_on_start)
        for name, v in (
            ("temperature", temperature),
            ("lengthscale", lengthscale),
            ("outputscale", outputscale),
            ("noise", noise),
            ("prior_count", prior_count),
            ("collision_penalty", collision_penalty),
        ):
            self.register_buffer(name, torch.tensor(float(v), dtype=torch.float64))
        self.checkpoint_meta: dict[str, Any] = {}
        if checkpoint is not None:
            from .robot_checkpoint import load_fitted

            load_fitted(self, checkpoint)

    def extra_repr(self) -> str:
        return (
            f"temperature={self.temperature.item():.4g}, lengthscale={self.lengthscale.item():.4g}, "
            f"outputscale={self.outputscale.item():.4g}, noise={self.noise.item():.3g}, "
            f"prior_count={self.prior_count.item():.4g}, collision={self.collision!r}"
        )

    # ------------------------------------------------------------------ prior
    def prior_covariance(self, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None) -> torch.Tensor:
        """``(T x T)`` the kernel prior over the planner's waypoint times (noise included)."""
        K = rbf_time_covariance(
            self.planner.times,
            float(self.lengthscale),
            float(self.outputscale),
            float(self.noise),
            condition_on_start=self.condition_on_start,
        )
        return K.to(dtype=dtype, device=device)

    # ------------------------------------------------------------------ forward
    def plan(
        self,
        start: torch.Tensor,
        goal: torch.Tensor,
        obstacles: torch.Tensor | None = None,
        radii: torch.Tensor | float | None = None,
        *,
        crowd: torch.Tensor | None = None,
        crowd_radii: torch.Tensor | float | None = None,
        generator: torch.Generator | None = None,
    ) -> PlannerOutput:
        """Run the planner (same arguments as :meth:`HomotopyPlanner.forward`)."""
        return self.planner(start, goal, obstacles, radii, crowd=crowd, crowd_radii=crowd_radii, generator=generator)

    def mixture(self, plan: PlannerOutput) -> GaussianMixture:
        """The robot mixture ``(B x P x 2T)`` of a :class:`PlannerOutput`."""
        dtype, device = plan.paths.dtype, plan.paths.device
        B, P, T, _ = plan.paths.shape
        K = self.prior_covariance(dtype, device)
        n = plan.num_samples.to(dtype)
        alpha = (n / (n + self.prior_count.to(dtype))).nan_to_num(0.0)[..., None, None, None]  # B P 1 1 1
        cov = (1 - alpha) * K + alpha * plan.sample_covariance  # B P 2 T T
        eye = torch.eye(T, dtype=dtype, device=device)
        cov = torch.where(plan.valid[..., None, None, None], cov, eye)
        logits = self.class_logits(plan)
        return GaussianMixture.from_trajectories(logits, plan.paths, cov)

    def class_logits(self, plan: PlannerOutput, temperature: torch.Tensor | float | None = None) -> torch.Tensor:
        """``(B x P)`` normalised log weights of the classes: ``log_softmax(-cost / τ)`` with the
        collision rule applied and padded classes ``-inf`` (``temperature``: default the buffer)."""
        dtype = plan.costs.dtype
        tau = self.temperature if temperature is None else torch.as_tensor(temperature, dtype=torch.float64)
        costs = torch.where(plan.valid, plan.costs, torch.zeros_like(plan.costs))  # padded: +inf, kept out of the gradient
        logits = -costs / tau.to(dtype)
        collides = plan.valid & ~plan.collision_free
        if self.collision == "prune":
            some_free = plan.collision_free.any(-1, keepdim=True)
            logits = logits.masked_fill(collides & some_free, float("-inf"))
        else:
            logits = logits - self.collision_penalty.to(dtype) * collides.to(dtype)
        logits = logits.masked_fill(~plan.valid, float("-inf"))
        return torch.log_softmax(logits, dim=-1)

    def forward(
        self,
        start: torch.Tensor,
        goal: torch.Tensor,
        obstacles: torch.Tensor | None = None,
        radii: torch.Tensor | float | None = None,
        *,
        crowd: torch.Tensor | None = None,
        crowd_radii: torch.Tensor | float | None = None,
        generator: torch.Generator | None = None,
    ) -> GaussianMixture:
        """Plan and return the robot mixture ``(B x P x 2T)`` (channel-major, world coordinates,
        dtype of ``start``). Arguments as :meth:`HomotopyPlanner.forward`."""
        return self.mixture(self.plan(start, goal, obstacles, radii, crowd=crowd, crowd_radii=crowd_radii, generator=generator))

    # ------------------------------------------------------------------ learning
    def fit_kernel(
        self,
        trajectories: torch.Tensor,
        predictions: torch.Tensor | None = None,
        *,
        times: torch.Tensor | None = None,
        iterations: int = 100,
        anchored: bool = False,
    ) -> dict[str, float]:
        r"""Learn ``lengthscale``, ``outputscale`` and ``noise`` from real trajectories.

        The residuals ``trajectories - predictions`` (x and y of every trajectory are independent
        series with shared hyper-parameters) are fitted by an exact GP with
        ``ScaleKernel(RBFKernel)`` and white noise, maximising the exact marginal likelihood by
        full-batch L-BFGS (:func:`gsc_torch.models.fitting.minimize`), in float64. As all series
        share one covariance, the likelihood is evaluated exactly from the residuals' scatter
        matrix (:func:`gsc_torch.models.fitting.scatter_nll`), so the cost does not grow with ``N``.

        Args:
            trajectories: ``(N x T' x 2)`` observed future waypoints.
            predictions: ``(N x T' x 2)`` what the planner (or a straight line) predicted for
                them. None: the straight-line part of each series (an offset and a constant
                velocity per trajectory and channel) is integrated out instead, by adding a
                learned constant + linear kernel, so raw trajectories can be given.
            times: ``(T')`` their times; default the planner's ``dt, ..., T dt`` (``T' = T``).
            iterations: L-BFGS iterations.
            anchored: the residual is known to be 0 at ``t = 0`` (predictions start at the
                observed current position): the kernel is conditioned on ``f(0) = 0`` (noise
                free), as :meth:`prior_covariance` does with ``condition_on_start``.

        Returns:
            the fitted values (``lengthscale``, ``outputscale``, ``noise``) and the final mean
            marginal log likelihood per point (``mll``); the buffers are updated in place.
        """
        if not isinstance(trajectories, torch.Tensor) or not trajectories.is_floating_point():
            raise ValueError(f"trajectories must be a floating-point tensor (N x T x 2), got {type(trajectories).__name__}")
        if trajectories.dim() != 3 or trajectories.shape[-1] != 2 or trajectories.shape[0] < 1 or trajectories.shape[1] < 2:
            raise ValueError(f"trajectories must have shape (N x T x 2) with T >= 2, got {tuple(trajectories.shape)}")
        if not bool(torch.isfinite(trajectories).all()):
            raise ValueError("trajectories contains NaN or inf")
        N, T, _ = trajectories.shape
        if predictions is not None:
            if not isinstance(predictions, torch.Tensor) or predictions.shape != trajectories.shape:
                raise ValueError(
                    f"predictions must have the shape of trajectories {tuple(trajectories.shape)}, got "
                    f"{tuple(predictions.shape) if isinstance(predictions, torch.Tensor) else type(predictions).__name__}"
                )
            if not bool(torch.isfinite(predictions).all()):
                raise ValueError("predictions contains NaN or inf")
            resid = trajectories.to(torch.float64) - predictions.to(torch.float64)
        else:
            resid = trajectories.to(torch.float64)
            resid = resid - resid.mean(1, keepdim=True)  # numerics only: the offset is integrated out
        if times is None:
            if T != self.planner.horizon:
                raise ValueError(f"times is required when T={T} differs from the planner's horizon {self.planner.horizon}")
            times = self.planner.times
        times = torch.as_tensor(times, dtype=torch.float64).reshape(-1)
        if times.shape[0] != T:
            raise ValueError(f"times must have {T} entries, got {times.shape[0]}")
        y = resid.permute(0, 2, 1).reshape(2 * N, T)
        x = times
        scale = float(y.std().clamp_min(1e-12))
        y = y / scale
        S, n = y.shape
        # every series has the same covariance K, so the summed log likelihood needs only the
        # scatter matrix Y^T Y (gsc_torch.models.fitting.scatter_nll): the cost does not grow with N
        scatter = y.T @ y
        X = torch.cat([x.new_zeros(1), x])[:, None] if anchored else x[:, None]
        trend = predictions is None
        rbf = gpytorch.kernels.ScaleKernel(gpytorch.kernels.RBFKernel()).to(torch.float64)
        noise_c = gpytorch.constraints.GreaterThan(1e-6)
        raw_noise = torch.nn.Parameter(torch.zeros((), dtype=torch.float64))
        span = float(x.max() - x.min())
        rbf.base_kernel.lengthscale = min(float(self.lengthscale), span) if span > 0 else float(self.lengthscale)
        rbf.outputscale = 1.0
        raw_noise.data.fill_(float(noise_c.inverse_transform(torch.tensor(1e-2, dtype=torch.float64))))
        kernels: list[gpytorch.kernels.Kernel] = [rbf]
        if trend:  # offset + velocity * t of each series, integrated out; start at the least-squares lines' spread
            linear = gpytorch.kernels.LinearKernel().to(torch.float64)
            constant = gpytorch.kernels.ConstantKernel().to(torch.float64)
            xc = x - x.mean()
            slope = (y * xc).sum(-1) / xc.square().sum().clamp_min(1e-12)
            intercept = y.mean(-1) - slope * x.mean()
            linear.variance = float(slope.square().mean().clamp_min(1e-4))
            constant.constant = intercept.square().mean().clamp_min(1e-4).reshape(1)
            rbf.outputscale = float((y - intercept[:, None] - slope[:, None] * x).var().clamp_min(1e-4))
            kernels += [linear, constant]
        params = [p for k in kernels for p in k.parameters()] + [raw_noise]
        eye = torch.eye(n, dtype=torch.float64)

        def covariance() -> torch.Tensor:
            K = kernels[0](X).to_dense()
            for k in kernels[1:]:  # the kernels' sum, in order
                K = K + k(X).to_dense()
            if anchored:  # conditioned on the known start, f(0) = 0 (as prior_covariance)
                K = K[1:, 1:] - K[1:, :1] @ K[:1, 1:] / K[0, 0]
            return K + noise_c.transform(raw_noise) * eye

        losses = minimize(lambda: scatter_nll(covariance(), scatter, S) / (S * n), params, max_iter=iterations)
        value = -losses[-1]  # mean log likelihood per point
        with torch.no_grad():
            ls = float(rbf.base_kernel.lengthscale.reshape(()))
            os_ = float(rbf.outputscale.reshape(())) * scale**2
            noise = float(noise_c.transform(raw_noise)) * scale**2
        self.lengthscale.fill_(ls)
        self.outputscale.fill_(os_)
        self.noise.fill_(noise)
        return {"lengthscale": ls, "outputscale": os_, "noise": noise, "mll": value}

    def fit_temperature(
        self, plan: PlannerOutput, chosen: torch.Tensor, max_iter: int = 50, bounds: tuple[float, float] = (1e-3, 10.0)
    ) -> dict[str, float]:
        r"""Learn ``τ`` by maximum likelihood of the classes real walkers took.

        Maximises ``sum_b log w_b[chosen_b](τ)`` (:meth:`class_logits`) over the problems where
        the chosen class is collision-free and one of at least two classes with a finite weight.
        The others say nothing about ``τ``: with one class there is no choice, and where the
        planner finds the walker's own class in collision (a companion walking closer than the
        planner's radii, say) its cost is dominated by the collision penalty, not by preference.

        Args:
            plan: the planner's output for ``B`` problems.
            chosen: ``(B,)`` int64 index of the class each walker took (``-1``: none of the
                planned ones, skipped).
            max_iter: L-BFGS iterations.
            bounds: the range of ``τ`` searched (log scale).

        Returns:
            ``temperature``, the number of informative problems (``problems``), how often the
            walker took the cheapest class (``cheapest_rate``) and the mean log likelihood
            (``log_lik``); the buffer is updated in place. With no informative problem ``τ`` is
            left as it is.
        """
        if chosen.shape != plan.costs.shape[:1]:
            raise ValueError(f"chosen must be (B,) for B={plan.costs.shape[0]} problems, got {tuple(chosen.shape)}")
        with torch.no_grad():
            lw = self.class_logits(plan, torch.ones((), dtype=torch.float64))  # masks do not depend on τ
            finite = torch.isfinite(lw)
            idx = chosen.clamp_min(0)[:, None]
            free = plan.collision_free.gather(1, idx).squeeze(1)
            ok = (chosen >= 0) & free & (finite.sum(-1) >= 2) & finite.gather(1, idx).squeeze(1)
        n = int(ok.sum())
        if n == 0:
            return {"temperature": float(self.temperature), "problems": 0.0, "cheapest_rate": float("nan"), "log_lik": float("nan")}
        sub = PlannerOutput(*(f[ok] if isinstance(f, torch.Tensor) and f.shape[:1] == ok.shape else f for f in plan))
        pick = chosen[ok][:, None]
        cheapest = sub.costs.masked_fill(~torch.isfinite(self.class_logits(sub, 1.0)), float("inf")).argmin(-1) == pick[:, 0]
        # τ in [lo, hi] (log scale, a sigmoid): if every walker took the cheapest class, the
        # likelihood keeps rising as τ -> 0, and the fit stops at the bound instead of diverging
        lo, hi = math.log(bounds[0]), math.log(bounds[1])
        t0 = min(max(float(self.temperature), bounds[0] * 1.01), bounds[1] / 1.01)
        x0 = (math.log(t0) - lo) / (hi - lo)
        u = torch.nn.Parameter(torch.tensor(math.log(x0 / (1 - x0)), dtype=torch.float64))

        def tau_of(v: torch.Tensor) -> torch.Tensor:
            return (lo + (hi - lo) * torch.sigmoid(v)).exp()

        def loss() -> torch.Tensor:
            return -self.class_logits(sub, tau_of(u)).gather(1, pick).mean()

        losses = minimize(loss, [u], max_iter=max_iter)
        tau = float(tau_of(u.detach()))
        if not math.isfinite(tau):
            raise ValueError(f"temperature fit diverged (τ = {tau})")
        self.temperature.fill_(tau)
        return {"temperature": tau, "problems": float(n), "cheapest_rate": float(cheapest.double().mean()), "log_lik": -losses[-1]}

    def observed_class(
        self,
        plan: PlannerOutput,
        paths: torch.Tensor,
        start: torch.Tensor,
        goal: torch.Tensor,
        obstacles: torch.Tensor | None = None,
        *,
        crowd: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``(B,)`` int64 index of the planned class the observed path ``paths (B x T x 2)`` took.

        The path's homotopy signature (same obstacles and crowd as the plan) is compared with the
        classes' on the obstacles and people where the planned classes differ (the ones that
        decide between them; a problem with one class is always that class). ``-1``: the path
        takes none of the planned classes.
        """
        sig = homotopy_signature(paths[:, None], start, goal, obstacles, crowd=crowd, min_winding=self.planner.min_winding)  # B 1 M'
        ref = plan.signatures[:, :1]
        differs = ((plan.signatures != ref) & plan.valid[..., None]).any(1, keepdim=True)  # B 1 M'
        same = ((plan.signatures == sig) | ~differs).all(-1) & plan.valid  # B P
        return torch.where(same.any(-1), same.to(torch.int8).argmax(-1), torch.full_like(same[:, 0], -1, dtype=torch.long))

    # ------------------------------------------------------------------ checkpoints
    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike[str], planner: HomotopyPlanner | None = None, **kwargs: Any) -> "RobotIntentModel":
        """A model with the fitted values of a robot checkpoint (:mod:`gsc_torch.models.robot_checkpoint`)."""
        return cls(planner, checkpoint=path, **kwargs)
