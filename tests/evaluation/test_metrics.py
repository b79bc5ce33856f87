"""Evaluation metrics against hand-computed values and closed forms."""

from __future__ import annotations

import math

import pytest
import torch

from gsc_torch import GaussianMixture, delta_product
from gsc_torch.evaluation.metrics import (
    MetricConfig,
    clearance,
    coefficient_ratio,
    frozen,
    intention_ambiguity,
    mean_interval,
    min_person_distance,
    path_metrics,
    time_to_goal,
    wilson_interval,
)

D64 = torch.float64


def straight(n: int = 5, step: float = 1.0) -> torch.Tensor:
    """(1 x (n+1) x 2): along +x from the origin."""
    x = step * torch.arange(n + 1, dtype=D64)
    return torch.stack([x, torch.zeros_like(x)], -1)[None]


def test_clearance_person_point_and_radius():
    path = straight()
    people = torch.full((1, 6, 1, 2), float("nan"), dtype=D64)
    people[0, 2, 0] = torch.tensor([2.0, 0.5])  # present at one time only: a point check
    c = clearance(path, people, person_radius=0.35, platform_radius=0.0)
    assert math.isclose(float(c), 0.5 - 0.35, abs_tol=1e-12)
    assert float(clearance(path, people, person_radius=0.6, platform_radius=0.0)) < 0  # collision at 0.6 m


def test_clearance_moving_person_cannot_tunnel():
    """Platform along +x at 1 m/step, a person crossing downwards: they meet between waypoints."""
    path = straight()
    people = torch.full((1, 6, 1, 2), float("nan"), dtype=D64)
    people[0, 2, 0] = torch.tensor([2.5, 0.5])
    people[0, 3, 0] = torch.tensor([2.5, -0.5])  # at the half step both are at (2.5, 0)
    c = clearance(path, people, person_radius=0.3, platform_radius=0.0)
    assert math.isclose(float(c), -0.3, abs_tol=1e-12)
    # at the waypoints alone the distances would be |(2,0)-(2.5,.5)| = |(3,0)-(2.5,-.5)| = 0.707
    assert math.isclose(float((path[0, 2] - people[0, 2, 0]).norm()), math.sqrt(0.5))


def test_clearance_static_obstacle_segment():
    path = straight(n=2, step=2.0)  # waypoints at x = 0, 2, 4: the obstacle at x = 1 lies between
    obst = torch.tensor([[[1.0, 0.7]]], dtype=D64)
    c = clearance(path, None, obst, torch.tensor([[0.25]], dtype=D64), person_radius=0.35, platform_radius=0.3)
    assert math.isclose(float(c), 0.7 - 0.25 - 0.3, abs_tol=1e-12)


def test_mean_distance_time_to_goal_and_length_ratio():
    path = straight(4)  # 0..4 along x
    ref = path.clone()
    ref[..., 1] = 1.0  # 1 m to the left at every time
    ref[0, 0] = path[0, 0]
    cfg = MetricConfig(goal_radius=0.5)
    m = path_metrics(path, **_kw(ref, torch.tensor([[4.0, 0.0]], dtype=D64), dt=0.5, config=cfg))
    assert math.isclose(float(m.mean_dist_human), 1.0)
    # the goal radius 0.5 is crossed at x = 3.5, half way between waypoints 3 and 4: t = 3.5 * 0.5 s
    assert math.isclose(float(m.time_to_destination), 1.75)
    assert math.isclose(float(m.progress), 4.0)  # from 4 m to 0 m away
    # the human's path: from the start (0, 0) up to (1, 1), then 3 m along y = 1
    assert math.isclose(float(m.path_length_ratio), 4.0 / (math.sqrt(2.0) + 3.0))
    assert not bool(m.collision) and not bool(m.freeze) and not bool(m.failure)


def test_time_to_goal_never_is_nan():
    path = straight(3)
    assert math.isnan(float(time_to_goal(path, torch.tensor([[10.0, 0.0]], dtype=D64), 0.4, 0.5)))


def _kw(reference, destination, **over):
    cfg = MetricConfig()
    kw = dict(
        reference=reference,
        destination=destination,
        dt=0.4,
        people=None,
        obstacles=None,
        obstacle_radii=None,
        free_path=torch.tensor([True]),
        human_collision=torch.tensor([False]),
        config=cfg,
    )
    kw.update(over)
    return kw


