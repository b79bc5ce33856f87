"""Fitting :class:`~gsc_torch.models.human.HumanIntentModel` by the likelihood of the futures given the prefixes.

Everything the base GP computes (level posteriors, moment-matched means and covariances, heading
frames, head features) has no fitted parameter, so it is computed once per training set
(:func:`precompute`) together with the Cholesky factor of each window's base covariance. The
learned parameters enter each mode's covariance as a scale and a rank-one term,
``g C + beta tau tau^T``, so the exact mixture NLL per iteration needs only triangular products
(Sherman-Morrison and the matrix determinant lemma), not a factorisation per window and mode.

* :func:`fit_base_noise`: the base GP's intensity ``q`` by maximum likelihood of the futures given
  the prefixes under the exact noise-level mixture (one parameter, L-BFGS).
* :func:`init_modes`: offsets by k-means (k-means++, seeded; the first centre fixed at the median)
  over the heading-frame residuals of the training futures per unit speed, each window weighted by
  its squared speed (the error in metres of the offsets the modes predict), weights by their
  frequencies.
* :func:`mixture_nll`: ``-sum_windows log sum_k w_k N(future | mu_k, Sigma_k)``, exact.
* :func:`fit_standing_regime`: with ``stationary=True``, the standing regime's 3 scalars by the NLL
  of the whole mixture, the modes fixed.
* :func:`fit_human_model`: both, then full-batch L-BFGS (:func:`gsc_torch.models.fitting.minimize`) on the mean NLL per window and step, then the standing regime.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from ...linalg import LOG_2PI
from ..fitting import minimize
from ..human_kmeans import KMeansResult, kmeans
from .model import HumanIntentModel

__all__ = [
    "TrainingStatistics",
    "base_nll",
    "fit_base_noise",
    "precompute",
    "init_modes",
    "kmeans_offsets",
    "KMEANS_WEIGHTINGS",
    "mixture_nll",
    "fit_standing_regime",
    "fit_human_model",
]


class TrainingStatistics(NamedTuple):
    """Per-window constants of the NLL (float64).

    Attributes:
        whiten: ``(N x 2 x T x T)`` inverse Cholesky factor ``L^-1`` of the base covariance per channel.
        resid: ``(N x 2 x T)`` whitened base residual ``L^-1 (future - base mean)``.
        tau_w: ``(N x 2 x T)`` whitened ``L^-1 tau``.
        half_logdet: ``(N x 2)`` ``log det L`` per channel.
        rotation: ``(N x 2 x 2)``; speed: ``(N,)``; features: ``(N x F)``.
        heading_resid: ``(N x T x 2)`` heading-frame residual of the future (for the initialisation).
        obs, fut: ``(N x T_obs x 2)``, ``(N x T x 2)`` the windows (float64; the standing regime's
            GP depends on a fitted intensity, so it is conditioned again at every evaluation).
        moving_evidence: ``(N,)`` the base GP's log evidence of each prefix.
    """

    whiten: torch.Tensor
    resid: torch.Tensor
    tau_w: torch.Tensor
    half_logdet: torch.Tensor
    rotation: torch.Tensor
    speed: torch.Tensor
    features: torch.Tensor
    heading_resid: torch.Tensor
    obs: torch.Tensor | None = None
    fut: torch.Tensor | None = None
    moving_evidence: torch.Tensor | None = None


def base_nll(model: HumanIntentModel, obs: torch.Tensor, fut: torch.Tensor) -> torch.Tensor:
    """``(N,)`` exact ``-log sum_j p(j | prefix) N(future | mean_j, P_j)`` of the base GP's noise levels."""
    T = fut.shape[1]
    mean, cov, _, ll, valid = model.condition(obs, T)
    lp, _ = model.level_posterior(ll, model.level_log_prior("moving"))  # N J
    # a fully observed batch shares one covariance per level (expanded): factor it once
    r = fut.to(torch.float64)[:, None] - mean  # N J T 2
    if bool(valid.all()):
        L = torch.linalg.cholesky(cov[0])  # J T T
        Linv = torch.linalg.solve_triangular(L, torch.eye(T, dtype=L.dtype, device=L.device).expand_as(L), upper=False)
        e = torch.einsum("jst,njtc->njsc", Linv, r)
        half_logdet = L.diagonal(dim1=-2, dim2=-1).log().sum(-1)[None]
    else:
        L = torch.linalg.cholesky(cov)  # N J T T
        e = torch.linalg.solve_triangular(L, r, upper=False)
        half_logdet = L.diagonal(dim1=-2, dim2=-1).log().sum(-1)
    lc = -0.5 * e.pow(2).sum((-1, -2)) - 2.0 * half_logdet - T * LOG_2PI
    return -torch.logsumexp(lp + lc, -1)


