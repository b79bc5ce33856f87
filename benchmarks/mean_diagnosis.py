"""Why the most likely mode does not beat constant velocity on UCY: a diagnosis of the base GP's mean.

For each held-out ETH/UCY scene (eth = ``eth/obsmat.txt``) this loads ``checkpoints/human_loo_<scene>.pt``
(no training) and prints the ADE (m, 8 observed -> 12 predicted at 0.4 s) of

* constant velocity (the last observed step continued);
* the model's base GP mean (the once-integrated Wiener process, IWP, with its noise levels
  averaged by their evidence) and its central intention mode (base mean plus mode 0's offset, the
  mode the head weighs most; bench_intent's ML ADE also counts the windows where the standing
  component is the most likely);
* the same conditioning under a *velocity-jump* GP: on the sample grid, position integrates a
  velocity that changes by a random step at each sample, ``p_i = p_0 + dt sum_{j<=i} v_j``,
  ``v_j = v_{j-1} + w_j``, ``Var w_j = q_j dt``, the same initial-state prior and noise levels. For
  noise-free positions its velocity estimate is exactly the last step, as keyframe interpolation
  makes tracks; the IWP's is a smooth (spline) end derivative, which overshoots after a kink;
* both families together, each track's mean averaged over the 2 x J (kernel, noise level) models
  by their exact evidence on the prefix: can the prefix tell which dynamics it follows?
* the base GP with its fitted intensity ``q`` scaled by ``--q-scales`` (a rougher velocity);
* the base GP over a grid of intensities, ``q`` times each of ``--q-levels``, each with every noise
  level, the track's mean averaged over the grid by the exact evidence of its prefix (uniform
  prior): the interacting-multiple-model idea of manoeuvring-target tracking, one intensity per
  track chosen by its own prefix.

``q_j`` is the checkpoint's IWP intensity times ``--jump-scales``. Nothing here is fitted.

Usage::

    GSC_DATA_ROOT=/path/to/data python benchmarks/mean_diagnosis.py
    python benchmarks/mean_diagnosis.py --scenes zara1 eth --jump-scales 1 4
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import torch
from _diagnosis import prepare, scene_parser


def iwp_kernel(t: torch.Tensor, q: float, pos_var: float, vel_var: float) -> torch.Tensor:
    """``(n x n)`` the IWP covariance at times ``t`` (from the first slot, the model's prior)."""
    s, u = t[:, None], t[None, :]
    m = torch.minimum(s, u)
    return pos_var + vel_var * s * u + q * (m.pow(3) / 3 + (s - u).abs() * m.pow(2) / 2)


def jump_kernel(n: int, dt: float, q: float, pos_var: float, vel_var: float) -> torch.Tensor:
    """``(n x n)`` the velocity-jump covariance on the grid ``0, dt, ..., (n - 1) dt``."""
    j = torch.arange(1, n, dtype=torch.float64)
    cov_v = vel_var + q * dt * torch.minimum(j[:, None], j[None, :])  # Cov(v_j, v_j'), j >= 1
    A = (torch.arange(n)[:, None] >= torch.arange(1, n)[None, :]).to(torch.float64) * dt  # p_i sums v_1..v_i
    return pos_var + A @ cov_v @ A.T


def condition(K: torch.Tensor, r: float, z: torch.Tensor, t_obs: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Future mean ``(B x T x 2)`` and log evidence ``(B,)`` of prefixes ``z (B x T_obs x 2)`` (relative to
    the first observation) under the kernel ``K`` with noise ``r``."""
    L = torch.linalg.cholesky(K[:t_obs, :t_obs] + r * torch.eye(t_obs, dtype=K.dtype))
    a = torch.cholesky_solve(z, L)
    mean = torch.einsum("fo,boc->bfc", K[t_obs:, :t_obs], a)
    ll = -0.5 * (z * a).sum((1, 2)) - 2.0 * L.diagonal().log().sum() - t_obs * math.log(2 * math.pi)
    return mean, ll


def evidence_average(specs: list[tuple[torch.Tensor, float]], z: torch.Tensor, t_obs: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The evidence-weighted mean over the models ``specs`` and each model's posterior ``(B x M)``."""
    means, lls = zip(*(condition(K, r, z, t_obs) for K, r in specs))
    w = torch.softmax(torch.stack(lls, 1), 1)
    return torch.einsum("bm,bmtc->btc", w, torch.stack(means, 1)), w


def main(argv: list[str] | None = None) -> int:
    p = scene_parser(__doc__)
    p.add_argument("--jump-scales", nargs="+", type=float, default=[0.25, 1.0, 4.0], help="q_j / q of the velocity-jump GP")
    p.add_argument("--q-scales", nargs="+", type=float, default=[2.0, 4.0], help="also the IWP base with its intensity q times these")
    p.add_argument(
        "--q-levels", nargs="+", type=float, default=[0.25, 1.0, 4.0, 16.0], help="the intensity grid (times q) averaged by evidence"
    )
    args = p.parse_args(argv)
    root = prepare(args)
    if root is None:
        return 2
    from gsc_torch.models import HumanIntentModel
    from gsc_torch.training import TrajectoryDataModule

    t_start = time.perf_counter()
    print("Mean diagnosis, ETH/UCY leave-one-scene-out, shipped checkpoints (eth = eth/obsmat.txt): ADE (m), obs 8 -> 12")
    head = [f"{c:>10}" for c in ("CV", "IWP base", "mode 0")] + [f"{f'IWP q x{s:g}':>11}" for s in args.q_scales]
    head += [f"{'q levels':>10}"]
    head += [f"{f'jump x{s:g} / both':>26}" for s in args.jump_scales]
    print(f"  {'scene':<7}{'windows':>8}" + "".join(head))
    for scene in args.scenes:
        dm = TrajectoryDataModule(test_scene=scene, data_root=str(root))
        dm.setup("fit")
        model = HumanIntentModel.from_checkpoint(Path(args.checkpoint.format(scene=scene)))
        o, f = dm.test.obs.to(torch.float64), dm.test.fut.to(torch.float64)
        if bool(torch.isnan(o).any()):
            raise ValueError(f"{scene}: this diagnosis needs fully observed prefixes")
        To, T = o.shape[1], f.shape[1]
        ade = lambda m: float((m - f).norm(dim=-1).mean())  # noqa: E731
        steps = torch.arange(1, T + 1, dtype=torch.float64)[None, :, None]
        cv = o[:, -1:] + (o[:, -1:] - o[:, -2:-1]) * steps
        with torch.no_grad():
            base = model.base(o, T)
            ml = model.mode_means(base, T)[:, 0]
        q, dt = float(model.kernel.q.detach()), model.dt
        t = torch.arange(To + T, dtype=torch.float64) * dt
        levels = [float(r) for r in model.level_r]
        z = o - o[:, :1]  # the model's levels (intensity, noise), re-derived
        iwp = [
            (iwp_kernel(t, float(qj), model.pos_var, model.vel_var), float(rj)) for qj, rj in zip(model.level_q.detach(), model.level_noise)
        ]
        mine, _ = evidence_average(iwp, z, To)
        if not torch.allclose(mine + o[:, :1], base.mean, rtol=0.0, atol=1e-6):  # the same conditioning as the model's
            raise RuntimeError(f"{scene}: the IWP re-derivation disagrees with the model's base GP")
        row = [ade(cv), ade(base.mean), ade(ml)]
        scaled = []
        for s in args.q_scales:
            m_q, _ = evidence_average([(iwp_kernel(t, s * q, model.pos_var, model.vel_var), r) for r in levels], z, To)
            scaled.append(ade(m_q + o[:, :1]))
        grid = [(iwp_kernel(t, s * q, model.pos_var, model.vel_var), r) for s in args.q_levels for r in levels]
        m_l, _ = evidence_average(grid, z, To)
        by_levels = ade(m_l + o[:, :1])
        jump_cells = []
        for s in args.jump_scales:
            jump = [(jump_kernel(To + T, dt, s * q, model.pos_var, model.vel_var), r) for r in levels]
            mj, _ = evidence_average(jump, z, To)
            mb, w = evidence_average(iwp + jump, z, To)
            share = float(w[:, len(levels) :].sum(1).mean())
            jump_cells.append(f"{ade(mj + o[:, :1]):.4f} / {ade(mb + o[:, :1]):.4f} ({100 * share:.0f}%)")
        cells = (
            "".join(f"{x:>10.4f}" for x in row)
            + "".join(f"{x:>11.4f}" for x in scaled)
            + f"{by_levels:>10.4f}"
            + "".join(f"{c:>26}" for c in jump_cells)
        )
        print(f"  {scene:<7}{len(o):>8}" + cells)
    print("IWP q xS: the model's base GP with its intensity scaled (the noise levels re-weighted by their evidence)")
    print(f"q levels: the base GP over the intensities q x {args.q_levels} and the noise levels, averaged by evidence")
    print("jump xS / both (J%): the velocity-jump GP alone / both families by evidence (J: its mean posterior share)")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; wall {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
