"""The paper's Fig. 5 obstacle fork and, with one mode a side, the irreconcilable case of Sec. V."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch

from ... import GaussianMixture, flatten_trajectory, unflatten_trajectory
from ..intent import trajectory_covariance
from .base import EpisodeBatch, EpisodeSpec, Scenario, check_numbers, episode_seed

__all__ = ["ObstacleForkScenario"]


def _fork_paths(offsets: torch.Tensor, horizon: int, distance: float) -> torch.Tensor:
    """``(K x T x 2)``: paths from (0, 0) to (0, distance) bulging to x = offset at mid-way."""
    s = torch.arange(1, horizon + 1, dtype=offsets.dtype) / horizon
    y = distance * s
    x = offsets[:, None] * torch.sin(math.pi * s)[None, :]
    return torch.stack([x, y.expand_as(x)], -1)


class ObstacleForkScenario(Scenario):
    """Fig. 5: a static obstacle ahead, human and robot both bimodal (left / right).

    The platform starts at the origin heading +y; the obstacle sits at ``(0, distance/2)``. Each
    agent's mode ``L`` / ``R`` is a path bulging to ``x = -offset`` / ``+offset`` at the obstacle
    and rejoining the axis at ``(0, distance)`` (the goal), with a GP time covariance
    (:func:`~gsc_torch.evaluation.intent.trajectory_covariance`). A zero weight drops that mode:
    ``human_weights = [1, 0]``, ``robot_weights = [0, 1]`` is the irreconcilable case of Sec. V
    (the human only left, the robot only right).

    The human's path (for μ) is the mean of their heaviest mode. With ``jitter > 0`` every run
    seed gives one episode with the obstacle moved by ``N(0, jitter²)`` (m) in x and y; with
    ``jitter = 0`` there is one episode.

    Args:
        human_weights, robot_weights: ``[w_L, w_R]`` (the paper: 0.8 / 0.2 and 0.4 / 0.6).
        human_offset, robot_offset: lateral clearance of each agent's modes at the obstacle (m).
        human_sigma, robot_sigma: flexibility: covariance amplitude at the horizon (m).
        obstacle_radius: (m). distance: start to goal (m). horizon, dt: waypoints, spacing (s).
        length_scale: covariance time scale (s).
    """

    name = "fig5"

    def __init__(
        self,
        name: str | None = None,
        human_weights: Sequence[float] = (0.8, 0.2),
        robot_weights: Sequence[float] = (0.4, 0.6),
        human_offset: float = 1.1,
        robot_offset: float = 1.5,
        human_sigma: float = 0.4,
        robot_sigma: float = 0.4,
        obstacle_radius: float = 0.5,
        distance: float = 6.0,
        horizon: int = 12,
        dt: float = 0.4,
        length_scale: float = 1.5,
        jitter: float = 0.0,
    ) -> None:
        super().__init__(name)
        for who, w in (("human_weights", human_weights), ("robot_weights", robot_weights)):
            if len(w) != 2 or min(w) < 0 or sum(w) <= 0:
                raise ValueError(f"{who} must be [w_L, w_R], non-negative, not both zero; got {list(w)}")
        if not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon must be an int >= 1, got {horizon!r}")
        check_numbers(
            positive=dict(human_sigma=human_sigma, robot_sigma=robot_sigma, distance=distance, dt=dt, length_scale=length_scale),
            nonnegative=dict(human_offset=human_offset, robot_offset=robot_offset, obstacle_radius=obstacle_radius, jitter=jitter),
        )
        self.human_weights, self.robot_weights = list(map(float, human_weights)), list(map(float, robot_weights))
        self.human_offset, self.robot_offset = human_offset, robot_offset
        self.human_sigma, self.robot_sigma = human_sigma, robot_sigma
        self.obstacle_radius, self.distance, self.horizon, self.dt = obstacle_radius, distance, horizon, dt
        self.length_scale, self.jitter = length_scale, jitter

    def episodes(self) -> list[EpisodeSpec]:
        seeds = list(self.context.seeds) if self.jitter > 0 else [None]
        out = []
        for s in seeds:
            key = f"{self.name}|fork|operator|0.00" + ("" if s is None else f"|s{s}")
            out.append(EpisodeSpec(key, {"scenario": self.name, "scene": "fork", "agent": "operator", "t0": 0.0, "seed": s}, seed=s))
        return out

    def _mixture(self, weights: Sequence[float], offset: float, sigma: float, dtype: torch.dtype, B: int) -> GaussianMixture:
        w = torch.tensor(weights, dtype=dtype)
        mean = _fork_paths(torch.tensor([-offset, offset], dtype=dtype), self.horizon, self.distance)
        cov = trajectory_covariance(self.horizon, self.dt, sigma, self.length_scale, dtype=dtype)
        logits = torch.where(w > 0, w.log(), torch.full_like(w, float("-inf")))
        return GaussianMixture(
            logits.expand(B, 2), flatten_trajectory(mean).expand(B, 2, -1), block_covariance=cov.expand(B, 2, 2, *cov.shape)
        )

    def build(self, specs: Sequence[EpisodeSpec]) -> EpisodeBatch:
        dtype, B = self.context.dtype, len(specs)
        obst = torch.tensor([[0.0, self.distance / 2]], dtype=dtype).expand(B, 1, 2).clone()
        for i, sp in enumerate(specs):
            seed = sp.seed
            if seed is not None:
                g = torch.Generator().manual_seed(episode_seed(sp.key, seed))
                obst[i, 0] += self.jitter * torch.randn(2, generator=g, dtype=dtype)
        human = self._mixture(self.human_weights, self.human_offset, self.human_sigma, dtype, B)
        robot = self._mixture(self.robot_weights, self.robot_offset, self.robot_sigma, dtype, B)
        start = torch.zeros(B, 2, dtype=dtype)
        top = int(np.argmax(self.human_weights))
        ref = torch.cat([start[:, None], unflatten_trajectory(human.loc[:, top])], 1)
        return EpisodeBatch(
            specs=list(specs),
            dt=self.dt,
            start=start,
            goal=torch.tensor([0.0, self.distance], dtype=dtype).expand(B, 2).clone(),
            reference=ref,
            people=None,
            obstacles=obst,
            obstacle_radii=torch.full((B, 1), self.obstacle_radius, dtype=dtype),
            human=human,
            robot=robot,
        )
