"""Paired statistics for comparing two arbiters on the same episodes.

Two arbiters scored on the same episodes are *paired* samples, and the episodes are not
independent: overlapping windows of one pedestrian (a *cluster*) share most of their data. The
statistics here respect both:

* :func:`mcnemar_exact` — the exact (binomial) McNemar test of a paired binary outcome, from the
  discordant counts ``b`` (only A fails) and ``c`` (only B fails):
  ``p = min(1, 2 P(X <= min(b, c)))``, ``X ~ Bin(b + c, 1/2)``.
* :func:`cluster_bootstrap` — percentile interval of a mean by resampling whole clusters with
  replacement (the estimate of each replicate is the ratio of the resampled cluster sums to the
  resampled cluster sizes, so clusters of any size are handled exactly).
* :func:`paired_difference` — both for one metric of two arbiters: rates, their difference
  ``A - B`` with its clustered interval, the discordant counts and the McNemar p-value.

Everything is NumPy, seeded, and independent of the order of the episodes given.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

__all__ = ["mcnemar_exact", "binom_cdf", "cluster_bootstrap", "PairedDifference", "paired_difference"]


def binom_cdf(k: int, n: int, p: float = 0.5) -> float:
    """``P(X <= k)`` for ``X ~ Bin(n, p)``, summed exactly in log space (any ``n``)."""
    if k < 0:
        return 0.0
    if k >= n:
        return 1.0
    if p in (0.0, 1.0):
        return 1.0 if p == 0.0 else 0.0
    i = np.arange(0, k + 1, dtype=np.float64)
    logpmf = (
        math.lgamma(n + 1) - np.array([math.lgamma(x + 1) + math.lgamma(n - x + 1) for x in i]) + i * math.log(p) + (n - i) * math.log1p(-p)
    )
    m = logpmf.max()
    return float(min(1.0, math.exp(m) * np.exp(logpmf - m).sum()))


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value from the discordant pair counts ``b`` and ``c``.

    ``b``: pairs where only the first arbiter fails; ``c``: where only the second does. With no
    discordant pair the p-value is 1.
    """
    b, c = int(b), int(c)
    if b < 0 or c < 0:
        raise ValueError(f"discordant counts must be >= 0, got b={b}, c={c}")
    n = b + c
    if n == 0:
        return 1.0
    return min(1.0, 2.0 * binom_cdf(min(b, c), n, 0.5))


def _cluster_index(clusters: Sequence[Any]) -> tuple[np.ndarray, int]:
    """Dense cluster ids ``0..G-1`` in order of first appearance of the *sorted* labels."""
    labels = np.asarray([str(c) for c in clusters])
    uniq, inv = np.unique(labels, return_inverse=True)
    return inv.astype(np.int64), len(uniq)


# Replicate counts up to this size are kept (a summary bootstraps many metrics over the same
# clusters: the headline run's 127 intervals draw 12 distinct count matrices).
_COUNTS_CACHE_BYTES = 64 * 2**20


def _draw_counts(G: int, num_samples: int, seed: int) -> np.ndarray:
    """``(num_samples x G)`` float64: how often each cluster is drawn in each replicate."""
    rng = np.random.default_rng(seed)
    return rng.multinomial(G, np.full(G, 1.0 / G), size=num_samples).astype(np.float64)


@functools.lru_cache(maxsize=8)
def _cached_counts(G: int, num_samples: int, seed: int) -> np.ndarray:
    counts = _draw_counts(G, num_samples, seed)
    counts.flags.writeable = False  # shared by every call with these arguments
    return counts


def _replicate_counts(G: int, num_samples: int, seed: int) -> np.ndarray:
    """:func:`_draw_counts`, cached for the sizes below ``_COUNTS_CACHE_BYTES`` (the same draws: they
    depend on ``G``, ``num_samples`` and ``seed`` only; the multinomial draw is most of a bootstrap's
    time, ~0.3 s for 1,000 clusters)."""
    if G * num_samples * 8 > _COUNTS_CACHE_BYTES:
        return _draw_counts(G, num_samples, seed)
    return _cached_counts(G, num_samples, seed)


