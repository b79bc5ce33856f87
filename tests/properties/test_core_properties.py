"""Property-based tests of the arbitration core (hypothesis): for random valid mixtures,

* the δ-product's density equals the pointwise product of the two beliefs;
* results are invariant to permuting components, to padding with ``-inf`` components and to
  translating the whole problem;
* ``stop`` and ``command`` are never NaN.

float64, small ``K`` and ``D`` so that every example is cheap; the examples are derived from a
hypothesis-drawn seed, so a failure is reproducible from the printed seed.
"""

from __future__ import annotations

import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gsc_torch import GaussianMixture, GSCArbiter, MixtureLinearBlendArbiter, delta_product

D64 = torch.float64
SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)


def _mixture(g: torch.Generator, K: int, D: int, spread: float, scale: float) -> GaussianMixture:
    logits = torch.randn(K, generator=g, dtype=D64)
    loc = spread * torch.randn(K, D, generator=g, dtype=D64)
    a = torch.randn(K, D, D, generator=g, dtype=D64)
    cov = scale * (a @ a.transpose(-1, -2) / D + 0.2 * torch.eye(D, dtype=D64))
    return GaussianMixture(logits, loc, covariance_matrix=cov)


problems = st.tuples(
    st.integers(0, 2**31 - 1),  # seed
    st.integers(1, 4),  # K_h
    st.integers(1, 4),  # K_r
    st.integers(1, 4),  # D
    st.floats(0.1, 3.0),  # spread of the means
    st.floats(0.05, 2.0),  # covariance scale
)


def _draw(p):
    seed, kh, kr, D, spread, scale = p
    g = torch.Generator().manual_seed(seed)
    return _mixture(g, kh, D, spread, scale), _mixture(g, kr, D, spread, scale), g


def _permuted(m: GaussianMixture, perm: torch.Tensor) -> GaussianMixture:
    return GaussianMixture(m.logits[perm], m.loc[perm], covariance_matrix=m.covariance_matrix[perm])


def _padded(m: GaussianMixture, extra: int) -> GaussianMixture:
    D = m.event_size
    logits = torch.cat([m.logits, torch.full((extra,), float("-inf"), dtype=D64)])
    loc = torch.cat([m.loc, 100.0 * torch.ones(extra, D, dtype=D64)])
    cov = torch.cat([m.covariance_matrix, torch.eye(D, dtype=D64).expand(extra, D, D)])
    return GaussianMixture(logits, loc, covariance_matrix=cov)


def _shifted(m: GaussianMixture, t: torch.Tensor) -> GaussianMixture:
    return GaussianMixture(m.logits, m.loc + t, covariance_matrix=m.covariance_matrix)


@SETTINGS
@given(problems)
def test_joint_density_equals_the_pointwise_product(p):
    h, r, g = _draw(p)
    x = 2.0 * torch.randn(5, h.event_size, generator=g, dtype=D64)
    joint = delta_product(h, r, "normalized")
    torch.testing.assert_close(joint.unnormalized_log_prob(x), h.log_prob(x) + r.log_prob(x), rtol=1e-9, atol=1e-9)


@SETTINGS
@given(problems)
def test_invariant_to_permuting_components(p):
    h, r, g = _draw(p)
    ph = torch.randperm(h.num_components, generator=g)
    pr = torch.randperm(r.num_components, generator=g)
    for arb in (GSCArbiter(argmax="coefficient"), GSCArbiter(), MixtureLinearBlendArbiter()):
        a, b = arb(h, r), arb(_permuted(h, ph), _permuted(r, pr))
        torch.testing.assert_close(a.command, b.command, rtol=1e-7, atol=1e-7)
        assert bool(a.stop) == bool(b.stop)
    x = torch.randn(3, h.event_size, generator=g, dtype=D64)
    torch.testing.assert_close(
        delta_product(h, r).unnormalized_log_prob(x),
        delta_product(_permuted(h, ph), _permuted(r, pr)).unnormalized_log_prob(x),
        rtol=1e-9,
        atol=1e-9,
    )


@SETTINGS
@given(problems, st.integers(1, 3))
def test_invariant_to_padding_with_minus_inf_components(p, extra):
    h, r, _ = _draw(p)
    for arb in (GSCArbiter(argmax="coefficient"), GSCArbiter(), MixtureLinearBlendArbiter()):
        a, b = arb(h, r), arb(_padded(h, extra), _padded(r, extra))
        torch.testing.assert_close(a.command, b.command, rtol=1e-9, atol=1e-9)
        assert bool(a.stop) == bool(b.stop)
        assert float(b.pruned_mass) == float(a.pruned_mass) or abs(float(b.pruned_mass) - float(a.pruned_mass)) < 1e-12


@SETTINGS
@given(problems, st.floats(-50.0, 50.0), st.floats(-50.0, 50.0))
def test_translating_the_problem_translates_the_command(p, tx, ty):
    h, r, g = _draw(p)
    t = torch.full((h.event_size,), tx, dtype=D64)
    t[1::2] = ty
    hold = torch.randn(h.event_size, generator=g, dtype=D64)  # where a stop stays: it moves with the problem
    for arb in (GSCArbiter(argmax="coefficient"), GSCArbiter(), MixtureLinearBlendArbiter()):
        a, b = arb(h, r, hold=hold), arb(_shifted(h, t), _shifted(r, t), hold=hold + t)
        torch.testing.assert_close(b.command - t, a.command, rtol=1e-6, atol=1e-6)
        assert bool(a.stop) == bool(b.stop)


@SETTINGS
@given(problems, st.floats(0.0, 0.5))
def test_stop_and_command_are_never_nan(p, level):
    h, r, _ = _draw(p)
    out = GSCArbiter(agreement_level=level)(h, r, hold=torch.zeros(h.event_size, dtype=D64))
    assert torch.isfinite(out.command).all()
    assert out.stop.dtype == torch.bool
    far = _shifted(r, torch.full((r.event_size,), 1e3, dtype=D64))  # irreconcilable beliefs
    out = GSCArbiter(agreement_level=max(level, 1e-4))(h, far, hold=torch.zeros(h.event_size, dtype=D64))
    assert torch.isfinite(out.command).all() and bool(out.stop)
