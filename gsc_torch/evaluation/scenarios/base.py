"""The scenario interface: episodes (:class:`EpisodeSpec`), built batches (:class:`EpisodeBatch`),
rollouts (:class:`Rollout`) and :class:`Scenario`; shapes and the scenarios themselves are described
in the package docstring (:mod:`gsc_torch.evaluation.scenarios`)."""

from __future__ import annotations

import time
import zlib
from dataclasses import dataclass, field
from typing import Any, Sequence

import torch

from ... import Arbiter, ArbitrationResult, GaussianMixture, flatten_trajectory, unflatten_trajectory
from ...geometry import point_at_arc_length

__all__ = [
    "EpisodeSpec",
    "EpisodeBatch",
    "Rollout",
    "RunContext",
    "Scenario",
    "episode_seed",
    "check_numbers",
    "retime",
    "cat_mixtures",
]


@dataclass
class RunContext:
    """What the runner hands every scenario before :meth:`Scenario.episodes`."""

    data_root: str | None = None
    dtype: torch.dtype = torch.float64
    seeds: Sequence[int] = (0,)
    timing_repeats: int = 1


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode: its deterministic id, the fields written to its records, and where it comes from.

    Attributes:
        key: the episode's id (stable across runs, batching and sharding).
        info: the fields written to its records.
        window: index of its window in the scenario's window table (crowd scenarios), or None.
        seed: its run seed (scenarios with one episode per seed), or None.
    """

    key: str
    info: dict[str, Any]
    window: int | None = None
    seed: int | None = None


@dataclass
class EpisodeBatch:
    """A batch of built episodes (``B`` of them, all with ``T`` waypoints at spacing ``dt``).

    Attributes:
        specs: the episodes, in batch order.
        dt: seconds between waypoints.
        start: ``(B x 2)`` the platform at ``t0``.
        goal: ``(B x 2)`` the operator's destination (metrics and plots; a scenario gives it to a
            belief only where its configuration says so).
        reference: ``(B x (T+1) x 2)`` the human's path (recorded, or intended in synthetic
            scenarios) including the start.
        people: ``(B x (T+1) x M x 2)`` people at the path's times, NaN = absent; or None.
        obstacles, obstacle_radii: ``(B x N x 2)`` and ``(B x N)`` static obstacles; or None.
        human, robot: the beliefs (at ``t0`` for a closed loop), ``(B x K x D)`` mixtures.
        observed: ``(B x T_obs x 2)`` what the human model saw (NaN = missing), for plots.
        extra: scenario-private tensors (e.g. for :meth:`ClosedLoopScenario.rollout`).
    """

    specs: list[EpisodeSpec]
    dt: float
    start: torch.Tensor
    goal: torch.Tensor
    reference: torch.Tensor
    people: torch.Tensor | None
    obstacles: torch.Tensor | None
    obstacle_radii: torch.Tensor | None
    human: GaussianMixture
    robot: GaussianMixture
    observed: torch.Tensor | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.specs)

    @property
    def horizon(self) -> int:
        return self.reference.shape[1] - 1

    def hold(self) -> torch.Tensor:
        """``(B x D)``: the current position repeated (a stop stays in place)."""
        return flatten_trajectory(self.start[:, None, :].expand(-1, self.horizon, 2))

    def select(self, index: Sequence[int]) -> "EpisodeBatch":
        """The sub-batch of episodes ``index`` (every tensor sliced along the batch)."""
        idx = torch.as_tensor(list(index), dtype=torch.long)

        def pick(v: Any) -> Any:
            if isinstance(v, torch.Tensor) and v.dim() and v.shape[0] == len(self):
                return v[idx]
            if isinstance(v, GaussianMixture):
                return v[idx]
            return v

        return EpisodeBatch(
            specs=[self.specs[i] for i in idx.tolist()],
            dt=self.dt,
            **{
                k: pick(getattr(self, k))
                for k in ("start", "goal", "reference", "people", "obstacles", "obstacle_radii", "human", "robot", "observed")
            },
            extra={k: pick(v) for k, v in self.extra.items()},
        )


@dataclass
class Rollout:
    """An arbiter's outcome on a batch: the path, whether it stopped, its compute time."""

    path: torch.Tensor  # B x (T+1) x 2
    stop: torch.Tensor  # B bool (any stop along a closed loop)
    seconds: float  # arbiter compute time for the whole batch (all calls)
    calls: int = 1  # arbiter calls per episode
    result: ArbitrationResult | None = None  # the (first) arbitration result
    pruned_mass: torch.Tensor | None = None
    people: torch.Tensor | None = None  # B x (T+1) x M x 2: the crowd of *this* rollout where it reacts