def test_a_frozen_platform_freezes_only_when_the_operator_wanted_to_move_and_could():
    hold = torch.zeros(1, 13, 2, dtype=D64)  # stays in place for 4.8 s
    walk = straight(12, 0.5)  # the human walks at 1.25 m/s
    far = torch.tensor([[20.0, 0.0]], dtype=D64)
    f = dict(freeze_time=2.0, freeze_speed=0.1, goal_radius=0.5)
    assert bool(frozen(hold, walk, far, 0.4, **f))
    assert not bool(frozen(walk, walk, far, 0.4, **f))
    # the human stood still too: stopping with them is not a freeze
    assert not bool(frozen(hold, hold, far, 0.4, **f))
    assert bool(path_metrics(hold, **_kw(walk, far)).freeze)
    assert bool(path_metrics(hold, **_kw(walk, far)).failure)
    # no collision-free path existed: holding is not a freeze either
    assert not bool(path_metrics(hold, **_kw(walk, far, free_path=torch.tensor([False]))).freeze)


def test_overshooting_or_passing_the_destination_is_never_a_freeze():
    walk = straight(12, 0.5)  # 0 .. 6 m along x
    dest = torch.tensor([[3.0, 0.0]], dtype=D64)  # passed half-way: the distance to it grows again
    f = dict(freeze_time=2.0, freeze_speed=0.1, goal_radius=0.5)
    assert not bool(frozen(walk, walk, dest, 0.4, **f))
    # reaching the destination, then stopping there, is not a freeze
    arrive = walk.clone()
    arrive[0, 7:] = arrive[0, 6]  # at x = 3 from step 6 on
    assert not bool(frozen(arrive, walk, dest, 0.4, **f))
    # stopping 2 m short of it is
    short = walk.clone()
    short[0, 3:] = short[0, 2]
    assert bool(frozen(short, walk, dest, 0.4, **f))


def test_excess_collisions_are_zero_for_the_recorded_path_itself():
    walk = straight(6, 0.5)
    people = torch.full((1, 7, 1, 2), float("nan"), dtype=D64)
    people[0, :, 0] = walk[0] + torch.tensor([0.0, 0.2], dtype=D64)  # a companion 0.2 m beside the walker
    d = min_person_distance(walk, people)
    assert math.isclose(float(d), 0.2, abs_tol=1e-12)
    human_collision = d < 0.35
    m = path_metrics(walk, **_kw(walk, torch.tensor([[9.0, 0.0]], dtype=D64), people=people, human_collision=human_collision))
    assert bool(m.collision) and not bool(m.excess_collision) and not bool(m.failure)
    # another path that meets the companion while the human did not collide counts
    other = walk + torch.tensor([0.0, 0.3], dtype=D64)
    m2 = path_metrics(other, **_kw(walk, torch.tensor([[9.0, 0.0]], dtype=D64), people=people, human_collision=torch.tensor([False])))
    assert bool(m2.collision) and bool(m2.excess_collision) and bool(m2.failure)


def test_metric_config_checks_its_keys():
    for bad in (
        dict(freeze_time=0.0),
        dict(freeze_speed=-1.0),
        dict(collision_radii=[]),
        dict(collision_radii=[0.3, -1]),
        dict(bootstrap_samples=0),
        dict(person_radius=float("nan")),
    ):
        with pytest.raises(ValueError, match="metrics."):
            MetricConfig(**bad)


@pytest.mark.parametrize("k,n", [(0, 10), (3, 10), (10, 10), (17, 250)])
def test_wilson_interval_closed_form(k, n):
    z = 1.959963984540054
    p = k / n
    centre = (p + z**2 / (2 * n)) / (1 + z**2 / n)
    half = z / (1 + z**2 / n) * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2))
    lo, hi = wilson_interval(k, n)
    assert math.isclose(lo, max(0.0, centre - half), abs_tol=1e-12)
    assert math.isclose(hi, min(1.0, centre + half), abs_tol=1e-12)
    # 0 of 10 -> [0, z^2/(n+z^2)], the textbook form of the upper Wilson limit at p = 0
    if k == 0:
        assert math.isclose(hi, z**2 / (n + z**2), rel_tol=1e-12)


def test_mean_interval():
    m, h, n = mean_interval([1.0, 2.0, 3.0, None, float("nan")])
    assert (m, n) == (2.0, 3)
    assert math.isclose(h, 1.959963984540054 * 1.0 / math.sqrt(3))


def _two_by_two(wh, wr, mu_h, mu_r, var=0.1):
    cov = var * torch.eye(2, dtype=D64).expand(2, 2, 2)
    h = GaussianMixture(torch.tensor(wh, dtype=D64).log(), torch.tensor(mu_h, dtype=D64), cov)
    r = GaussianMixture(torch.tensor(wr, dtype=D64).log(), torch.tensor(mu_r, dtype=D64), cov)
    return h, r


