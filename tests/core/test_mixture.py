"""GaussianMixture: densities against torch.distributions and brute force, padding, validation."""

from __future__ import annotations

import math

import pytest
import torch
from torch.distributions import MultivariateNormal

from gsc_torch import GaussianMixture, InvalidMixtureError, NotPSDError, NumericalWarning, flatten_trajectory, unflatten_trajectory
from gsc_torch.testing import assert_close, random_mixture, random_spd


def brute_log_prob(gm: GaussianMixture, x: torch.Tensor) -> torch.Tensor:
    """Per-component MultivariateNormal in float64, summed with normalised weights."""
    w = torch.softmax(gm.logits.double(), -1)
    comps = MultivariateNormal(gm.loc.double(), covariance_matrix=gm.covariance_matrix.double())
    return torch.log((w * comps.log_prob(x.double().unsqueeze(-2)).exp()).sum(-1))


@pytest.mark.parametrize("blocks", [1, 2])
def test_shapes_and_log_prob(batch_shape, dtype, blocks):
    gm = random_mixture(batch_shape, K=3, D=4, dtype=dtype, blocks=blocks)
    assert gm.batch_shape == torch.Size(batch_shape)
    assert (gm.num_components, gm.event_size, gm.num_blocks) == (3, 4, blocks)
    x = torch.randn(5, *batch_shape, 4, dtype=dtype)
    lp = gm.log_prob(x)
    assert lp.shape == (5, *batch_shape) and lp.dtype == dtype
    assert_close(lp, brute_log_prob(gm, x).to(dtype), "log_prob vs brute force", scale=10)
    assert_close(gm.to_distribution().log_prob(x), lp, "to_distribution().log_prob", scale=10)


def test_to_distribution_type_and_sample_moments():
    gm = random_mixture((2,), K=2, D=3, dtype=torch.float64, blocks=1)
    dist = gm.to_distribution()
    assert isinstance(dist, torch.distributions.MixtureSameFamily)
    assert isinstance(dist.component_distribution, MultivariateNormal)
    s = gm.sample((40000,))
    assert s.shape == (40000, 2, 3)
    # mixture mean and covariance in closed form; sample mean within 6 standard errors
    w = gm.weights
    mean = (w[..., None] * gm.loc).sum(-2)
    second = (w[..., None, None] * (gm.covariance_matrix + gm.loc[..., :, None] * gm.loc[..., None, :])).sum(-3)
    var = (second - mean[..., :, None] * mean[..., None, :]).diagonal(dim1=-2, dim2=-1)
    err = (s.mean(0) - mean).abs() / (var / 40000).sqrt()
    assert float(err.max()) < 6.0, f"sample mean off by {float(err.max()):.1f} standard errors"


def test_block_equals_dense(dtype):
    gm = random_mixture((3,), K=2, D=6, dtype=dtype, blocks=2)
    dense = GaussianMixture(gm.logits, gm.loc, covariance_matrix=gm.covariance_matrix)
    x = torch.randn(4, 3, 6, dtype=dtype)
    assert_close(gm.log_prob(x), dense.log_prob(x), "block vs dense log_prob", scale=10)
    # off-diagonal blocks of the dense matrix are exactly zero
    assert torch.all(gm.covariance_matrix[..., :3, 3:] == 0)


def test_trajectory_flattening_roundtrip():
    traj = torch.randn(2, 7, 2)
    flat = flatten_trajectory(traj)
    assert torch.equal(flat[..., :7], traj[..., 0]) and torch.equal(flat[..., 7:], traj[..., 1])
    assert torch.equal(unflatten_trajectory(flat), traj)


def test_from_trajectories_shared_time_covariance():
    mean = torch.randn(4, 3, 5, 2, dtype=torch.float64)
    cov = random_spd((4, 3), 5, torch.float64)
    gm = GaussianMixture.from_trajectories(torch.zeros(4, 3, dtype=torch.float64), mean, cov)
    assert gm.event_size == 10 and gm.num_blocks == 2
    assert torch.equal(gm.block_covariance[..., 0, :, :], cov)
    assert torch.equal(gm.block_covariance[..., 1, :, :], cov)


@pytest.mark.parametrize("validate_args", [True, False])
def test_padding_is_ignored(validate_args):
    """A -inf component changes nothing, whatever garbage it holds (NaN included), validated or not."""
    gm = random_mixture((3,), K=2, D=2)
    loc = torch.cat([gm.loc, torch.full((3, 1, 2), float("nan"), dtype=torch.float64)], -2)
    cov = torch.cat([gm.covariance_matrix, torch.zeros(3, 1, 2, 2, dtype=torch.float64)], -3)
    logits = torch.cat([gm.logits, torch.full((3, 1), float("-inf"), dtype=torch.float64)], -1)
    padded = GaussianMixture(logits, loc, covariance_matrix=cov, validate_args=validate_args)
    assert torch.isfinite(padded.loc).all() and torch.isfinite(padded.covariance_matrix).all()
    x = torch.randn(6, 3, 2, dtype=torch.float64)
    assert_close(padded.log_prob(x), gm.log_prob(x), "padded log_prob")
    assert padded.num_active.tolist() == [2, 2, 2]
    assert_close(padded.to_distribution().log_prob(x), gm.log_prob(x), "padded to_distribution")


