"""``gsc-demo``: arbitrate the paper's Fig. 5 fork for a batch of perturbed problems.

Runs on a fresh install with no data: builds bimodal human (left 0.8 / right 0.2) and robot
(left 0.4 / right 0.6) trajectory mixtures around an obstacle, perturbs them into a batch, and
compares GSC with mixture-based linear blending (Def. 6).
"""

from __future__ import annotations

import argparse
import time

import torch

from .arbitration import GSCArbiter
from .baselines import MixtureLinearBlendArbiter
from .mixture import GaussianMixture, unflatten_trajectory

__all__ = ["fork_problem", "main"]


def fork_problem(
    batch: int = 10_000,
    horizon: int = 12,
    human_weights: tuple[float, float] = (0.8, 0.2),
    robot_weights: tuple[float, float] = (0.4, 0.6),
    jitter: float = 0.3,
    dtype: torch.dtype = torch.float32,
    seed: int = 0,
    origin: tuple[float, float] = (0.0, 0.0),
) -> tuple[GaussianMixture, GaussianMixture, torch.Tensor]:
    """Fig. 5: paths from (0, 0) to (0, 10) left / right of an obstacle at (0, 5).

    ``origin`` translates the whole scene (built in float64, then cast to ``dtype``): e.g.
    ``(5e5, 5.3e6)`` puts it at a UTM position, to check that float32 arbitration does not depend
    on where the problem lies.

    Returns ``(human, robot, obstacle)`` with batch shape ``(batch,)``, ``K = 2``, ``D = 2 T``.
    """
    g = torch.Generator().manual_seed(seed)
    s = torch.linspace(0, 1, horizon + 1, dtype=torch.float64)[1:]
    bulge = 2.5 * torch.sin(torch.pi * s)
    paths = torch.stack([torch.stack([-bulge, 10 * s], -1), torch.stack([bulge, 10 * s], -1)])  # 2 T 2
    shift = torch.tensor(origin, dtype=torch.float64)
    paths = paths + shift
    t = torch.arange(1, horizon + 1, dtype=torch.float64)
    kern = 0.3 * torch.exp(-0.5 * (t[:, None] - t[None, :]) ** 2 / 9.0) * torch.sqrt(t[:, None] * t[None, :]) / horizon
    kern = kern + 1e-4 * torch.eye(horizon, dtype=torch.float64)

    def belief(weights: tuple[float, float]) -> GaussianMixture:
        noise = jitter * torch.randn(batch, 2, 1, 2, generator=g, dtype=torch.float64) * s[:, None]
        w = torch.tensor(weights, dtype=torch.float64).expand(batch, 2)
        return GaussianMixture.from_trajectories(
            w.log().to(dtype), (paths + noise).to(dtype), kern.expand(batch, 2, 2, horizon, horizon).to(dtype)
        )

    return belief(human_weights), belief(robot_weights), (torch.tensor([0.0, 5.0], dtype=torch.float64) + shift).to(dtype)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="gsc-demo", description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=10_000)
    p.add_argument("--horizon", type=int, default=12)
    args = p.parse_args(argv)
    human, robot, obstacle = fork_problem(args.batch, args.horizon)
    print(f"human: {human}\nrobot: {robot}")
    for name, arb in [
        ("GSC (true mode)", GSCArbiter()),
        ("GSC (paper arg max)", GSCArbiter(argmax="coefficient")),
        ("CSC mixture linear blend", MixtureLinearBlendArbiter()),
    ]:
        t0 = time.perf_counter()
        out = arb(human, robot)
        dt = time.perf_counter() - t0
        path = unflatten_trajectory(out.command)
        clearance = (path - obstacle).norm(dim=-1).amin(-1)
        left = (path[..., args.horizon // 2, 0] < 0).float().mean()
        print(
            f"{name:26s} {dt * 1e3:8.1f} ms  left={left:.3f}  collisions(r=1 m)={(clearance < 1).float().mean():.3f}  "
            f"stops={out.stop.float().mean():.3f}  kept modes={out.joint.num_components}  "
            f"pruned mass={out.pruned_mass.mean():.2e}"
        )
    dist = GSCArbiter()(human[:1], robot[:1]).joint.to_distribution()
    print(
        f"joint of problem 0 as torch distribution: {type(dist).__name__}, batch {tuple(dist.batch_shape)}, event {tuple(dist.event_shape)}"
    )


if __name__ == "__main__":
    main()