def cluster_bootstrap(
    values: Sequence[float] | np.ndarray,
    clusters: Sequence[Any] | None = None,
    *,
    num_samples: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """Mean of ``values`` and its percentile bootstrap interval, resampling whole clusters.

    Args:
        values: ``(n)`` finite per-episode values (a paired difference, an indicator).
        clusters: ``(n)`` cluster label of each value (e.g. ``"<recording>/<pedestrian>"``);
            None = every value its own cluster (the ordinary bootstrap).
        num_samples: bootstrap replicates.
        confidence: level of the two-sided interval.
        seed: seed of the replicates (the result depends on the data and the seed only).

    Returns:
        ``(mean, low, high)``; ``(nan, nan, nan)`` for no values.
    """
    x = np.asarray(values, dtype=np.float64).reshape(-1)
    if x.size == 0:
        return (float("nan"),) * 3
    if not np.isfinite(x).all():
        raise ValueError("cluster_bootstrap: values must be finite (drop missing values first)")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    if num_samples < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples}")
    if clusters is None:  # every value its own cluster; sorted, so the result ignores the input order
        x = np.sort(x)
        idx, G = np.arange(x.size), x.size
    else:
        if len(clusters) != x.size:
            raise ValueError(f"clusters has {len(clusters)} labels for {x.size} values")
        idx, G = _cluster_index(clusters)
    sums = np.bincount(idx, weights=x, minlength=G)
    sizes = np.bincount(idx, minlength=G).astype(np.float64)
    counts = _replicate_counts(G, num_samples, seed)  # S x G
    reps = (counts @ sums) / (counts @ sizes)
    alpha = 1.0 - confidence
    lo, hi = np.quantile(reps, [alpha / 2, 1 - alpha / 2])
    return float(sums.sum() / sizes.sum()), float(lo), float(hi)


@dataclass
class PairedDifference:
    """A paired comparison of arbiters A and B on one binary or real metric.

    Attributes:
        n: paired episodes; clusters: distinct clusters among them.
        mean_a, mean_b: the metric's mean (a rate for indicators) under A and B.
        diff, low, high: ``mean_a - mean_b`` and its cluster-bootstrap interval.
        b, c: discordant counts (only A fails / only B fails; binary metrics only, else None).
        p_value: exact McNemar p-value (binary metrics only, else None).
    """

    n: int
    clusters: int
    mean_a: float
    mean_b: float
    diff: float
    low: float
    high: float
    b: int | None = None
    c: int | None = None
    p_value: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def paired_difference(
    a: Sequence[float] | np.ndarray,
    b: Sequence[float] | np.ndarray,
    clusters: Sequence[Any] | None = None,
    *,
    binary: bool | None = None,
    num_samples: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> PairedDifference:
    """Compare ``a`` and ``b`` (same episodes, same order); NaN pairs are dropped.

    ``binary`` (default: both arrays hold only 0 and 1) adds McNemar's exact test.
    """
    xa = np.asarray(a, dtype=np.float64).reshape(-1)
    xb = np.asarray(b, dtype=np.float64).reshape(-1)
    if xa.shape != xb.shape:
        raise ValueError(f"paired_difference: a and b must have the same length, got {xa.size} and {xb.size}")
    ok = np.isfinite(xa) & np.isfinite(xb)
    cl = None if clusters is None else [c for c, k in zip(clusters, ok) if k]
    if clusters is not None and len(clusters) != xa.size:
        raise ValueError(f"clusters has {len(clusters)} labels for {xa.size} pairs")
    xa, xb = xa[ok], xb[ok]
    if binary is None:
        binary = bool(np.isin(xa, (0.0, 1.0)).all() and np.isin(xb, (0.0, 1.0)).all())
    d, lo, hi = cluster_bootstrap(xa - xb, cl, num_samples=num_samples, confidence=confidence, seed=seed)
    n = int(xa.size)
    G = n if cl is None else len(set(map(str, cl)))
    out = PairedDifference(
        n=n,
        clusters=G,
        mean_a=float(xa.mean()) if n else float("nan"),
        mean_b=float(xb.mean()) if n else float("nan"),
        diff=d,
        low=lo,
        high=hi,
    )
    if binary:
        out.b = int(((xa == 1) & (xb == 0)).sum())
        out.c = int(((xa == 0) & (xb == 1)).sum())
        out.p_value = mcnemar_exact(out.b, out.c)
    return out
