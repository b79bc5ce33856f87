"""RobotIntentModel: planner classes as a valid GP mixture, kernel learning, checkpoints, Fig. 5 GSC."""

from __future__ import annotations

import io

import pytest
import torch

from gsc_torch import GaussianMixture, GSCArbiter, MixtureLinearBlendArbiter, unflatten_trajectory
from gsc_torch.models import HomotopyPlanner, RobotIntentModel, homotopy_signature, rbf_time_covariance


def fig5_scene(dtype: torch.dtype = torch.float64, offset: float = 0.0, batch: int = 1):
    start = torch.zeros(batch, 2, dtype=dtype)
    goal = torch.tensor([[5.0, 0.0]], dtype=dtype).expand(batch, 2).clone()
    obstacles = torch.tensor([[[2.5, offset]]], dtype=dtype).expand(batch, 1, 2).clone()
    radii = torch.full((batch, 1), 0.5, dtype=dtype)
    return start, goal, obstacles, radii


def segment_min_distance(path: torch.Tensor, start: torch.Tensor, centre: torch.Tensor) -> float:
    full = torch.cat([start[None], path])
    a, b = full[:-1] - centre, full[1:] - centre
    seg = b - a
    t = (-(a * seg).sum(-1) / (seg * seg).sum(-1).clamp_min(1e-12)).clamp(0, 1)
    return float((a + t[:, None] * seg).norm(dim=-1).min())


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_fig5_mixture_is_valid(dtype: torch.dtype) -> None:
    model = RobotIntentModel(HomotopyPlanner())
    start, goal, obs, radii = fig5_scene(dtype, batch=3)
    plan = model.plan(start, goal, obs, radii)
    gm = model.mixture(plan)
    T = model.planner.horizon
    assert isinstance(gm, GaussianMixture)
    assert gm.batch_shape == (3,) and gm.num_components == model.planner.max_classes and gm.event_size == 2 * T
    assert gm.dtype == dtype and gm.num_blocks == 2
    assert gm.num_active.tolist() == [2, 2, 2]
    torch.testing.assert_close(gm.weights.sum(-1), torch.ones(3, dtype=dtype))
    assert bool((gm.weights[:, 2:] == 0).all())
    # symmetric scene: roughly equal weights for left and right
    assert bool(((gm.weights[:, :2] - 0.5).abs() < 0.2).all())
    # means are the planner's best paths, channel-major
    torch.testing.assert_close(unflatten_trajectory(gm.loc[:, :2]), plan.paths[:, :2])
    # positive definite blocks; variance grows away from the known start
    cov = gm.block_covariance[:, :2]
    assert bool((torch.linalg.eigvalsh(cov.double()) > 0).all())
    var = cov.diagonal(dim1=-2, dim2=-1)
    assert bool((var[..., -1] > 5 * var[..., 0]).all())
    assert bool(torch.isfinite(gm.log_prob(gm.loc[:, 0])).all())


def test_longer_side_gets_lower_weight() -> None:
    model = RobotIntentModel(HomotopyPlanner())
    plan = model.plan(*fig5_scene(offset=-0.3))  # obstacle to the right: the right way is longer
    gm = model.mixture(plan)
    sig = plan.signatures[0, :2, 0]
    w_left, w_right = gm.weights[0, :2][sig == 1], gm.weights[0, :2][sig == -1]
    assert float(w_left) > float(w_right) + 0.1
    # weights are softmax(-cost / temperature) over the valid, collision-free classes
    expect = torch.softmax(-plan.costs[0, :2] / model.temperature, -1)
    torch.testing.assert_close(gm.weights[0, :2], expect)


def test_collision_classes_pruned_or_downweighted() -> None:
    model = RobotIntentModel(HomotopyPlanner())
    plan = model.plan(*fig5_scene())
    hit = plan._replace(collision_free=torch.tensor([[False, True, False, False]]))
    gm = model.mixture(hit)
    assert float(gm.weights[0, 0]) == 0.0 and float(gm.weights[0, 1]) == pytest.approx(1.0)
    soft = RobotIntentModel(model.planner, collision="downweight", collision_penalty=2.0).mixture(hit)
    ref = torch.log_softmax(-plan.costs[0, :2] / model.temperature - torch.tensor([2.0, 0.0], dtype=torch.float64), -1)
    torch.testing.assert_close(soft.log_weights[0, :2], ref)
    # every class collides: nothing is pruned (the mixture stays valid)
    allhit = plan._replace(collision_free=torch.zeros(1, 4, dtype=torch.bool))
    assert int(model.mixture(allhit).num_active) == 2


def test_no_obstacles_single_component() -> None:
    model = RobotIntentModel(HomotopyPlanner())
    gm = model(torch.zeros(2, 2), torch.tensor([[3.0, 4.0], [-2.0, 1.0]]))
    assert gm.num_active.tolist() == [1, 1]
    assert bool(torch.isneginf(gm.logits[:, 1:]).all())
    torch.testing.assert_close(gm.weights[:, 0], torch.ones(2))


