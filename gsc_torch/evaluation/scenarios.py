"""Evaluation scenarios: where the episodes, the beliefs and the shared paths come from.

A scenario enumerates its episodes (:meth:`Scenario.episodes`, deterministic order, one
:class:`EpisodeSpec` each), builds a batch of them at once (:meth:`Scenario.build` ->
:class:`EpisodeBatch`: the human and robot beliefs, the human's path, the people and obstacles)
and turns an arbiter into a shared path for the whole batch (:meth:`Scenario.rollout`).

* :class:`ObstacleForkScenario` — the paper's Fig. 5 (bimodal human and robot around a static
  obstacle) and, with one mode a side, the irreconcilable case of Sec. V.
* :class:`CrowdReplayScenario` — Sec. VI on ETH/UCY: a recorded pedestrian is the operator, the
  others are the crowd, the robot plans from the same position.
* :class:`DegradedTeleopScenario` — crowd replay with operator measurements dropped or delayed.
* :class:`ClosedLoopScenario` — the platform executes the shared command and replans each step;
  a simulated operator steers towards their own (recorded) route from where the platform is.

Shapes: ``B`` episodes, ``T`` waypoints (``horizon``), ``M`` people, ``N`` obstacles,
``D = 2T`` channel-major (see :mod:`gsc_torch.mixture`). Paths include the start:
``(B x (T+1) x 2)`` at times ``t0 + k dt``.
"""

from __future__ import annotations

import math
import time
import zlib
from dataclasses import dataclass, field
from typing import Any, Literal, Sequence

import numpy as np
import torch
from torch import nn

from .. import Arbiter, ArbitrationResult, GaussianMixture, flatten_trajectory, unflatten_trajectory
from .intent import trajectory_covariance

