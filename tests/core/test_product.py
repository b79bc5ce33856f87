"""δ-product: the product identity, Lemma IV.2, Thm V.2, coefficient rules, fast path vs dense."""

from __future__ import annotations

import math

import pytest
import torch

from gsc_torch import GaussianMixture, GSCArbiter, IncompatibleMixturesError, delta_product
from gsc_torch.testing import assert_close, random_mixture, random_spd


@pytest.mark.parametrize("blocks", [1, 2])
def test_joint_density_is_pointwise_product(batch_shape, dtype, blocks):
    """Σ c_ij N(x | μ_ij, Σ_ij) = p_h(x) p_r(x) exactly with the normalized rule (Pyro's test_add)."""
    h = random_mixture(batch_shape, K=3, D=4, dtype=dtype, blocks=blocks, spread=0.7)
    r = random_mixture(batch_shape, K=2, D=4, dtype=dtype, blocks=blocks, spread=0.7)
    joint = delta_product(h, r, "normalized")
    assert joint.num_components == 6 and joint.batch_shape == torch.Size(batch_shape)
    x = 0.5 * torch.randn(7, *batch_shape, 4, dtype=dtype)
    assert_close(joint.unnormalized_log_prob(x), h.log_prob(x) + r.log_prob(x), "log joint vs log p_h + log p_r", scale=20)


def test_paper_rule_is_product_up_to_constant_when_covariances_shared():
    """With one covariance for all modes the paper's Z^-1 w w differ from the exact constants by one factor."""
    cov = random_spd((), 3, torch.float64)
    h = GaussianMixture(torch.randn(3, dtype=torch.float64), torch.randn(3, 3, dtype=torch.float64), covariance_matrix=cov.expand(3, 3, 3))
    r = GaussianMixture(torch.randn(2, dtype=torch.float64), torch.randn(2, 3, dtype=torch.float64), covariance_matrix=cov.expand(2, 3, 3))
    paper, exact = delta_product(h, r, "paper"), delta_product(h, r, "normalized")
    gap = exact.logits - paper.logits
    expected = -0.5 * (3 * math.log(2 * math.pi) + torch.logdet(2 * cov))
    assert_close(gap, expected.expand(6), "log(normalized) - log(paper) = log N normaliser of 2Σ")


def test_paper_rule_favours_broad_pairs():
    """Equal Mahalanobis distance, different |Σ_i + Σ_j|: only the exact rule penalises the broad pair."""
    D = 10
    mu = torch.zeros(2, D, dtype=torch.float64)
    h = GaussianMixture(torch.zeros(2, dtype=torch.float64), mu, covariance_matrix=torch.stack([torch.eye(D), 9 * torch.eye(D)]).double())
    r = GaussianMixture(torch.zeros(1, dtype=torch.float64), mu[:1], covariance_matrix=torch.eye(D, dtype=torch.float64)[None])
    paper, exact = delta_product(h, r, "paper").logits, delta_product(h, r, "normalized").logits
    assert_close(paper[0], paper[1], "paper coefficients equal for co-located means")
    assert_close(exact[0] - exact[1], torch.tensor(0.5 * D * math.log(10 / 2), dtype=torch.float64), "|Σ| ratio")


@pytest.mark.parametrize("D", [1, 3, 6])
def test_lemma_iv2_single_modes_give_precision_weighted_blend(batch_shape, dtype, D):
    h = random_mixture(batch_shape, K=1, D=D, dtype=dtype)
    r = random_mixture(batch_shape, K=1, D=D, dtype=dtype)
    ih, ir = torch.linalg.inv(h.covariance_matrix[..., 0, :, :].double()), torch.linalg.inv(r.covariance_matrix[..., 0, :, :].double())
    sigma = torch.linalg.inv(ih + ir)
    blend = (sigma @ (ih @ h.loc[..., 0, :].double().unsqueeze(-1) + ir @ r.loc[..., 0, :].double().unsqueeze(-1))).squeeze(-1)
    for argmax in ("coefficient", "mode"):
        out = GSCArbiter(argmax=argmax, agreement_level=0.0)(h, r)  # Lemma IV.2 is about the arg max: never stop
        assert out.command.dtype == dtype and not bool(out.stop.any())
        assert_close(out.command, blend.to(dtype), f"GSC ({argmax}) vs linear blend", scale=50)
    joint = delta_product(h, r)
    assert_close(joint.covariance_matrix[..., 0, :, :], sigma.to(dtype), "Σ_11 = (Σ_h^-1 + Σ_r^-1)^-1", scale=50)


