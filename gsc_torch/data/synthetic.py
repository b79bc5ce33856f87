"""Synthetic pedestrian windows for tests and demos (no recording is involved)."""

from __future__ import annotations

import math

import torch

__all__ = ["synthetic_walks"]


def synthetic_walks(
    n: int,
    obs_len: int = 8,
    horizon: int = 12,
    dt: float = 0.4,
    noise: float = 0.02,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float64,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Synthetic pedestrian windows for tests and demos (not data: no recording is involved).

    Each walker starts at a random position with speed 0..1.8 m/s and heading uniform, and then
    walks straight (50 %), turns at +-0.35 rad/s (30 %) or slows down to a stop (20 %), with
    Gaussian position noise ``noise`` (m).

    Returns:
        ``obs (n x obs_len x 2)``, ``fut (n x horizon x 2)``.
    """
    g = generator if generator is not None else torch.Generator().manual_seed(0)
    L = obs_len + horizon
    t = torch.arange(L, dtype=torch.float64) * dt
    p0 = (torch.rand(n, 2, generator=g, dtype=torch.float64) - 0.5) * 20
    speed = torch.rand(n, generator=g, dtype=torch.float64) * 1.8
    th0 = torch.rand(n, generator=g, dtype=torch.float64) * 2 * math.pi
    kind = torch.rand(n, generator=g, dtype=torch.float64)
    turn = torch.where(kind < 0.5, 0.0, torch.where(torch.rand(n, generator=g, dtype=torch.float64) < 0.5, 0.35, -0.35))
    turn = torch.where(kind >= 0.8, 0.0, turn)
    t_turn = obs_len * dt - dt
    theta = th0[:, None] + turn[:, None] * (t[None] - t_turn).clamp_min(0.0)
    decel = torch.where(kind >= 0.8, speed / 3.0, torch.zeros_like(speed))
    sp = (speed[:, None] - decel[:, None] * (t[None] - t_turn).clamp_min(0.0)).clamp_min(0.0)
    vel = torch.stack([sp * theta.cos(), sp * theta.sin()], -1)
    pos = p0[:, None] + torch.cumsum(vel * dt, 1) - vel[:, :1] * dt
    pos = pos + noise * torch.randn(pos.shape, generator=g, dtype=torch.float64)
    pos = pos.to(dtype)
    return pos[:, :obs_len].contiguous(), pos[:, obs_len:].contiguous()
