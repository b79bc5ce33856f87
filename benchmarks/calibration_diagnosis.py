"""Why the human belief's regions are too wide: a diagnosis on the shipped leave-one-scene-out checkpoints.

For each held-out ETH/UCY scene (eth = ``eth/obsmat.txt``) this loads ``checkpoints/human_loo_<scene>.pt``
(no training), fits the Kalman filter's two noise parameters on the training scenes, and prints

* how much of the scene's annotation is *piecewise linear*: the share of steps whose second
  difference is below ``--tol`` (1 mm: exactly constant velocity, as keyframe interpolation gives),
  and the share of windows whose future (from the last two observed points on) is one straight
  line at constant speed;
* the per-step calibration of the most likely component (squared Mahalanobis distance of each true
  position under its 2-D marginal: a calibrated Gaussian gives mean 2 and median 2 ln 2 = 1.39, and
  39.3 % / 86.5 % of the points inside the 1- / 2-sigma ellipses) and the mixture's highest-density
  region coverage, for all windows and split into windows with an exactly linear future and the rest,
  beside the Kalman filter's;
* with ``--scales S`` (S >= 1): the same model with every component replaced by a *scale mixture*
  ``sum_s pi_s N(mu, c_s Sigma)`` whose ``S`` scales and weights are fitted on the training windows by
  the exact joint NLL of the futures (the modes fixed), scored on the held-out windows: does a
  heavier-tailed shape fix the coverage, and at what cost in components?

Usage::

    GSC_DATA_ROOT=/path/to/data python benchmarks/calibration_diagnosis.py
    python benchmarks/calibration_diagnosis.py --scenes zara1 eth --scales 2
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import torch
from _diagnosis import prepare, scene_parser

NOMINAL = (1.0 - math.exp(-0.5), 1.0 - math.exp(-2.0))


def exactly_linear(obs: torch.Tensor, fut: torch.Tensor, tol: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``(N x (T_obs + T - 2))`` steps with a second difference below ``tol`` and ``(N,)`` windows
    whose future continues the last observed step in a straight line at constant speed."""
    x = torch.cat([obs, fut], 1)
    acc = (x[:, 2:] - 2 * x[:, 1:-1] + x[:, :-2]).norm(dim=-1)
    flat = acc < tol  # NaN (missing rows) compares False
    return flat, flat[:, obs.shape[1] - 2 :].all(-1)