def test_batch_indexing():
    gm = random_mixture((2, 3), K=2, D=3)
    x = torch.randn(3, dtype=torch.float64)
    assert_close(gm[1, 2].log_prob(x), gm.log_prob(x)[1, 2], "gm[1, 2]")
    assert gm[1].batch_shape == (3,)


# ----------------------------------------------------------------------------- bad input
def _valid(**over):
    args = dict(logits=torch.zeros(3, 2), loc=torch.zeros(3, 2, 2), covariance_matrix=torch.eye(2).repeat(3, 2, 1, 1))
    args.update(over)
    return args


def test_nan_loc_names_argument_and_element():
    loc = torch.zeros(3, 2, 2)
    loc[1, 0, 1] = float("nan")
    with pytest.raises(InvalidMixtureError, match=r"loc .*batch element \(1,\)"):
        GaussianMixture(**_valid(loc=loc))


def test_non_psd_names_element():
    cov = torch.eye(2).repeat(3, 2, 1, 1)
    cov[2, 1] = torch.tensor([[1.0, 2.0], [2.0, 1.0]])  # eigenvalues 3 and -1
    with pytest.raises(NotPSDError, match=r"covariance_matrix is not positive definite at batch element \(2,\)"):
        GaussianMixture(**_valid(covariance_matrix=cov))


def test_asymmetric_rejected():
    cov = torch.eye(2).repeat(3, 2, 1, 1)
    cov[0, 0, 0, 1] = 0.5
    with pytest.raises(NotPSDError, match="not symmetric"):
        GaussianMixture(**_valid(covariance_matrix=cov))


def test_near_singular_is_jittered_and_reported():
    cov = torch.tensor([[1.0, 1.0], [1.0, 1.0]], dtype=torch.float64).repeat(1, 1, 1)  # rank one
    with pytest.warns(NumericalWarning, match="added jitter"):
        gm = GaussianMixture(torch.zeros(1, dtype=torch.float64), torch.zeros(1, 2, dtype=torch.float64), covariance_matrix=cov)
    assert torch.isfinite(gm.log_prob(torch.zeros(2, dtype=torch.float64)))


@pytest.mark.parametrize(
    "over, pattern",
    [
        (dict(logits=torch.zeros(3, 0), loc=torch.zeros(3, 0, 2), covariance_matrix=torch.zeros(3, 0, 2, 2)), "K >= 1"),
        (dict(logits=torch.full((3, 2), float("-inf"))), r"all mixture weights are zero .*\(0,\)"),
        (dict(logits=torch.tensor([[0.0, float("nan")]] * 3)), "NaN"),
        (dict(loc=torch.zeros(3, 3, 2)), "loc has 3 components"),
        (dict(covariance_matrix=torch.eye(3).repeat(3, 2, 1, 1)), "do not cover event size"),
        (dict(loc=torch.zeros(3, 2, 2, dtype=torch.float64)), "dtype"),
        (dict(logits=torch.zeros(4, 2)), "do not broadcast"),
    ],
)
def test_bad_input_messages(over, pattern):
    with pytest.raises(InvalidMixtureError, match=pattern):
        GaussianMixture(**_valid(**over))


def test_negative_weights_rejected():
    with pytest.raises(InvalidMixtureError, match=r"non-negative.*\(1,\)"):
        GaussianMixture.from_weights(
            torch.tensor([[0.5, 0.5], [0.5, -0.1]]), torch.zeros(2, 2, 2), covariance_matrix=torch.eye(2).repeat(2, 2, 1, 1)
        )
    gm = GaussianMixture.from_weights(torch.tensor([2.0, 0.0]), torch.zeros(2, 2), covariance_matrix=torch.eye(2).repeat(2, 1, 1))
    assert gm.num_active.item() == 1 and math.isclose(float(gm.weights[0]), 1.0)


def test_exactly_one_covariance():
    with pytest.raises(InvalidMixtureError, match="exactly one"):
        GaussianMixture(torch.zeros(2), torch.zeros(2, 2))


def test_select_components_per_batch_element():
    gm = random_mixture((3,), K=4, D=2)
    index = torch.tensor([[0, 2], [3, 1], [1, 1]])
    sub = gm.select(index)
    x = torch.randn(5, 3, 2, dtype=torch.float64)
    for b in range(3):
        i = index[b]
        ref = GaussianMixture(gm.logits[b, i], gm.loc[b, i], covariance_matrix=gm.covariance_matrix[b, i])
        assert_close(sub[b].log_prob(x[:, b]), ref.log_prob(x[:, b]), f"selected components of element {b}")
