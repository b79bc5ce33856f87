r"""Calibration of trajectory beliefs: HDR coverage, NLL, ADE / FDE, reliability diagrams.

Every score is computed per step on the 2-D marginal of each future position (x and y of one
step), the region a planner uses when it asks "where will this person be at ``t``?".

* **HDR level** of a true point ``x`` under a density ``p``: ``u(x) = P_{X~p}(p(X) > p(x))``, the
  mass of the highest-density region whose boundary passes through ``x``. For a calibrated belief
  ``u`` is uniform on ``[0, 1]``, so the *coverage* of the ``alpha`` region,
  ``mean(u <= alpha)``, equals ``alpha``. For a 2-D Gaussian ``u = 1 - exp(-m²/2)`` with ``m²``
  the squared Mahalanobis distance (exact); for a mixture it is estimated by Monte Carlo from
  samples of the same 2-D marginal mixture (:func:`mixture_hdr_level`).
* **Nominal levels** :data:`NOMINAL`: 39.3 % and 86.5 %, the masses of the 1-sigma and 2-sigma
  ellipses of a 2-D Gaussian (``1 - exp(-1/2)``, ``1 - exp(-2)``).
* **ML component**: the component of largest weight; **mixture**: the whole belief.

Shapes: mixtures over ``T`` future positions with ``C = 2`` independent channels (block
covariance), batch ``(B,)``; futures ``(B x T x 2)``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Sequence

import torch

from .. import GaussianMixture
from ..linalg import LOG_2PI

__all__ = [
    "NOMINAL",
    "gaussian_hdr_level",
    "step_marginals",
    "mixture_hdr_level",
    "coverage",
    "binomial_tolerance",
    "reliability_curve",
    "trajectory_scores",
    "summarise_scores",
    "plot_reliability",
]

#: The 1-sigma and 2-sigma masses of a 2-D Gaussian: ``1 - exp(-1/2)``, ``1 - exp(-2)``.
NOMINAL: tuple[float, float] = (1.0 - math.exp(-0.5), 1.0 - math.exp(-2.0))


def gaussian_hdr_level(maha2: torch.Tensor, dim: int = 2) -> torch.Tensor:
    """HDR level of points at squared Mahalanobis distance ``maha2`` of a ``dim``-D Gaussian (chi² CDF)."""
    if dim == 2:
        return -torch.expm1(-0.5 * maha2)
    return torch.special.gammainc(torch.full_like(maha2, dim / 2.0), 0.5 * maha2)


def step_marginals(mixture: GaussianMixture, horizon: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-step 2-D marginals: log weights ``(B x K)``, means ``(B x K x T x 2)``, variances ``(B x K x T x 2)``.

    Needs independent channels (block covariance with ``C = 2`` blocks of size ``T``), so each
    step's 2-D marginal has a diagonal covariance.
    """
    B, K, T = mixture.batch_shape[0], mixture.num_components, int(horizon)
    if mixture.event_size != 2 * T or mixture.num_blocks != 2:
        raise ValueError(f"expected a trajectory mixture with 2 channels of {T} steps, got D={mixture.event_size}, C={mixture.num_blocks}")
    mean = mixture.loc.reshape(B, K, 2, T).transpose(-1, -2)
    var = mixture.block_covariance.diagonal(dim1=-2, dim2=-1).transpose(-1, -2)  # B K T 2
    return mixture.log_weights, mean, var