def test_thm_v2_exactly_n_min_nonnegligible(dtype):
    """Well-separated modes: 3 human, 5 robot, 3 of which agree -> exactly N_min = 3 coefficients matter."""
    D = 4
    centres = 20.0 * torch.randn(5, D, dtype=torch.float64)
    h_mu = centres[:3] + 0.1 * torch.randn(3, D, dtype=torch.float64)
    r_mu = centres[[2, 0, 3, 1, 4]] + 0.1 * torch.randn(5, D, dtype=torch.float64)
    cov = 0.2 * torch.eye(D, dtype=torch.float64)
    h = GaussianMixture(
        torch.tensor([0.5, 0.3, 0.2], dtype=torch.float64).log().to(dtype), h_mu.to(dtype), covariance_matrix=cov.expand(3, D, D).to(dtype)
    )
    r = GaussianMixture(
        torch.full((5,), 0.2, dtype=torch.float64).log().to(dtype), r_mu.to(dtype), covariance_matrix=cov.expand(5, D, D).to(dtype)
    )
    w = torch.softmax(delta_product(h, r).logits.double(), -1)
    big = w > 1e-12
    assert int(big.sum()) == 3
    expected_pairs = {(0, 1), (1, 3), (2, 0)}
    assert {(int(i) // 5, int(i) % 5) for i in torch.nonzero(big).flatten()} == expected_pairs
    out = GSCArbiter()(h, r)
    assert {tuple(p) for p in out.pairs.tolist()} == expected_pairs
    assert float(out.pruned_mass) < 1e-12


def test_human_major_order():
    h = random_mixture((), K=2, D=2)
    r = random_mixture((), K=3, D=2)
    joint = delta_product(h, r)
    for i in range(2):
        for j in range(3):
            single = delta_product(
                GaussianMixture(h.logits[i : i + 1], h.loc[i : i + 1], covariance_matrix=h.covariance_matrix[i : i + 1]),
                GaussianMixture(r.logits[j : j + 1], r.loc[j : j + 1], covariance_matrix=r.covariance_matrix[j : j + 1]),
            )
            assert_close(joint.loc[i * 3 + j], single.loc[0], f"component {i * 3 + j} = pair ({i}, {j})")


def test_block_fast_path_equals_dense(dtype):
    h = random_mixture((4,), K=3, D=8, dtype=dtype, blocks=2)
    r = random_mixture((4,), K=2, D=8, dtype=dtype, blocks=2)
    fast = delta_product(h, r)
    slow = delta_product(h.to_dense(), r.to_dense())
    assert fast.num_blocks == 2 and slow.num_blocks == 1
    assert_close(fast.logits, slow.logits, "block vs dense coefficients", scale=50)
    assert_close(fast.loc, slow.loc, "block vs dense means", scale=50)
    assert_close(fast.covariance_matrix, slow.covariance_matrix, "block vs dense covariances", scale=50)
    mixed = delta_product(h, r.to_dense())  # one side dense: densified, same answer
    assert_close(mixed.logits, slow.logits, "mixed block/dense coefficients", scale=50)


def test_total_disagreement_stays_finite():
    """Means 1e4 standard deviations apart: coefficients underflow in linear space, not in log space."""
    far = GaussianMixture(torch.zeros(1), torch.full((1, 2), 1e3), covariance_matrix=1e-2 * torch.eye(2)[None])
    near = GaussianMixture(torch.zeros(1), torch.zeros(1, 2), covariance_matrix=1e-2 * torch.eye(2)[None])
    joint = delta_product(far, near)
    assert torch.isfinite(joint.logits).all() and float(joint.logits[0]) < -1e7
    out = GSCArbiter()(far, near)
    assert bool(out.stop) and torch.isfinite(out.command).all() and torch.isfinite(out.pruned_mass).all()


def test_incompatible_mixtures():
    a = random_mixture((), K=2, D=2)
    with pytest.raises(IncompatibleMixturesError, match="event size"):
        delta_product(a, random_mixture((), K=2, D=3))
    with pytest.raises(IncompatibleMixturesError, match="float32"):
        delta_product(a, random_mixture((), K=2, D=2, dtype=torch.float32))
    with pytest.raises(IncompatibleMixturesError, match="broadcast"):
        delta_product(random_mixture((2,), K=2, D=2), random_mixture((3,), K=2, D=2))
    with pytest.raises(ValueError, match="coefficient"):
        delta_product(a, a, "bogus")  # type: ignore[arg-type]


@pytest.mark.parametrize("robot_batch", [(2, 3), (3,)])
def test_arbiter_kept_pairs_equal_full_product(dtype, robot_batch):
    """The arbiter gathers and blends only the kept pairs; they equal those of the full δ-product."""
    h = random_mixture((2, 3), K=3, D=8, dtype=dtype, blocks=2, spread=0.7)
    r = random_mixture(robot_batch, K=4, D=8, dtype=dtype, blocks=2, spread=0.7)
    full = delta_product(h, r)
    out = GSCArbiter(argmax="coefficient", k=5)(h, r)
    flat = out.pairs[..., 0] * 4 + out.pairs[..., 1]  # human-major component index, -1 = unused
    assert bool((flat >= 0).all()), "all 3 x 4 pairs are real: every one of the 5 slots is used"
    loc = full.loc.gather(-2, flat[..., None].expand(*flat.shape, 8))
    cov = full.block_covariance.gather(-4, flat[..., None, None, None].expand(*flat.shape, 2, 4, 4))
    assert_close(out.joint.loc, loc, "kept blended means", scale=50)
    assert_close(out.joint.block_covariance, cov, "kept blended covariances", scale=50)
    assert_close(out.joint.logits, full.logits.gather(-1, flat), "kept coefficients", scale=50)
    assert_close(out.command, loc[..., 0, :], "command = mean of the top pair", scale=50)
