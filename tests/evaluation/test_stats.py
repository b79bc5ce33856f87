"""Paired statistics against closed forms, brute force and an independent implementation (SciPy)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import stats as sps

from gsc_torch.evaluation.stats import binom_cdf, cluster_bootstrap, mcnemar_exact, paired_difference


@pytest.mark.parametrize("b,c", [(0, 0), (0, 1), (1, 0), (3, 10), (10, 3), (7, 7), (0, 25), (40, 61), (500, 560)])
def test_mcnemar_exact_equals_the_two_sided_binomial_test(b, c):
    p = mcnemar_exact(b, c)
    ref = 1.0 if b + c == 0 else sps.binomtest(b, b + c, 0.5, alternative="two-sided").pvalue
    assert math.isclose(p, ref, rel_tol=1e-9, abs_tol=1e-300)


def test_mcnemar_small_cases_by_enumeration():
    """Brute force: every sign pattern of n discordant pairs under H0 (each pattern 2^-n)."""
    for n in range(1, 11):
        for b in range(n + 1):
            c = n - b
            extreme = sum(1 for signs in itertools.product((0, 1), repeat=n) if min(sum(signs), n - sum(signs)) <= min(b, c))
            assert math.isclose(mcnemar_exact(b, c), min(1.0, extreme / 2**n), rel_tol=1e-12)


def test_binom_cdf_closed_forms():
    assert binom_cdf(0, 10) == pytest.approx(2.0**-10)
    assert binom_cdf(10, 10) == 1.0 and binom_cdf(-1, 10) == 0.0
    assert binom_cdf(3, 7, 0.3) == pytest.approx(sps.binom.cdf(3, 7, 0.3), rel=1e-12)


def test_mcnemar_rejects_negative_counts():
    with pytest.raises(ValueError, match="discordant"):
        mcnemar_exact(-1, 2)


def test_cluster_bootstrap_duplicated_clusters_give_the_interval_of_the_unique_data():
    """m identical copies of each cluster carry no more information than one copy: the clustered
    interval is exactly that of the de-duplicated data, while a naive bootstrap would shrink it."""
    rng = np.random.default_rng(1)
    x = rng.normal(size=40)
    m = 8
    dup = np.repeat(x, m)
    labels = np.repeat(np.arange(40), m)
    a = cluster_bootstrap(x, np.arange(40), seed=3)
    b = cluster_bootstrap(dup, labels, seed=3)
    assert np.allclose(a, b, rtol=0, atol=1e-12)
    naive = cluster_bootstrap(dup, None, seed=3)
    assert (naive[2] - naive[1]) < 0.6 * (b[2] - b[1])


def test_cluster_bootstrap_covers_the_true_mean_at_the_nominal_rate():
    rng = np.random.default_rng(0)
    hits, reps = 0, 300
    for r in range(reps):
        x = rng.exponential(size=60)  # skewed, true mean 1
        _, lo, hi = cluster_bootstrap(x, np.arange(60), num_samples=1000, seed=r)
        hits += lo <= 1.0 <= hi
    # nominal 95 %: a binomial(300, 0.95) lies in [0.91, 0.99] with overwhelming probability;
    # the percentile bootstrap under-covers slightly at n = 60 on a skewed law
    assert 0.88 <= hits / reps <= 0.99


def test_cluster_bootstrap_ignores_the_order_of_the_episodes():
    rng = np.random.default_rng(2)
    x = rng.normal(size=50)
    labels = rng.integers(0, 12, size=50)
    perm = rng.permutation(50)
    a = cluster_bootstrap(x, labels, seed=0)
    b = cluster_bootstrap(x[perm], labels[perm], seed=0)
    assert np.allclose(a, b, atol=1e-12)


def test_cluster_bootstrap_bad_input():
    with pytest.raises(ValueError, match="finite"):
        cluster_bootstrap([1.0, float("nan")])
    with pytest.raises(ValueError, match="labels"):
        cluster_bootstrap([1.0, 2.0], ["a"])
    assert all(math.isnan(v) for v in cluster_bootstrap([]))


def test_paired_difference_counts_discordant_pairs_and_drops_nan_pairs():
    a = [1, 1, 0, 0, 1, float("nan")]
    b = [0, 1, 1, 0, 0, 1]
    d = paired_difference(a, b, ["p1", "p1", "p2", "p3", "p4", "p5"])
    assert (d.n, d.clusters, d.b, d.c) == (5, 4, 2, 1)
    assert d.diff == pytest.approx(3 / 5 - 2 / 5)
    assert d.p_value == pytest.approx(mcnemar_exact(2, 1))
    real = paired_difference([0.5, 1.5], [0.0, 0.5])
    assert real.p_value is None and real.diff == pytest.approx(0.75)


def test_cluster_bootstrap_cached_draws_equal_fresh_ones(monkeypatch):
    from gsc_torch.evaluation import stats

    rng = np.random.default_rng(3)
    x = rng.normal(size=300)
    clusters = [f"p{i % 70}" for i in range(300)]
    stats._cached_counts.cache_clear()
    first = stats.cluster_bootstrap(x, clusters, seed=5)
    again = stats.cluster_bootstrap(x + 1.0, clusters, seed=5)  # the same draws, other values
    assert stats._cached_counts.cache_info().hits >= 1
    monkeypatch.setattr(stats, "_COUNTS_CACHE_BYTES", 0)  # nothing cached: a fresh draw every call
    assert stats.cluster_bootstrap(x, clusters, seed=5) == first
    assert stats.cluster_bootstrap(x + 1.0, clusters, seed=5) == again
    assert stats.cluster_bootstrap(x, clusters, seed=6) != first
    with pytest.raises(ValueError):  # the cached matrix is read-only
        stats._cached_counts(70, 2000, 5)[0, 0] = 1.0
