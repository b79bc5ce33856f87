"""Deterministic k-means in torch (k-means++ seeding, Lloyd iterations, optional fixed centres).

Used by :class:`~gsc_torch.models.human.HumanIntentModel` to learn egocentric intention modes
(cluster centres of future displacements) and per-scene goals (cluster centres of where the
tracks of a scene end). Everything is seeded by an explicit :class:`torch.Generator`, so the same
data give the same centres on every process of a distributed run.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

__all__ = ["kmeans", "KMeansResult"]


class KMeansResult(NamedTuple):
    """Result of :func:`kmeans`.

    Attributes:
        centres: ``(k x d)`` cluster centres.
        assignment: ``(N,)`` int64 index of the nearest centre of every point.
        counts: ``(k,)`` int64 points per centre.
        inertia: ``()`` sum of squared distances to the assigned centres.
    """

    centres: torch.Tensor
    assignment: torch.Tensor
    counts: torch.Tensor
    inertia: torch.Tensor


def _assign(x: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    # squared distances without cdist's sqrt (exact ties are broken towards the lower index)
    d2 = (x.pow(2).sum(-1, keepdim=True) - 2.0 * x @ c.T + c.pow(2).sum(-1)).clamp_min(0.0)
    val, idx = d2.min(-1)
    return idx, val


def kmeans(
    x: torch.Tensor,
    k: int,
    *,
    fixed: torch.Tensor | None = None,
    iters: int = 100,
    restarts: int = 3,
    generator: torch.Generator | None = None,
    weights: torch.Tensor | None = None,
) -> KMeansResult:
    """Cluster ``x (N x d)`` into ``k`` centres.

    Args:
        x: ``(N x d)`` points (finite).
        k: number of centres, ``1 <= k``; if ``N < k`` the missing centres repeat points.
        fixed: ``(f x d)`` centres that are kept fixed (they take part in the assignment but are
            never moved); they are the first ``f`` of the returned centres (``f <= k``).
        iters: maximum Lloyd iterations per restart.
        restarts: independent k-means++ seedings; the one with the lowest inertia is returned.
        generator: random generator for the seeding (default: a fresh one seeded with 0).
        weights: ``(N,)`` non-negative point weights (default all one).

    Returns:
        :class:`KMeansResult`.
    """
    if x.dim() != 2 or x.shape[0] == 0:
        raise ValueError(f"kmeans needs a non-empty (N x d) tensor, got shape {tuple(x.shape)}")
    if k < 1:
        raise ValueError(f"kmeans needs k >= 1, got {k}")
    if not bool(torch.isfinite(x).all()):
        raise ValueError("kmeans: x contains NaN or inf")
    g = generator if generator is not None else torch.Generator().manual_seed(0)
    n = x.shape[0]
    w = torch.ones(n, dtype=x.dtype, device=x.device) if weights is None else weights.to(x)
    f = 0 if fixed is None else fixed.shape[0]
    if f > k:
        raise ValueError(f"kmeans: {f} fixed centres but k={k}")
    best: KMeansResult | None = None
    for _ in range(max(1, restarts)):
        cs = [] if fixed is None else [c for c in fixed.to(x)]
        while len(cs) < k:
            if not cs:
                i = int(torch.multinomial(w / w.sum(), 1, generator=g))
            else:
                _, d2 = _assign(x, torch.stack(cs))
                p = d2 * w
                if float(p.sum()) <= 0.0:
                    i = int(torch.randint(n, (1,), generator=g))
                else:
                    i = int(torch.multinomial(p / p.sum(), 1, generator=g))
            cs.append(x[i].clone())
        c = torch.stack(cs)
        for _ in range(iters):
            a, _ = _assign(x, c)
            onehot = torch.zeros(n, k, dtype=x.dtype, device=x.device)
            onehot[torch.arange(n), a] = w
            mass = onehot.sum(0)
            new = (onehot.T @ x) / mass.clamp_min(torch.finfo(x.dtype).tiny)[:, None]
            new = torch.where(mass[:, None] > 0, new, c)
            if f:
                new[:f] = c[:f]
            if torch.equal(new, c):
                break
            c = new
        a, d2 = _assign(x, c)
        res = KMeansResult(c, a, torch.bincount(a, minlength=k), (d2 * w).sum())
        if best is None or float(res.inertia) < float(best.inertia):
            best = res
    assert best is not None
    return best
