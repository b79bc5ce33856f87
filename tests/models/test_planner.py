"""HomotopyPlanner: homotopy labels vs brute-force geometry, the Fig. 5 scene, batching, inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gsc_torch.models.planner import HomotopyPlanner, homotopy_signature


# ---------------------------------------------------------------------------------- helpers
def fig5_scene(dtype: torch.dtype = torch.float64, offset: float = 0.0):
    """Start, goal 5 m ahead, one obstacle (radius 0.5) half-way, ``offset`` to the left."""
    start = torch.zeros(1, 2, dtype=dtype)
    goal = torch.tensor([[5.0, 0.0]], dtype=dtype)
    obstacles = torch.tensor([[[2.5, offset]]], dtype=dtype)
    radii = torch.tensor([[0.5]], dtype=dtype)
    return start, goal, obstacles, radii


def min_segment_distance(paths: torch.Tensor, start: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
    """Brute force: smallest distance from ``centre (B x 2)`` to the polylines start -> paths."""
    full = torch.cat([start[:, None, None, :].expand(-1, paths.shape[1], 1, 2), paths], 2)
    a = full[:, :, :-1] - centre[:, None, None, :]
    b = full[:, :, 1:] - centre[:, None, None, :]
    seg = b - a
    t = (-(a * seg).sum(-1) / (seg * seg).sum(-1).clamp_min(1e-12)).clamp(0, 1)
    return (a + t[..., None] * seg).norm(dim=-1).amin(-1)


def point_in_polygon(point: np.ndarray, poly: np.ndarray) -> bool:
    """Even-odd ray casting."""
    x, y = point
    inside = False
    n = len(poly)
    for i in range(n):
        x1, y1 = poly[i]
        x2, y2 = poly[(i + 1) % n]
        if (y1 > y) != (y2 > y):
            xc = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
            if xc > x:
                inside = not inside
    return inside


def brute_force_side(path: np.ndarray, start: np.ndarray, goal: np.ndarray, o: np.ndarray) -> int:
    """+1 if the path start -> path -> goal passes left of ``o``, -1 right (simple paths).

    The straight line passes left of ``o`` iff ``o`` lies to its right; the path passes on the
    other side iff ``o`` lies inside the polygon enclosed by the path and the line.
    """
    d, r = goal - start, o - start
    line = 1 if d[0] * r[1] - d[1] * r[0] < 0 else -1
    poly = np.concatenate([start[None], path, goal[None]])
    return -line if point_in_polygon(o, poly) else line


# ---------------------------------------------------------------------------------- labels
def test_signature_matches_brute_force_geometry() -> None:
    rng = np.random.default_rng(0)
    T, n_paths, n_obs = 12, 40, 6
    paths, starts, goals, obstacles, expected = [], [], [], [], []
    for _ in range(n_paths):
        theta = rng.uniform(-math.pi, math.pi)
        R = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
        L = rng.uniform(3, 8)
        s = rng.normal(size=2) * 3
        tau = np.arange(1, T + 1) / (T + 1)
        amp = rng.choice([-1, 1]) * rng.uniform(0.5, 2.5)
        local = np.stack([L * tau, amp * np.sin(math.pi * tau)], -1)  # a one-signed bump: a simple path
        path = s + local @ R.T
        g = s + np.array([L, 0.0]) @ R.T
        obs, exp = [], []
        while len(obs) < n_obs:
            ol = np.array([rng.uniform(0.05, 0.95) * L, rng.uniform(-3, 3)])
            # keep the point clearly off the path and the line
            bump_y = amp * math.sin(math.pi * ol[0] / L)
            if abs(ol[1]) < 0.2 or abs(ol[1] - bump_y) < 0.2:
                continue
            o = s + ol @ R.T
            obs.append(o)
            exp.append(brute_force_side(path, s, g, o))
        paths.append(path)
        starts.append(s)
        goals.append(g)
        obstacles.append(np.stack(obs))
        expected.append(exp)
    t = lambda a: torch.tensor(np.stack(a), dtype=torch.float64)  # noqa: E731
    sig = homotopy_signature(t(paths)[:, None], t(starts), t(goals), t(obstacles))
    assert sig.dtype == torch.int8 and sig.shape == (n_paths, 1, n_obs)
    assert torch.equal(sig[:, 0], torch.tensor(expected, dtype=torch.int8))
    assert set(np.unique(expected).tolist()) == {-1, 1}


def test_signature_left_right_of_a_point_and_padding() -> None:
    T = 10
    x = torch.linspace(0.5, 5.0, T, dtype=torch.float64)
    bump = torch.sin(math.pi * x / 5.0)
    left = torch.stack([x, bump], -1)  # passes above (left of) the origin-line obstacle
    right = torch.stack([x, -bump], -1)
    start = torch.zeros(1, 2, dtype=torch.float64)
    goal = torch.tensor([[5.0, 0.0]], dtype=torch.float64)
    obs = torch.tensor([[[2.5, 0.0], [float("nan"), float("nan")], [2.5, 6.0], [2.5, 50.0]]], dtype=torch.float64)
    sig = homotopy_signature(torch.stack([left, right])[None], start, goal, obs)
    assert sig[0, :, 0].tolist() == [1, -1]
    assert sig[0, :, 1].tolist() == [0, 0]  # padding
    assert sig[0, :, 2].tolist() == [-1, -1]  # on the left: both pass it on its right
    assert sig[0, :, 3].tolist() == [0, 0]  # so far that neither goes "around" it (min_winding)


def test_crowd_signature_head_on() -> None:
    # a person walking towards the robot; the robot's path sidesteps to the left
    T, dt = 12, 0.4
    t = torch.arange(1, T + 1, dtype=torch.float64) * dt
    person = torch.stack([8.0 - t, torch.zeros(T, dtype=torch.float64)], -1)[None, :, None, :]
    x = 1.2 * t
    side = 0.8 * torch.sin(math.pi * t / t[-1])
    path = torch.stack([torch.stack([x, side], -1), torch.stack([x, -side], -1)])[None]
    start = torch.zeros(1, 2, dtype=torch.float64)
    goal = torch.tensor([[14.4, 0.0]], dtype=torch.float64)
    sig = homotopy_signature(path, start, goal, crowd=person)
    assert sig[0, :, 0].tolist() == [1, -1]


# ---------------------------------------------------------------------------------- Fig. 5
def test_fig5_two_classes_left_and_right_collision_free() -> None:
    start, goal, obs, radii = fig5_scene()
    out = HomotopyPlanner()(start, goal, obs, radii)
    assert out.valid.tolist() == [[True, True, False, False]]
    assert sorted(out.signatures[0, :2, 0].tolist()) == [-1, 1]
    assert out.collision_free[0, :2].all()
    d = min_segment_distance(out.paths[:, :2], start, obs[:, 0])
    assert bool((d >= radii[0, 0]).all()), d
    assert torch.allclose(out.clearance[0, :2], d[0] - radii[0, 0], atol=1e-9)
    c = out.costs[0]
    assert bool(torch.isinf(c[2:]).all()) and bool(torch.isfinite(c[:2]).all())
    assert abs(float(c[0] - c[1])) < 0.03 * float(c[0])  # symmetric scene: equal costs
    # both paths reach the goal and respect the speed limit
    assert torch.allclose(out.paths[0, :2, -1], goal.expand(2, 2), atol=0.15)
    full = torch.cat([start[:, None, None].expand(1, 4, 1, 2), out.paths], 2)
    steps = (full[:, :, 1:] - full[:, :, :-1]).norm(dim=-1)
    assert float(steps.max()) <= 1.5 * 0.4 + 1e-9


@pytest.mark.parametrize("scene", ["shifted", "narrow"])
def test_longer_or_narrower_side_costs_more(scene: str) -> None:
    if scene == "shifted":  # obstacle shifted to the right: the right detour is longer
        start, goal, obs, radii = fig5_scene(offset=-0.3)
    else:  # a second obstacle on the right leaves a gap narrower than twice the clearance
        start, goal, _, _ = fig5_scene()
        obs = torch.tensor([[[2.5, 0.0], [2.5, -1.15]]], dtype=torch.float64)
        radii = torch.tensor([[0.5, 0.5]], dtype=torch.float64)
    out = HomotopyPlanner()(start, goal, obs, radii)
    sig = out.signatures[0, :, 0]
    left = int((sig == 1).nonzero()[0, 0])
    right = (sig == -1).nonzero()[:, 0]
    assert left == 0 and out.collision_free[0, 0]  # the left class is the cheapest
    assert bool((out.costs[0, right] > out.costs[0, left] + 0.02).all())


# ---------------------------------------------------------------------------------- batching
def _mixed_batch(dtype: torch.dtype = torch.float64):
    g = torch.Generator().manual_seed(3)
    B, M, T = 5, 4, 12
    start = torch.randn(B, 2, generator=g, dtype=dtype)
    goal = start + torch.tensor([6.0, 1.0], dtype=dtype) + torch.randn(B, 2, generator=g, dtype=dtype)
    u = torch.rand(B, M, 1, generator=g, dtype=dtype)
    lateral = torch.randn(B, M, 1, generator=g, dtype=dtype)
    d = goal - start
    n = torch.stack([-d[:, 1], d[:, 0]], -1) / d.norm(dim=-1, keepdim=True)
    obs = start[:, None] + u * d[:, None] + 0.8 * lateral * n[:, None]
    obs[1, 2:] = float("nan")  # padding
    obs[3] = float("nan")  # no obstacles at all
    radii = 0.3 + 0.3 * torch.rand(B, M, generator=g, dtype=dtype)
    t = torch.arange(1, T + 1, dtype=dtype) * 0.4
    crowd = goal[:, None, None] + torch.tensor([1.0, 0.0], dtype=dtype) - t[None, :, None, None] * d[:, None, None] / 4.8
    crowd = crowd + 0.3 * torch.randn(B, 1, 1, 2, generator=g, dtype=dtype)
    crowd[2] = float("nan")
    return start, goal, obs, radii, crowd


def test_batched_equals_per_problem_loop() -> None:
    start, goal, obs, radii, crowd = _mixed_batch()
    planner = HomotopyPlanner()
    batched = planner(start, goal, obs, radii, crowd=crowd, generator=torch.Generator().manual_seed(7))
    for b in range(start.shape[0]):
        one = planner(
            start[b : b + 1],
            goal[b : b + 1],
            obs[b : b + 1],
            radii[b : b + 1],
            crowd=crowd[b : b + 1],
            generator=torch.Generator().manual_seed(7),
        )
        assert torch.equal(one.valid[0], batched.valid[b])
        assert torch.equal(one.signatures[0], batched.signatures[b])
        assert torch.equal(one.collision_free[0], batched.collision_free[b])
        torch.testing.assert_close(one.paths[0], batched.paths[b], atol=1e-7, rtol=0)
        torch.testing.assert_close(one.costs[0], batched.costs[b], atol=1e-7, rtol=0)
        torch.testing.assert_close(one.sample_covariance[0], batched.sample_covariance[b], atol=1e-7, rtol=0)


def test_default_generator_is_deterministic() -> None:
    start, goal, obs, radii, crowd = _mixed_batch()
    a = HomotopyPlanner()(start, goal, obs, radii, crowd=crowd)
    b = HomotopyPlanner()(start, goal, obs, radii, crowd=crowd)
    assert torch.equal(a.paths, b.paths) and torch.equal(a.signatures, b.signatures)


def test_people_are_avoided_at_every_step() -> None:
    start, goal, obs, radii, crowd = _mixed_batch()
    planner = HomotopyPlanner()
    out = planner(start, goal, crowd=crowd, crowd_radii=0.5)
    present = ~torch.isnan(crowd[:, :, 0, 0])  # B T
    dist = (out.paths - crowd[:, None, :, 0, :]).norm(dim=-1)  # B P T
    ok = torch.where(present[:, None], dist >= 0.5, torch.ones_like(dist, dtype=torch.bool)).all(-1)
    assert bool((ok | ~out.collision_free).all())
    assert bool(out.collision_free[:, 0].all())
    assert bool((out.valid.sum(-1)[present.any(-1)] == 2).all())  # ahead of / behind the person


# ---------------------------------------------------------------------------------- edge cases
@pytest.mark.parametrize("kind", ["none", "all_padding", "far_away"])
def test_no_obstacles_single_straight_class(kind: str) -> None:
    start = torch.tensor([[1.0, 2.0], [0.0, 0.0]], dtype=torch.float64)
    goal = torch.tensor([[4.0, 6.0], [-3.0, 0.0]], dtype=torch.float64)
    if kind == "none":
        obs, radii = None, None
    elif kind == "all_padding":
        obs, radii = torch.full((2, 3, 2), float("nan"), dtype=torch.float64), 0.5
    else:
        obs, radii = torch.tensor([[[30.0, -30.0]], [[0.0, 40.0]]], dtype=torch.float64), 0.5
    out = HomotopyPlanner()(start, goal, obs, radii)
    assert out.valid.tolist() == [[True, False, False, False]] * 2
    assert bool(torch.isinf(out.costs[:, 1:]).all())
    assert bool((out.signatures == 0).all())
    assert bool(out.collision_free[:, 0].all())
    d = goal - start
    rel = out.paths[:, 0] - start[:, None]
    lateral = (rel[..., 0] * d[:, None, 1] - rel[..., 1] * d[:, None, 0]) / d.norm(dim=-1, keepdim=True)
    assert bool((lateral.abs().amax(-1) < 0.01 * d.norm(dim=-1)).all())  # straight, within 1 %
    assert torch.allclose(out.paths[:, 0, -1], goal, atol=0.05)
    assert out.num_samples[:, 0].tolist() == [HomotopyPlanner().num_candidates] * 2


def test_start_equals_goal_stays_put() -> None:
    start = torch.tensor([[1.0, 1.0]], dtype=torch.float64)
    out = HomotopyPlanner()(start, start.clone())
    assert out.valid.sum() == 1
    assert float((out.paths[0, 0] - start).norm(dim=-1).max()) < 0.05


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_dtype_follows_inputs(dtype: torch.dtype) -> None:
    start, goal, obs, radii = fig5_scene(dtype)
    out = HomotopyPlanner()(start, goal, obs, radii)
    for name in ("paths", "costs", "clearance", "sample_mean", "sample_covariance", "candidates"):
        assert getattr(out, name).dtype == dtype, name
    assert out.signatures.dtype == torch.int8 and out.collision_free.dtype == torch.bool
    assert out.valid.sum() == 2 and out.collision_free[0, :2].all()


def _bad(**kw):
    start, goal, obs, radii = fig5_scene()
    args = dict(start=start, goal=goal, obstacles=obs, radii=radii)
    args.update(kw)
    return args


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(start=torch.tensor([[float("nan"), 0.0]], dtype=torch.float64)), "start"),
        (dict(start=torch.zeros(2, dtype=torch.float64)), "start"),
        (dict(start=torch.zeros(1, 2, dtype=torch.int64)), "start"),
        (dict(goal=torch.zeros(1, 3, dtype=torch.float64)), "goal"),
        (dict(goal=torch.tensor([[float("inf"), 0.0]], dtype=torch.float64)), "goal"),
        (dict(goal=torch.zeros(1, 2, dtype=torch.float32)), "goal"),
        (dict(obstacles=torch.zeros(1, 2, dtype=torch.float64)), "obstacles"),
        (dict(obstacles=torch.zeros(1, 1, 2, dtype=torch.float32)), "obstacles"),
        (dict(radii=torch.tensor([[-1.0]], dtype=torch.float64)), "radii"),
        (dict(radii=torch.ones(1, 3, dtype=torch.float64)), "radii"),
        (dict(crowd=torch.zeros(1, 5, 1, 2, dtype=torch.float64)), "crowd"),
    ],
)
def test_bad_inputs_name_the_argument(kwargs: dict, match: str) -> None:
    args = _bad(**kwargs)
    with pytest.raises(ValueError, match=match):
        HomotopyPlanner()(args.pop("start"), args.pop("goal"), args.pop("obstacles"), args.pop("radii"), **args)


def test_bad_constructor_arguments() -> None:
    with pytest.raises(ValueError, match="horizon"):
        HomotopyPlanner(horizon=0)
    with pytest.raises(ValueError, match="max_speed"):
        HomotopyPlanner(max_speed=0.0)


# ---------------------------------------------------------------------------------- internals
@pytest.mark.parametrize("people", [True, False])
def test_analytic_gradient_matches_finite_differences(people: bool) -> None:
    start, goal, obs, radii, crowd = _mixed_batch()
    crowd = crowd if people else None
    planner = HomotopyPlanner(clearance=0.4)
    o, r, c, cr = planner._validate(start, goal, obs, radii, crowd, None)
    pb = planner._problem(start, goal, o, r, c, cr)
    z = planner._initial(pb, None).permute(3, 0, 2, 1).contiguous()
    z = z + 0.05 * torch.randn(z.shape, dtype=z.dtype, generator=torch.Generator().manual_seed(0))
    _, _, g = planner._evaluate(z.clone(), pb, grad=True)
    assert g is not None
    v = torch.randn(z.shape, dtype=z.dtype, generator=torch.Generator().manual_seed(1))
    eps = 1e-6
    cp, _, _ = planner._evaluate(z + eps * v, pb)
    cm, _, _ = planner._evaluate(z - eps * v, pb)
    fd = (cp - cm) / (2 * eps)
    an = (g * v).sum((0, 2))
    assert float((fd - an).abs().max()) <= 1e-5 * float(an.abs().max())


@pytest.mark.parametrize("people", [True, False])
def test_a_reused_workspace_gives_the_values_of_fresh_tensors(people: bool) -> None:
    from gsc_torch.buffers import Workspace

    start, goal, obs, radii, crowd = _mixed_batch()
    planner = HomotopyPlanner(clearance=0.4)
    o, r, c, cr = planner._validate(start, goal, obs, radii, crowd if people else None, None)
    pb = planner._problem(start, goal, o, r, c, cr)
    z = planner._initial(pb, None).permute(3, 0, 2, 1).contiguous()
    ws = Workspace(z.dtype, z.device)
    for grad in (True, False):
        planner._evaluate(z + 0.3, pb, grad=grad, ws=ws)  # the buffers hold another path's values
        reused = planner._evaluate(z, pb, grad=grad, ws=ws)
        fresh = planner._evaluate(z, pb, grad=grad)
        for a, b in zip(reused, fresh):
            assert (a is None and b is None) or torch.equal(a, b)
