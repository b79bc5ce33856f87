"""Intent models for the harness: closed-form stand-ins and the learned-model loaders.

The harness talks to two interfaces (the ones of :mod:`gsc_torch.models`):

* a **human model** has ``predict(obs (B x T_obs x 2), horizon) -> GaussianMixture`` over the
  next ``horizon`` waypoints (``D = 2 horizon``, channel-major), ``obs`` NaN where missing;
* a **robot model** is called as ``model(start (B x 2), goal (B x 2), obstacles (B x M x 2),
  radii=None, *, crowd=None (B x T x M x 2)) -> GaussianMixture`` of the same event size.

Configs name any ``torch.nn.Module`` with those methods by ``class_path`` / ``init_args``: the
learned :class:`gsc_torch.models.human.HumanIntentModel` (through :class:`HumanCheckpoint`, or
untrained with its own init args), :class:`gsc_torch.models.robot.RobotIntentModel`, or the
closed-form models of this module, which need no data and no training:

* :class:`ConstantTurnHumanModel` — the operator keeps their speed and turns left, goes straight
  or turns right (three weighted modes);
* :class:`DetourRobotModel` — the straight path to the goal, split into a left and a right
  detour around the first person or obstacle that blocks it (a two-class homotopy planner).

Both use the same GP-style time covariance (:func:`trajectory_covariance`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import torch
from torch import nn

from .. import GaussianMixture, flatten_trajectory

__all__ = [
    "trajectory_covariance",
    "ConstantTurnHumanModel",
    "DetourRobotModel",
    "HumanCheckpoint",
    "resolve_path",
]


def resolve_path(path: str | Path) -> Path:
    """A path as given if it exists, else relative to the repository (for shipped files)."""
    p = Path(path).expanduser()
    if p.exists() or p.is_absolute():
        return p
    repo = Path(__file__).resolve().parents[2]
    return repo / p if (repo / p).exists() else p


def trajectory_covariance(
    horizon: int,
    dt: float,
    sigma: float,
    length_scale: float,
    *,
    dtype: torch.dtype,
    device: torch.device | None = None,
    floor: float = 0.2,
    noise: float = 0.0,
) -> torch.Tensor:
    """``(T x T)`` time covariance ``s(t) s(t') exp(-(t-t')² / 2ℓ²) + noise² I``, ``s`` growing linearly.

    ``s(t) = sigma (floor + (1 - floor) t / t_T)``: the belief is tight near the platform and
    widens to ``sigma`` at the end of the horizon (a GP with a linearly growing amplitude).
    ``noise`` (m) is a white-noise nugget: without it the smooth RBF part is nearly singular and
    a recorded path, which always wiggles a little (annotation jitter), gets an absurd
    Mahalanobis distance (p < 1e-100 on ETH/UCY), and so would any pair of slightly different
    beliefs in GSC's agreement test.
    """
    t = dt * torch.arange(1, horizon + 1, dtype=dtype, device=device)
    s = sigma * (floor + (1.0 - floor) * t / t[-1])
    k = torch.exp(-0.5 * (t[:, None] - t[None, :]) ** 2 / length_scale**2)
    eye = torch.eye(horizon, dtype=dtype, device=device)
    return s[:, None] * s[None, :] * k + (noise**2 + 1e-6 * sigma**2) * eye


def _last_valid(obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Last valid point, the steps since it, and the velocity (per step) from the two last valid points."""
    B, T, _ = obs.shape
    ok = torch.isfinite(obs).all(-1)
    idx = torch.arange(T, device=obs.device).expand(B, T)
    last = torch.where(ok, idx, torch.full_like(idx, -1)).amax(-1)
    if bool((last < 0).any()):
        raise ValueError(f"human model: observation {int((last < 0).nonzero()[0])} has no valid point")
    prev = torch.where(ok & (idx < last[:, None]), idx, torch.full_like(idx, -1)).amax(-1)
    p_last = obs.gather(1, last[:, None, None].expand(B, 1, 2)).squeeze(1)
    p_prev = obs.gather(1, prev.clamp_min(0)[:, None, None].expand(B, 1, 2)).squeeze(1)
    gap = (last - prev).clamp_min(1).to(obs.dtype)
    vel = torch.where((prev >= 0)[:, None], (p_last - p_prev) / gap[:, None], torch.zeros_like(p_last))
    return p_last, (T - 1 - last).to(obs.dtype), vel