def fit_base_noise(model: HumanIntentModel, obs: torch.Tensor, fut: torch.Tensor, max_iter: int = 20) -> list[float]:
    """Fit the base intensity ``q`` (``model.kernel.raw_q``) by :func:`base_nll` (full-batch L-BFGS).

    Returns the loss (NLL per window and step) at every evaluation.
    """
    raw = model.kernel.raw_q
    n = float(obs.shape[0] * fut.shape[1])
    losses = minimize(lambda: base_nll(model, obs, fut).sum() / n, [raw], max_iter=max_iter)
    raw.requires_grad_(False)  # fixed from here on (the mode stage does not use it; DDP must not wait for it)
    model._solve_cache = {}
    return losses


@torch.no_grad()
def precompute(model: HumanIntentModel, obs: torch.Tensor, fut: torch.Tensor, chunk: int = 8192) -> TrainingStatistics:
    """:class:`TrainingStatistics` of the windows ``obs (N x T_obs x 2)``, ``fut (N x T x 2)``."""
    if fut.dim() != 3 or fut.shape[0] != obs.shape[0] or fut.shape[-1] != 2:
        raise ValueError(f"fut must be (N x T x 2) with the N of obs, got {tuple(fut.shape)} for obs {tuple(obs.shape)}")
    if not bool(torch.isfinite(fut).all()):
        raise ValueError("training futures must be finite")
    T = fut.shape[1]
    tau = model.future_times(T)
    parts: list[tuple[torch.Tensor, ...]] = []
    eye = torch.eye(T, dtype=torch.float64, device=tau.device)
    for i in range(0, obs.shape[0], chunk):
        o, f = obs[i : i + chunk], fut[i : i + chunk].to(torch.float64)
        b = model.base(o, T)
        L = torch.linalg.cholesky(b.cov)  # n 2 T T
        M = torch.linalg.solve_triangular(L, eye.expand_as(L), upper=False)
        r = f - b.mean  # n T 2
        resid = torch.einsum("bcst,btc->bcs", M, r)
        tau_w = torch.einsum("bcst,t->bcs", M, tau)
        hl = L.diagonal(dim1=-2, dim2=-1).log().sum(-1)
        hr = torch.einsum("bji,btj->bti", b.frame.rotation, r)
        assert b.log_evidence is not None
        parts.append((M, resid, tau_w, hl, b.frame.rotation, b.frame.speed, b.features, hr, o.to(torch.float64), f, b.log_evidence))
    return TrainingStatistics(*(torch.cat([p[j] for p in parts]) for j in range(11)))


#: How :func:`init_modes` weighs the windows: ``"metres"`` (each by its squared speed: the k-means
#: objective is then the squared error in metres of the offsets ``s c_k`` the modes predict) or
#: ``"unit_speed"`` (all alike: the error per unit speed, which lets slow walkers' large per-unit-speed
#: residuals place centres; the shipped checkpoints' initialisation until the metres weighting).
KMEANS_WEIGHTINGS = ("metres", "unit_speed")


@torch.no_grad()
def kmeans_offsets(
    heading_resid: torch.Tensor,
    speed: torch.Tensor,
    num_modes: int,
    min_speed: float,
    base_mode: bool = False,
    generator: torch.Generator | None = None,
    restarts: int = 3,
    weighting: str = "metres",
) -> KMeansResult:
    """The k-means of :func:`init_modes` on windows given by their heading-frame residuals
    ``heading_resid (N x T x 2)`` and base speeds ``speed (N,)``: the walkers above ``min_speed``,
    per unit speed, flattened (centres ``(num_modes x 2T)``, time-major); the first centre fixed at
    their median (zero with ``base_mode``)."""
    if weighting not in KMEANS_WEIGHTINGS:
        raise ValueError(f"weighting must be one of {KMEANS_WEIGHTINGS}, got {weighting!r}")
    g = generator if generator is not None else torch.Generator().manual_seed(0)
    mv = speed > min_speed
    if int(mv.sum()) < num_modes:
        raise ValueError(f"need at least {num_modes} training windows faster than min_speed={min_speed}")
    x = (heading_resid[mv] / speed[mv, None, None]).reshape(int(mv.sum()), -1)
    w = speed[mv].pow(2) if weighting == "metres" else None
    first = torch.zeros_like(x[:1]) if base_mode else x.median(0).values[None]  # base_mode: the base GP's mean itself
    return kmeans(x, num_modes, fixed=first, generator=g, restarts=restarts, weights=w)