def _log_density(lw: torch.Tensor, mean: torch.Tensor, var: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``lw (B x K)``, ``mean/var (B x K x T x 2)``, ``x (B x S x T x 2)`` -> ``(B x S x T)`` 2-D mixture log density."""
    d = x[:, :, None] - mean[:, None]  # B S K T 2
    lc = -0.5 * (d.pow(2) / var[:, None]).sum(-1) - 0.5 * var[:, None].log().sum(-1) - LOG_2PI  # 2-D: (D / 2) log 2 pi
    return torch.logsumexp(lc + lw[:, None, :, None], dim=2)


def mixture_hdr_level(
    mixture: GaussianMixture,
    fut: torch.Tensor,
    num_samples: int = 256,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """``(B x T)`` Monte Carlo HDR level of each true future point under the per-step 2-D marginal mixture.

    ``u = mean_s [p(X_s) > p(x)]`` over ``num_samples`` draws ``X_s`` of the same marginal
    (ties count one half); the standard error of each ``u`` is at most ``0.5 / sqrt(num_samples)``,
    and it averages out in a coverage over many points.
    """
    g = generator if generator is not None else torch.Generator(device=fut.device).manual_seed(0)
    B, T = fut.shape[0], fut.shape[1]
    lw, mean, var = (t.to(torch.float64) for t in step_marginals(mixture, T))
    S = int(num_samples)
    comp = torch.multinomial(lw.exp(), S * T, replacement=True, generator=g).reshape(B, S, T)
    idx = comp[..., None].expand(B, S, T, 2)  # component of each sample
    tsel = torch.arange(T, device=fut.device)[None, None, :, None].expand(B, S, T, 2)
    cs = torch.arange(2, device=fut.device)[None, None, None, :].expand(B, S, T, 2)
    bsel = torch.arange(B, device=fut.device)[:, None, None, None].expand(B, S, T, 2)
    mu_s, var_s = mean[bsel, idx, tsel, cs], var[bsel, idx, tsel, cs]
    z = torch.randn(B, S, T, 2, generator=g, dtype=torch.float64, device=fut.device)
    xs = mu_s + var_s.sqrt() * z
    ls = _log_density(lw, mean, var, xs)  # B S T
    lx = _log_density(lw, mean, var, fut.to(torch.float64)[:, None])[:, 0]  # B T
    return (ls > lx[:, None]).to(torch.float64).mean(1) + 0.5 * (ls == lx[:, None]).to(torch.float64).mean(1)


def coverage(levels: torch.Tensor, nominal: float) -> float:
    """Share of points whose HDR level is at most ``nominal`` (the coverage of that region)."""
    return float((levels <= nominal).to(torch.float64).mean())


def binomial_tolerance(p: float, n: int, z: float = 4.0) -> float:
    """``z`` binomial standard errors of a coverage ``p`` measured on ``n`` independent points."""
    return z * math.sqrt(p * (1.0 - p) / max(int(n), 1))


def reliability_curve(levels: torch.Tensor, grid: Sequence[float] | torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``(grid, coverage at each grid level)``; default grid 0.05 .. 0.95 in steps of 0.05."""
    gr = torch.arange(1, 20, dtype=torch.float64) / 20 if grid is None else torch.as_tensor(grid, dtype=torch.float64)
    lv = levels.reshape(-1).to(torch.float64)
    return gr, (lv[None, :] <= gr[:, None]).to(torch.float64).mean(-1)


def trajectory_scores(
    mixture: GaussianMixture,
    fut: torch.Tensor,
    num_samples: int = 256,
    generator: torch.Generator | None = None,
    mixture_levels: bool = True,
) -> dict[str, torch.Tensor]:
    """Per-window scores of a trajectory belief against the true futures ``fut (B x T x 2)``.

    Returns ``(B,)`` tensors ``ade``, ``fde`` (most likely component), ``min_ade``, ``min_fde``
    (best of the active components), ``nll`` (``-log p(future) / T``, the joint density of the
    whole future), ``num_modes``, and ``(B x T)`` HDR levels ``ml_level`` (ML component, exact)
    and ``mix_level`` (mixture, Monte Carlo; omitted with ``mixture_levels=False`` and for
    one-component beliefs, where it equals ``ml_level``).
    """
    B, T, _ = fut.shape
    lw, mean, var = step_marginals(mixture, T)
    f = fut.to(mean.dtype)
    err = (mean - f[:, None]).norm(dim=-1)  # B K T
    active = torch.isfinite(mixture.logits)
    ade_k = err.mean(-1).masked_fill(~active, math.inf)
    fde_k = err[..., -1].masked_fill(~active, math.inf)
    top = mixture.logits.argmax(-1)
    bi = torch.arange(B, device=fut.device)
    flat = torch.cat([f[..., 0], f[..., 1]], -1)
    m2 = ((f - mean[bi, top]).pow(2) / var[bi, top]).sum(-1)  # B T
    out = {
        "ade": ade_k[bi, top],
        "fde": fde_k[bi, top],
        "min_ade": ade_k.min(-1).values,
        "min_fde": fde_k.min(-1).values,
        "nll": -mixture.log_prob(flat) / T,
        "num_modes": active.sum(-1).to(mean.dtype),
        "ml_level": gaussian_hdr_level(m2.to(torch.float64)),
    }
    if mixture.num_components == 1:
        out["mix_level"] = out["ml_level"]
    elif mixture_levels:
        out["mix_level"] = mixture_hdr_level(mixture, fut, num_samples, generator)
    return out


def summarise_scores(scores: Mapping[str, torch.Tensor], nominal: Sequence[float] = NOMINAL) -> dict[str, float]:
    """Averages of :func:`trajectory_scores` and the coverages ``ml_cov39``, ``ml_cov86``, ``mix_cov39``, ``mix_cov86``."""
    out: dict[str, float] = {}
    for k in ("ade", "fde", "min_ade", "min_fde", "nll", "num_modes"):
        if k in scores:
            out[k] = float(scores[k].to(torch.float64).mean())
    for src, name in (("ml_level", "ml"), ("mix_level", "mix")):
        if src in scores:
            for p in nominal:
                out[f"{name}_cov{round(100 * p)}"] = coverage(scores[src], p)
    return out


def plot_reliability(
    curves: Mapping[str, tuple[torch.Tensor, torch.Tensor]], path: str | Path, title: str = "Reliability (per-step HDR coverage)"
) -> Path:
    """Reliability diagram: observed coverage against the nominal level, one line per belief; writes a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 4.5), dpi=120)
    ax.plot([0, 1], [0, 1], color="0.6", lw=1, ls="--", label="calibrated")
    for name, (grid, cov) in curves.items():
        ax.plot(grid.tolist(), cov.tolist(), marker="o", ms=3, lw=1.5, label=name)
    for level in NOMINAL:
        ax.axvline(level, color="0.85", lw=0.8)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("nominal HDR mass")
    ax.set_ylabel("observed coverage")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p)
    plt.close(fig)
    return p
