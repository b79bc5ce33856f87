"""What the human model's family can reach at best: oracle bounds fitted on the held-out windows themselves.

Issue 9 asks for best of K <= 5 ADE / FDE <= 0.25 / 0.50 m on the leave-one-scene-out average and
for the mixture's 39 % / 86 % regions within +-5 points of nominal on every scene. This script asks
whether *any* setting of the model's free parts could get there, by fitting those parts on the
held-out scene itself (an oracle no deployable model has) and scoring on the same windows. For each
held-out ETH/UCY scene (eth = ``eth/obsmat.txt``) with its shipped checkpoint
``checkpoints/human_loo_<scene>.pt``:

* **Best of 5.** The model's five intention modes are the base GP's mean plus ``s R(theta) c_k``
  (``s``, ``theta``: the base speed and heading; ``c_k`` fixed offsets in the heading frame, per unit
  speed). Rows: the checkpoint's offsets (the five modes, none pruned, no standing component); the
  seeded k-means initialisation from the training windows (before the NLL fit); k-means fitted on
  the *held-out* windows (the best offsets in squared metres this family has for the scene); and
  the same oracle with separate offsets per bin of the prefix's along- / cross-track acceleration
  (quantile bins of the held-out windows, ``--bins``: a prefix-conditioned mode family, the signal
  a learned mode head would have).
* **Calibration** (``--scales``). Every component of the shipped mixture becomes a scale mixture
  ``sum_s pi_s N(mu, c_s Sigma)`` whose scales and weights are fitted on the *held-out* windows by
  the exact joint NLL of their futures (what the model is trained by), scored on all of them: the
  best any recalibration of the components' spread and tail by likelihood can do for the regions.
  The fit leaves out the windows whose future is exactly linear (keyframe interpolation, every
  second difference below 1 mm): on those a scale shrinking to zero makes the likelihood unbounded.

Usage::

    GSC_DATA_ROOT=/path/to/data python benchmarks/intent_bounds.py
    python benchmarks/intent_bounds.py --scenes hotel --bins 1 16 --scales 1
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import torch
from _diagnosis import prepare, scene_parser
from calibration_diagnosis import NOMINAL, exactly_linear, fit_scales, score

TARGET_MIN = (0.25, 0.50)


def best_of_k(offsets: torch.Tensor, heading_resid: torch.Tensor, speed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(N,)`` best-of-K ADE and FDE of the modes ``base + s R c_k`` given the heading-frame
    residuals ``heading_resid (N x T x 2)`` of the futures from the base mean (a rotation keeps
    distances, so the errors are computed in the heading frame); ``offsets (K x T x 2)`` or one
    set per window ``(N x K x T x 2)``."""
    off = offsets if offsets.dim() == 4 else offsets[None]
    err = (heading_resid[:, None] - speed[:, None, None, None] * off).norm(dim=-1)  # N K T
    return err.mean(-1).min(-1).values, err[..., -1].min(-1).values


def fitted_offsets(heading_resid: torch.Tensor, speed: torch.Tensor, K: int, min_speed: float) -> torch.Tensor:
    """``(K x T x 2)`` the offsets :func:`gsc_torch.models.human.fitting.init_modes` would place on these
    windows (:func:`~gsc_torch.models.human.fitting.kmeans_offsets`, seed 0)."""
    from gsc_torch.models.human.fitting import kmeans_offsets

    N, T, _ = heading_resid.shape
    if int((speed > min_speed).sum()) < 2 * K:  # too few walkers in the bin to place K modes: the base mean alone
        return torch.zeros(K, T, 2, dtype=heading_resid.dtype)
    return kmeans_offsets(heading_resid, speed, K, min_speed).centres.reshape(K, T, 2)


def binned_offsets(stats, K: int, min_speed: float, bins: int) -> torch.Tensor:
    """``(N x K x T x 2)`` oracle offsets fitted per cell of a ``bins x bins`` grid of quantile bins of
    the prefix's along- and cross-track acceleration (the model's head features 2 and 3)."""
    f, hr, s = stats.features, stats.heading_resid, stats.speed
    q = torch.linspace(0, 1, bins + 1, dtype=f.dtype)[1:-1]

    def cell(x: torch.Tensor) -> torch.Tensor:
        return torch.bucketize(x.contiguous(), torch.quantile(x, q).contiguous()) if bins > 1 else torch.zeros_like(x, dtype=torch.int64)

    b = cell(f[:, 3]) * bins + cell(f[:, 2])
    out = torch.zeros(hr.shape[0], K, *hr.shape[1:], dtype=hr.dtype)
    for k in b.unique():
        i = (b == k).nonzero().squeeze(1)
        out[i] = fitted_offsets(hr[i], s[i], K, min_speed)
    return out


