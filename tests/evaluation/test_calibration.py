"""Calibration scores: HDR levels of samples from the belief itself are uniform (nominal coverage)."""

from __future__ import annotations

import math

import pytest
import torch

from gsc_torch import GaussianMixture
from gsc_torch.evaluation.calibration import (
    NOMINAL,
    binomial_tolerance,
    coverage,
    gaussian_hdr_level,
    mixture_hdr_level,
    reliability_curve,
    summarise_scores,
    trajectory_scores,
)


def _random_belief(B: int, K: int, T: int, g: torch.Generator) -> GaussianMixture:
    """Mixtures with different time covariances per component and channel (random, PD)."""
    logits = torch.randn(B, K, generator=g, dtype=torch.float64)
    mean = 3.0 * torch.randn(B, K, T, 2, generator=g, dtype=torch.float64)
    A = torch.randn(B, K, 2, T, T, generator=g, dtype=torch.float64) * 0.4
    cov = A @ A.transpose(-1, -2) + 0.05 * torch.eye(T, dtype=torch.float64)
    return GaussianMixture.from_trajectories(logits, mean, cov)


def test_nominal_levels_are_the_2d_sigma_masses() -> None:
    assert NOMINAL[0] == pytest.approx(0.3935, abs=1e-4) and NOMINAL[1] == pytest.approx(0.8647, abs=1e-4)
    # chi2 CDF with 2 dof at 1 and 4, and the general formula agrees with the 2-D closed form
    m2 = torch.tensor([0.0, 1.0, 4.0, 9.0], dtype=torch.float64)
    torch.testing.assert_close(gaussian_hdr_level(m2), 1 - torch.exp(-m2 / 2))
    torch.testing.assert_close(gaussian_hdr_level(m2, dim=3)[1], torch.tensor(0.198748, dtype=torch.float64), atol=1e-6, rtol=0)


def test_samples_of_a_known_gaussian_have_nominal_coverage() -> None:
    g = torch.Generator().manual_seed(0)
    B, T = 4000, 6
    belief = _random_belief(B, 1, T, g)
    torch.manual_seed(10)
    x = belief.sample()
    fut = x.reshape(B, 2, T).transpose(-1, -2)
    s = trajectory_scores(belief, fut)
    n = B  # points of one step are independent; the T steps of a window are not
    for p in NOMINAL + (0.1, 0.5, 0.95):
        for t in range(T):
            assert abs(coverage(s["ml_level"][:, t], p) - p) < binomial_tolerance(p, n), (p, t)
    # a belief twice too narrow under-covers far beyond the tolerance
    narrow = GaussianMixture.from_trajectories(belief.logits, belief.loc.reshape(B, 1, 2, T).transpose(-1, -2), belief.block_covariance / 4)
    s2 = trajectory_scores(narrow, fut)
    assert coverage(s2["ml_level"], NOMINAL[1]) < NOMINAL[1] - 0.2


def test_samples_of_a_known_mixture_have_nominal_mixture_coverage() -> None:
    g = torch.Generator().manual_seed(1)
    B, K, T = 3000, 3, 4
    belief = _random_belief(B, K, T, g)
    torch.manual_seed(2)
    fut = belief.sample().reshape(B, 2, T).transpose(-1, -2)
    u = mixture_hdr_level(belief, fut, num_samples=400, generator=torch.Generator().manual_seed(3))
    assert u.shape == (B, T) and bool(((u >= 0) & (u <= 1)).all())
    for p in NOMINAL:
        for t in range(T):
            # binomial tolerance plus the Monte Carlo error of the levels (0.5/sqrt(S) at most, per point)
            assert abs(coverage(u[:, t], p) - p) < binomial_tolerance(p, B) + 0.02, (p, t)
    grid, cov = reliability_curve(u)
    assert grid.shape == cov.shape and bool((cov[1:] >= cov[:-1]).all())
    assert float((cov - grid).abs().max()) < 0.05


def test_mixture_level_of_one_gaussian_matches_the_exact_level() -> None:
    g = torch.Generator().manual_seed(4)
    B, T = 200, 3
    one = _random_belief(B, 1, T, g)
    two = GaussianMixture.from_trajectories(
        torch.zeros(B, 2, dtype=torch.float64),
        one.loc.reshape(B, 1, 2, T).transpose(-1, -2).expand(B, 2, T, 2),
        one.block_covariance.expand(B, 2, 2, T, T),
    )  # the same Gaussian twice: a mixture whose density is that Gaussian
    fut = one.loc.reshape(B, 2, T).transpose(-1, -2) + torch.randn(B, T, 2, generator=g, dtype=torch.float64)
    exact = trajectory_scores(one, fut)["ml_level"]
    mc = mixture_hdr_level(two, fut, num_samples=4000, generator=torch.Generator().manual_seed(5))
    assert float((mc - exact).abs().max()) < 4 * 0.5 / math.sqrt(4000)


def test_point_errors_and_nll_against_brute_force() -> None:
    g = torch.Generator().manual_seed(6)
    B, K, T = 5, 3, 4
    belief = _random_belief(B, K, T, g)
    fut = torch.randn(B, T, 2, generator=g, dtype=torch.float64)
    s = trajectory_scores(belief, fut, num_samples=64)
    mean = belief.loc.reshape(B, K, 2, T).transpose(-1, -2)
    for b in range(B):
        k = int(belief.logits[b].argmax())
        e = [(mean[b, j] - fut[b]).norm(dim=-1) for j in range(K)]
        assert float(s["ade"][b]) == pytest.approx(float(e[k].mean()))
        assert float(s["fde"][b]) == pytest.approx(float(e[k][-1]))
        assert float(s["min_ade"][b]) == pytest.approx(min(float(x.mean()) for x in e))
        assert float(s["min_fde"][b]) == pytest.approx(min(float(x[-1]) for x in e))
        dens = 0.0
        w = torch.softmax(belief.logits[b], -1)
        for j in range(K):
            cov = torch.block_diag(belief.block_covariance[b, j, 0], belief.block_covariance[b, j, 1])
            x = torch.cat([fut[b, :, 0], fut[b, :, 1]])
            dens += float(w[j]) * float(torch.distributions.MultivariateNormal(belief.loc[b, j], cov).log_prob(x).exp())
        assert float(s["nll"][b]) == pytest.approx(-math.log(dens) / T, rel=1e-9)
    summ = summarise_scores(s)
    assert set(summ) >= {"ade", "fde", "min_ade", "min_fde", "nll", "ml_cov39", "ml_cov86", "mix_cov39", "mix_cov86"}
