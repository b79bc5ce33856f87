"""The general-block mode search's safeguarded Newton steps (issue 8): the Hessian against autograd,
the modes against plain mean-shift run to convergence."""

from __future__ import annotations

import pytest
import torch

from gsc_torch import GaussianMixture, find_modes, modes
from gsc_torch.linalg import block_half_log_det
from gsc_torch.modes import _block_moments, _hessian_from_moments, _params, _terms, local_origin
from gsc_torch.testing import random_mixture


@pytest.mark.parametrize("blocks, n", [(1, 4), (2, 3), (3, 5)])
def test_negative_hessian_of_log_p_equals_autograd(blocks: int, n: int) -> None:
    torch.manual_seed(0)
    gm = random_mixture((5,), K=4, D=blocks * n, blocks=blocks, spread=0.8)
    tril = gm.block_scale_tril
    p = _params(gm.loc_blocks, tril, gm.log_weights - block_half_log_det(tril))
    x = gm.loc[..., :3, :] + 0.3 * torch.randn(5, 3, blocks * n, dtype=torch.float64)  # 3 points per problem
    lp, q = _terms(x.reshape(5, 3, blocks, n), p)
    neg_h, g = _hessian_from_moments(*_block_moments(p, lp, q[0]), q[0])
    for b in range(5):
        for s in range(3):
            one = GaussianMixture(gm.logits[b], gm.loc[b], block_covariance=gm.block_covariance[b])
            xs = x[b, s].clone().requires_grad_(True)
            grad = torch.autograd.grad(one.log_prob(xs), xs)[0]
            hess = torch.autograd.functional.hessian(one.log_prob, x[b, s])
            torch.testing.assert_close(g[b, s], grad, rtol=1e-9, atol=1e-10)
            torch.testing.assert_close(neg_h[b, s], -hess, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("blocks, n", [(2, 3), (2, 6)])
def test_newton_steps_reach_the_mean_shift_modes_in_fewer_iterations(blocks: int, n: int, monkeypatch: pytest.MonkeyPatch) -> None:
    torch.manual_seed(1)
    # overlapping components: where mean-shift crawls
    gm = random_mixture((48,), K=4, D=blocks * n, blocks=blocks, spread=0.5)
    fast = find_modes(gm, max_iter=100)
    with monkeypatch.context() as m:
        m.setattr(modes, "_NEWTON_AFTER", 10**6)  # plain mean-shift throughout
        slow = find_modes(gm, max_iter=20000, tol=1e-13)
    assert int(slow.point_iterations.max()) < 20000  # converged
    origin = local_origin(gm.logits, gm.loc)
    scale = 1.0 + (slow.modes - origin.unsqueeze(-2)).abs().amax(-1)
    assert float(((fast.modes - slow.modes).abs().amax(-1) / scale).max()) < 1e-7
    assert bool((fast.log_prob >= slow.log_prob - 1e-10).all())
    assert int(fast.point_iterations.max()) < 100  # no point reaches the cap
    with monkeypatch.context() as m:
        m.setattr(modes, "_NEWTON_AFTER", 10**6)
        plain = find_modes(gm, max_iter=100)  # the default tolerance, mean-shift only
    assert fast.point_iterations.double().mean() < plain.point_iterations.double().mean()
    assert int(fast.point_iterations.max()) < int(plain.point_iterations.max())


def test_gradients_stay_finite_where_the_hessian_is_not_negative_definite(monkeypatch: pytest.MonkeyPatch) -> None:
    torch.manual_seed(2)
    gm = random_mixture((32,), K=4, D=6, blocks=2, spread=0.9)
    indefinite = []
    real = modes._hessian_from_moments  # what the Newton step factorises

    def spy(*args):  # type: ignore[no-untyped-def]
        neg_h, g = real(*args)
        indefinite.append(bool((torch.linalg.eigvalsh(neg_h.detach()) <= 0).any()))
        return neg_h, g

    monkeypatch.setattr(modes, "_hessian_from_moments", spy)
    loc = gm.loc.clone().requires_grad_(True)
    res = find_modes(GaussianMixture(gm.logits, loc, block_covariance=gm.block_covariance))
    assert any(indefinite)  # some slow point met a Hessian that is not negative definite
    (grad,) = torch.autograd.grad(res.modes.sum(), loc)
    assert bool(torch.isfinite(grad).all())


def test_record_iterations_collects_every_searched_start() -> None:
    from gsc_torch import GSCArbiter
    from gsc_torch.modes import record_iterations

    torch.manual_seed(3)
    general = random_mixture((6,), K=3, D=6, blocks=2, spread=0.5)
    planar = random_mixture((6,), K=3, D=2, spread=0.5)
    with record_iterations() as rec:
        a, b = find_modes(general), find_modes(planar)
    assert [int(m) for _, m in rec] == [100, 100]
    for (got, _), res in zip(rec, (a, b)):  # the same counts (in the search's own order)
        assert torch.equal(got.sort().values, res.point_iterations.flatten().sort().values)
    # the arbiter's search: only the kept starts of problems that do not stop
    human = random_mixture((16,), K=3, D=24, blocks=2, spread=0.6)
    robot = random_mixture((16,), K=4, D=24, blocks=2, spread=0.6)
    with record_iterations() as rec:
        out = GSCArbiter()(human, robot)
        with record_iterations() as inner:
            GSCArbiter()(human, robot)
    searched = int(((out.pairs[..., 0] >= 0) & ~out.stop[:, None]).sum())
    assert len(rec) == 2 and len(inner) == 1
    assert rec[0][0].numel() == searched and torch.equal(rec[0][0], rec[1][0]) and torch.equal(inner[0][0], rec[0][0])
    assert bool((rec[0][0] >= 1).all())
    with record_iterations() as after:
        pass
    assert after == []


def test_step_control_doubles_after_a_climb_and_halves_after_a_miss() -> None:
    # one factor per point: the Newton increment's damping min(beta, 1), the stretch max(beta, 1)
    beta = torch.tensor([1.0, 0.25, 2.0**-10, 1.0, 8.0, 1024.0, 1.0, 0.5, 8.0])
    newton = torch.tensor([True, True, True, True, False, False, False, False, True])
    climbs = torch.tensor([True, True, False, False, True, True, False, False, False])
    damp, stretch = modes._step_scales(beta)
    assert torch.equal(damp, beta.clamp_max(1.0)) and torch.equal(stretch, beta.clamp_min(1.0))
    got = modes._next_beta(beta, newton, climbs)
    #       Newton: climbs (1 stays 1, 1/4 -> 1/2), misses (floor 2^-10, 1 -> 1/2); stretch: climbs (x2,
    #       capped at 1024), misses (never below 1; a damping below 1 counts as 1); a Newton miss at
    #       a stretch of 8 damps from 1
    want = torch.tensor([1.0, 0.5, 2.0**-10, 0.5, 16.0, 1024.0, 1.0, 1.0, 0.5])
    assert torch.equal(got, want)
    assert torch.equal(
        modes._next_beta(beta, False, climbs), torch.where(climbs, (2 * stretch).clamp_max(1024.0), (stretch / 2).clamp_min(1.0))
    )


def test_damped_newton_steps_shorten_the_slowest_searches(monkeypatch: pytest.MonkeyPatch) -> None:
    """Ablation: the same search with the step control of 0.3.0 (a Newton step that overshoots is
    followed by an undamped one, a stretch that overshoots restarts from the plain step) takes
    longer for its slowest points and reaches the same modes."""
    torch.manual_seed(0)
    gm = random_mixture((1024,), K=4, D=2, spread=0.8)
    monkeypatch.setattr(modes, "_REUSE_BUFFERS", False)  # the functional iteration reads the helpers
    now = find_modes(gm)

    def reset(beta, newton, climbs):  # type: ignore[no-untyped-def]
        nd = newton if isinstance(newton, torch.Tensor) else torch.full_like(climbs, bool(newton))
        return torch.where(climbs & ~nd, (2.0 * beta).clamp_max(1024.0), torch.ones_like(beta))

    monkeypatch.setattr(modes, "_step_scales", lambda beta: (torch.ones_like(beta), beta))
    monkeypatch.setattr(modes, "_next_beta", reset)
    before = find_modes(gm)
    assert int(now.point_iterations.max()) < int(before.point_iterations.max())
    assert float(now.point_iterations.double().mean()) <= float(before.point_iterations.double().mean())
    same = (now.modes - before.modes).abs().amax(-1) < 1e-6  # the same local maximum from this start
    assert float(same.double().mean()) > 0.99
    # a start that ends elsewhere ends at least as high (the steps climb; only their lengths differ)
    assert bool((now.log_prob[~same] >= before.log_prob[~same] - 1e-12).all())


def test_several_2x2_blocks_take_stretched_steps_and_reach_the_modes(monkeypatch: pytest.MonkeyPatch) -> None:
    """Trajectories with one 2 x 2 block per waypoint: the Hessian couples the blocks, so the slow
    points take stretched mean-shift steps; plain mean-shift leaves some at the iteration cap."""
    torch.manual_seed(0)
    gm = random_mixture((512,), K=4, D=4, blocks=2, spread=0.5)
    fast = find_modes(gm, max_iter=100)
    with monkeypatch.context() as m:
        m.setattr(modes, "_NEWTON_AFTER", 10**6)  # plain mean-shift throughout
        capped = find_modes(gm, max_iter=100)
        slow = find_modes(gm, max_iter=20000, tol=1e-13)
    assert int((capped.point_iterations == 100).sum()) > 0  # plain mean-shift does not get there
    assert int(fast.point_iterations.max()) < 100 and int(slow.point_iterations.max()) < 20000
    origin = local_origin(gm.logits, gm.loc)
    scale = 1.0 + (slow.modes - origin.unsqueeze(-2)).abs().amax(-1)
    assert float(((fast.modes - slow.modes).abs().amax(-1) / scale).max()) < 1e-6
    assert bool((fast.log_prob >= slow.log_prob - 1e-10).all())


@pytest.mark.parametrize("late", [False, True])
def test_unrolled_traced_step_equals_the_eager_step(late: bool) -> None:
    """The traced 2 x 2 iteration, written with the components unrolled (one fused loop when
    compiled), against the eager ``(k x N)`` iteration on the same points: the same increments,
    step control and mean-shift increments (the stopping rule's), Newton and stretched steps both."""
    torch.manual_seed(0)
    k, N = 4, 4096
    c = torch.randn(k, 1, N, 2, 2, dtype=torch.float64)
    cov = c @ c.mT + 0.05 * torch.eye(2, dtype=torch.float64)
    p = modes._cols_params(
        torch.log_softmax(torch.randn(k, N, dtype=torch.float64), 0),
        torch.randn(k, 1, N, dtype=torch.float64),
        torch.randn(k, 1, N, dtype=torch.float64),
        cov[..., 0, 0],
        cov[..., 0, 1],
        cov[..., 1, 1],
    )
    x1, x2 = 1.5 * torch.randn(1, N, dtype=torch.float64), 1.5 * torch.randn(1, N, dtype=torch.float64)
    beta = 2.0 ** torch.randint(-3, 4, (N,)).double()  # damped Newton steps and stretches alike
    want = modes._cols_advance(x1, x2, p, beta, late)  # eagerly: the (k x N) form
    got = modes._unrolled_advance(x1, x2, p, beta, late)
    for name, g, w in zip(("s1", "s2", "beta", "m1", "m2"), got, want):
        torch.testing.assert_close(g, w, rtol=1e-9, atol=1e-12, msg=name)
    if late:  # candidates that climb (beta grows) and candidates that do not, on these points
        assert 0 < int((got[2] > beta).sum()) < N