def cat_mixtures(parts: Sequence[GaussianMixture], index: torch.Tensor) -> GaussianMixture:
    """Concatenate batch-1-D mixtures (padding K with ``-inf`` components), then take ``index``."""
    K = max(p.num_components for p in parts)
    logits, loc, cov = [], [], []
    for p in parts:
        pad = K - p.num_components
        c = p.block_covariance
        if pad:
            eye = torch.eye(c.shape[-1], dtype=c.dtype, device=c.device).expand(c.shape[0], pad, c.shape[-3], -1, -1)
            logits.append(torch.cat([p.logits, p.logits.new_full((p.logits.shape[0], pad), float("-inf"))], -1))
            loc.append(torch.cat([p.loc, p.loc.new_zeros(p.loc.shape[0], pad, p.loc.shape[-1])], -2))
            cov.append(torch.cat([c, eye], -4))
        else:
            logits.append(p.logits)
            loc.append(p.loc)
            cov.append(c)
    return GaussianMixture(torch.cat(logits)[index], torch.cat(loc)[index], block_covariance=torch.cat(cov)[index], validate_args=False)


def retime(paths: torch.Tensor, start: torch.Tensor, speed: torch.Tensor, dt: float) -> torch.Tensor:
    """Re-time paths ``(B x K x T x 2)`` from ``start (B x 2)`` to move at ``speed (B)`` (m/s).

    Each path keeps its route (the polyline through its waypoints) and is re-sampled by arc
    length at ``speed * k * dt``, stopping at its end.
    """
    B, K, T, _ = paths.shape
    pts = torch.cat([start[:, None, None, :].expand(B, K, 1, 2), paths], 2)  # B K T+1 2
    k = torch.arange(1, T + 1, dtype=paths.dtype, device=paths.device)
    return point_at_arc_length(pts, (speed[:, None, None] * dt * k).expand(B, K, T), eps=1e-12)


def check_numbers(*, positive: dict[str, Any] | None = None, nonnegative: dict[str, Any] | None = None) -> None:
    """Raise a ValueError naming the first setting that is not a finite number ``> 0`` (``positive``)
    or ``>= 0`` (``nonnegative``); ``None`` values are skipped (optional settings)."""
    import math

    for bound, group in ((">", positive or {}), (">=", nonnegative or {})):
        for k, v in group.items():
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and (v > 0 if bound == ">" else v >= 0)
            if v is not None and not ok:
                raise ValueError(f"{k} must be a finite number {bound} 0, got {v!r}")


def episode_seed(key: str, seed: int) -> int:
    """A 63-bit seed from an episode id and a run seed: independent of batching and sharding."""
    return (zlib.crc32(key.encode()) << 20) ^ (int(seed) & 0xFFFFF)


def _arbitrate(
    arbiter: Arbiter, human: GaussianMixture, robot: GaussianMixture, hold: torch.Tensor, repeats: int = 1
) -> tuple[ArbitrationResult, float]:
    """The arbiter's result and its compute time (the median of ``repeats`` timed calls)."""
    times = []
    with torch.no_grad():
        for _ in range(max(1, repeats)):
            t = time.perf_counter()
            out = arbiter(human, robot, hold=hold)
            times.append(time.perf_counter() - t)
    return out, sorted(times)[len(times) // 2]


class Scenario:
    """Base class of the evaluation scenarios (see the module docstring).

    Args:
        name: the scenario's name in records, ids and tables.
    """

    name: str = "scenario"

    def __init__(self, name: str | None = None) -> None:
        if name is not None:
            self.name = name
        if not self.name or any(c in self.name for c in "/|\\ "):
            raise ValueError(f"scenario name must be non-empty without '/', '|', '\\' or spaces, got {self.name!r}")

    def setup(self, context: RunContext) -> None:
        """Load data, build models; called once per process before :meth:`episodes`."""
        self.context = context

    def episodes(self) -> list[EpisodeSpec]:  # pragma: no cover - interface
        raise NotImplementedError

    def build(self, specs: Sequence[EpisodeSpec]) -> EpisodeBatch:  # pragma: no cover - interface
        raise NotImplementedError

    def reference_rollout(self, batch: EpisodeBatch) -> Rollout:
        """The human's own path, scored like an arbiter's (``human_recorded``): the recorded one."""
        B = len(batch)
        return Rollout(batch.reference, torch.zeros(B, dtype=torch.bool, device=batch.start.device), float("nan"), 0)

    def rollout(self, batch: EpisodeBatch, arbiter: Arbiter) -> Rollout:
        """Open loop: the shared path is the arbiter's command for the whole batch, in one call."""
        out, sec = _arbitrate(arbiter, batch.human, batch.robot, batch.hold(), self.context.timing_repeats)
        path = torch.cat([batch.start[:, None], unflatten_trajectory(out.command)], 1)
        return Rollout(path, out.stop, sec, 1, out, out.pruned_mass)