def test_prior_covariance_shapes_and_conditioning() -> None:
    model = RobotIntentModel(HomotopyPlanner(horizon=8, dt=0.5), lengthscale=1.0, outputscale=0.2, noise=1e-3)
    K = model.prior_covariance(torch.float32)
    assert K.shape == (8, 8) and K.dtype == torch.float32
    assert bool((torch.linalg.eigvalsh(K.double()) > 0).all())
    free = rbf_time_covariance(model.planner.times, 1.0, 0.2, 1e-3)
    torch.testing.assert_close(free.diagonal(), torch.full((8,), 0.201, dtype=torch.float64))
    assert bool((K.diagonal()[1:] >= K.diagonal()[:-1]).all())  # uncertainty grows with time


def test_fit_kernel_recovers_lengthscale() -> None:
    planner = HomotopyPlanner(horizon=12, dt=0.4)
    true_ls, true_os, true_noise = 1.2, 0.3, 1e-3
    K = rbf_time_covariance(planner.times, true_ls, true_os, true_noise)
    L = torch.linalg.cholesky(K)
    g = torch.Generator().manual_seed(0)
    N = 40
    resid = (L @ torch.randn(N, 2, 12, 1, generator=g, dtype=torch.float64)).squeeze(-1).transpose(1, 2)
    model = RobotIntentModel(planner, lengthscale=0.5, outputscale=1.0)
    # residuals around given predictions
    preds = torch.randn(N, 1, 2, generator=g, dtype=torch.float64) + planner.times[None, :, None]
    fit = model.fit_kernel(preds + resid, preds, iterations=80)
    assert abs(fit["lengthscale"] - true_ls) < 0.2 * true_ls
    assert abs(fit["outputscale"] - true_os) < 0.35 * true_os
    assert float(model.lengthscale) == pytest.approx(fit["lengthscale"])
    # raw trajectories: the straight-line part (offset + velocity) is integrated out
    trend = 3 * torch.randn(N, 1, 2, generator=g, dtype=torch.float64)
    trend = trend + torch.randn(N, 1, 2, generator=g, dtype=torch.float64) * planner.times[None, :, None]
    fit = model.fit_kernel((trend + resid).float(), iterations=80)
    assert abs(fit["lengthscale"] - true_ls) < 0.2 * true_ls


def test_fit_kernel_bad_inputs() -> None:
    model = RobotIntentModel(HomotopyPlanner())
    with pytest.raises(ValueError, match="trajectories"):
        model.fit_kernel(torch.zeros(4, 12))
    with pytest.raises(ValueError, match="predictions"):
        model.fit_kernel(torch.zeros(4, 12, 2), torch.zeros(4, 11, 2))
    with pytest.raises(ValueError, match="times"):
        model.fit_kernel(torch.zeros(4, 7, 2))


def test_state_dict_roundtrip_weights_only() -> None:
    model = RobotIntentModel(HomotopyPlanner(), temperature=0.2, lengthscale=0.9, outputscale=0.05, noise=2e-4)
    buf = io.BytesIO()
    torch.save(model.state_dict(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    assert set(state) == {"temperature", "lengthscale", "outputscale", "noise", "prior_count", "collision_penalty"}
    fresh = RobotIntentModel(HomotopyPlanner())
    fresh.load_state_dict(state)
    scene = fig5_scene()
    a, b = model(*scene), fresh(*scene)
    torch.testing.assert_close(a.logits, b.logits)
    torch.testing.assert_close(a.block_covariance, b.block_covariance)


def test_bad_model_arguments() -> None:
    with pytest.raises(ValueError, match="temperature"):
        RobotIntentModel(temperature=0.0)
    with pytest.raises(ValueError, match="collision"):
        RobotIntentModel(collision="ignore")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="start"):
        RobotIntentModel()(torch.tensor([[float("nan"), 0.0]]), torch.zeros(1, 2))


def test_fig5_gsc_goes_left_blending_hits_the_obstacle() -> None:
    """Paper Fig. 5: human 0.8 left / 0.2 right, robot 0.4 left / 0.6 right."""
    model = RobotIntentModel(HomotopyPlanner())
    start, goal, obs, radii = fig5_scene()
    plan = model.plan(start, goal, obs, radii)
    robot = model.mixture(plan)
    sig = plan.signatures[0, :, 0]
    left, right = int((sig == 1).nonzero()[0, 0]), int((sig == -1).nonzero()[0, 0])
    w = torch.zeros(1, robot.num_components, dtype=torch.float64)
    w[0, left], w[0, right] = 0.4, 0.6
    robot = GaussianMixture(w.log(), robot.loc, block_covariance=robot.block_covariance)
    # the human's two intents: the same two ways around, slightly offset, own flexibility
    Kh = rbf_time_covariance(model.planner.times, 1.6, 0.1, 1e-4, condition_on_start=True)
    h_mean = torch.stack([plan.paths[0, left], plan.paths[0, right]])[None] + 0.05
    human = GaussianMixture.from_trajectories(
        torch.tensor([[0.8, 0.2]], dtype=torch.float64).log(), h_mean, Kh.expand(1, 2, 2, 12, 12)
    )
    gsc = GSCArbiter()(human, robot)
    assert not bool(gsc.stop)
    path = unflatten_trajectory(gsc.command)  # 1 x T x 2
    assert homotopy_signature(path[:, None], start, goal, obs)[0, 0, 0] == 1  # left
    assert segment_min_distance(path[0], start[0], obs[0, 0]) >= 0.5
    mlb = MixtureLinearBlendArbiter()(human, robot)
    blend = unflatten_trajectory(mlb.command)
    assert segment_min_distance(blend[0], start[0], obs[0, 0]) < 0.5  # through the obstacle
