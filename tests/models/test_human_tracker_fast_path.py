"""The online tracker's hot path with a shipped checkpoint (standing regime on): a fully observed window takes the
cached-solve path (one validated prefix shared by the moving and the standing GP), windows with missing rows the
masked path; either way the float32 mixtures equal batch prediction of the same window bit for bit."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from gsc_torch.models import HumanIntentModel, HumanIntentTracker

SHIPPED = Path(__file__).resolve().parents[2] / "checkpoints" / "human_loo_zara1.pt"


@pytest.mark.parametrize("num_agents", [1, 3])
@pytest.mark.parametrize("with_goals", [False, True])
@pytest.mark.parametrize("horizon", [12, 5])
@pytest.mark.parametrize("q_grid", [None, "levels", "fitted"])
def test_tracker_equals_batch_prediction_with_the_standing_regime(
    num_agents: int, with_goals: bool, horizon: int, q_grid: str | None
) -> None:
    model = HumanIntentModel.from_checkpoint(SHIPPED)
    if q_grid is not None:  # an intensity grid (HumanIntentModel(q_levels=...)): the same paths, more levels
        model = model._with_config({"q_levels": [0.25, 1.0, 4.0], "future_intensity": q_grid, "base_mode": q_grid == "fitted"}, {})
    assert model.stationary
    goals = torch.tensor([[10.0, 0.0], [0.0, 10.0]]) if with_goals else None
    g = torch.Generator().manual_seed(num_agents)
    steps = 20
    velocity = torch.randn(num_agents, 1, 2, generator=g)
    velocity[0] *= 0.01  # a standing walker: the standing component carries weight
    t = torch.arange(steps, dtype=torch.float32)[None, :, None]
    walk = torch.randn(num_agents, 1, 2, generator=g) + 0.4 * t * velocity + 0.03 * torch.randn(num_agents, steps, 2, generator=g)
    walk[-1, 10] = float("nan")  # missing measurements: the masked path for the next obs_len steps
    walk[0, 14:16] = float("nan")
    tracker = HumanIntentTracker(model, num_agents=num_agents, horizon=horizon, goals=goals)
    W = model.obs_len
    for step in range(steps):
        gm = tracker.update(walk[:, step])
        window = walk[:, max(0, step + 1 - W) : step + 1]
        pad = torch.full((num_agents, W - window.shape[1], 2), float("nan"))
        ref = model.predict(torch.cat([pad, window], 1), horizon, goals)
        assert gm.dtype == torch.float32
        assert torch.equal(gm.logits, ref.logits), step
        assert torch.equal(gm.loc, ref.loc), step
        assert torch.equal(gm.block_covariance, ref.block_covariance), step


def test_cached_constants_are_dropped_with_the_model_dtype() -> None:
    model = HumanIntentModel.from_checkpoint(SHIPPED)
    obs = torch.cumsum(torch.tensor([[0.5, 0.1]]).expand(8, 2), 0)[None]
    before = model.predict(obs)
    assert model._const_cache and model._solve_cache
    model.to(torch.float64)  # a module move forgets every cache; the prediction is unchanged
    assert not model._const_cache and not model._solve_cache
    after = model.predict(obs)
    assert torch.equal(before.loc, after.loc) and torch.equal(before.block_covariance, after.block_covariance)


def test_kept_covariances_in_place_path_equals_the_differentiable_one() -> None:
    """The kept covariances are formed in place (one buffer at large B): with and without gradients the
    same bits, and both equal the closed form ``g_k C + beta_k tau tau^T`` with the standing
    component's covariance in its slots, written out here independently."""
    model = HumanIntentModel.from_checkpoint(SHIPPED)
    g = torch.Generator().manual_seed(0)
    B = 40
    v = torch.randn(B, 1, 2, dtype=torch.float64, generator=g)
    v[: B // 2] *= 0.01  # standing walkers: the standing component is kept
    obs = torch.cumsum(v.expand(B, 8, 2) * 0.4 + 0.02 * torch.randn(B, 8, 2, dtype=torch.float64, generator=g), 1)
    with torch.no_grad():
        base = model.base(obs, 12)
        assert base.log_evidence is not None
        odds, _, c_s = model.stationary_component(obs, base.log_evidence, 12)
        logw = model.with_standing_weight(model.mode_logits(base.features), odds, torch.zeros_like(odds))
        _, keep = model._prune(logw)
        fast = model._kept_covariances(base, keep, 12, c_s)
    assert bool((keep == model.num_modes).any()), "no standing component kept: the test would not cover its slots"
    with torch.enable_grad():
        slow = model._kept_covariances(base, keep, 12, c_s)
    assert slow.requires_grad and not fast.requires_grad
    assert torch.equal(fast, slow.detach())
    K = model.num_modes
    tau = model.future_times(12)
    with torch.no_grad():
        g_k = 1.0 + model.log_scale.exp()
        kick = model.log_kick.exp()
        for b in range(B):
            for j, k in enumerate(keep[b].tolist()):
                if k == K:
                    want = c_s[b]
                else:
                    beta = kick[k, 0] + kick[k, 1] * base.frame.speed[b] ** 2
                    want = g_k[k] * base.cov[b] + beta * torch.outer(tau, tau)
                torch.testing.assert_close(fast[b, j], want, rtol=1e-12, atol=1e-15)


def test_the_tracker_learns_the_sensor_s_noise_prior() -> None:
    """``learn_noise_prior``: agents walking with 1 cm measurement noise; every ``prior_every`` steps
    the full windows add their level posteriors to the prior, each update predicts as
    ``model.with_noise_prior(tracker.noise_prior)`` bit for bit, the prior finds the sensor's noise,
    and an agent that has just appeared (two points) is predicted closer to its path than under the
    uniform prior. Off by default: the model itself."""
    from gsc_torch.models import integrated_wiener_covariance

    model = HumanIntentModel.from_checkpoint(SHIPPED)
    B, steps = 40, 30
    t = torch.arange(steps + 12, dtype=torch.float64) * model.dt
    K = integrated_wiener_covariance(t, t, 0.05, 0.0, 1.0, t[0]) + 1e-9 * torch.eye(steps + 12, dtype=torch.float64)
    g = torch.Generator().manual_seed(7)
    clean = torch.linalg.cholesky(K) @ torch.randn(B, steps + 12, 2, generator=g, dtype=torch.float64)
    noisy = clean + 0.01 * torch.randn(clean.shape, generator=g, dtype=torch.float64)
    walk, new = noisy[:32, :steps], noisy[32:, :steps].clone()  # eight more agents: seen at two points only
    new[:, : steps - 2] = float("nan")
    B = 32
    learner = HumanIntentTracker(model, num_agents=B, learn_noise_prior=True, prior_every=5, dtype=torch.float64)
    plain = HumanIntentTracker(model, num_agents=B, dtype=torch.float64)
    assert learner.noise_prior is None and plain.noise_prior is None
    W = model.obs_len
    for step in range(steps):
        gm, ref_plain = learner.update(walk[:, step]), plain.update(walk[:, step])
        window = walk[:, max(0, step + 1 - W) : step + 1]
        obs = torch.cat([torch.full((B, W - window.shape[1], 2), float("nan"), dtype=torch.float64), window], 1)
        ref = model if learner.noise_prior is None else model.with_noise_prior(learner.noise_prior)
        expect = ref.predict(obs)
        assert torch.equal(gm.loc, expect.loc) and torch.equal(gm.block_covariance, expect.block_covariance), step
        assert torch.equal(ref_plain.loc, model.predict(obs).loc)
        if step + 1 < 5 * math.ceil(W / 5):
            assert learner.noise_prior is None  # no full window pooled yet
    prior = learner.noise_prior
    assert prior is not None and learner.pooled_windows > 0
    r = torch.tensor(model.r_levels, dtype=torch.float64)
    assert float(r[prior.argmax()]) == 1e-4 and float(prior[r >= 4e-3].sum()) < 0.05, prior  # the sensor's sd 1 cm
    fut = clean[32:, steps:]
    ade = lambda m: float((m.base(new[:, -W:], 12).mean - fut).norm(dim=-1).mean())  # noqa: E731
    with torch.no_grad():
        assert ade(learner.model) < 0.96 * ade(model), (ade(learner.model), ade(model))
    learner.reset()
    assert learner.noise_prior is not None  # the sensor's, kept
    learner.reset_noise_prior()
    assert learner.noise_prior is None and learner.model is model
    with pytest.raises(ValueError, match="prior_every"):
        HumanIntentTracker(model, prior_every=0)