def main(argv: list[str] | None = None) -> int:
    p = scene_parser(__doc__)
    p.add_argument("--bins", type=int, nargs="*", default=[2, 4], help="acceleration bins per axis of the conditioned oracle")
    p.add_argument("--scales", type=int, nargs="*", default=[1, 2], help="scale-mixture sizes of the calibration oracle (none: skip)")
    p.add_argument("--chunk", type=int, default=1024)
    args = p.parse_args(argv)
    root = prepare(args)
    if root is None:
        return 2
    from gsc_torch.models import HumanIntentModel
    from gsc_torch.models.human.fitting import init_modes, precompute
    from gsc_torch.training import TrajectoryDataModule

    t_start = time.perf_counter()
    mins: dict[str, dict[str, tuple[float, float]]] = {}
    cal: dict[str, dict[str, str]] = {}
    for scene in args.scenes:
        dm = TrajectoryDataModule(test_scene=scene, data_root=str(root))
        dm.setup("fit")
        model = HumanIntentModel.from_checkpoint(Path(args.checkpoint.format(scene=scene)))
        K, T = model.num_modes, dm.horizon
        te = precompute(model, dm.test.obs, dm.test.fut)
        init = HumanIntentModel.from_checkpoint(Path(args.checkpoint.format(scene=scene)))
        init_modes(init, precompute(init, dm.train.obs, dm.train.fut))
        rows = {
            "checkpoint offsets": model.mode_offsets(T).detach(),
            "k-means of the training windows": init.mode_offsets(T).detach(),
            "oracle: k-means of the held-out windows": fitted_offsets(te.heading_resid, te.speed, K, model.min_speed),
        }
        for nb in args.bins:
            rows[f"oracle, {nb}x{nb} acceleration bins"] = binned_offsets(te, K, model.min_speed, nb)
        mins[scene] = {}
        for name, off in rows.items():
            a, f = best_of_k(off, te.heading_resid, te.speed)
            mins[scene][name] = (float(a.mean()), float(f.mean()))
        if args.scales:
            cal[scene] = {}
            s = score(model, dm.test.obs, dm.test.fut, args.chunk)
            # exactly linear futures (keyframe interpolation) would pull a scale to 0: an unbounded
            # likelihood, no belief; the oracle is fitted on the other held-out windows, scored on all
            _, linear = exactly_linear(dm.test.obs, dm.test.fut, 1e-3)
            cal[scene]["shipped mixture"] = _cells(s)
            for S in args.scales:
                theta, _, _ = fit_scales(model, dm.test.obs[~linear], dm.test.fut[~linear], S)
                s = score(model, dm.test.obs, dm.test.fut, max(args.chunk // S, 64), theta)
                c = "/".join(f"{float(x):.3g}" for x in theta[:S].exp())
                cal[scene][f"oracle {S}-scale (c = {c})"] = _cells(s)
        print(f"... {scene}: {len(dm.test)} held-out windows", file=sys.stderr, flush=True)

    print("Best of the K = 5 intention modes (no standing component, none pruned), ADE / FDE in m; oracles fitted on the held-out windows")
    names = list(next(iter(mins.values())))
    print(f"{'offsets':<44}" + "".join(f"{s:>14}" for s in mins) + f"{'avg':>14}")
    for name in names:
        vals = [mins[s][name] for s in mins]
        avg = tuple(sum(v[i] for v in vals) / len(vals) for i in (0, 1))
        print(f"{name:<44}" + "".join(f"{a:>7.3f}/{f:<6.3f}" for a, f in vals + [avg]))
    print(f"target (issue 9): best of 5 <= {TARGET_MIN[0]} / {TARGET_MIN[1]} on the average")
    if cal:
        print(
            f"\nMixture HDR coverage (% of true positions per step, nominal {100 * NOMINAL[0]:.1f} / {100 * NOMINAL[1]:.1f}) and NLL/step"
        )
        print("oracle: each component a scale mixture fitted on the held-out windows (without the exactly linear futures) by the joint NLL")
        for scene, rows_ in cal.items():
            for name, cells in rows_.items():
                print(f"  {scene:<7}{name:<44}{cells}")
    print(f"\ntorch {torch.__version__}, {torch.get_num_threads()} threads; wall {time.perf_counter() - t_start:.0f} s")
    return 0


def _cells(s: dict[str, torch.Tensor]) -> str:
    cov = [100 * float((s["mix_level"] <= p).double().mean()) for p in NOMINAL]
    return f"mix39 {cov[0]:5.1f}  mix86 {cov[1]:5.1f}  NLL/step {float(s['nll'].mean()):7.3f}"


if __name__ == "__main__":
    sys.exit(main())
