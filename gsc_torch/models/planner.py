r"""A batched, collision-aware multimodal path planner that returns one path per homotopy class.

The paper (Sec. VI) runs "a multimodal path planner" and represents its output as the robot's GP
mixture (Eq. III.1): in congested spaces every way around an obstacle is a local optimum, a mode.
:class:`HomotopyPlanner` finds those modes for ``B`` problems at once, in pure torch:

1. **Candidates.** ``N`` initial paths per problem are polylines from the start through one
   *passing point* per obstacle (or person, at its closest approach) near the straight line to
   the goal. The side of each obstacle comes from a bit pattern per candidate (candidate ``n``
   passes the ``r``-th most blocking obstacle on the left iff bit ``r`` of ``n`` is 0; bits
   beyond ``log2 N`` are random); a passing point's lateral offset satisfies the sides of every
   obstacle whose disk spans that point (``>= lat + radius + 1.5 clearance`` to pass left,
   ``<=`` the mirror image to pass right), as close to the line as they allow, so
   neighbouring obstacles give consistent, gap-threading initial paths. The polylines are walked
   at the maximum speed (stopping at the goal), plus a smooth random lateral perturbation.
2. **Optimisation.** All ``B x N`` candidates take ``iterations`` Adam steps on the cost
   ``length + smoothness + speed-limit + collision + goal + progress`` (see
   :class:`HomotopyPlanner`) with an analytic gradient; each keeps its best iterate, then the
   speed limit is enforced exactly.
3. **Labelling.** Each optimised path gets its homotopy signature (:func:`homotopy_signature`):
   per obstacle, the side it passes, from the total winding angle of the path around the
   obstacle (static obstacles: path closed by the straight segment from its last waypoint to the
   goal; people: winding of the relative position over the horizon).
4. **Grouping.** Paths with equal signatures form a class; a class is represented by its
   cheapest path, and classes are sorted by that cost. The spread of the class's collision-free
   members (mean and per-channel covariance over time) is returned as well.

Everything is vectorised over the batch; the only Python loops are over optimisation iterations
and over the ``T`` waypoints of the final speed projection. The random perturbations and the
side patterns of candidates beyond ``log2(N)`` obstacles come from one bank of shape ``(N x ...)``
drawn from the generator and *shared by all problems of the batch* (expressed in each
problem's own frame), so a problem's result does not depend on which batch it is planned in.

Units: positions in world units (metres), ``dt`` in seconds, ``max_speed`` in units per second.
Costs are dimensionless: the optimisation runs in each problem's normalised frame (origin at the
start, unit = the start-goal distance), so one temperature fits scenes of any size.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import nn

from ..buffers import Workspace
from ..geometry import arc_length, point_at_arc_length

__all__ = ["HomotopyPlanner", "PlannerOutput", "homotopy_signature", "winding_angles"]

_EPS = 1e-9


class PlannerOutput(NamedTuple):
    """What :class:`HomotopyPlanner` returns (``P = max_classes``, ``N = num_candidates``,
    ``M' = M + M_c`` static obstacles then people).

    Attributes:
        paths: ``(B x P x T x 2)`` best path of each class, world coordinates, the future waypoints
            at times ``dt, 2 dt, ..., T dt`` (padded classes: the start repeated).
        costs: ``(B x P)`` dimensionless cost of each class's best path, ascending; ``+inf`` pads.
        signatures: ``(B x P x M')`` int8 homotopy signature: ``+1`` passes left of the obstacle,
            ``-1`` right, ``0`` irrelevant (no candidate path of the problem passes it on the
            other side, padded obstacle, or padded class).
        collision_free: ``(B x P)`` bool, the best path keeps at least ``radius`` from every
            obstacle and person, along its segments (False for padded classes).
        clearance: ``(B x P)`` smallest distance between the best path and an obstacle's edge,
            world units (negative = collision; ``+inf`` without obstacles or for padding).
        valid: ``(B x P)`` bool, the class exists.
        sample_mean: ``(B x P x T x 2)`` mean of the class's collision-free member paths (of all
            members if none is collision-free).
        sample_covariance: ``(B x P x 2 x T x T)`` their per-channel covariance over time
            (unbiased; zeros for classes with fewer than two members).
        num_samples: ``(B x P)`` int64 number of members used for the two statistics.
        candidates: ``(B x N x T x 2)`` every optimised candidate path.
        candidate_costs: ``(B x N)`` their costs.
        candidate_class: ``(B x N)`` int64 class of each candidate (``-1``: its class was beyond
            ``max_classes``).
    """

    paths: torch.Tensor
    costs: torch.Tensor
    signatures: torch.Tensor
    collision_free: torch.Tensor
    clearance: torch.Tensor
    valid: torch.Tensor
    sample_mean: torch.Tensor
    sample_covariance: torch.Tensor
    num_samples: torch.Tensor
    candidates: torch.Tensor
    candidate_costs: torch.Tensor
    candidate_class: torch.Tensor


# ---------------------------------------------------------------------------------- geometry
def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a * b).sum(-1)


def winding_angles(relative: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """Total signed angle swept by the vectors ``relative (... x V x 2)`` (counter-clockwise > 0).

    Each step's angle is ``atan2(cross, dot)`` of consecutive vectors, which is exact for steps of
    less than half a turn and needs no angle unwrapping. ``valid (... x V)`` masks vertices; a step
    counts only when both its ends are valid.
    """
    a, b = relative[..., :-1, :], relative[..., 1:, :]
    step = torch.atan2(_cross(a, b), _dot(a, b))
    if valid is not None:
        step = torch.where(valid[..., :-1] & valid[..., 1:], step, torch.zeros_like(step))
    return step.sum(-1)


def _labels(winding: torch.Tensor, min_winding: float) -> torch.Tensor:
    """Winding -> side label: counter-clockwise around the obstacle = it is on the left of the
    path = the path passes on its *right* (-1); clockwise = left (+1); small = 0."""
    lab = -torch.sign(winding)
    return torch.where(winding.abs() < min_winding, torch.zeros_like(lab), lab).to(torch.int8)


def homotopy_signature(
    paths: torch.Tensor,
    start: torch.Tensor,
    goal: torch.Tensor,
    obstacles: torch.Tensor | None = None,
    *,
    crowd: torch.Tensor | None = None,
    min_winding: float = 0.3,
) -> torch.Tensor:
    """Raw homotopy labels of paths around static obstacles and moving people.

    Args:
        paths: ``(B x N x T x 2)`` future waypoints (the start is prepended).
        start, goal: ``(B x 2)``.
        obstacles: ``(B x M x 2)`` static centres (NaN rows = padding). The path is closed by the
            straight segment from its last waypoint to the goal, so a path that has not reached the
            goal is labelled by where it is heading.
        crowd: ``(B x T x M_c x 2)`` people's positions at the ``T`` future steps (NaN = absent at
            that step); their position at time 0 is extrapolated at constant velocity.
        min_winding: ``|winding|`` below which the label is 0 (radians).

    Returns:
        ``(B x N x M + M_c)`` int8: ``+1`` the path passes left of the obstacle, ``-1`` right,
        ``0`` it does not go around it (or padding). Computed exactly from the winding angle of
        the path around each centre; valid for paths that do not loop around an obstacle.
    """
    w, ok = _windings(paths, start, goal, obstacles, crowd)
    lab = _labels(w, min_winding)
    return torch.where(ok, lab, torch.zeros_like(lab))


def _windings(
    paths: torch.Tensor,
    start: torch.Tensor,
    goal: torch.Tensor,
    obstacles: torch.Tensor | None,
    crowd: torch.Tensor | None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Windings ``(B x N x M')`` and obstacle validity ``(B x 1 x M')``."""
    B, N, T, _ = paths.shape
    out, ok = [], []
    full = torch.cat([start[:, None, None, :].expand(B, N, 1, 2), paths], dim=2)  # B N T+1 2
    if obstacles is not None and obstacles.shape[1] > 0:
        closed = torch.cat([full, goal[:, None, None, :].expand(B, N, 1, 2)], dim=2)  # B N T+2 2
        valid = ~torch.isnan(obstacles).any(-1)  # B M
        o = torch.where(valid[..., None], obstacles, torch.zeros_like(obstacles))
        rel = closed[:, :, None, :, :] - o[:, None, :, None, :]  # B N M T+2 2
        out.append(winding_angles(rel))
        ok.append(valid[:, None, :])
    if crowd is not None and crowd.shape[2] > 0:
        p, pv = _crowd_track(crowd)  # B T+1 Mc 2, B T+1 Mc
        rel = full[:, :, None, :, :] - p.permute(0, 2, 1, 3)[:, None]  # B N Mc T+1 2
        out.append(winding_angles(rel, pv.permute(0, 2, 1)[:, None].expand(B, N, -1, -1)))
        ok.append(pv.any(1)[:, None, :])
    if not out:
        return paths.new_zeros(B, N, 0), torch.zeros(B, 1, 0, dtype=torch.bool, device=paths.device)
    return torch.cat(out, -1), torch.cat(ok, -1)