class ConstantTurnHumanModel(nn.Module):
    """Closed-form human model: constant speed, three turning intentions (left / straight / right).

    From the last observed point and velocity (NaN observations skipped, a trailing gap
    extrapolated), mode ``k`` turns the heading linearly by ``turns[k]`` radians over the
    horizon. Weights are fixed (``weights``); the covariance is :func:`trajectory_covariance`.

    Args:
        turns: heading change of each mode by the end of the horizon (rad).
        weights: prior weight of each mode.
        dt: time between waypoints (s).
        sigma, length_scale: covariance amplitude at the horizon (m) and time scale (s).
        noise: white-noise standard deviation per waypoint (m), see :func:`trajectory_covariance`.
        min_speed: below this speed (m/s) the operator is standing: one stay-in-place mode.
    """

    def __init__(
        self,
        turns: Sequence[float] = (0.6, 0.0, -0.6),
        weights: Sequence[float] = (0.25, 0.5, 0.25),
        dt: float = 0.4,
        sigma: float = 0.6,
        length_scale: float = 1.5,
        noise: float = 0.05,
        min_speed: float = 0.1,
    ) -> None:
        super().__init__()
        if len(turns) != len(weights) or not turns:
            raise ValueError(f"turns and weights must have the same non-zero length, got {len(turns)} and {len(weights)}")
        if any(w < 0 for w in weights) or sum(weights) <= 0:
            raise ValueError(f"weights must be non-negative with a positive sum, got {list(weights)}")
        self.turns, self.weights = [float(t) for t in turns], [float(w) for w in weights]
        self.dt, self.sigma, self.length_scale, self.noise, self.min_speed = dt, sigma, length_scale, noise, min_speed

    def predict(self, obs: torch.Tensor, horizon: int = 12) -> GaussianMixture:
        p, lag, vel = _last_valid(obs)
        B, dtype = obs.shape[0], obs.dtype
        K = len(self.turns)
        k = torch.arange(1, horizon + 1, dtype=dtype, device=obs.device)
        steps = lag[:, None] + k[None, :]  # B T, steps after the last valid point
        total = lag + horizon
        turns = torch.tensor(self.turns, dtype=dtype, device=obs.device)
        # heading(n) = h0 + turn * n / total ; position = p + sum_{m<=n} speed * dir(heading(m))
        n_max = int(total.max().item()) if B else horizon
        m = torch.arange(1, n_max + 1, dtype=dtype, device=obs.device)
        h0 = torch.atan2(vel[:, 1], vel[:, 0])
        heading = h0[:, None, None] + turns[None, :, None] * (m[None, None, :] / total[:, None, None])  # B K n
        speed = vel.norm(dim=-1)
        moving = speed >= self.min_speed * self.dt
        step = torch.stack([heading.cos(), heading.sin()], -1) * speed[:, None, None, None]  # B K n 2
        step = torch.where((m[None, None, :, None] <= total[:, None, None, None]), step, torch.zeros_like(step))
        cum = step.cumsum(-2)
        idx = (steps - 1).long().clamp(max=n_max - 1)  # B T
        mean = p[:, None, None, :] + cum.gather(2, idx[:, None, :, None].expand(B, K, horizon, 2))
        w = torch.tensor(self.weights, dtype=dtype, device=obs.device).expand(B, K)
        still = torch.zeros(K, dtype=dtype, device=obs.device)
        still[int(torch.tensor(self.weights).argmax())] = 1.0
        w = torch.where(moving[:, None], w, still.expand(B, K))
        mean = torch.where(moving[:, None, None, None], mean, p[:, None, None, :].expand_as(mean))
        cov = trajectory_covariance(horizon, self.dt, self.sigma, self.length_scale, dtype=dtype, device=obs.device, noise=self.noise)
        cov = cov.expand(B, K, 2, horizon, horizon)
        return GaussianMixture(w.log(), flatten_trajectory(mean), block_covariance=cov)