def test_coefficient_ratio_fig5_closed_form():
    """Fig. 5 in 2-D: the ratio is (c_LR + c_RL) / (c_LL + c_RR) with c = Z^-1 w w."""
    L, R = [-1.0, 1.0], [1.0, 1.0]
    h, r = _two_by_two([0.8, 0.2], [0.4, 0.6], [L, R], [L, R])
    zlr = math.exp(-0.5 * 4.0 / 0.2)  # |L - R|^2 = 4, S = 0.2 I
    expected = (0.8 * 0.6 * zlr + 0.2 * 0.4 * zlr) / (0.8 * 0.4 + 0.2 * 0.6)
    assert math.isclose(float(coefficient_ratio(h, r, "paper")), expected, rel_tol=1e-10)
    assert math.isclose(float(coefficient_ratio(h, r, "agreement")), 2 * zlr / 2, rel_tol=1e-10)
    # "normalized": the exact product constants, equal covariances -> same ratio as "paper"
    assert math.isclose(float(coefficient_ratio(h, r, "normalized")), expected, rel_tol=1e-10)


def test_coefficient_ratio_uses_the_optimal_assignment_not_the_index():
    """Robot modes listed in the other order: the agreeing pairs are (0, 1) and (1, 0)."""
    L, R = [-1.0, 1.0], [1.0, 1.0]
    h, r = _two_by_two([0.8, 0.2], [0.6, 0.4], [L, R], [R, L])
    h2, r2 = _two_by_two([0.8, 0.2], [0.4, 0.6], [L, R], [L, R])
    assert math.isclose(float(coefficient_ratio(h, r)), float(coefficient_ratio(h2, r2)), rel_tol=1e-10)
    # it matches the brute-force definition over the δ-product's coefficients
    c = delta_product(h, r, "paper").logits.exp().reshape(2, 2)
    assert math.isclose(float(coefficient_ratio(h, r)), float((c[0, 0] + c[1, 1]) / (c[0, 1] + c[1, 0])), rel_tol=1e-10)


def test_coefficient_ratio_single_mode_and_padding():
    cov = 0.1 * torch.eye(2, dtype=D64).expand(2, 2, 2)
    h = GaussianMixture(torch.tensor([0.0, float("-inf")], dtype=D64), torch.tensor([[0.0, 0.0], [9.0, 9.0]], dtype=D64), cov)
    r = GaussianMixture(torch.tensor([0.5, 0.5], dtype=D64).log(), torch.tensor([[0.0, 0.0], [1.0, 0.0]], dtype=D64), cov)
    # one valid human mode: one agreeable pair (with robot mode 0), one disagreeable
    expected = math.exp(-0.5 * 1.0 / 0.2)
    assert math.isclose(float(coefficient_ratio(h, r, "agreement")), expected, rel_tol=1e-10)


def test_intention_ambiguity_merges_near_duplicates():
    T = 3
    cov = 0.01 * torch.eye(2 * T, dtype=D64).expand(3, 2 * T, 2 * T)
    xs = torch.tensor([[0.0] * T + [1.0] * T, [0.1] * T + [1.0] * T, [3.0] * T + [1.0] * T], dtype=D64)
    w = torch.tensor([0.5, 0.3, 0.2], dtype=D64)
    m = GaussianMixture(w.log(), xs, cov)
    assert int(intention_ambiguity(m, weight=0.05, separation=0.5)) == 2  # modes 0 and 1 are one intention
    assert int(intention_ambiguity(m, weight=0.25, separation=0.5)) == 1  # mode 2 is negligible
    assert int(intention_ambiguity(m, weight=0.05, separation=0.05)) == 3


def test_coefficient_ratio_matches_the_mass_not_the_log_sum():
    """1-D, S = 1: A-X agree exactly (c = 1), B-Y barely (e^-40), the cross pairs at e^-10 each.

    The agreeable pairs are A-X and B-Y; a log-sum matching would pick the cross pairs (product
    e^-20 > e^-40) and call the strongest agreement "disagreeable".
    """
    cov = 0.5 * torch.ones(2, 1, 1, dtype=D64)  # S = 0.5 + 0.5 = 1: Z^-1 = exp(-d^2 / 2)
    a, b, x, y = 0.0, math.sqrt(20.0), 0.0, -math.sqrt(20.0)
    h = GaussianMixture(torch.tensor([0.5, 0.5], dtype=D64).log(), torch.tensor([[a], [b]], dtype=D64), cov)
    r = GaussianMixture(torch.tensor([0.5, 0.5], dtype=D64).log(), torch.tensor([[x], [y]], dtype=D64), cov)
    z = lambda d: math.exp(-0.5 * d * d)  # noqa: E731
    c_ax, c_ay, c_bx, c_by = z(a - x), z(a - y), z(b - x), z(b - y)
    assert c_ax * c_by < c_ay * c_bx
    expected = (c_ay + c_bx) / (c_ax + c_by)
    assert math.isclose(float(coefficient_ratio(h, r, "agreement")), expected, rel_tol=1e-10)