@torch.no_grad()
def init_modes(
    model: HumanIntentModel,
    stats: TrainingStatistics,
    generator: torch.Generator | None = None,
    restarts: int = 3,
    weighting: str = "metres",
) -> torch.Tensor:
    """Offsets by k-means of the heading-frame residuals per unit speed (walkers above ``min_speed``),
    the first centre fixed at their median; head bias = log frequencies, head weights zero. Returns
    the assignment of the moving windows.

    A centre ``c`` predicts the offset ``s c`` in metres for a walker of speed ``s``, whose residual
    per unit speed is ``x``: its squared error is ``s² |x - c|²``. With ``weighting="metres"`` (the
    default) each window weighs ``s²``, so the free centres minimise the squared error in metres,
    what best-of-K scores (the fixed first one stays the unweighted median); the assignment (nearest centre) is the same either way. ``"unit_speed"``
    weighs every window alike (see :data:`KMEANS_WEIGHTINGS`).
    """
    T = stats.heading_resid.shape[1]
    if T != model.horizon:
        raise ValueError(f"training futures have {T} steps, the model predicts horizon={model.horizon}")
    res = kmeans_offsets(
        stats.heading_resid, stats.speed, model.num_modes, model.min_speed, model.base_mode, generator, restarts, weighting
    )
    model.offsets.copy_(res.centres.reshape(model.num_modes, T, 2))
    model.head_bias.copy_((res.counts.to(torch.float64) + 1.0).log())
    model.head_weight.zero_()
    return res.assignment


def mixture_nll(model: HumanIntentModel, stats: TrainingStatistics, standing: bool | None = None) -> torch.Tensor:
    """``(N,)`` exact negative log density of each training future under the model's mixture.

    ``standing`` (default: ``model.stationary``) includes the standing regime; ``False`` scores the
    intention modes alone (their own fit, which the regime does not change).
    """
    lc = _mode_log_terms(model, stats)
    if model.stationary if standing is None else standing:
        return _with_standing(model, stats, lc)
    return -torch.logsumexp(lc, -1)


def _mode_log_terms(model: HumanIntentModel, stats: TrainingStatistics) -> torch.Tensor:
    """``(N x K)`` ``log w_k + log N(future | mode k)`` of the intention modes."""
    T = stats.resid.shape[-1]
    off = torch.einsum("bij,ktj->bkti", stats.rotation, model.mode_offsets(T)) * stats.speed[:, None, None, None]  # N K T 2
    e = stats.resid[:, None] - torch.einsum("bcst,bktc->bkcs", stats.whiten, off)  # N K 2 T
    # Sigma = g C + beta tau tau^T = g (C + (beta / g) tau tau^T): Sherman-Morrison in C's whitened frame
    g = model.covariance_scale()[None, :, None]  # 1 K 1
    beta = model.kick_variance(stats.speed)[..., None] / g  # N K 1
    ww = stats.tau_w.pow(2).sum(-1)[:, None]  # N 1 2
    dot = (stats.tau_w[:, None] * e).sum(-1)  # N K 2
    den = 1.0 + beta * ww
    maha = (e.pow(2).sum(-1) - beta * dot.pow(2) / den) / g
    logdet = 2.0 * stats.half_logdet[:, None] + den.log() + T * g.log()
    lc = -0.5 * (maha + logdet).sum(-1) - T * LOG_2PI  # N K (two channels)
    return model.mode_logits(stats.features) + lc


def _with_standing(model: HumanIntentModel, stats: TrainingStatistics, mode_terms: torch.Tensor) -> torch.Tensor:
    """``(N,)`` the NLL of the whole mixture given the modes' ``(N x K)`` log terms."""
    if stats.obs is None or stats.fut is None or stats.moving_evidence is None:
        raise ValueError("the standing regime needs TrainingStatistics from precompute (obs, fut, moving_evidence)")
    odds, lc_s = _stationary_log_density(model, stats.obs, stats.fut, stats.moving_evidence)
    return -torch.logsumexp(model.with_standing_weight(mode_terms, odds, lc_s), -1)


def fit_standing_regime(model: HumanIntentModel, stats: TrainingStatistics, max_iter: int = 100) -> list[float]:
    """Fit the standing regime's 3 scalars (:meth:`HumanIntentModel.standing_parameters`) by the NLL
    of the whole mixture, the intention modes fixed (their log terms are computed once).

    Returns the loss (NLL per window and step) at every evaluation; ``[]`` without the regime.
    """
    params = model.standing_parameters()
    if not params:
        return []
    with torch.no_grad():
        terms = _mode_log_terms(model, stats)
    n = float(terms.shape[0] * stats.resid.shape[-1])
    flags = [p.requires_grad for p in params]
    for p in params:
        p.requires_grad_(True)
    try:
        return minimize(lambda: _with_standing(model, stats, terms).sum() / n, params, max_iter=max_iter)
    finally:  # frozen again outside this fit (DDP must not wait for gradients the modes' loss never gives them)
        for p, f in zip(params, flags):
            p.requires_grad_(f)