def component_terms(mixture, fut: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(B x K)`` squared Mahalanobis distance of the whole future under each component and the
    log determinant of its covariance (the mixture's own block factors)."""
    from gsc_torch.linalg import block_half_log_det, block_mahalanobis

    tril = mixture.block_scale_tril.to(torch.float64)  # B K 2 T T
    diff = fut.to(torch.float64).transpose(-1, -2)[:, None] - mixture.loc_blocks.to(torch.float64)  # B K 2 T
    return block_mahalanobis(diff, tril), 2.0 * block_half_log_det(tril)


def scale_mixture_nll(theta: torch.Tensor, logw: torch.Tensor, maha: torch.Tensor, logdet: torch.Tensor, dim: int) -> torch.Tensor:
    """``(B,)`` NLL of the futures when each component ``k`` becomes ``sum_s pi_s N(mu_k, c_s Sigma_k)``;
    ``theta = (log c_1..S, logits pi_1..S)``."""
    S = theta.shape[0] // 2
    log_c, log_pi = theta[:S], torch.log_softmax(theta[S:], -1)
    lc = logw[..., None] + log_pi - 0.5 * (maha[..., None] / log_c.exp() + logdet[..., None] + dim * log_c + dim * math.log(2 * math.pi))
    lc = lc.masked_fill(~torch.isfinite(logw)[..., None], -math.inf)
    return -torch.logsumexp(lc.flatten(-2), -1)


def scaled_mixture(mixture, theta: torch.Tensor):
    from gsc_torch import GaussianMixture

    S = theta.shape[0] // 2
    c, log_pi = theta[:S].exp(), torch.log_softmax(theta[S:], -1)
    B, K = mixture.batch_shape[0], mixture.num_components
    dt = mixture.loc.dtype
    logits = (mixture.log_weights.to(torch.float64)[..., None] + log_pi).reshape(B, K * S)
    loc = mixture.loc[:, :, None].expand(B, K, S, -1).reshape(B, K * S, -1)
    # the factor of c Sigma is sqrt(c) L, exactly (refactorising c Sigma fails for a tiny fitted c)
    tril = (mixture.block_scale_tril[:, :, None].to(torch.float64) * c.sqrt()[:, None, None, None]).reshape(
        B, K * S, *mixture.block_scale_tril.shape[-3:]
    )
    return GaussianMixture(logits.to(dt), loc, block_scale_tril=tril.to(dt), validate_args=False)


def predict_chunks(model, obs: torch.Tensor, horizon: int, chunk: int):
    for i in range(0, obs.shape[0], chunk):
        with torch.no_grad():
            yield i, model.predict(obs[i : i + chunk], horizon)


def fit_scales(model, obs: torch.Tensor, fut: torch.Tensor, S: int, chunk: int = 4096) -> tuple[torch.Tensor, float, float]:
    """Fit ``S`` scales and weights on training windows; returns ``theta`` and the NLL per step before / after."""
    lw, mh, ld = [], [], []
    for i, mix in predict_chunks(model, obs, fut.shape[1], chunk):
        m2, l2 = component_terms(mix, fut[i : i + chunk])
        lw.append(mix.log_weights.to(torch.float64))
        mh.append(m2)
        ld.append(l2)
    logw, maha, logdet = torch.cat(lw), torch.cat(mh), torch.cat(ld)
    dim, T = 2 * fut.shape[1], fut.shape[1]
    theta = torch.zeros(2 * S, dtype=torch.float64)
    theta[:S] = torch.linspace(-1.0, 1.0, S) if S > 1 else 0.0
    before = float(scale_mixture_nll(torch.zeros(2, dtype=torch.float64), logw, maha, logdet, dim).mean()) / T
    theta.requires_grad_(True)
    opt = torch.optim.LBFGS([theta], max_iter=200, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        loss = scale_mixture_nll(theta, logw, maha, logdet, dim).mean() / T
        loss.backward()
        return loss

    opt.step(closure)
    after = float(scale_mixture_nll(theta.detach(), logw, maha, logdet, dim).mean()) / T
    return theta.detach(), before, after


def score(belief, obs: torch.Tensor, fut: torch.Tensor, chunk: int, theta: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    from gsc_torch.evaluation.calibration import step_marginals, trajectory_scores

    g = torch.Generator().manual_seed(0)
    acc: dict[str, list[torch.Tensor]] = {}
    for i, mix in predict_chunks(belief, obs, fut.shape[1], chunk):
        f = fut[i : i + chunk]
        if theta is not None:
            mix = scaled_mixture(mix, theta)
        s = trajectory_scores(mix, f, generator=g)
        lw, mean, var = step_marginals(mix, f.shape[1])
        top = lw.argmax(-1)
        bi = torch.arange(f.shape[0])
        s["ml_z2"] = ((f.to(mean.dtype) - mean[bi, top]).pow(2) / var[bi, top]).sum(-1).to(torch.float64)  # B T
        for k, v in s.items():
            acc.setdefault(k, []).append(v)
    return {k: torch.cat(v) for k, v in acc.items()}


def row(label: str, s: dict[str, torch.Tensor], sel: torch.Tensor) -> str:
    if not bool(sel.any()):
        return f"  {label:<38}{'(none)':>8}"
    z2 = s["ml_z2"][sel]
    cells = [f"{int(sel.sum()):>7}", f"{float(z2.mean()):>7.2f}", f"{float(z2.median()):>7.2f}"]
    for key in ("ml_level", "mix_level"):
        for p in NOMINAL:
            cells.append(f"{100 * float((s[key][sel] <= p).double().mean()):>7.1f}")
    cells.append(f"{float(s['nll'][sel].mean()):>8.2f}")
    return f"  {label:<38}" + "".join(cells)


def main(argv: list[str] | None = None) -> int:
    p = scene_parser(__doc__)
    p.add_argument("--tol", type=float, default=1e-3, help="second difference (m) below which a step is exactly linear")
    p.add_argument("--scales", type=int, default=0, help="also fit and score an S-scale mixture per component (0 = no)")
    p.add_argument(
        "--fit-windows",
        choices=["all", "nonlinear"],
        default="all",
        help="training windows the scale mixture is fitted on (nonlinear: without the exactly linear futures)",
    )
    p.add_argument("--chunk", type=int, default=1024)
    args = p.parse_args(argv)
    root = prepare(args)
    if root is None:
        return 2
    from gsc_torch.models import HumanIntentModel, KalmanFilterCV
    from gsc_torch.training import TrajectoryDataModule

    t_start = time.perf_counter()
    print("Calibration diagnosis, ETH/UCY leave-one-scene-out, shipped checkpoints (eth = eth/obsmat.txt), obs 8 -> 12")
    print(f"'linear' = the future is one straight line at constant speed (every second difference below {1e3 * args.tol:g} mm)")
    print(
        "z2: squared Mahalanobis distance of each true position under the ML component's 2-D marginal (calibrated: mean 2.00, median 1.39)"
    )
    head = f"  {'belief / windows':<38}{'n':>7}{'z2 mean':>8}{'median':>7}{'ML39':>7}{'ML86':>7}{'mix39':>7}{'mix86':>7}{'NLL/st':>8}"
    for scene in args.scenes:
        dm = TrajectoryDataModule(test_scene=scene, data_root=str(root))
        dm.setup("fit")
        model = HumanIntentModel.from_checkpoint(Path(args.checkpoint.format(scene=scene)))
        kf = KalmanFilterCV(dt=dm.dt)
        kf.fit(dm.train.obs, dm.train.fut)
        te, tr = dm.test, dm.train
        flat_te, lin_te = exactly_linear(te.obs, te.fut, args.tol)
        flat_tr, lin_tr = exactly_linear(tr.obs, tr.fut, args.tol)
        print(
            f"\n{scene}: held out {len(te)} windows, {100 * float(flat_te.double().mean()):.1f} % of steps exactly linear, "
            f"{100 * float(lin_te.double().mean()):.1f} % of futures; training scenes {100 * float(flat_tr.double().mean()):.1f} % / "
            f"{100 * float(lin_tr.double().mean()):.1f} %"
        )
        print(head)
        beliefs = {"model": score(model, te.obs, te.fut, args.chunk), "Kalman filter": score(kf, te.obs, te.fut, args.chunk)}
        if args.scales:
            keep = ~lin_tr if args.fit_windows == "nonlinear" else torch.ones_like(lin_tr)
            theta, before, after = fit_scales(model, tr.obs[keep], tr.fut[keep], args.scales)
            S = args.scales
            beliefs[f"model, {S}-scale mixture"] = score(model, te.obs, te.fut, max(args.chunk // S, 64), theta)
            c = ", ".join(f"{float(x):.3g}" for x in theta[:S].exp())
            w = ", ".join(f"{float(x):.2f}" for x in torch.softmax(theta[S:], -1))
        for name, s in beliefs.items():
            for label, sel in (("all", torch.ones_like(lin_te)), ("linear future", lin_te), ("other", ~lin_te)):
                print(row(f"{name}, {label}" if label != "all" else name, s, sel))
        if args.scales:
            print(
                f"  {S}-scale mixture fitted on the training windows: scales {c}, weights {w}; training NLL/step {before:.3f} -> {after:.3f}"
            )
    print(f"\ntorch {torch.__version__}, {torch.get_num_threads()} threads; wall {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