def _crowd_track(crowd: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """People's positions at steps ``0..T`` ``(B x T+1 x Mc x 2)`` (zeros where absent) and the
    presence mask ``(B x T+1 x Mc)``; step 0 is extrapolated back from steps 1 and 2."""
    valid = ~torch.isnan(crowd).any(-1)  # B T Mc
    p = torch.where(valid[..., None], crowd, torch.zeros_like(crowd))
    if crowd.shape[1] >= 2:
        both = valid[:, 0] & valid[:, 1]
        p0 = torch.where(both[..., None], 2 * p[:, 0] - p[:, 1], p[:, 0])
    else:
        p0 = p[:, 0]
    return torch.cat([p0[:, None], p], 1), torch.cat([valid[:, :1], valid], 1)


# ---------------------------------------------------------------------------------- planner
class _Problem(NamedTuple):
    """A batch of problems in normalised frames (unit = start-goal distance, origin = start)."""

    scale: torch.Tensor  # B
    goal: torch.Tensor  # B 2
    direction: torch.Tensor  # B 2 unit start->goal
    normal: torch.Tensor  # B 2 left normal
    step: torch.Tensor  # B, max step per dt
    pos: torch.Tensor  # B T+1 Mo 2 obstacle/person centres per step 0..T
    present: torch.Tensor  # B T+1 Mo bool
    radius: torch.Tensor  # B Mo (0 where padded)
    num_static: int
    px: torch.Tensor  # B Mo T 1, x of the centres at the start of each segment
    py: torch.Tensor
    dpx: torch.Tensor  # B Mo T 1, centre displacement over each segment
    dpy: torch.Tensor
    reach: torch.Tensor  # B Mo T 1, radius + clearance (-inf where absent: never a violation)
    radius_seg: torch.Tensor  # B Mo T 1, radius (-inf where absent)
    moving: bool  # any person: centres move (else the relative segments are the path's own)


class HomotopyPlanner(nn.Module):
    r"""Plan the best path of each homotopy class around obstacles and people, for ``B`` problems.

    Args:
        horizon: ``T``, the number of future waypoints (at times ``dt, ..., T dt``).
        dt: time step, seconds.
        max_speed: speed limit, world units per second (enforced exactly on the output).
        radius: default radius of static obstacles (used when ``radii`` is None).
        crowd_radius: default radius of people (used when ``crowd_radii`` is None); a
            person's radius should include the robot's own.
        clearance: extra margin the optimiser tries to keep from every obstacle (world units).
            Collision checks (``collision_free``) use the bare radius.
        num_candidates: ``N`` candidate paths per problem; ``N = 2^k`` enumerates every side
            pattern of the ``k`` most blocking obstacles.
        iterations: Adam steps.
        lr: Adam step size in normalised units (fraction of the start-goal distance), decayed
            linearly to a tenth.
        max_classes: ``P``, the number of classes returned (the cheapest).
        perturbation: standard deviation of the random lateral perturbation of the candidates,
            in normalised units.
        relevance: an obstacle gets passing points if the straight line passes within
            ``radius + clearance + relevance · distance(start, goal)`` of it.
        min_winding: winding (radians) below which a path is not considered to go around an
            obstacle (label 0).
        w_length, w_smooth, w_speed, w_collision, w_goal, w_progress: cost weights, below.
        seed: seed of the generator used when ``forward`` gets none.

    The cost of a path, in the problem's normalised frame (start ``z_0 = 0``, goal ``g`` at unit
    distance, ``Δ_k = z_k - z_{k-1}``, ``h`` the largest step ``max_speed · dt``), is

    * ``w_length · Σ_k |Δ_k|`` (path length),
    * ``w_smooth · Σ_k |Δ_{k+1} - Δ_k|² / h`` (smoothness),
    * ``w_speed · Σ_k relu(|Δ_k| - h)² / h²`` (speed limit; enforced exactly afterwards),
    * ``w_collision · Σ_{k,m} relu(r_m + c - d_{km})²``, ``d_{km}`` the distance between
      obstacle ``m`` and segment ``k`` (for people: of the relative motion over the step), ``c``
      the clearance,
    * ``w_goal · |z_T - g|`` (reach the goal: with ``w_goal > w_length`` every step towards it
      pays) and ``w_progress · mean_k |z_k - g|`` (get there early).

    Costs are therefore dimensionless (a straight, free path to a reachable goal costs about
    ``w_length + w_progress · mean_k |z_k - g|``), and comparable between scenes of any size.

    Example:
        >>> import torch
        >>> planner = HomotopyPlanner(horizon=12, dt=0.4, max_speed=1.5)
        >>> out = planner(torch.zeros(1, 2), torch.tensor([[5.0, 0.0]]),
        ...               torch.tensor([[[2.5, 0.0]]]), radii=torch.tensor([[0.5]]))
        >>> out.valid.sum().item(), sorted(out.signatures[0, :2, 0].tolist())
        (2, [-1, 1])
    """

    def __init__(
        self,
        horizon: int = 12,
        dt: float = 0.4,
        max_speed: float = 1.5,
        radius: float = 0.5,
        crowd_radius: float = 0.6,
        clearance: float = 0.1,
        num_candidates: int = 24,
        iterations: int = 30,
        lr: float = 0.025,
        max_classes: int = 4,
        perturbation: float = 0.03,
        relevance: float = 0.25,
        min_winding: float = 0.3,
        w_length: float = 1.0,
        w_smooth: float = 1.0,
        w_speed: float = 50.0,
        w_collision: float = 2000.0,
        w_goal: float = 2.0,
        w_progress: float = 1.0,
        seed: int = 0,
    ) -> None:
        super().__init__()
        v: float  # the settings checked below: ints, then floats
        for name, v in (("horizon", horizon), ("num_candidates", num_candidates), ("max_classes", max_classes)):
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive int, got {v!r}")
        if iterations < 0:
            raise ValueError(f"iterations must be >= 0, got {iterations}")
        for name, v in (("dt", dt), ("max_speed", max_speed), ("lr", lr)):
            if not v > 0:
                raise ValueError(f"{name} must be > 0, got {v}")
        for name, v in (
            ("radius", radius),
            ("crowd_radius", crowd_radius),
            ("clearance", clearance),
            ("perturbation", perturbation),
            ("relevance", relevance),
            ("min_winding", min_winding),
        ):
            if not v >= 0:
                raise ValueError(f"{name} must be >= 0, got {v}")
        self.horizon, self.dt, self.max_speed = horizon, float(dt), float(max_speed)
        self.radius, self.crowd_radius, self.clearance = float(radius), float(crowd_radius), float(clearance)
        self.num_candidates, self.iterations, self.lr = num_candidates, iterations, float(lr)
        self.max_classes, self.perturbation, self.relevance = max_classes, float(perturbation), float(relevance)
        self.min_winding = float(min_winding)
        self.w_length, self.w_smooth, self.w_speed = float(w_length), float(w_smooth), float(w_speed)
        self.w_collision, self.w_goal, self.w_progress = float(w_collision), float(w_goal), float(w_progress)
        self.seed = seed

    def extra_repr(self) -> str:
        return (
            f"horizon={self.horizon}, dt={self.dt}, max_speed={self.max_speed}, "
            f"num_candidates={self.num_candidates}, iterations={self.iterations}, max_classes={self.max_classes}"
        )

    @property
    def times(self) -> torch.Tensor:
        """``(T)`` float64 times of the waypoints, ``dt, 2 dt, ..., T dt``."""
        return torch.arange(1, self.horizon + 1, dtype=torch.float64) * self.dt

    # ------------------------------------------------------------------ validation
    def _validate(
        self,
        start: torch.Tensor,
        goal: torch.Tensor,
        obstacles: torch.Tensor | None,
        radii: torch.Tensor | float | None,
        crowd: torch.Tensor | None,
        crowd_radii: torch.Tensor | float | None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Check the inputs; return (obstacles B M 2, radii B M, crowd B T Mc 2, crowd radii B Mc)."""
        if not isinstance(start, torch.Tensor) or not start.is_floating_point():
            raise ValueError(f"start must be a floating-point torch.Tensor of shape (B x 2), got {_what(start)}")
        if start.dim() != 2 or start.shape[-1] != 2:
            raise ValueError(f"start must have shape (B x 2), got {tuple(start.shape)} (use start[None] for one problem)")
        B, dtype, device = start.shape[0], start.dtype, start.device
        _check_tensor("goal", goal, (B, 2), dtype, device)
        for name, v in (("start", start), ("goal", goal)):
            bad = ~torch.isfinite(v).all(-1)
            if bool(bad.any()):
                raise ValueError(f"{name} contains NaN or inf at batch element {int(bad.nonzero()[0, 0])}")
        if obstacles is None:
            obstacles = start.new_zeros(B, 0, 2)
        _check_tensor("obstacles", obstacles, (B, None, 2), dtype, device)
        M = obstacles.shape[1]
        radii = _radii("radii", radii, self.radius, (B, M), dtype, device)
        valid = ~torch.isnan(obstacles).any(-1)
        bad = valid & (torch.isinf(obstacles).any(-1) | ~torch.isfinite(radii) | (radii < 0))
        if bool(bad.any()):
            b, m = bad.nonzero()[0].tolist()
            raise ValueError(
                f"obstacles/radii: obstacle {m} of batch element {b} has an infinite centre or a NaN, "
                f"infinite or negative radius (mark padding with a NaN centre)"
            )
        if crowd is None:
            crowd = start.new_zeros(B, self.horizon, 0, 2)
        _check_tensor("crowd", crowd, (B, self.horizon, None, 2), dtype, device)
        if bool(torch.isinf(crowd).any()):
            raise ValueError("crowd contains inf (mark absent people with NaN)")
        Mc = crowd.shape[2]
        crowd_radii = _radii("crowd_radii", crowd_radii, self.crowd_radius, (B, Mc), dtype, device)
        present = (~torch.isnan(crowd).any(-1)).any(1)
        bad = present & (~torch.isfinite(crowd_radii) | (crowd_radii < 0))
        if bool(bad.any()):
            b, m = bad.nonzero()[0].tolist()
            raise ValueError(f"crowd_radii: person {m} of batch element {b} has a NaN, infinite or negative radius")
        return obstacles, radii, crowd, crowd_radii

    # ------------------------------------------------------------------ problem setup
    def _problem(
        self,
        start: torch.Tensor,
        goal: torch.Tensor,
        obstacles: torch.Tensor,
        radii: torch.Tensor,
        crowd: torch.Tensor,
        crowd_radii: torch.Tensor,
    ) -> _Problem:
        B, T = start.shape[0], self.horizon
        delta = goal - start
        dist = delta.norm(dim=-1)
        reach = self.max_speed * self.dt
        scale = torch.clamp(dist, min=reach)
        degenerate = dist < 1e-9 * scale
        direction = torch.where(
            degenerate[:, None],
            torch.tensor([1.0, 0.0], dtype=start.dtype, device=start.device),
            delta / dist.clamp_min(_EPS)[:, None],
        )
        normal = torch.stack([-direction[:, 1], direction[:, 0]], -1)
        s = scale[:, None]
        valid = ~torch.isnan(obstacles).any(-1)  # B M
        o = torch.where(valid[..., None], (obstacles - start[:, None]) / s[..., None], torch.zeros_like(obstacles))
        pos_static = o[:, None].expand(B, T + 1, -1, -1)
        pres_static = valid[:, None].expand(B, T + 1, -1)
        p, pv = _crowd_track(crowd)
        p = torch.where(pv[..., None], (p - start[:, None, None]) / s[:, None, None], p)
        pos = torch.cat([pos_static, p], 2)
        present = torch.cat([pres_static, pv], 2)
        radius = (
            torch.cat(
                [
                    torch.where(valid, radii, torch.zeros_like(radii)),
                    torch.where(pv.any(1), crowd_radii, torch.zeros_like(crowd_radii)),
                ],
                1,
            )
            / s
        )
        both = (present[:, :-1] & present[:, 1:]).transpose(1, 2)[..., None]  # B Mo T 1
        neg_inf = torch.full(both.shape, float("-inf"), dtype=start.dtype, device=start.device)
        r_seg = torch.where(both, radius[:, :, None, None].expand_as(both), neg_inf)
        c = (self.clearance / scale)[:, None, None, None]
        p0 = pos[:, :-1].permute(0, 2, 1, 3)  # B Mo T 2
        dpos = (pos[:, 1:] - pos[:, :-1]).permute(0, 2, 1, 3)
        return _Problem(
            scale,
            delta / s,
            direction,
            normal,
            reach / scale,
            pos,
            present,
            radius,
            obstacles.shape[1],
            p0[..., 0, None].contiguous(),
            p0[..., 1, None].contiguous(),
            dpos[..., 0, None].contiguous(),
            dpos[..., 1, None].contiguous(),
            (r_seg + c).contiguous(),
            r_seg,
            crowd.shape[2] > 0,
        )

    def _initial(self, pb: _Problem, generator: torch.Generator | None) -> torch.Tensor:
        """``(B x N x T x 2)`` initial candidates in normalised frames."""
        B, Tp1, Mo, _ = pb.pos.shape
        T, N = Tp1 - 1, self.num_candidates
        dtype, device = pb.goal.dtype, pb.goal.device
        gen = generator
        if gen is None:
            gen = torch.Generator().manual_seed(self.seed)
        gdev = gen.device
        # the shared bank: lateral perturbation coefficients and random side bits (ranks beyond
        # log2 N), drawn in a fixed order and size so that they do not depend on the padding M
        coef = torch.randn(N, 3, generator=gen, device=gdev, dtype=torch.float64).to(device=device, dtype=dtype)
        coef[0] = 0.0  # candidate 0 (every obstacle on its left) is not perturbed
        rand_bits = torch.randint(0, 2, (N, max(Mo, 64)), generator=gen, device=gdev).to(device)
        # the straight nominal path at max speed (stops at the goal)
        k = torch.arange(1, T + 1, dtype=dtype, device=device)
        frac = torch.minimum(k[None] * pb.step[:, None], torch.ones_like(k)[None])  # B T, fraction of the way
        straight = frac[..., None] * pb.goal[:, None, :]  # B T 2
        straight0 = torch.cat([straight.new_zeros(B, 1, 2), straight], 1)  # B T+1 2
        # closest approach of the nominal path to every obstacle / person
        rel = straight0[:, :, None, :] - pb.pos  # B T+1 Mo 2
        d = rel.norm(dim=-1).masked_fill(~pb.present, float("inf"))
        kstar = d.argmin(1)  # B Mo
        centre = pb.pos.gather(1, kstar[:, None, :, None].expand(B, 1, Mo, 2)).squeeze(1)  # B Mo 2
        exists = pb.present.any(1)
        L = pb.goal.norm(dim=-1)[:, None]  # B 1 (1, or less when the goal is within one step)
        along = _dot(centre, pb.direction[:, None, :])  # B Mo
        lat = _dot(centre, pb.normal[:, None, :])  # signed, > 0 = left of the line
        a_c = torch.minimum(along.clamp_min(0.0), L)
        lateral = (centre - a_c[..., None] * pb.direction[:, None, :]).norm(dim=-1)
        c = self.clearance / pb.scale[:, None]
        gap = lateral - pb.radius - c
        relevant = exists & (gap < self.relevance)
        # rank relevant obstacles by how much they block (smallest gap first)
        key = torch.where(relevant, gap, torch.full_like(gap, float("inf")))
        rank = key.argsort(dim=-1, stable=True).argsort(-1)  # B Mo
        nbits = int(math.log2(N)) if N > 1 else 0
        n_idx = torch.arange(N, device=device)
        r_idx = torch.arange(rand_bits.shape[1], device=device)
        enum_bits = (n_idx[:, None] >> r_idx.clamp(max=62)[None]) & 1  # N x ranks
        bits = torch.where(r_idx[None] < nbits, enum_bits, rand_bits)
        side = 1.0 - 2.0 * bits[:, :Mo].to(dtype)[None].expand(B, N, Mo).gather(2, rank[:, None, :].expand(B, N, Mo))
        # one passing point per relevant obstacle m, at its position along the line; its lateral
        # offset satisfies the sides of every relevant obstacle whose disk spans that position
        # (left of m' -> offset >= lat' + r' + 1.5c, right -> <= lat' - r' - 1.5c), as close to
        # the line as they allow; conflicting sides (an impossible class) get the midpoint
        if Mo == 0:
            return self._resample(pb.goal.new_zeros(B, N, 0, 2), pb, coef, k)
        rr = pb.radius + 1.5 * c  # B Mo
        spans = relevant[:, None, :] & ((along[:, None, :] - along[:, :, None]).abs() < (pb.radius + c)[:, None, :])  # B m m'
        inf = torch.full((), float("inf"), dtype=dtype, device=device)
        lo_c = torch.where(spans[:, None] & (side[:, :, None, :] > 0), (lat + rr)[:, None, None, :], -inf)  # B N m m'
        hi_c = torch.where(spans[:, None] & (side[:, :, None, :] < 0), (lat - rr)[:, None, None, :], inf)
        lo, hi = lo_c.amax(-1), hi_c.amin(-1)  # B N m
        via_lat = torch.where(lo <= hi, torch.minimum(torch.maximum(torch.zeros_like(lo), lo), hi), 0.5 * (lo + hi))
        via_lat = torch.where(torch.isfinite(via_lat), via_lat, torch.zeros_like(via_lat))
        via = a_c[:, None, :, None] * pb.direction[:, None, None, :] + via_lat[..., None] * pb.normal[:, None, None, :]
        # irrelevant obstacles: no passing point (their vertex sorts last and sits on the goal)
        via = torch.where(relevant[:, None, :, None], via, pb.goal[:, None, None, :].expand(B, N, Mo, 2))
        order = torch.where(relevant, a_c, inf).argsort(dim=-1, stable=True)  # B Mo
        via = via.gather(2, order[:, None, :, None].expand(B, N, Mo, 2))
        return self._resample(via, pb, coef, k)

    def _resample(self, via: torch.Tensor, pb: _Problem, coef: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """The polylines start -> ``via (B x N x V x 2)`` -> goal, walked at the maximum speed
        (stopping at the goal), plus the smooth lateral perturbations ``coef (N x 3)``."""
        B, N = via.shape[:2]
        dtype, device = via.dtype, via.device
        verts = torch.cat([via.new_zeros(B, N, 1, 2), via, pb.goal[:, None, None, :].expand(B, N, 1, 2)], 2)  # B N V 2
        cum = arc_length(verts)  # B N V
        total = cum[..., -1:]
        s_query = torch.minimum(k[None, None] * pb.step[:, None, None], total)  # B N T
        path = point_at_arc_length(verts, s_query, cumulative=cum, eps=_EPS)
        # smooth lateral perturbation that vanishes at the start and at the end of the path
        tau = (s_query / total.clamp_min(_EPS)).clamp(0.0, 1.0)  # B N T
        j = torch.arange(1, 4, dtype=dtype, device=device)
        basis = torch.sin(math.pi * j * tau[..., None])  # B N T 3
        lat = self.perturbation * (basis * coef[None, :, None, :]).sum(-1)  # B N T
        return path + lat[..., None] * pb.normal[:, None, None, :]

    # ------------------------------------------------------------------ cost
    def _evaluate(
        self, z: torch.Tensor, pb: _Problem, grad: bool = False, ws: Workspace | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """Cost ``(B x N)`` of normalised paths ``z (2 x B x T x N)``; the smallest distance of each
        path to an obstacle's edge ``(B x N)`` (normalised units; None when ``grad``); and, if
        ``grad``, the analytic gradient of the summed cost with respect to ``z``. ``ws``: where the
        obstacle terms' large intermediates are written (:class:`gsc_torch.buffers.Workspace`;
        the optimiser passes one for all its iterations; the same values as fresh tensors).

        The layout (x and y in separate tensors, candidates innermost) makes every broadcast and
        reduction over obstacles and time a vectorised elementwise loop; with the analytic gradient
        (no autograd graph) an iteration is several times cheaper than autograd on
        ``(B x N x T x M x 2)`` tensors.
        """
        zx, zy = z[0], z[1]
        B, T, N = zx.shape
        ws = Workspace(z.dtype, z.device) if ws is None else ws
        h = pb.step[:, None, None]  # B 1 1
        Zx = torch.nn.functional.pad(zx, (0, 0, 1, 0))  # B T+1 N (Z_0 = start = 0)
        Zy = torch.nn.functional.pad(zy, (0, 0, 1, 0))
        dx = Zx[:, 1:] - Zx[:, :-1]
        dy = Zy[:, 1:] - Zy[:, :-1]
        step = torch.sqrt(dx * dx + dy * dy + 1e-12)  # B T N
        accx = dx[:, 1:] - dx[:, :-1]
        accy = dy[:, 1:] - dy[:, :-1]
        excess = torch.relu(step - h)
        rx = zx - pb.goal[:, 0, None, None]
        ry = zy - pb.goal[:, 1, None, None]
        rnorm = torch.sqrt(rx * rx + ry * ry + 1e-12)
        total = (
            self.w_length * step.sum(1)
            + (self.w_smooth / h[..., 0]) * (accx * accx + accy * accy).sum(1)
            + (self.w_speed / h[..., 0].square()) * excess.square().sum(1)
            + self.w_goal * rnorm[:, -1]
            + self.w_progress * rnorm.mean(1)
        )
        g = None
        if grad:
            coef = (self.w_length + (2 * self.w_speed) * excess / h.square()) / step
            ga = 2 * self.w_smooth / h
            gout = []
            for dc, acc, rc in ((dx, accx, rx), (dy, accy, ry)):
                gd = dc * coef
                gacc = acc * ga
                gd[:, 1:] += gacc
                gd[:, :-1] -= gacc
                gc = gd.clone()
                gc[:, :-1] -= gd[:, 1:]
                gc += rc * (self.w_progress / T / rnorm)
                gc[:, -1] += rc[:, -1] * (self.w_goal / rnorm[:, -1])
                gout.append(gc)
            g = torch.stack(gout)
        if pb.px.shape[1] == 0:
            return total, None if grad else torch.full_like(total, float("inf")), g
        # segment k runs from Z_k to Z_{k+1}, relative to a centre moving from p_k to p_{k+1};
        # the (B x Mo x T x N) intermediates live in the workspace (the same memory every iteration)
        big = (B, pb.px.shape[1], T, N)
        ax = torch.sub(Zx[:, None, :-1], pb.px, out=ws("ax", big))  # B Mo T N
        ay = torch.sub(Zy[:, None, :-1], pb.py, out=ws("ay", big))
        if pb.moving:
            sx = torch.sub(dx[:, None], pb.dpx, out=ws("sx", big))
            sy = torch.sub(dy[:, None], pb.dpy, out=ws("sy", big))
            ss = torch.mul(sx, sx, out=ws("ss", big)).addcmul_(sy, sy)
        else:  # static centres: the segments are the path's own, shared by all obstacles
            sx, sy = dx[:, None], dy[:, None]
            ss = (dx * dx + dy * dy)[:, None]
        # the point-to-segment distance of gsc_torch.geometry, fused in place on this layout
        den = torch.clamp_min(ss, _EPS, out=ws("den", tuple(ss.shape)))
        t = torch.mul(ax, sx, out=ws("t", big)).addcmul_(ay, sy).div_(den).clamp_(-1.0, 0.0)
        t.neg_()
        cx = ax.addcmul_(t, sx)  # closest points (in place: a is not needed any more)
        cy = ay.addcmul_(t, sy)
        dist = torch.mul(cx, cx, out=ws("dist", big)).addcmul_(cy, cy).add_(_EPS**2).sqrt_()
        viol = torch.sub(pb.reach, dist, out=ws("viol", big)).clamp_min_(0.0)  # B Mo T N
        total = total + self.w_collision * torch.square(viol, out=ws("tmp", big)).sum((1, 2))
        edge = None if grad else torch.sub(dist, pb.radius_seg, out=ws("tmp", big)).amin(1).amin(1)
        if grad:
            assert g is not None
            # Danskin: the closest point's parameter t is optimal, so only its explicit terms count
            gdist = viol.mul_(-2 * self.w_collision).div_(dist)
            gcx = cx.mul_(gdist)
            gcy = cy.mul_(gdist)
            gbx = torch.mul(gcx, t, out=ws("tmp", big)).sum(1)  # w.r.t. the segment's end Z_{k+1}
            gby = torch.mul(gcy, t, out=ws("tmp", big)).sum(1)
            gax = gcx.sum(1) - gbx  # w.r.t. its start Z_k
            gay = gcy.sum(1) - gby
            g[0] += gbx
            g[1] += gby
            g[0, :, :-1] += gax[:, 1:]
            g[1, :, :-1] += gay[:, 1:]
        return total, edge, g

    # ------------------------------------------------------------------ forward
    def forward(
        self,
        start: torch.Tensor,
        goal: torch.Tensor,
        obstacles: torch.Tensor | None = None,
        radii: torch.Tensor | float | None = None,
        *,
        crowd: torch.Tensor | None = None,
        crowd_radii: torch.Tensor | float | None = None,
        generator: torch.Generator | None = None,
    ) -> PlannerOutput:
        """Plan ``B`` problems.

        Args:
            start: ``(B x 2)`` current positions.
            goal: ``(B x 2)`` goals.
            obstacles: ``(B x M x 2)`` static obstacle centres, NaN rows = padding (None: none).
            radii: ``(B x M)``, ``(M)`` or a scalar; None = ``self.radius``.
            crowd: ``(B x T x M_c x 2)`` people's predicted positions at the ``T`` future steps
                (NaN = absent at that step).
            crowd_radii: ``(B x M_c)``, ``(M_c)`` or a scalar; None = ``self.crowd_radius``.
            generator: source of the candidates' random perturbations; None = a fresh generator
                seeded with ``self.seed`` (deterministic).

        Returns:
            :class:`PlannerOutput` in the dtype and on the device of ``start``.
        """
        obstacles, radii, crowd, crowd_radii = self._validate(start, goal, obstacles, radii, crowd, crowd_radii)
        with torch.no_grad():
            pb = self._problem(start, goal, obstacles, radii, crowd, crowd_radii)
            z0 = self._initial(pb, generator).permute(3, 0, 2, 1).contiguous()  # 2 B T N
            z = self._optimise(z0, pb)
            z = self._project_speed(z.permute(1, 3, 2, 0), pb.step)  # B N T 2
            cost, edge, _ = self._evaluate(z.permute(3, 0, 2, 1).contiguous(), pb)
            assert edge is not None
            world = start[:, None, None, :] + z * pb.scale[:, None, None, None]
            return self._group(world, cost, edge * pb.scale[:, None], start, goal, obstacles, crowd)

    def _optimise(self, z0: torch.Tensor, pb: _Problem) -> torch.Tensor:
        """``iterations`` Adam steps on all candidates at once (elementwise, so batch-invariant);
        returns each candidate's best iterate (the cost never increases)."""
        z = z0.clone()
        best = z0.clone()
        best_cost = torch.full(z.shape[1:2] + z.shape[3:], float("inf"), dtype=z.dtype, device=z.device)  # B N
        m = torch.zeros_like(z)
        v = torch.zeros_like(z)
        b1, b2, eps = 0.9, 0.99, 1e-8
        ws = Workspace(z.dtype, z.device)  # every iteration's large intermediates, reused
        step, root = torch.empty_like(z), torch.empty_like(z)
        for it in range(self.iterations + 1):
            cost, _, g = self._evaluate(z, pb, grad=it < self.iterations, ws=ws)
            better = cost < best_cost
            torch.where(better[None, :, None, :], z, best, out=best)
            best_cost = torch.where(better, cost, best_cost)
            if g is None:
                break
            m.mul_(b1).add_(g, alpha=1 - b1)
            v.mul_(b2).addcmul_(g, g, value=1 - b2)
            lr = self.lr * (1.0 - 0.9 * it / max(self.iterations - 1, 1))
            # step = (lr / (1 - b1^(it+1))) m / (sqrt(v / (1 - b2^(it+1))) + eps), in place
            torch.mul(m, lr / (1 - b1 ** (it + 1)), out=step)
            step.div_(torch.div(v, 1 - b2 ** (it + 1), out=root).sqrt_().add_(eps))
            z.sub_(step)
        return best

    @staticmethod
    def _project_speed(z: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
        """Clip every step to the speed limit, shifting the rest of the path with it."""
        h = step[:, None]
        prev = torch.zeros_like(z[:, :, 0])
        out = []
        for k in range(z.shape[2]):
            d = z[:, :, k] - (z[:, :, k - 1] if k else torch.zeros_like(prev))
            n = d.norm(dim=-1)
            d = d * torch.clamp(h / n.clamp_min(_EPS), max=1.0)[..., None]
            prev = prev + d
            out.append(prev)
        return torch.stack(out, 2)

    # ------------------------------------------------------------------ grouping
    def _group(
        self,
        paths: torch.Tensor,
        cost: torch.Tensor,
        edge: torch.Tensor,
        start: torch.Tensor,
        goal: torch.Tensor,
        obstacles: torch.Tensor,
        crowd: torch.Tensor,
    ) -> PlannerOutput:
        B, N, T, _ = paths.shape
        P = min(self.max_classes, N)
        w, ok = _windings(paths, start, goal, obstacles, crowd)
        lab = torch.where(ok, _labels(w, self.min_winding), torch.zeros((), dtype=torch.int8, device=paths.device))
        # an obstacle is relevant when candidates pass it on both sides
        relevant = (lab > 0).any(1, keepdim=True) & (lab < 0).any(1, keepdim=True)
        lab = torch.where(relevant, lab, torch.zeros_like(lab))
        free = edge >= 0
        # sort candidates by cost; the first of each signature leads its class
        order = cost.argsort(dim=-1, stable=True)
        lab_s = lab.gather(1, order[..., None].expand_as(lab))
        same = (lab_s[:, :, None, :] == lab_s[:, None, :, :]).all(-1)  # B N N
        earlier = torch.ones(N, N, dtype=torch.bool, device=paths.device).tril(-1)
        leader = ~(same & earlier).any(-1)  # B N (sorted positions)
        first = same.to(torch.int8).argmax(-1)  # sorted position of each candidate's leader
        cls_rank = leader.to(torch.int64).cumsum(-1) - 1  # class index of each leader
        cls_sorted = cls_rank.gather(1, first)  # B N class of each sorted candidate
        cls_sorted = torch.where(cls_sorted < P, cls_sorted, torch.full_like(cls_sorted, -1))
        cand_class = torch.empty_like(cls_sorted).scatter_(1, order, cls_sorted)
        n_classes = leader.sum(-1)
        slot = torch.arange(P, device=paths.device)
        valid = slot[None] < n_classes[:, None]  # B P
        key = torch.where(leader, torch.arange(N, device=paths.device)[None], N + torch.arange(N, device=paths.device)[None])
        lead_pos = key.argsort(dim=-1, stable=True)[:, :P]  # sorted positions of the first P leaders
        best = order.gather(1, lead_pos)  # B P candidate index
        paths_b = paths.gather(1, best[..., None, None].expand(B, P, T, 2))
        start_rep = start[:, None, None, :].expand(B, P, T, 2)
        out_paths = torch.where(valid[..., None, None], paths_b, start_rep)
        out_cost = torch.where(valid, cost.gather(1, best), torch.full_like(cost[:, :P], float("inf")))
        sig = lab.gather(1, best[..., None].expand(B, P, lab.shape[-1]))
        sig = torch.where(valid[..., None], sig, torch.zeros_like(sig))
        cfree = valid & free.gather(1, best)
        clear = torch.where(valid, edge.gather(1, best), torch.full_like(out_cost, float("inf")))
        # spread of the class members (collision-free ones where the class has any)
        member = cand_class[:, None, :] == slot[None, :, None]  # B P N
        member_free = member & free[:, None, :]
        use = torch.where(member_free.any(-1, keepdim=True), member_free, member)
        wts = use.to(paths.dtype)
        count = wts.sum(-1)  # B P
        mean = torch.einsum("bpn,bntc->bptc", wts, paths) / count.clamp_min(1)[..., None, None]
        mean = torch.where(valid[..., None, None], mean, start_rep)
        dev = (paths[:, None] - mean[:, :, None]) * wts[..., None, None]  # B P N T 2
        cov = torch.einsum("bpnsc,bpntc->bpcst", dev, dev) / (count - 1).clamp_min(1)[..., None, None, None]
        cov = torch.where((count >= 2)[..., None, None, None], cov, torch.zeros_like(cov))
        return PlannerOutput(
            out_paths,
            out_cost,
            sig,
            cfree,
            clear,
            valid,
            mean,
            0.5 * (cov + cov.transpose(-1, -2)),
            count.to(torch.int64),
            paths,
            cost,
            cand_class,
        )


# ---------------------------------------------------------------------------------- helpers
def _what(v: object) -> str:
    if isinstance(v, torch.Tensor):
        return f"a {v.dtype} tensor of shape {tuple(v.shape)}"
    return type(v).__name__


def _check_tensor(name: str, v: object, shape: tuple, dtype: torch.dtype, device: torch.device) -> None:
    want = "(" + " x ".join("*" if s is None else str(s) for s in shape) + ")"
    if not isinstance(v, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor of shape {want}, got {_what(v)}")
    if v.dim() != len(shape) or any(s is not None and s != d for s, d in zip(shape, v.shape)):
        raise ValueError(f"{name} must have shape {want}, got {tuple(v.shape)}")
    if v.dtype != dtype:
        raise ValueError(f"{name} has dtype {v.dtype} but start has dtype {dtype}; cast explicitly")
    if v.device != device:
        raise ValueError(f"{name} is on {v.device} but start is on {device}")


def _radii(
    name: str, r: torch.Tensor | float | None, default: float, shape: tuple[int, int], dtype: torch.dtype, device: torch.device
) -> torch.Tensor:
    if r is None:
        r = default
    if not isinstance(r, torch.Tensor):
        try:
            r = float(r)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a tensor or a number, got {type(r).__name__}") from None
        return torch.full(shape, r, dtype=dtype, device=device)
    if not r.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor, got dtype {r.dtype}")
    if r.dtype != dtype:
        raise ValueError(f"{name} has dtype {r.dtype} but start has dtype {dtype}; cast explicitly")
    if r.device != device:
        raise ValueError(f"{name} is on {r.device} but start is on {device}")
    if r.dim() == 0:
        return r.expand(shape)
    if r.dim() == 1 and r.shape[0] == shape[1]:
        return r[None].expand(shape)
    if tuple(r.shape) != shape:
        raise ValueError(f"{name} must be a scalar, ({shape[1]}) or ({shape[0]} x {shape[1]}), got {tuple(r.shape)}")
    return r