class DetourRobotModel(nn.Module):
    """Closed-form robot model: the straight path to the goal and its two homotopy classes.

    The nominal path runs from ``start`` to ``goal`` at constant speed over the horizon. The first
    obstacle or person (at the time of each waypoint; ``crowd`` if given, else ``obstacles``
    held still) that comes closer than ``clearance`` to it splits the belief into two modes: a
    detour passing it on the left and one on the right, each a smooth lateral bump just large
    enough to clear it. Weights favour the shorter detour, ``w ∝ exp(-extra length / temperature)``.
    With nothing in the way there is one mode (the second is padding).

    Args:
        horizon, dt: waypoints and their spacing (s).
        clearance: distance the path keeps from a person or obstacle centre (m), plus its radius.
        width: width of the detour bump in waypoints.
        temperature: length scale of the weights (m).
        sigma, length_scale: covariance amplitude (m) and time scale (s).
        noise: white-noise standard deviation per waypoint (m).
    """

    def __init__(
        self,
        horizon: int = 12,
        dt: float = 0.4,
        clearance: float = 0.8,
        width: float = 2.5,
        temperature: float = 0.5,
        sigma: float = 0.5,
        length_scale: float = 1.5,
        noise: float = 0.05,
    ) -> None:
        super().__init__()
        self.horizon, self.dt, self.clearance, self.width = horizon, dt, clearance, width
        self.temperature, self.sigma, self.length_scale, self.noise = temperature, sigma, length_scale, noise

    def forward(
        self,
        start: torch.Tensor,
        goal: torch.Tensor,
        obstacles: torch.Tensor,
        radii: torch.Tensor | None = None,
        *,
        crowd: torch.Tensor | None = None,
    ) -> GaussianMixture:
        B, T, dtype = start.shape[0], self.horizon, start.dtype
        s = torch.arange(1, T + 1, dtype=dtype, device=start.device) / T
        line = goal - start
        length = line.norm(dim=-1).clamp_min(1e-9)
        u = line / length[:, None]
        nrm = torch.stack([-u[:, 1], u[:, 0]], -1)  # left normal
        nominal = start[:, None, :] + s[None, :, None] * line[:, None, :]  # B T 2
        if crowd is not None and crowd.shape[-2] > 0:
            others = crowd  # B T M 2
            r = torch.zeros(crowd.shape[0], crowd.shape[2], dtype=dtype, device=start.device) if radii is None else radii
        elif obstacles.shape[-2] > 0:
            others = obstacles[:, None].expand(B, T, *obstacles.shape[1:])
            r = torch.zeros(obstacles.shape[:2], dtype=dtype, device=start.device) if radii is None else radii
        else:
            others = start.new_zeros(B, T, 0, 2)
            r = start.new_zeros(B, 0)
        rel = others - nominal[:, :, None, :]  # B T M 2
        lateral = (rel * nrm[:, None, None, :]).sum(-1)
        dist = rel.norm(dim=-1)
        need = (self.clearance + r[:, None, :]).expand_as(dist)
        block = torch.isfinite(dist) & (dist < need)
        # first blocking (waypoint, person): the smallest waypoint index, then the nearest
        score = torch.where(
            block, torch.arange(T, device=start.device, dtype=dtype)[None, :, None] * 1e3 + dist, torch.full_like(dist, float("inf"))
        )
        flat = score.flatten(1)
        blocked = torch.isfinite(flat).any(-1) if flat.shape[1] else torch.zeros(B, dtype=torch.bool, device=start.device)
        first = flat.argmin(-1) if flat.shape[1] else torch.zeros(B, dtype=torch.long, device=start.device)
        M = max(others.shape[2], 1)
        k_star = (first // M).clamp(max=T - 1)
        lat = lateral.flatten(1).gather(1, first[:, None]).squeeze(1) if flat.shape[1] else start.new_zeros(B)
        nd = need.flatten(1).gather(1, first[:, None]).squeeze(1) if flat.shape[1] else start.new_zeros(B)
        lat = torch.nan_to_num(lat)
        off_left = (lat + nd).clamp_min(0.0)  # shift left so the person ends up `need` to the right
        off_right = (lat - nd).clamp_max(0.0)
        kk = torch.arange(T, dtype=dtype, device=start.device)
        bump = torch.exp(-0.5 * ((kk[None, :] - k_star[:, None].to(dtype)) / self.width) ** 2)  # B T
        bump = bump * (kk[None, :] < T - 1).to(dtype)  # the goal waypoint stays put
        left = nominal + (off_left[:, None] * bump)[..., None] * nrm[:, None, :]
        right = nominal + (off_right[:, None] * bump)[..., None] * nrm[:, None, :]

        def _len(p: torch.Tensor) -> torch.Tensor:
            q = torch.cat([start[:, None], p], 1)
            return (q[:, 1:] - q[:, :-1]).norm(dim=-1).sum(-1)

        extra_l, extra_r = _len(left) - length, _len(right) - length
        logits = torch.stack([-extra_l, -extra_r], -1) / self.temperature
        logits = torch.where(blocked[:, None], logits, torch.tensor([0.0, float("-inf")], dtype=dtype, device=start.device))
        mean = torch.stack([torch.where(blocked[:, None, None], left, nominal), right], 1)
        cov = trajectory_covariance(T, self.dt, self.sigma, self.length_scale, dtype=dtype, device=start.device, noise=self.noise)
        return GaussianMixture(logits, flatten_trajectory(mean), block_covariance=cov.expand(B, 2, 2, T, T))


class HumanCheckpoint(nn.Module):
    """The learned human model loaded from a checkpoint (``HumanIntentModel.from_checkpoint``).

    Args:
        path: checkpoint file; a relative path is tried from the working directory, then from the
            repository (the shipped ``checkpoints/human_eth_ucy.pt``).
        q_levels: if given, the model runs over the intensity grid ``q x q_levels``
            (``HumanIntentModel.with_intensity_levels``): for recordings faster than the ones it
            was trained on, e.g. ``[1, 4, 16]`` (README, "Faster movers").
        future_intensity: with ``q_levels``, the intensity after the last observation
            (``HumanIntentModel(future_intensity=...)``: ``"levels"`` or ``"fitted"``; default: the
            checkpoint's).
        noise_prior: prior weights over the checkpoint's noise levels, one per level
            (``HumanIntentModel.with_noise_prior``: your sensor's, e.g. the average of
            ``noise_posterior`` over a calibration log's full prefixes; default: the checkpoint's).
    """

    def __init__(
        self,
        path: str = "checkpoints/human_eth_ucy.pt",
        q_levels: list[float] | None = None,
        future_intensity: str | None = None,
        noise_prior: list[float] | None = None,
    ) -> None:
        super().__init__()
        from ..models.human import HumanIntentModel  # the learned model layer (gpytorch)

        p = resolve_path(path)
        if not p.is_file():
            raise FileNotFoundError(f"human_model.init_args.path: checkpoint {str(path)!r} not found")
        self.path = str(path)
        model = HumanIntentModel.from_checkpoint(p)
        if future_intensity is not None and q_levels is None:
            raise ValueError("human_model.init_args.future_intensity needs q_levels (an intensity grid)")
        # a bad grid or future_intensity: ValueError naming it
        self.model = model if q_levels is None else model.with_intensity_levels(q_levels, future_intensity)
        if noise_prior is not None:  # a wrong count or a non-positive weight: ValueError naming noise_prior
            self.model = self.model.with_noise_prior(noise_prior)
        # no .eval(): the model has no train/eval-dependent layers, and gpytorch constraints share one
        # transform module, so eval() here would put every later Lightning fit "in eval mode"

    @property
    def scene_goals(self) -> dict:
        """The goal sets the checkpoint holds, by scene name."""
        return getattr(self.model, "scene_goals", {})

    def predict(self, obs: torch.Tensor, horizon: int = 12, scene: str | None = None) -> GaussianMixture:
        with torch.no_grad():
            kw: dict[str, Any] = {} if scene is None else {"scene": scene}
            return self.model.predict(obs, horizon=horizon, **kw)
