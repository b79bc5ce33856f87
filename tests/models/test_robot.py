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
    human = GaussianMixture.from_trajectories(torch.tensor([[0.8, 0.2]], dtype=torch.float64).log(), h_mean, Kh.expand(1, 2, 2, 12, 12))
    gsc = GSCArbiter()(human, robot)
    assert not bool(gsc.stop)
    path = unflatten_trajectory(gsc.command)  # 1 x T x 2
    assert homotopy_signature(path[:, None], start, goal, obs)[0, 0, 0] == 1  # left
    assert segment_min_distance(path[0], start[0], obs[0, 0]) >= 0.5
    mlb = MixtureLinearBlendArbiter()(human, robot)
    blend = unflatten_trajectory(mlb.command)
    assert segment_min_distance(blend[0], start[0], obs[0, 0]) < 0.5  # through the obstacle


# ---------------------------------------------------------------------- fitting from recorded paths
def _crowd_problems(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``n`` problems: start 0, goal 6 m ahead, one standing person near the straight line."""
    g = torch.Generator().manual_seed(seed)
    start = torch.zeros(n, 2, dtype=torch.float64)
    goal = torch.tensor([6.0, 0.0], dtype=torch.float64).expand(n, 2).clone()
    person = torch.stack([torch.full((n,), 3.0, dtype=torch.float64), 0.6 * torch.rand(n, generator=g, dtype=torch.float64) - 0.3], -1)
    crowd = person[:, None, None, :].expand(n, 12, 1, 2).clone()
    return start, goal, crowd


def _anchored_residuals(times: torch.Tensor, n: int, ls: float, os_: float, noise: float, seed: int) -> torch.Tensor:
    K = rbf_time_covariance(times, ls, os_, noise, condition_on_start=True)
    L = torch.linalg.cholesky(K)
    z = torch.randn(n, 2, times.shape[0], 1, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return (L @ z).squeeze(-1).transpose(1, 2)  # n T 2


def test_fit_kernel_anchored_recovers_the_conditioned_prior() -> None:
    planner = HomotopyPlanner(horizon=12, dt=0.4)
    resid = _anchored_residuals(planner.times, 400, 1.0, 0.05, 1e-3, seed=3)
    model = RobotIntentModel(planner)
    preds = torch.zeros_like(resid)
    fit = model.fit_kernel(resid, preds, anchored=True)
    assert abs(fit["lengthscale"] - 1.0) < 0.1 and abs(fit["outputscale"] - 0.05) < 0.1 * 0.05
    assert abs(fit["noise"] - 1e-3) < 0.2e-3


def test_fit_temperature_recovers_the_class_temperature() -> None:
    model = RobotIntentModel(HomotopyPlanner(horizon=12, dt=0.4, num_candidates=8, iterations=10))
    start, goal, crowd = _crowd_problems(400, seed=1)
    with torch.no_grad():
        plan = model.plan(start, goal, crowd=crowd, generator=torch.Generator().manual_seed(0))
    assert int((plan.valid.sum(-1) >= 2).sum()) > 300
    true_tau = 0.4
    probs = model.class_logits(plan, true_tau).exp()
    chosen = torch.multinomial(probs, 1, generator=torch.Generator().manual_seed(2)).squeeze(-1)
    chosen[:5] = -1  # unmatched problems are skipped
    fit = model.fit_temperature(plan, chosen)
    assert abs(fit["temperature"] - true_tau) < 0.25 * true_tau, fit
    assert float(model.temperature) == pytest.approx(fit["temperature"])
    assert 0.0 < fit["cheapest_rate"] < 1.0 and fit["problems"] <= 395
    # every walker takes the cheapest class: the likelihood rises as tau -> 0; the fit stops at the bound
    cheapest = model.class_logits(plan, 1.0).argmax(-1)
    assert model.fit_temperature(plan, cheapest, bounds=(1e-3, 10.0))["temperature"] < 2e-3


def test_observed_class_is_the_side_the_path_passes() -> None:
    model = RobotIntentModel(HomotopyPlanner(horizon=12, dt=0.4))
    start, goal, obstacles, radii = fig5_scene(batch=2)
    plan = model.plan(start, goal, obstacles, radii, generator=torch.Generator().manual_seed(0))
    t = torch.linspace(0.5, 6.0, 12, dtype=torch.float64)
    bump = 1.2 * torch.sin(torch.pi * t / 6.0)
    left = torch.stack([t, bump], -1)
    right = torch.stack([t, -bump], -1)
    chosen = model.observed_class(plan, torch.stack([left, right]), start, goal, obstacles)
    sides = plan.signatures[torch.arange(2), chosen, 0].tolist()
    assert sides == [1, -1]


def test_robot_checkpoint_round_trip_and_named_errors(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from gsc_torch.models import CheckpointError
    from gsc_torch.models.robot_checkpoint import ROBOT_FORMAT, save_robot_checkpoint

    fitted = RobotIntentModel(HomotopyPlanner(), temperature=0.2, lengthscale=0.9, outputscale=0.05, noise=2e-4)
    path = save_robot_checkpoint(fitted, tmp_path / "robot.pt", meta={"train_scenes": ["hotel"]})
    state = torch.load(path, weights_only=True)
    assert state["format"] == ROBOT_FORMAT and state["planner"]["horizon"] == 12
    loaded = RobotIntentModel(HomotopyPlanner(), temperature=1.0, noise=0.5, checkpoint=path)
    for k in ("temperature", "lengthscale", "outputscale", "noise"):
        assert torch.equal(getattr(loaded, k), getattr(fitted, k)), k
    assert loaded.checkpoint_meta["train_scenes"] == ["hotel"]
    assert float(RobotIntentModel.from_checkpoint(path).lengthscale) == 0.9
    with pytest.raises(CheckpointError, match="missing.pt.*no such file"):
        RobotIntentModel(checkpoint=tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    with pytest.raises(CheckpointError, match="junk.pt.*cannot be read"):
        RobotIntentModel(checkpoint=tmp_path / "junk.pt")
    for name, bad, match in (
        ("format", {**state, "format": "gsc_torch.human_intent"}, "format"),
        ("version", {**state, "version": 7}, "unsupported version 7"),
        ("fitted", {k: v for k, v in state.items() if k != "fitted"}, "missing key 'fitted'"),
        ("negative", {**state, "fitted": {**state["fitted"], "noise": -1.0}}, r"fitted\['noise'\] must be a positive"),
        ("nan", {**state, "fitted": {**state["fitted"], "lengthscale": float("nan")}}, r"fitted\['lengthscale'\]"),
    ):
        p = tmp_path / f"{name}.pt"
        torch.save(bad, p)
        with pytest.raises(CheckpointError, match=match):
            RobotIntentModel(checkpoint=p)
