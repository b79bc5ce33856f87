"""Per-episode metrics of a shared path, and their aggregates with confidence intervals.

Shapes: ``B`` episodes, ``T`` waypoints, ``M`` people, ``N`` static obstacles. A *path* is
``(B x (T+1) x 2)``: the start (time ``t0``) followed by the ``T`` waypoints at
``t0 + k dt``, ``k = 1..T``. People are ``(B x (T+1) x M x 2)`` at the same times, NaN where a
person is not recorded (or is padding).

Definitions (thresholds in :class:`MetricConfig`, printed in every summary):

* **min_person_distance** — the smallest centre-to-centre distance between the path and any
  person (inf if no-one). Exact for the piecewise-linear motion between waypoints (both the
  platform and each person move linearly within a step), so a fast path cannot tunnel through
  someone between samples. A collision at *any* radius ``r`` is ``min_person_distance < r``:
  the records carry it, so the collision-radius sweep is recomputed from records alone.
* **collision** — ``min_person_distance < person_radius``, or closer than
  ``platform_radius + r_n`` to a static obstacle ``n`` of radius ``r_n``.
* **excess_collision** — a collision on an episode where the human's own recorded path does
  *not* collide (same window, same crowd). Against a replayed crowd that does not react, the
  recorded pedestrians themselves come within ``person_radius`` of someone (mostly the people
  they walk with); those contacts are not the arbiter's doing, and the recorded path has zero
  excess collisions by construction.
* **freeze** — the platform *freezes*: over some window of ``freeze_time`` seconds it moves
  less than ``freeze_speed · freeze_time`` metres *along its own path*, while (i) the human's
  recorded path over the same window moved at least that much (the operator wanted to move),
  (ii) the destination had not been reached by the window's start, and (iii) a free path
  exists for the episode (``free_path``: the human's recorded path, or one of the robot's mode
  means, is collision-free). Passing or overshooting a point is motion, never a freeze. A GSC
  stop therefore counts as a freeze exactly when the operator wanted to move and could have.
* **failure** — ``excess_collision or freeze``: the C column of Table I, with collisions the
  arbiter caused.
* **mean_dist_human** — Table I's μ: mean over the ``T`` waypoints of the distance between the
  shared path and the human's (recorded) path at the same time.
* **progress** — metres gained towards the destination over the episode
  (``|p_0 - g| - |p_T - g|``); **time_to_destination** — first time within ``goal_radius`` of it
  (linear interpolation between waypoints), NaN if never; ``reached_destination``.
* **path_length_ratio** — length of the shared path over the length of the human's path.
* **coef_ratio** — Table I's μ(Z_{i≠j}/Z_{i=j}) for general mode sets, see
  :func:`coefficient_ratio`.
* **modes_human / modes_robot** — distinct non-negligible intentions: modes with weight at least
  ``ambiguity_weight`` whose means are at least ``ambiguity_separation`` metres apart at some
  waypoint (:func:`intention_ambiguity`); **both_multimodal** — both sides have more than one:
  the paper's case.

Aggregates: rates with Wilson score intervals (:func:`wilson_interval`), means with normal
intervals ``mean ± z s / sqrt(n)`` (:func:`mean_interval`); paired comparisons between arbiters
in :mod:`gsc_torch.evaluation.stats`.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Literal, Protocol, Sequence

import torch

from .. import GaussianMixture, chi2_survival, unflatten_trajectory
from ..geometry import arc_length, closest_approach, point_segment_distance, polyline_length
from ..product import pair_coefficients

__all__ = [
    "MetricConfig",
    "PathMetrics",
    "path_metrics",
    "clearance",
    "min_person_distance",
    "frozen",
    "time_to_goal",
    "path_length",
    "coefficient_ratio",
    "pair_terms",
    "intention_ambiguity",
    "wilson_interval",
    "mean_interval",
]

CoefficientRule = Literal["paper", "normalized", "agreement"]


@dataclass
class MetricConfig:
    """Thresholds of the episode metrics and of the statistics (SI units).

    Args:
        person_radius: collision distance between the platform's centre and a person's (m).
        collision_radii: the collision-radius sweep of the summary (m); recomputed from the
            records' ``min_person_distance``.
        platform_radius: the platform's radius, added to each static obstacle's radius (m).
        freeze_time: a freeze must last this long (s).
        freeze_speed: moving slower than this along the path over ``freeze_time`` is a freeze
            (m/s).
        goal_radius: the destination is reached within this distance (m).
        ambiguity_weight: a mode with at least this weight is non-negligible.
        ambiguity_separation: two non-negligible modes are distinct intentions when their means
            are at least this far apart at some waypoint (m).
        ratio_coefficient: coefficients summed by :func:`coefficient_ratio`: ``"paper"``
            (``Z_ij^-1 w_i w_j``, default), ``"normalized"`` (the exact δ-product constants) or
            ``"agreement"`` (``Z_ij^-1`` alone, the symbol of Table I's column).
        confidence: level of every confidence interval.
        bootstrap_samples: replicates of the pedestrian-clustered bootstrap.
        bootstrap_seed: seed of the bootstrap replicates.
    """

    person_radius: float = 0.35
    collision_radii: Sequence[float] = (0.2, 0.25, 0.3, 0.35, 0.4, 0.5)
    platform_radius: float = 0.3
    freeze_time: float = 2.0
    freeze_speed: float = 0.1
    goal_radius: float = 0.5
    ambiguity_weight: float = 0.05
    ambiguity_separation: float = 0.5
    ratio_coefficient: CoefficientRule = "paper"
    confidence: float = 0.95
    bootstrap_samples: int = 2000
    bootstrap_seed: int = 0

    def __post_init__(self) -> None:
        for name in ("person_radius", "platform_radius", "goal_radius", "ambiguity_separation", "freeze_speed"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v >= 0 and math.isfinite(v)):
                raise ValueError(f"metrics.{name} must be a finite number >= 0, got {v!r}")
        if not (isinstance(self.freeze_time, (int, float)) and self.freeze_time > 0 and math.isfinite(self.freeze_time)):
            raise ValueError(f"metrics.freeze_time must be a finite number > 0, got {self.freeze_time!r}")
        radii = list(self.collision_radii)
        if not radii or any(not (isinstance(r, (int, float)) and r > 0 and math.isfinite(r)) for r in radii):
            raise ValueError(f"metrics.collision_radii must be a non-empty list of finite numbers > 0, got {radii}")
        self.collision_radii = tuple(float(r) for r in radii)
        if not 0.0 <= self.ambiguity_weight <= 1.0:
            raise ValueError(f"metrics.ambiguity_weight must lie in [0, 1], got {self.ambiguity_weight}")
        if not 0.0 < self.confidence < 1.0:
            raise ValueError(f"metrics.confidence must lie in (0, 1), got {self.confidence}")
        if not (isinstance(self.bootstrap_samples, int) and self.bootstrap_samples >= 1):
            raise ValueError(f"metrics.bootstrap_samples must be an int >= 1, got {self.bootstrap_samples!r}")
        if self.ratio_coefficient not in ("paper", "normalized", "agreement"):
            raise ValueError(f"metrics.ratio_coefficient must be 'paper', 'normalized' or 'agreement', got {self.ratio_coefficient!r}")

    @property
    def z(self) -> float:
        """Two-sided normal quantile of :attr:`confidence` (1.96 for 0.95)."""
        return math.sqrt(2.0) * float(torch.special.erfinv(torch.tensor(self.confidence, dtype=torch.float64)))


# ---------------------------------------------------------------------------------------- geometry
_EPS = 1e-18  # squared step (m^2) below which a relative motion is a point


def min_person_distance(path: torch.Tensor, people: torch.Tensor | None) -> torch.Tensor:
    """``(B)`` smallest centre distance between the path and any person (inf if no-one).

    Args:
        path: ``(B x (T+1) x 2)``.
        people: ``(B x (T+1) x M x 2)``, NaN = not present; a step is checked as a moving segment
            where the person is present at both ends, as a point where only at one.
    """
    B = path.shape[0]
    inf = torch.full((B,), float("inf"), dtype=path.dtype, device=path.device)
    if people is None or people.shape[-2] == 0:
        return inf
    p = path.unsqueeze(-2)  # B T+1 1 2
    ok = torch.isfinite(people).all(-1)  # B T+1 M
    pt = (p - people).norm(dim=-1)
    pt = torch.where(ok, pt, torch.full_like(pt, float("inf")))
    d = pt.amin((-1, -2))
    if path.shape[1] > 1:
        seg = closest_approach(p[:, :-1], p[:, 1:], people[:, :-1], people[:, 1:], eps=_EPS)
        both = ok[:, :-1] & ok[:, 1:]
        seg = torch.where(both, seg, torch.full_like(seg, float("inf")))
        d = torch.minimum(d, seg.amin((-1, -2)))
    return d


def obstacle_clearance(
    path: torch.Tensor, obstacles: torch.Tensor | None, obstacle_radii: torch.Tensor | None, *, platform_radius: float
) -> torch.Tensor:
    """``(B)`` smallest distance to a static obstacle minus its radius and the platform's (inf if none)."""
    B = path.shape[0]
    inf = torch.full((B,), float("inf"), dtype=path.dtype, device=path.device)
    if obstacles is None or obstacles.shape[-2] == 0:
        return inf
    if obstacle_radii is None:
        obstacle_radii = torch.zeros(obstacles.shape[:-1], dtype=path.dtype, device=path.device)
    o = obstacles.unsqueeze(1)  # B 1 N 2
    a, b = path[:, :-1].unsqueeze(-2), path[:, 1:].unsqueeze(-2)
    seg = point_segment_distance(o, a, b, eps=_EPS) if path.shape[1] > 1 else (path.unsqueeze(-2) - o).norm(dim=-1)
    seg = seg - obstacle_radii.unsqueeze(1) - platform_radius
    ok = torch.isfinite(obstacles).all(-1).unsqueeze(1).expand_as(seg)
    seg = torch.where(ok, seg, torch.full_like(seg, float("inf")))
    return seg.amin((-1, -2))


def clearance(
    path: torch.Tensor,
    people: torch.Tensor | None,
    obstacles: torch.Tensor | None = None,
    obstacle_radii: torch.Tensor | None = None,
    *,
    person_radius: float,
    platform_radius: float,
) -> torch.Tensor:
    """Smallest distance of the path to anyone minus the collision radius, ``(B)`` (inf if no-one).

    ``min(min_person_distance - person_radius, obstacle_clearance)``; negative = a collision.
    """
    d = min_person_distance(path, people) - person_radius
    return torch.minimum(d, obstacle_clearance(path, obstacles, obstacle_radii, platform_radius=platform_radius))


def frozen(
    path: torch.Tensor,
    reference: torch.Tensor,
    destination: torch.Tensor,
    dt: float,
    *,
    freeze_time: float,
    freeze_speed: float,
    goal_radius: float,
) -> torch.Tensor:
    """``(B)`` bool: some ``freeze_time`` window where the path moves less than ``freeze_speed`` (m/s).

    Only windows in which the ``reference`` (the human's recorded path) moved at least as far as
    the threshold, and that start before the path first came within ``goal_radius`` of
    ``destination``, count. Motion is arc length along the path, so passing or overshooting is
    never a freeze. With fewer than ``freeze_time`` seconds of path the whole path is the window.
    """
    B, n = path.shape[0], path.shape[1] - 1
    if n < 1:
        return torch.zeros(B, dtype=torch.bool, device=path.device)
    w = min(max(1, int(round(freeze_time / dt))), n)
    limit = freeze_speed * w * dt

    def moved(p: torch.Tensor) -> torch.Tensor:  # B x (n - w + 1) arc length over each window
        cum = arc_length(p)
        return cum[:, w:] - cum[:, :-w]

    r = (path - destination.unsqueeze(1)).norm(dim=-1)  # B T+1
    before = torch.cummax((r <= goal_radius).to(torch.int8), dim=1).values == 0  # not reached by step k
    slow = moved(path) < limit
    wanted = moved(reference) >= limit
    return (slow & wanted & before[:, : n - w + 1]).any(-1)


def time_to_goal(path: torch.Tensor, goal: torch.Tensor, dt: float, goal_radius: float) -> torch.Tensor:
    """``(B)`` first time (s after ``t0``) within ``goal_radius`` of the goal, NaN if never.

    Between waypoints the distance is interpolated linearly.
    """
    r = (path - goal.unsqueeze(1)).norm(dim=-1)
    inside = r <= goal_radius
    first = torch.where(inside.any(-1), inside.float().argmax(-1), torch.full_like(r[:, 0], -1, dtype=torch.long))
    k = first.clamp_min(1)
    r_prev = r.gather(1, (k - 1).unsqueeze(1)).squeeze(1)
    r_k = r.gather(1, k.unsqueeze(1)).squeeze(1)
    frac = ((r_prev - goal_radius) / (r_prev - r_k).clamp_min(1e-12)).clamp(0.0, 1.0)
    t = (k - 1 + frac) * dt
    t = torch.where(first == 0, torch.zeros_like(t), t)
    return torch.where(first < 0, torch.full_like(t, float("nan")), t)


def path_length(path: torch.Tensor) -> torch.Tensor:
    """``(B)`` polyline length of ``(B x (T+1) x 2)``."""
    return polyline_length(path)


# ---------------------------------------------------------------------------------------- metrics
@dataclass
class PathMetrics:
    """Per-episode metrics of one batch of paths (each field ``(B)``; see the module docstring)."""

    collision: torch.Tensor
    excess_collision: torch.Tensor
    min_person_distance: torch.Tensor
    min_obstacle_clearance: torch.Tensor
    freeze: torch.Tensor
    failure: torch.Tensor
    mean_dist_human: torch.Tensor
    final_dist_human: torch.Tensor
    progress: torch.Tensor
    time_to_destination: torch.Tensor
    reached_destination: torch.Tensor
    path_length: torch.Tensor
    path_length_ratio: torch.Tensor

    def as_lists(self) -> dict[str, list]:
        return {k: v.tolist() for k, v in self.__dict__.items()}


def path_metrics(
    path: torch.Tensor,
    *,
    reference: torch.Tensor,
    destination: torch.Tensor,
    dt: float,
    people: torch.Tensor | None,
    obstacles: torch.Tensor | None,
    obstacle_radii: torch.Tensor | None,
    free_path: torch.Tensor,
    human_collision: torch.Tensor,
    config: MetricConfig,
) -> PathMetrics:
    """All per-episode path metrics (module docstring).

    Args:
        path, reference: ``(B x (T+1) x 2)`` the shared path and the human's path, same times.
        destination: ``(B x 2)`` where the operator is going (metrics only, never a belief).
        free_path: ``(B)`` bool, a collision-free path exists (for the freeze rule).
        human_collision: ``(B)`` bool, the human's recorded path collides (for excess collisions).
    """
    c = config
    dist = min_person_distance(path, people)
    obst = obstacle_clearance(path, obstacles, obstacle_radii, platform_radius=c.platform_radius)
    collision = (dist < c.person_radius) | (obst < 0)
    excess = collision & ~human_collision
    fr = frozen(path, reference, destination, dt, freeze_time=c.freeze_time, freeze_speed=c.freeze_speed, goal_radius=c.goal_radius)
    fr = fr & free_path
    gap = (path[:, 1:] - reference[:, 1:]).norm(dim=-1)
    ttg = time_to_goal(path, destination, dt, c.goal_radius)
    to_goal = (path - destination.unsqueeze(1)).norm(dim=-1)
    length = path_length(path)
    ref_len = path_length(reference)
    ratio = torch.where(ref_len > 1e-6, length / ref_len.clamp_min(1e-6), torch.full_like(length, float("nan")))
    return PathMetrics(
        collision=collision,
        excess_collision=excess,
        min_person_distance=dist,
        min_obstacle_clearance=obst,
        freeze=fr,
        failure=excess | fr,
        mean_dist_human=gap.mean(-1),
        final_dist_human=gap[:, -1],
        progress=to_goal[:, 0] - to_goal[:, -1],
        time_to_destination=ttg,
        reached_destination=torch.isfinite(ttg),
        path_length=length,
        path_length_ratio=ratio,
    )


# ---------------------------------------------------------------------------------------- intent
def _best_assignment(score: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """``(B x Kh x Kr)`` bool: the pairs of a maximum-score one-to-one matching of valid modes.

    The matching pairs ``min(#valid human, #valid robot)`` modes and maximises the summed score
    (here the coefficients, scaled by their maximum); it is found exactly by enumerating the
    injective maps of the smaller side into the larger one, batched (``K <= 7`` per side).
    """
    B, Kh, Kr = score.shape
    transpose = Kh > Kr
    if transpose:
        score, valid = score.transpose(1, 2), valid.transpose(1, 2)
        Kh, Kr = Kr, Kh
    if Kr > 7:
        raise ValueError(f"coefficient_ratio enumerates assignments and supports at most 7 modes a side, got {Kr}")
    # a pair with a padded mode costs `big` so the matching first maximises the valid pairs
    big = -1e12
    s = torch.where(valid, score, torch.full_like(score, big))
    perms = torch.tensor(list(itertools.permutations(range(Kr), Kh)), dtype=torch.long, device=score.device)  # P x Kh
    rows = torch.arange(Kh, device=score.device)
    total = s[:, rows.unsqueeze(0), perms].sum(-1)  # B x P
    best = perms[total.argmax(-1)]  # B x Kh
    match = torch.zeros_like(valid)
    match.scatter_(2, best.unsqueeze(-1), True)
    match &= valid
    return match.transpose(1, 2) if transpose else match


class PairTerms(Protocol):
    """What the pair metrics read of the δ-product: ``(... x K_h x K_r)`` log product constants
    and Mahalanobis distances (:class:`gsc_torch.DeltaProductTerms` has them too)."""

    @property
    def log_normalized(self) -> torch.Tensor: ...

    @property
    def mahalanobis(self) -> torch.Tensor: ...


def pair_terms(human: GaussianMixture, robot: GaussianMixture) -> PairTerms:
    """The δ-product's pairwise terms of two beliefs (the "normalized" rule), once for every pair
    metric of a batch: the values of :func:`gsc_torch.delta_product_terms`, without the blended
    means and covariances (which no metric reads). Pairs with a padded mode are not factorised
    (their distance reads 0; the metrics mask them)."""
    return pair_coefficients(human, robot, "normalized", skip_padded=True)


def coefficient_ratio(
    human: GaussianMixture, robot: GaussianMixture, rule: CoefficientRule = "paper", terms: PairTerms | None = None
) -> torch.Tensor:
    r"""Table I's :math:`\mu(Z_{i\neq j}/Z_{i=j})` generalised to any mode sets, ``(B)``.

    The "agreeable" pairs ``i = j`` of the paper's 2 x 2 example become the pairs of the optimal
    one-to-one assignment of human to robot modes (the ``min(K_h, K_r)`` matched pairs with the
    largest summed coefficient, padded modes excluded); every other pair is "disagreeable".
    (Maximising the summed *log* coefficient instead would trade one strongly agreeing pair for
    two moderately disagreeing ones.)
    The ratio is (sum of the coefficients of the disagreeable pairs) / (sum over the agreeable
    pairs). For the Fig. 5 beliefs this is exactly :math:`(c_{LR} + c_{RL}) / (c_{LL} + c_{RR})`;
    it is 0 when one side has a single mode (no pair is left out) and small when the δ-product
    is sparse. Computed in log space, returned as a float (may underflow to 0).

    Args:
        rule: ``"paper"``: :math:`c_{ij} = Z_{ij}^{-1} w^h_i w^R_j`; ``"normalized"``: the exact
            product constants; ``"agreement"``: :math:`Z_{ij}^{-1}` alone.
        terms: the pairs' terms of these two beliefs (:func:`pair_terms`), when the caller has
            them (computed here otherwise).
    """
    t = pair_terms(human, robot) if terms is None else terms
    if rule == "normalized":
        logc = t.log_normalized
    elif rule == "paper":
        logc = human.log_weights.unsqueeze(-1) + robot.log_weights.unsqueeze(-2) - 0.5 * t.mahalanobis
    else:
        logc = -0.5 * t.mahalanobis
    valid = torch.isfinite(human.logits).unsqueeze(-1) & torch.isfinite(robot.logits).unsqueeze(-2)
    logc = torch.where(valid, logc, torch.full_like(logc, float("-inf")))
    batch = logc.shape[:-2]
    Kh, Kr = logc.shape[-2:]
    lc, vd = logc.reshape(-1, Kh, Kr), valid.reshape(-1, Kh, Kr)
    top = torch.where(vd, lc, torch.full_like(lc, float("-inf"))).flatten(1).amax(-1)
    scaled = torch.where(vd, torch.exp(lc - top[:, None, None]), torch.zeros_like(lc))
    match = _best_assignment(scaled, vd)
    ninf = torch.full_like(lc, float("-inf"))
    agree = torch.logsumexp(torch.where(match, lc, ninf).flatten(1), -1)
    disagree = torch.logsumexp(torch.where(vd & ~match, lc, ninf).flatten(1), -1)
    return torch.exp(disagree - agree).reshape(batch)


def intention_ambiguity(mixture: GaussianMixture, *, weight: float, separation: float, num_channels: int = 2) -> torch.Tensor:
    """``(B)`` number of distinct non-negligible intentions of a trajectory mixture.

    A mode is non-negligible with weight ``>= weight``; non-negligible modes whose mean paths
    stay within ``separation`` metres of each other at every waypoint are one intention (they
    are merged greedily, heaviest first). The episode is ambiguous when either side has more
    than one intention.
    """
    w = mixture.weights
    keep = (w >= weight) & torch.isfinite(mixture.logits)
    paths = unflatten_trajectory(mixture.loc, num_channels)  # B K T C
    sep = (paths.unsqueeze(-3) - paths.unsqueeze(-4)).norm(dim=-1).amax(-1)  # B K K
    order = torch.argsort(w.masked_fill(~keep, -1.0), dim=-1, descending=True)
    K = w.shape[-1]
    flat_keep = keep.reshape(-1, K)
    flat_sep = sep.reshape(-1, K, K)
    flat_order = order.reshape(-1, K)
    rep = torch.zeros_like(flat_keep)  # representatives of distinct intentions
    for r in range(K):
        k = flat_order[:, r]
        kk = flat_keep.gather(1, k[:, None]).squeeze(1)
        d = flat_sep.gather(1, k[:, None, None].expand(-1, 1, K)).squeeze(1)  # distance to every mode
        near = (rep & (d < separation)).any(-1)
        rep.scatter_(1, k[:, None], (kk & ~near)[:, None])
    return rep.sum(-1).reshape(w.shape[:-1])


def best_agreement(human: GaussianMixture, robot: GaussianMixture, terms: PairTerms | None = None) -> torch.Tensor:
    """``(B)`` largest pairwise χ² agreement p-value (the statistic GSC's stop rule uses);
    ``terms``: as in :func:`coefficient_ratio`."""
    t = pair_terms(human, robot) if terms is None else terms
    valid = torch.isfinite(human.logits).unsqueeze(-1) & torch.isfinite(robot.logits).unsqueeze(-2)
    p = chi2_survival(t.mahalanobis, human.event_size)
    return torch.where(valid, p, torch.zeros_like(p)).flatten(-2).amax(-1)


# ---------------------------------------------------------------------------------------- aggregates
def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion; ``(nan, nan)`` for ``n = 0``."""
    if n <= 0:
        return (float("nan"), float("nan"))
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (max(0.0, centre - half), min(1.0, centre + half))


def mean_interval(values: Sequence[float], z: float = 1.959963984540054) -> tuple[float, float, int]:
    """``(mean, half width z s / sqrt(n), n)`` over the finite values (NaN mean when none)."""
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    n = len(v)
    if n == 0:
        return (float("nan"), float("nan"), 0)
    m = sum(v) / n
    if n == 1:
        return (m, float("nan"), 1)
    var = sum((x - m) ** 2 for x in v) / (n - 1)
    return (m, z * math.sqrt(var / n), n)