__all__ = [
    "EpisodeSpec",
    "EpisodeBatch",
    "Rollout",
    "RunContext",
    "Scenario",
    "ObstacleForkScenario",
    "CrowdReplayScenario",
    "DegradedTeleopScenario",
    "ClosedLoopScenario",
    "episode_seed",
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
    """One episode: its deterministic id, the fields written to its records, and private indices."""

    key: str
    info: dict[str, Any]
    ref: tuple = ()


@dataclass
class EpisodeBatch:
    """A batch of built episodes (``B`` of them, all with ``T`` waypoints at spacing ``dt``).

    Attributes:
        specs: the episodes, in batch order.
        dt: seconds between waypoints.
        start, goal: ``(B x 2)``.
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
            specs=[self.specs[i] for i in idx.tolist()], dt=self.dt,
            **{k: pick(getattr(self, k)) for k in ("start", "goal", "reference", "people", "obstacles", "obstacle_radii", "human", "robot", "observed")},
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


def _cat_mixtures(parts: Sequence[GaussianMixture], index: torch.Tensor) -> GaussianMixture:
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
    return GaussianMixture._raw(torch.cat(logits)[index], torch.cat(loc)[index], torch.cat(cov)[index], None)


def retime(paths: torch.Tensor, start: torch.Tensor, speed: torch.Tensor, dt: float) -> torch.Tensor:
    """Re-time paths ``(B x K x T x 2)`` from ``start (B x 2)`` to move at ``speed (B)`` (m/s).

    Each path keeps its route (the polyline through its waypoints) and is re-sampled by arc
    length at ``speed * k * dt``, stopping at its end.
    """
    B, K, T, _ = paths.shape
    pts = torch.cat([start[:, None, None, :].expand(B, K, 1, 2), paths], 2)  # B K T+1 2
    seg = (pts[:, :, 1:] - pts[:, :, :-1]).norm(dim=-1)
    cum = torch.cat([seg.new_zeros(B, K, 1), seg.cumsum(-1)], -1)  # B K T+1
    k = torch.arange(1, T + 1, dtype=paths.dtype, device=paths.device)
    target = torch.minimum(speed[:, None, None] * dt * k, cum[..., -1:])  # B K T
    j = torch.searchsorted(cum.contiguous(), target.contiguous(), right=True).clamp(1, T)
    c0, c1 = cum.gather(2, j - 1), cum.gather(2, j)
    f = ((target - c0) / (c1 - c0).clamp_min(1e-12)).clamp(0.0, 1.0)[..., None]
    p0 = pts.gather(2, (j - 1)[..., None].expand(B, K, T, 2))
    p1 = pts.gather(2, j[..., None].expand(B, K, T, 2))
    return p0 + f * (p1 - p0)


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

    def rollout(self, batch: EpisodeBatch, arbiter: Arbiter) -> Rollout:
        """Open loop: the shared path is the arbiter's command for the whole batch, in one call."""
        out, sec = _arbitrate(arbiter, batch.human, batch.robot, batch.hold(), self.context.timing_repeats)
        path = torch.cat([batch.start[:, None], unflatten_trajectory(out.command)], 1)
        return Rollout(path, out.stop, sec, 1, out, out.pruned_mass)


# ============================================================================ Fig. 5 / Sec. V
def _fork_paths(offsets: torch.Tensor, horizon: int, distance: float) -> torch.Tensor:
    """``(K x T x 2)``: paths from (0, 0) to (0, distance) bulging to x = offset at mid-way."""
    s = torch.arange(1, horizon + 1, dtype=offsets.dtype) / horizon
    y = distance * s
    x = offsets[:, None] * torch.sin(math.pi * s)[None, :]
    return torch.stack([x, y.expand_as(x)], -1)


class ObstacleForkScenario(Scenario):
    """Fig. 5: a static obstacle ahead, human and robot both bimodal (left / right).

    The platform starts at the origin heading +y; the obstacle sits at ``(0, distance/2)``. Each
    agent's mode ``L`` / ``R`` is a path bulging to ``x = -offset`` / ``+offset`` at the obstacle
    and rejoining the axis at ``(0, distance)`` (the goal), with a GP time covariance
    (:func:`~gsc_torch.evaluation.intent.trajectory_covariance`). A zero weight drops that mode:
    ``human_weights = [1, 0]``, ``robot_weights = [0, 1]`` is the irreconcilable case of Sec. V
    (the human only left, the robot only right).

    The human's path (for μ) is the mean of their heaviest mode. With ``jitter > 0`` every run
    seed gives one episode with the obstacle moved by ``N(0, jitter²)`` (m) in x and y; with
    ``jitter = 0`` there is one episode.

    Args:
        human_weights, robot_weights: ``[w_L, w_R]`` (the paper: 0.8 / 0.2 and 0.4 / 0.6).
        human_offset, robot_offset: lateral clearance of each agent's modes at the obstacle (m).
        human_sigma, robot_sigma: flexibility: covariance amplitude at the horizon (m).
        obstacle_radius: (m). distance: start to goal (m). horizon, dt: waypoints, spacing (s).
        length_scale: covariance time scale (s).
    """

    name = "fig5"

    def __init__(
        self,
        name: str | None = None,
        human_weights: Sequence[float] = (0.8, 0.2),
        robot_weights: Sequence[float] = (0.4, 0.6),
        human_offset: float = 1.1,
        robot_offset: float = 1.5,
        human_sigma: float = 0.4,
        robot_sigma: float = 0.4,
        obstacle_radius: float = 0.5,
        distance: float = 6.0,
        horizon: int = 12,
        dt: float = 0.4,
        length_scale: float = 1.5,
        jitter: float = 0.0,
    ) -> None:
        super().__init__(name)
        for who, w in (("human_weights", human_weights), ("robot_weights", robot_weights)):
            if len(w) != 2 or min(w) < 0 or sum(w) <= 0:
                raise ValueError(f"{who} must be [w_L, w_R], non-negative, not both zero; got {list(w)}")
        self.human_weights, self.robot_weights = list(map(float, human_weights)), list(map(float, robot_weights))
        self.human_offset, self.robot_offset = human_offset, robot_offset
        self.human_sigma, self.robot_sigma = human_sigma, robot_sigma
        self.obstacle_radius, self.distance, self.horizon, self.dt = obstacle_radius, distance, horizon, dt
        self.length_scale, self.jitter = length_scale, jitter

    def episodes(self) -> list[EpisodeSpec]:
        seeds = list(self.context.seeds) if self.jitter > 0 else [None]
        out = []
        for s in seeds:
            key = f"{self.name}|fork|operator|0.00" + ("" if s is None else f"|s{s}")
            out.append(EpisodeSpec(key, {"scenario": self.name, "scene": "fork", "agent": "operator", "t0": 0.0, "seed": s}, (s,)))
        return out

    def _mixture(self, weights: Sequence[float], offset: float, sigma: float, dtype: torch.dtype, B: int) -> GaussianMixture:
        w = torch.tensor(weights, dtype=dtype)
        mean = _fork_paths(torch.tensor([-offset, offset], dtype=dtype), self.horizon, self.distance)
        cov = trajectory_covariance(self.horizon, self.dt, sigma, self.length_scale, dtype=dtype)
        logits = torch.where(w > 0, w.log(), torch.full_like(w, float("-inf")))
        return GaussianMixture(
            logits.expand(B, 2), flatten_trajectory(mean).expand(B, 2, -1), block_covariance=cov.expand(B, 2, 2, *cov.shape)
        )

    def build(self, specs: Sequence[EpisodeSpec]) -> EpisodeBatch:
        dtype, B, T = self.context.dtype, len(specs), self.horizon
        obst = torch.tensor([[0.0, self.distance / 2]], dtype=dtype).expand(B, 1, 2).clone()
        for i, sp in enumerate(specs):
            (seed,) = sp.ref
            if seed is not None:
                g = torch.Generator().manual_seed(episode_seed(sp.key, seed))
                obst[i, 0] += self.jitter * torch.randn(2, generator=g, dtype=dtype)
        human = self._mixture(self.human_weights, self.human_offset, self.human_sigma, dtype, B)
        robot = self._mixture(self.robot_weights, self.robot_offset, self.robot_sigma, dtype, B)
        start = torch.zeros(B, 2, dtype=dtype)
        top = int(np.argmax(self.human_weights))
        ref = torch.cat([start[:, None], unflatten_trajectory(human.loc[:, top])], 1)
        return EpisodeBatch(
            specs=list(specs),
            dt=self.dt,
            start=start,
            goal=torch.tensor([0.0, self.distance], dtype=dtype).expand(B, 2).clone(),
            reference=ref,
            people=None,
            obstacles=obst,
            obstacle_radii=torch.full((B, 1), self.obstacle_radius, dtype=dtype),
            human=human,
            robot=robot,
        )


# ============================================================================ crowd replay
@dataclass
class _SceneTable:
    """One recording on a dense time grid of step ``dt / sub``: ``pos (F x A x 2)``, NaN = absent.

    ``sub > 1`` when pedestrians are annotated at different phases of the ``dt`` grid (the
    original ETH annotation: frames step by 6 but tracks start on any frame). Between two
    consecutive samples of a track no more than ``1.5 dt`` apart, positions are interpolated
    linearly onto the grid; longer gaps stay NaN. Samples on the grid are exact.
    """

    name: str
    scene: str
    agents: list[str]
    t_first: float
    sub: int
    pos: np.ndarray
    windows: Any  # the recording's TrajectoryWindows


def _phase_divisor(rec: Any, dt: float, t_first: float, max_sub: int = 12) -> int:
    ph = np.concatenate([((tr.t - t_first) / dt) % 1.0 for tr in rec.tracks.values()])
    for m in range(1, max_sub + 1):
        x = ph * m
        if np.all(np.abs(x - np.rint(x)) <= 1e-3 * m):
            return m
    raise ValueError(f"recording {rec.name}: annotation times are not on a grid of dt / k for k <= {max_sub}")


def _scene_table(rec: Any, scene: str, dt: float, windows: Any) -> _SceneTable:
    agents = list(rec.tracks)
    t_first = min(float(tr.t[0]) for tr in rec.tracks.values())
    t_last = max(float(tr.t[-1]) for tr in rec.tracks.values())
    sub = _phase_divisor(rec, dt, t_first)
    q = dt / sub
    F = int(round((t_last - t_first) / q)) + 1
    pos = np.full((F, len(agents), 2), np.nan, dtype=np.float64)
    for a, tr in enumerate(rec.tracks.values()):
        fi = np.rint((tr.t - t_first) / q).astype(np.int64)
        if len(fi) == 1:
            pos[fi[0], a] = tr.xy[0]
            continue
        g = np.arange(fi[0], fi[-1] + 1)
        seg = np.searchsorted(fi, g, side="right") - 1  # the sample at or before each grid point
        seg = np.clip(seg, 0, len(fi) - 2)
        ok = (fi[seg + 1] - fi[seg]) * q <= 1.5 * dt + 1e-9
        ok |= np.isin(g, fi)
        xs = np.interp(g, fi, tr.xy[:, 0])
        ys = np.interp(g, fi, tr.xy[:, 1])
        pos[g[ok], a, 0] = xs[ok]
        pos[g[ok], a, 1] = ys[ok]
    return _SceneTable(rec.name, scene, agents, t_first, sub, pos, windows)


class CrowdReplayScenario(Scenario):
    """Sec. VI: a recorded ETH/UCY pedestrian is the operator; the other pedestrians are the crowd.

    Every window of ``obs_len + horizon`` consecutive annotations of a pedestrian (starting every
    ``stride`` annotations) whose mean speed is at least ``min_speed`` is an episode. The human
    model sees the ``obs_len`` observed positions (the operator's inputs); the robot model plans
    from the same (last observed) position to the goal, the pedestrian's recorded position at
    the end of the horizon (the task goal of the shared platform), among the crowd: obstacles =
    the people present at ``t0``, ``crowd`` = their forecast over the horizon (``crowd_forecast``:
    ``"constant_velocity"`` from their last two positions, ``"recorded"`` = the oracle future,
    ``"static"``). Collisions are checked against the recorded crowd.

    Args:
        scenes: ETH/UCY scene names (``eth``, ``hotel``, ``univ``, ``zara1``, ``zara2``, ...).
        human_model: ``predict(obs, horizon)`` model (see :mod:`gsc_torch.evaluation.intent`).
        robot_model: ``model(start, goal, obstacles, radii, crowd=...)`` model.
        obs_len, horizon, dt: window (annotations) and spacing (s).
        stride: annotations between window starts of one pedestrian.
        min_speed: eligibility: mean speed over the window (m/s).
        max_episodes_per_scene: keep at most this many, evenly spaced (None = all).
        crowd_forecast: what the robot model is told about the crowd's future.
        planner_range: only people whose forecast comes within this distance (m) of the straight
            start-goal segment are passed to the robot model (None: everyone present). Collisions
            are always checked against everyone.
        robot_batch_size: the robot model plans at most this many episodes per call; a chunk is
            sorted by the number of people passed so that padding stays small.
        robot_speed: ``"planner"``: the robot's modes as planned; ``"operator"``: each mode keeps
            its route but is re-timed to the speed the operator has been driving (mean over the
            last ``speed_window`` observed steps), so that the two beliefs differ by the way they
            take, not by a planner's preferred speed (:func:`retime`).
        speed_window: observed steps averaged for the operator's speed.
        scene_goals: call the human model with ``scene=<scene>`` where it holds a goal set for
            that scene (``HumanIntentModel.scene_goals``): goal intentions besides its
            egocentric modes.
    """

    name = "crowd_replay"
    _extra_future = 0  # annotations needed beyond the horizon (closed loop)

    def __init__(
        self,
        scenes: Sequence[str],
        human_model: nn.Module,
        robot_model: nn.Module,
        name: str | None = None,
        obs_len: int = 8,
        horizon: int = 12,
        dt: float = 0.4,
        stride: int = 1,
        min_speed: float = 0.2,
        max_episodes_per_scene: int | None = None,
        crowd_forecast: Literal["constant_velocity", "recorded", "static"] = "constant_velocity",
        planner_range: float | None = 3.0,
        robot_batch_size: int = 512,
        robot_speed: Literal["planner", "operator"] = "planner",
        speed_window: int = 4,
        scene_goals: bool = True,
    ) -> None:
        super().__init__(name)
        if not scenes:
            raise ValueError("scenes must name at least one ETH/UCY scene")
        if not hasattr(human_model, "predict"):
            raise TypeError(f"human_model {type(human_model).__name__} has no predict(obs, horizon) method")
        if stride < 1 or obs_len < 2 or horizon < 1:
            raise ValueError(f"need stride >= 1, obs_len >= 2, horizon >= 1; got {stride}, {obs_len}, {horizon}")
        if crowd_forecast not in ("constant_velocity", "recorded", "static"):
            raise ValueError(f"crowd_forecast must be constant_velocity, recorded or static, got {crowd_forecast!r}")
        self.scenes = list(scenes)
        self.human_model, self.robot_model = human_model, robot_model
        self.obs_len, self.horizon, self.dt, self.stride = obs_len, horizon, dt, stride
        self.min_speed, self.max_episodes_per_scene = min_speed, max_episodes_per_scene
        if robot_batch_size < 1 or (planner_range is not None and planner_range <= 0):
            raise ValueError(f"need robot_batch_size >= 1 and planner_range > 0 or null; got {robot_batch_size}, {planner_range}")
        if robot_speed not in ("planner", "operator") or not 1 <= speed_window < obs_len:
            raise ValueError(f"robot_speed must be planner or operator and 1 <= speed_window < obs_len; got {robot_speed!r}, {speed_window}")
        self.crowd_forecast, self.planner_range, self.robot_batch_size = crowd_forecast, planner_range, robot_batch_size
        self.robot_speed, self.speed_window, self.scene_goals = robot_speed, speed_window, scene_goals

    # ------------------------------------------------------------------ data
    def setup(self, context: RunContext) -> None:
        super().setup(context)
        from ..data import data_root, extract_windows, load_scene  # the data layer

        try:
            root = data_root(context.data_root)
        except FileNotFoundError as e:
            where = f"data_root={context.data_root!r}" if context.data_root else "data_root: null (GSC_DATA_ROOT)"
            raise FileNotFoundError(f"{where}: {e}") from None
        self.tables: list[_SceneTable] = []
        self._windows: list[tuple[int, int, int, int]] = []  # (table, window, agent column, grid index of t0)
        self._by_scene: dict[str, list[int]] = {}
        L = self.obs_len + self.horizon + self._extra_future
        for scene in self.scenes:
            start = len(self._windows)
            for rec in load_scene(scene, root):
                w = extract_windows(rec, self.obs_len, self.horizon + self._extra_future, self.dt, stride=self.stride, dtype=torch.float64)
                tab = _scene_table(rec, scene, self.dt, w)
                ti = len(self.tables)
                self.tables.append(tab)
                if len(w) == 0:
                    continue
                full = torch.cat([w.obs, w.fut], 1)
                speed = (full[:, 1:] - full[:, :-1]).norm(dim=-1).sum(-1) / ((L - 1) * self.dt)
                col = {a: j for j, a in enumerate(tab.agents)}
                f0 = np.rint((w.t0.numpy() - tab.t_first) / (self.dt / tab.sub)).astype(np.int64)
                for i in torch.nonzero(speed >= self.min_speed).flatten().tolist():
                    self._windows.append((ti, i, col[w.agent_ids[i]], int(f0[i])))
            n = len(self._windows) - start
            keep = list(range(start, start + n))
            if self.max_episodes_per_scene is not None and n > self.max_episodes_per_scene:
                pick = np.unique(np.linspace(0, n - 1, self.max_episodes_per_scene).round().astype(np.int64))
                keep = [start + int(i) for i in pick]
            self._by_scene[scene] = keep

    def _key_info(self, wi: int) -> tuple[str, dict[str, Any]]:
        ti, i, a, _ = self._windows[wi]
        tab = self.tables[ti]
        agent, t0 = tab.agents[a], float(tab.windows.t0[i])
        scene_file = tab.name  # e.g. "univ/students003"
        return f"{self.name}|{scene_file}|{agent}|{t0:.2f}", {
            "scenario": self.name, "scene": tab.scene, "recording": scene_file, "agent": agent, "t0": round(t0, 4)
        }

    def episodes(self) -> list[EpisodeSpec]:
        out = []
        for scene in self.scenes:
            for wi in self._by_scene[scene]:
                key, info = self._key_info(wi)
                out.append(EpisodeSpec(key, info, (wi,)))
        return out

    # ------------------------------------------------------------------ batches
    def _gather(self, specs: Sequence[EpisodeSpec], steps: int) -> dict[str, torch.Tensor]:
        """Ego track ``(B x (obs_len + steps) x 2)`` and people ``(B x (steps+2) x M x 2)`` from t0 - dt."""
        B, dtype = len(specs), self.context.dtype
        ego = np.zeros((B, self.obs_len + steps, 2))
        crowd_cols: list[np.ndarray] = []
        for b, sp in enumerate(specs):
            ti, i, a, f0 = self._windows[sp.ref[0]]
            tab = self.tables[ti]
            w = tab.windows
            ego[b, : self.obs_len] = w.obs[i].numpy()
            ego[b, self.obs_len :] = w.fut[i, :steps].numpy()
            idx = f0 + tab.sub * np.arange(-1, steps + 1)  # t0 - dt, t0, ..., t0 + steps dt
            inside = (idx >= 0) & (idx < tab.pos.shape[0])
            win = np.full((steps + 2, tab.pos.shape[1], 2), np.nan)
            win[inside] = tab.pos[idx[inside]]
            win = np.delete(win, a, axis=1)
            present = np.isfinite(win[1:, :, 0]).any(0)  # anyone recorded from t0 on
            crowd_cols.append(win[:, present])
        M = max((c.shape[1] for c in crowd_cols), default=0)
        people = np.full((B, steps + 2, M, 2), np.nan)
        for i, c in enumerate(crowd_cols):
            people[i, :, : c.shape[1]] = c
        return {"ego": torch.as_tensor(ego, dtype=dtype), "people": torch.as_tensor(people, dtype=dtype)}

    def _forecast(self, people: torch.Tensor, horizon: int) -> torch.Tensor:
        """Crowd future ``(B x horizon x M x 2)`` given people ``(B x (≥2) x M x 2)`` from t0 - dt."""
        now, before = people[:, 1], people[:, 0]
        if self.crowd_forecast == "recorded":
            return people[:, 2 : 2 + horizon]
        vel = torch.where(torch.isfinite(before), now - before, torch.zeros_like(now))
        if self.crowd_forecast == "static":
            vel = torch.zeros_like(now)
        k = torch.arange(1, horizon + 1, dtype=people.dtype)
        return now[:, None] + k[None, :, None, None] * vel[:, None]

    def _relevant(self, start: torch.Tensor, goal: torch.Tensor, crowd: torch.Tensor) -> torch.Tensor:
        """``(B x M)`` bool: people forecast within ``planner_range`` of the start-goal segment."""
        present = torch.isfinite(crowd).all(-1)  # B T M
        if self.planner_range is None:
            return present.any(1)
        a, ab = start[:, None, None, :], (goal - start)[:, None, None, :]
        t = (((crowd - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp_min(1e-12)).clamp(0.0, 1.0)
        d = (crowd - (a + t[..., None] * ab)).norm(dim=-1)
        return (present & (d < self.planner_range)).any(1)

    def _operator_speed(self, history: torch.Tensor) -> torch.Tensor:
        """``(B)`` m/s over the last ``speed_window`` steps of ``history (B x L x 2)`` (NaN skipped)."""
        h = history[:, -(self.speed_window + 1) :]
        step = (h[:, 1:] - h[:, :-1]).norm(dim=-1)
        ok = torch.isfinite(step)
        n = ok.sum(-1).clamp_min(1)
        return torch.where(ok, step, torch.zeros_like(step)).sum(-1) / (n * self.dt)

    def _robot(
        self, start: torch.Tensor, goal: torch.Tensor, forecast: torch.Tensor, history: torch.Tensor | None = None
    ) -> GaussianMixture:
        """The robot model's belief: no static obstacles, the relevant crowd's forecast.

        ``history (B x L x 2)``: the platform's past positions, for ``robot_speed = "operator"``.
        """
        T = forecast.shape[1]
        rel = self._relevant(start, goal, forecast)
        counts = rel.sum(-1)
        order = torch.argsort(counts, stable=True)
        parts = []
        for part in order.split(self.robot_batch_size):
            Mc = int(counts[part].max()) if len(part) else 0
            col = torch.argsort((~rel[part]).to(torch.int8), dim=-1, stable=True)[:, :Mc]
            crowd = forecast[part].gather(2, col[:, None, :, None].expand(-1, T, -1, 2))
            ok = rel[part].gather(1, col)
            crowd = torch.where(ok[:, None, :, None], crowd, torch.full_like(crowd, float("nan")))
            with torch.no_grad():
                out = self.robot_model(start[part], goal[part], start.new_zeros(len(part), 0, 2), None, crowd=crowd)
            parts.append(self._check(out, "robot_model", start.dtype))
        robot = _cat_mixtures(parts, torch.argsort(order))
        if self.robot_speed == "operator" and history is not None:
            paths = unflatten_trajectory(robot.loc)
            loc = flatten_trajectory(retime(paths, start, self._operator_speed(history), self.dt))
            loc = torch.where(torch.isfinite(robot.logits)[..., None], loc, robot.loc)
            robot = GaussianMixture._raw(robot.logits, loc, robot.block_covariance, None)
        return robot

    def _human(self, obs: torch.Tensor, specs: Sequence[EpisodeSpec]) -> GaussianMixture:
        """The human model's belief; per scene with that scene's goal set where the model has one."""
        goals = getattr(self.human_model, "scene_goals", None) if self.scene_goals else None
        scenes = [sp.info["scene"] for sp in specs]
        groups: dict[str | None, list[int]] = {}
        for i, sc in enumerate(scenes):
            groups.setdefault(sc if goals and sc in goals else None, []).append(i)
        parts, order = [], []
        with torch.no_grad():
            for sc, idx in groups.items():
                kw = {} if sc is None else {"scene": sc}
                out = self.human_model.predict(obs[idx], horizon=self.horizon, **kw)
                parts.append(self._check(out, "human_model", obs.dtype))
                order += idx
        if len(parts) == 1:
            return parts[0]
        return _cat_mixtures(parts, torch.argsort(torch.tensor(order)))

    def _check(self, m: GaussianMixture, who: str, dtype: torch.dtype) -> GaussianMixture:
        if not isinstance(m, GaussianMixture):
            raise TypeError(f"{who} must return a GaussianMixture, got {type(m).__name__}")
        if m.event_size != 2 * self.horizon:
            raise ValueError(f"{who} returned event size {m.event_size}, expected 2 * horizon = {2 * self.horizon}")
        return m if m.dtype == dtype else m.to(dtype=dtype)

    def _observe(self, specs: Sequence[EpisodeSpec], obs: torch.Tensor) -> torch.Tensor:
        """What reaches the human model (the identity here; see :class:`DegradedTeleopScenario`)."""
        return obs

    def build(self, specs: Sequence[EpisodeSpec]) -> EpisodeBatch:
        T = self.horizon
        g = self._gather(specs, T + self._extra_future)
        ego, people = g["ego"], g["people"]
        obs = ego[:, : self.obs_len]
        start = obs[:, -1]
        reference = ego[:, self.obs_len - 1 : self.obs_len + T]
        goal = reference[:, -1]
        seen = self._observe(specs, obs)
        human = self._human(seen, specs)
        robot = self._robot(start, goal, self._forecast(people, T), obs)
        return EpisodeBatch(
            specs=list(specs), dt=self.dt, start=start, goal=goal, reference=reference,
            people=people[:, 1 : T + 2], obstacles=None, obstacle_radii=None, human=human, robot=robot,
            observed=seen, extra={"ego": ego, "people_all": people},
        )


class DegradedTeleopScenario(CrowdReplayScenario):
    """Crowd replay over an unreliable link: operator measurements dropped or delayed.

    Each of the ``obs_len`` observations is lost with probability ``dropout`` (independently,
    seeded per episode and run seed; the newest and at least one more are kept unless delayed),
    and the newest ``delay`` observations have not arrived yet (NaN). The human model runs on the
    gaps; the robot still knows the platform's true position. One episode per window and seed.

    Args:
        dropout: probability that an observation is lost.
        delay: observations (annotations) of latency.
        (others: see :class:`CrowdReplayScenario`)
    """

    name = "degraded"

    def __init__(self, *args: Any, dropout: float = 0.3, delay: int = 0, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must lie in [0, 1), got {dropout}")
        if not 0 <= delay <= self.obs_len - 2:
            raise ValueError(f"delay must lie in [0, obs_len - 2 = {self.obs_len - 2}], got {delay}")
        self.dropout, self.delay = dropout, delay

    def episodes(self) -> list[EpisodeSpec]:
        out = []
        for sp in super().episodes():
            for s in self.context.seeds:
                info = dict(sp.info, seed=s, dropout=self.dropout, delay=self.delay)
                out.append(EpisodeSpec(f"{sp.key}|s{s}", info, sp.ref + (s,)))
        return out

    def _observe(self, specs: Sequence[EpisodeSpec], obs: torch.Tensor) -> torch.Tensor:
        B, L = obs.shape[:2]
        keep = torch.ones(B, L, dtype=torch.bool)
        for i, sp in enumerate(specs):
            g = torch.Generator().manual_seed(episode_seed(sp.key, sp.ref[1]))
            keep[i] = torch.rand(L, generator=g, dtype=torch.float64) >= self.dropout
        if self.delay:
            keep[:, L - self.delay :] = False
        newest = L - 1 - self.delay
        keep[:, newest] = True  # the newest arrived measurement defines the link's state
        older = keep[:, :newest].any(-1)
        keep[:, newest - 1] |= ~older  # at least two measurements to estimate a velocity
        return torch.where(keep[..., None], obs, torch.full_like(obs, float("nan")))


class ClosedLoopScenario(CrowdReplayScenario):
    """Beyond the paper: the platform executes the shared command and replans every step.

    Episodes are crowd-replay windows with ``steps`` recorded annotations after ``t0`` (plus the
    horizon, for the goals). At each step ``k`` the human model sees the operator's last
    ``obs_len`` commands, the robot model plans from the platform's position ``p_k`` towards the
    operator's recorded position one horizon later (the task goal that moves with time, as in the
    open-loop replay), the arbiter fuses both, and the platform moves to the first waypoint of
    the shared command (it stays where the arbiter stops). The crowd replays as recorded.

    The simulated operator wants their own route: every step they command a move of their
    recorded speed towards the point ``lookahead`` metres ahead, along their recorded path, of
    the point of it closest to the platform (pure pursuit): so they react to where the platform
    actually is, and correct a drift. ``operator_noise`` (m) adds seeded Gaussian jitter.

    Metrics use the executed path (``steps + 1`` points) against the recorded one; the goal for
    time-to-goal is the recorded position ``steps`` annotations after ``t0``.

    Args:
        steps: executed steps per episode.
        lookahead: pure-pursuit look-ahead along the recorded path (m).
        operator_noise: standard deviation of the operator's command jitter (m).
        (others: see :class:`CrowdReplayScenario`)
    """

    name = "closed_loop"

    def __init__(self, *args: Any, steps: int = 12, lookahead: float = 1.0, operator_noise: float = 0.0, **kwargs: Any) -> None:
        kwargs.setdefault("crowd_forecast", "constant_velocity")
        super().__init__(*args, **kwargs)
        if steps < 1 or lookahead <= 0 or operator_noise < 0:
            raise ValueError(f"need steps >= 1, lookahead > 0, operator_noise >= 0; got {steps}, {lookahead}, {operator_noise}")
        self.steps, self.lookahead, self.operator_noise = steps, lookahead, operator_noise
        self._extra_future = steps

    def episodes(self) -> list[EpisodeSpec]:
        if self.operator_noise == 0:
            return super().episodes()
        return [EpisodeSpec(f"{sp.key}|s{s}", dict(sp.info, seed=s), sp.ref + (s,)) for sp in super().episodes() for s in self.context.seeds]

    def build(self, specs: Sequence[EpisodeSpec]) -> EpisodeBatch:
        S, T = self.steps, self.horizon
        batch = super().build(specs)
        ego, people = batch.extra["ego"], batch.extra["people_all"]
        batch.reference = ego[:, self.obs_len - 1 : self.obs_len + S]
        batch.goal = batch.reference[:, -1]
        batch.people = people[:, 1 : S + 2]
        route = ego[:, self.obs_len - 1 :]  # recorded path from t0, S + T steps
        batch.extra["route"] = route
        seg = (route[:, 1 : S + 1] - route[:, :S]).norm(dim=-1)
        batch.extra["speed"] = seg.sum(-1) / S  # metres per step
        if self.operator_noise > 0:
            noise = torch.zeros(len(specs), S, 2, dtype=ego.dtype)
            for i, sp in enumerate(specs):
                g = torch.Generator().manual_seed(episode_seed(sp.key, sp.ref[-1]))
                noise[i] = self.operator_noise * torch.randn(S, 2, generator=g, dtype=torch.float64).to(ego.dtype)
            batch.extra["noise"] = noise
        return batch

    def _operator(self, p: torch.Tensor, route: torch.Tensor, speed: torch.Tensor, S: int) -> torch.Tensor:
        """The operator's commanded next position ``(B x 2)`` from platform position ``p``."""
        pts = route[:, : S + 1]  # the recorded path to the goal
        seg_a, seg_b = pts[:, :-1], pts[:, 1:]
        v = seg_b - seg_a
        vv = (v * v).sum(-1).clamp_min(1e-12)
        tau = (((p[:, None] - seg_a) * v).sum(-1) / vv).clamp(0, 1)
        proj = seg_a + tau[..., None] * v
        d = (proj - p[:, None]).norm(dim=-1)
        j = d.argmin(-1)  # nearest segment
        seg_len = v.norm(dim=-1)
        cum = torch.cat([torch.zeros_like(seg_len[:, :1]), seg_len.cumsum(-1)], -1)  # B S+1
        s_here = cum.gather(1, j[:, None]).squeeze(1) + tau.gather(1, j[:, None]).squeeze(1) * seg_len.gather(1, j[:, None]).squeeze(1)
        s_aim = (s_here + self.lookahead).clamp(max=cum[:, -1])
        k = torch.searchsorted(cum.contiguous(), s_aim[:, None].contiguous()).squeeze(1).clamp(1, S)
        c0, c1 = cum.gather(1, (k - 1)[:, None]).squeeze(1), cum.gather(1, k[:, None]).squeeze(1)
        f = ((s_aim - c0) / (c1 - c0).clamp_min(1e-12)).clamp(0, 1)
        aim = pts.gather(1, (k - 1)[:, None, None].expand(-1, 1, 2)).squeeze(1) * (1 - f[:, None]) + pts.gather(1, k[:, None, None].expand(-1, 1, 2)).squeeze(1) * f[:, None]
        step = aim - p
        n = step.norm(dim=-1, keepdim=True)
        return p + step / n.clamp_min(1e-9) * torch.minimum(n, speed[:, None])

    def rollout(self, batch: EpisodeBatch, arbiter: Arbiter) -> Rollout:
        S, T, L = self.steps, self.horizon, self.obs_len
        route, speed, people = batch.extra["route"], batch.extra["speed"], batch.extra["people_all"]
        cmds = batch.observed.clone()  # the operator's inputs so far (the recorded past)
        p = batch.start.clone()
        path = [p]
        stop_any = torch.zeros(len(batch), dtype=torch.bool)
        seconds, first, pruned = 0.0, None, torch.zeros(len(batch), dtype=p.dtype)
        human, robot = batch.human, batch.robot
        for k in range(S):
            if k > 0:
                human = self._human(cmds[:, -L:], batch.specs)
                hist = torch.cat([batch.extra["ego"][:, :L], torch.stack(path[1:], 1)], 1)[:, -L:]
                robot = self._robot(p, route[:, k + T], self._forecast(people[:, k : k + 2 + T], T), hist)
            hold = flatten_trajectory(p[:, None].expand(-1, T, 2))
            out, sec = _arbitrate(arbiter, human, robot, hold, self.context.timing_repeats)
            seconds += sec
            if first is None:
                first = out
            stop_any |= out.stop
            pruned += out.pruned_mass
            # the operator's input at step k, from where the platform is now: where they want it
            # to be at step k + 1 (the newest "measurement" of the human model at that step)
            c = self._operator(p, route, speed, S)
            if "noise" in batch.extra:
                c = c + batch.extra["noise"][:, k]
            cmds = torch.cat([cmds, c[:, None]], 1)
            p = unflatten_trajectory(out.command)[:, 0]
            path.append(p)
        return Rollout(torch.stack(path, 1), stop_any, seconds, S, first, pruned / S)