def _stationary_log_density(
    model: HumanIntentModel, obs: torch.Tensor, fut: torch.Tensor, moving_evidence: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """``log odds (N,)`` and ``log N(future | standing regime) (N,)`` of each training window.

    For fully observed prefixes the standing regime's covariance has a closed structure: given the
    prefix, the future is the current position (posterior variance ``v_j`` at level ``j``) plus a
    Wiener process and the annotation noise, ``P_j = v_j 1 1^T + q_s M + r_j I`` with
    ``M = min(tau, tau')``, and its mean is constant in time. The level average is then
    ``(r̄ I + q_s M) + a_c 1 1^T`` per channel (``a_c`` = mean of ``v_j`` plus the spread of the
    level means), diagonal in the eigenbasis of ``M`` up to a rank-one term: the exact density costs
    ``O(T)`` per window (Sherman-Morrison, determinant lemma). Prefixes with missing rows take the
    general path (:meth:`HumanIntentModel.stationary_component` and a factorisation per window).
    """
    T = fut.shape[1]
    if bool(torch.isnan(obs).any()):
        odds, m_s, c_s = model.stationary_component(obs, moving_evidence, T)
        L = torch.linalg.cholesky(c_s)  # N 2 T T
        e_s = torch.linalg.solve_triangular(L, (fut - m_s).transpose(-1, -2)[..., None], upper=False)[..., 0]
        return odds, -0.5 * e_s.pow(2).sum((-1, -2)) - L.diagonal(dim1=-2, dim2=-1).log().sum((-1, -2)) - T * LOG_2PI
    mean_j, _, _, ll, _ = model.condition(obs, T, kind="stationary")
    prior = model.level_log_prior("stationary")
    w = torch.softmax(ll if prior is None else ll + prior, -1)  # N J: the level posterior
    odds = model.standing_log_odds(model.level_posterior(ll, prior)[1], moving_evidence)
    q = model.log_stationary_q.exp()
    tau = model.future_times(T)
    r = model.level_r
    P = model._solves(obs.shape[1], T, "stationary")["P"]  # J T T (differentiable in q_s)
    v = P[:, 0, 0] - q * tau[0] - r  # J: posterior variance of the current position
    mean = torch.einsum("nj,njtc->ntc", w, mean_j)
    spread = (w[..., None] * (mean_j[:, :, 0] - mean[:, None, 0]).pow(2)).sum(1)  # N 2 (level means are constant in time)
    a = (w * v).sum(-1)[:, None] + spread  # N 2
    lam, U = torch.linalg.eigh(torch.minimum(tau[:, None], tau[None, :]))
    d = (w * r).sum(-1)[:, None] + q * lam  # N T
    y = torch.einsum("tk,ntc->nck", U, fut - mean)  # N 2 T
    u = U.sum(0)  # U^T 1
    yd = y / d[:, None]
    den = 1.0 + a * (u.pow(2) / d).sum(-1)[:, None]  # N 2
    maha = (y * yd).sum(-1) - a * (yd * u).sum(-1).pow(2) / den
    logdet = d.log().sum(-1)[:, None] + den.log()
    return odds, -0.5 * (maha + logdet).sum(-1) - T * LOG_2PI


def fit_human_model(
    model: HumanIntentModel,
    obs: torch.Tensor,
    fut: torch.Tensor,
    max_iter: int = 30,
    steps: int = 1,
    generator: torch.Generator | None = None,
    weighting: str = "metres",
) -> list[float]:
    """Fit ``q`` (:func:`fit_base_noise`), initialise the modes (:func:`init_modes` with
    ``weighting``), then fit the mode parameters by full-batch L-BFGS on the mixture NLL.

    Returns the losses (NLL per window and step) of both stages, in order.
    """
    losses = fit_base_noise(model, obs, fut)
    stats = precompute(model, obs, fut)
    init_modes(model, stats, generator, weighting=weighting)
    n = float(obs.shape[0] * fut.shape[1])
    losses += minimize(lambda: mixture_nll(model, stats, standing=False).sum() / n, model.mode_parameters(), max_iter=max_iter, steps=steps)
    losses += fit_standing_regime(model, stats)
    model.fitted.fill_(True)
    return losses
