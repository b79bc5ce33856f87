"""Sec. VI on real crowds: a recorded pedestrian is the operator, the others are the crowd.

* :class:`CrowdReplayScenario` — open loop: the shared command over one horizon, scored against
  the recorded crowd.
* :class:`DegradedTeleopScenario` — the same with operator measurements dropped or delayed.

**Information rule.** At an episode's ``t0`` the beliefs see only what a real shared controller
has: the human model the operator's ``obs_len`` past positions; the robot model the platform's
position and past (the operator's past measurements), the crowd's positions at ``t0 - dt`` and
``t0`` (forecast by constant velocity), and the scene's destinations learned from the training
split (the tracks that *ended* before the scene's evaluation period, see ``destination_split``).
No position recorded after ``t0`` reaches a belief (``tests/evaluation/test_information.py``
perturbs them all and checks both beliefs and every arbiter's command bit for bit). The
operator's destination (the end of their whole track) is used for the metrics, and for the
robot only in the labelled variant ``robot_goal = "destination_known"``; ``"recorded_future"``
(the operator's recorded position one horizon ahead) is an oracle, kept as an ablation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, Sequence

import numpy as np
import torch
from torch import nn

from ... import GaussianMixture, flatten_trajectory, unflatten_trajectory
from ...data.grid import SceneGrid, scene_grid
from ...data.logs import LogSpec, as_log_spec
from ...data.resample import resample_track
from ...geometry import point_segment_distance, polyline_length
from ..beliefs import (
    DestinationPrior,
    destination_log_weights,
    fit_heading_concentration,
    learn_destinations,
    recent_velocity,
    sub_goal,
)
from .base import EpisodeBatch, EpisodeSpec, RunContext, Scenario, cat_mixtures, check_numbers, episode_seed, retime

__all__ = ["CrowdReplayScenario", "DegradedTeleopScenario", "RobotGoal", "ROBOT_GOALS", "ORACLE_GOALS"]

RobotGoal = Literal["destinations", "destination_known", "constant_velocity", "recorded_future"]
ROBOT_GOALS = ("destinations", "destination_known", "constant_velocity", "recorded_future")
ORACLE_GOALS = ("recorded_future",)  # told the operator's future position: ablation only


@dataclass
class _SceneTable:
    """One recording of a scene: its grid (:func:`gsc_torch.data.scene_grid`, walkers annotated off
    the ``dt`` phase interpolated) and its windows."""

    scene: str
    grid: SceneGrid
    windows: Any  # the recording's TrajectoryWindows


class CrowdReplayScenario(Scenario):
    """Sec. VI: a recorded ETH/UCY pedestrian is the operator; the other pedestrians are the crowd.

    Every window of ``obs_len + horizon`` consecutive annotations of a pedestrian (starting every
    ``stride`` annotations) whose mean speed is at least ``min_speed`` and that starts in the
    recording's evaluation period (after the first ``destination_split`` of its time span) is an
    episode. The human model sees the ``obs_len`` observed positions (the operator's inputs);
    the robot model plans from the same (last observed) position among the crowd (``crowd``
    = the forecast of the people present at ``t0``: ``crowd_forecast = "constant_velocity"`` from
    their last two positions; ``"recorded"`` = the oracle future, ablation only; ``"static"``)
    towards a goal chosen by ``robot_goal`` (module docstring):

    * ``"destinations"`` (default) — a mixture over the scene's destinations learned from the
      training split: one set of homotopy modes per plausible destination (towards the point
      one horizon of travel along the way to it), weighted by ``p(d | heading)`` (its
      concentration fitted on the training tracks) times the planner's ``softmax(-cost / τ)``
      within the destination; the ``max_destinations`` most likely destinations with weight at
      least ``min_destination_weight`` are kept (the most likely always).
    * ``"destination_known"`` — the end of the operator's whole track (task-level knowledge a
      wheelchair user may have given), plus ``goal_noise`` metres of seeded Gaussian error per
      axis; never a position one horizon ahead.
    * ``"constant_velocity"`` — the operator's recent velocity extrapolated over the horizon.
    * ``"recorded_future"`` — ORACLE: the operator's recorded position at ``t0 + horizon dt``.

    Collisions are checked against the recorded crowd; the metrics' destination is the end of
    the operator's whole track.

    Args:
        scenes: ETH/UCY scene names (``eth``, ``hotel``, ``univ``, ``zara1``, ``zara2``, ...); may be
            empty (``[]``) when ``logs`` are given.
        logs: your own recordings (:class:`~gsc_torch.data.logs.LogSpec`: path or glob, format,
            units, reader settings), each its own scene, put on the ``dt`` grid (gaps up to
            ``max_gap`` interpolated, longer ones split a track).
        max_gap: the longest gap bridged when resampling ``logs`` (s; default ``2 dt``).
        obstacles: static obstacles per scene or log name, circles ``[x, y, r]`` in metres (the
            recording's frame): the robot model plans around them and the metrics count a
            collision with them (``< platform_radius + r``). Default: none.
        destinations: known destinations per scene or log name, points ``[x, y]`` in metres:
            they replace the k-means centres of ``robot_goal: destinations`` (the heading
            concentration is still fitted on the training split). Default: learned.
        human_model: ``predict(obs, horizon)`` model (see :mod:`gsc_torch.evaluation.intent`).
        robot_model: ``model(start, goal, obstacles, radii, crowd=...)`` model.
        obs_len, horizon, dt: window (annotations) and spacing (s).
        stride: annotations between window starts of one pedestrian.
        min_speed: eligibility: mean speed over the window (m/s).
        max_episodes_per_scene: keep at most this many, evenly spaced (None = all).
        crowd_forecast: what the robot model is told about the crowd's future.
        planner_range: only people whose forecast comes within this distance (m) of the straight
            start-goal segment are passed to the robot model (None: everyone present).
        robot_batch_size: the robot model plans at most this many problems per call.
        robot_speed: ``"planner"``: the robot's modes as planned; ``"operator"``: each mode keeps
            its route but is re-timed to the operator's recent speed (:func:`retime`).
        speed_window: observed steps averaged for the operator's speed and heading.
        scene_goals: call the human model with ``scene=<scene>`` where it holds a goal set for
            that scene (learned from its training split).
        robot_goal: see above; every record and table carries it.
        goal_noise: standard deviation (m) of the error added to the known destination.
        destination_split: fraction of each recording's time span that is the training split of
            the destinations (no episode starts in it); 0 with a robot goal other than
            ``"destinations"`` evaluates every window.
        num_destinations: k-means centres of the training tracks' end points.
        max_destinations: destinations kept per episode.
        min_destination_weight: destinations below this weight are dropped (the best is kept).
        min_reach_speed: the sub-goal lies at least this speed times the horizon away (m/s).
        max_robot_modes: the robot belief keeps its this many heaviest components.
    """

    name = "crowd_replay"
    _extra_future = 0  # annotations needed beyond the horizon (closed loop)

    def __init__(
        self,
        scenes: Sequence[str],
        human_model: nn.Module,
        robot_model: nn.Module,
        name: str | None = None,
        logs: Sequence[dict[str, Any] | str | LogSpec] | None = None,  # dict first: a CLI override replaces, never merges
        max_gap: float | None = None,
        obstacles: dict[str, list[list[float]]] | None = None,
        destinations: dict[str, list[list[float]]] | None = None,
        obs_len: int = 8,
        horizon: int = 12,
        dt: float = 0.4,
        stride: int = 1,
        min_speed: float = 0.2,
        max_episodes_per_scene: int | None = None,
        crowd_forecast: Literal["constant_velocity", "recorded", "static"] = "constant_velocity",
        planner_range: float | None = 3.0,
        robot_batch_size: int = 512,
        robot_speed: Literal["planner", "operator"] = "operator",
        speed_window: int = 4,
        scene_goals: bool = True,
        robot_goal: RobotGoal = "destinations",
        goal_noise: float = 0.0,
        destination_split: float = 0.3,
        num_destinations: int = 8,
        max_destinations: int = 3,
        min_destination_weight: float = 0.05,
        min_reach_speed: float = 0.5,
        max_robot_modes: int = 6,
    ) -> None:
        super().__init__(name)
        if not scenes and not logs:
            raise ValueError("give scenes (ETH/UCY scene names) or logs (your own recordings, with scenes: []), or both")
        if not hasattr(human_model, "predict"):
            raise TypeError(f"human_model {type(human_model).__name__} has no predict(obs, horizon) method")
        for k, v, lo in (
            ("stride", stride, 1),
            ("obs_len", obs_len, 2),
            ("horizon", horizon, 1),
            ("robot_batch_size", robot_batch_size, 1),
            ("num_destinations", num_destinations, 1),
            ("max_destinations", max_destinations, 1),
            ("max_robot_modes", max_robot_modes, 1),
        ):
            if not isinstance(v, int) or v < lo:
                raise ValueError(f"{k} must be an int >= {lo}, got {v!r}")
        if max_episodes_per_scene is not None and (not isinstance(max_episodes_per_scene, int) or max_episodes_per_scene < 1):
            raise ValueError(f"max_episodes_per_scene must be an int >= 1 or null, got {max_episodes_per_scene!r}")
        check_numbers(
            positive=dict(dt=dt, planner_range=planner_range, min_reach_speed=min_reach_speed),
            nonnegative=dict(goal_noise=goal_noise, min_speed=min_speed),
        )
        if crowd_forecast not in ("constant_velocity", "recorded", "static"):
            raise ValueError(f"crowd_forecast must be constant_velocity, recorded or static, got {crowd_forecast!r}")
        if robot_speed not in ("planner", "operator") or not 1 <= speed_window < obs_len:
            raise ValueError(
                f"robot_speed must be planner or operator and 1 <= speed_window < obs_len; got {robot_speed!r}, {speed_window}"
            )
        if robot_goal not in ROBOT_GOALS:
            raise ValueError(f"robot_goal must be one of {list(ROBOT_GOALS)}, got {robot_goal!r}")
        if not 0.0 <= destination_split < 1.0:
            raise ValueError(f"destination_split must lie in [0, 1), got {destination_split!r}")
        if robot_goal == "destinations" and destination_split <= 0.0:
            raise ValueError("robot_goal 'destinations' needs destination_split > 0 (the destinations' training split)")
        if not 0.0 <= min_destination_weight < 1.0:
            raise ValueError(f"min_destination_weight must lie in [0, 1), got {min_destination_weight!r}")
        self.logs = [as_log_spec(x, where=f"logs[{i}]") for i, x in enumerate(logs or [])]
        check_numbers(positive=dict(max_gap=max_gap))
        self.max_gap = max_gap
        self.obstacle_map = {k: _points(v, f"obstacles[{k!r}]", 3) for k, v in (obstacles or {}).items()}
        for k, pts in self.obstacle_map.items():
            if bool((pts[:, 2] <= 0).any()):
                raise ValueError(f"obstacles[{k!r}]: every radius must be > 0 m, got {pts[:, 2].tolist()}")
        self.known_destinations = {k: _points(v, f"destinations[{k!r}]", 2) for k, v in (destinations or {}).items()}
        self.scenes = list(scenes)
        self.human_model, self.robot_model = human_model, robot_model
        self.obs_len, self.horizon, self.dt, self.stride = obs_len, horizon, dt, stride
        self.min_speed, self.max_episodes_per_scene = min_speed, max_episodes_per_scene
        self.crowd_forecast, self.planner_range, self.robot_batch_size = crowd_forecast, planner_range, robot_batch_size
        self.robot_speed, self.speed_window, self.scene_goals = robot_speed, speed_window, scene_goals
        self.robot_goal, self.goal_noise, self.destination_split = robot_goal, float(goal_noise), float(destination_split)
        self.num_destinations, self.max_destinations = num_destinations, max_destinations
        self.min_destination_weight, self.min_reach_speed = float(min_destination_weight), float(min_reach_speed)
        self.max_robot_modes = max_robot_modes

    @property
    def oracle(self) -> bool:
        """The robot is told something recorded after ``t0`` (ablation configurations only)."""
        return self.robot_goal in ORACLE_GOALS or self.crowd_forecast == "recorded"

    # ------------------------------------------------------------------ data
    def setup(self, context: RunContext) -> None:
        super().setup(context)
        from ...data import data_root, extract_windows, load_scene  # the data layer
        from ...data.logs import load_logs
        from ...data.resample import warn_short

        root = None
        if self.scenes:
            try:
                root = data_root(context.data_root)
            except FileNotFoundError as e:
                where = f"data_root={context.data_root!r}" if context.data_root else "data_root: null (GSC_DATA_ROOT)"
                raise FileNotFoundError(f"{where}: {e}") from None
        self.tables: list[_SceneTable] = []
        self._windows: list[tuple[int, int, int]] = []  # (table, window, agent column)
        self._by_scene: dict[str, list[int]] = {}
        self.destinations: dict[str, DestinationPrior] = {}
        L = self.obs_len + self.horizon + self._extra_future
        sources: list[tuple[str, list[Any]]] = [(scene, load_scene(scene, root)) for scene in self.scenes]
        if self.logs:
            for rec, _ in load_logs(self.logs, self.dt, max_gap=self.max_gap):
                warn_short(rec, (L - 1) * self.dt)
                sources.append((rec.name, [rec]))
        self.scenes = [sc for sc, _ in sources]
        if len(set(self.scenes)) != len(self.scenes):
            raise ValueError(f"scene and recording names must be unique, got {self.scenes}")
        for what, given in (("obstacles", self.obstacle_map), ("destinations", self.known_destinations)):
            unknown = sorted(set(given) - set(self.scenes))
            if unknown:
                raise ValueError(f"{what}: {unknown} name no scene or log of this scenario; its scenes and logs: {self.scenes}")
        for scene, recordings in sources:
            start = len(self._windows)
            train_tracks: list[np.ndarray] = []
            for rec in recordings:
                w = extract_windows(rec, self.obs_len, self.horizon + self._extra_future, self.dt, stride=self.stride, dtype=torch.float64)
                tab = _SceneTable(scene, scene_grid(rec, self.dt), w)
                ti = len(self.tables)
                self.tables.append(tab)
                t_first = min(float(tr.t[0]) for tr in rec.tracks.values())
                t_last = max(float(tr.t[-1]) for tr in rec.tracks.values())
                t_split = t_first + self.destination_split * (t_last - t_first)
                # the training split: tracks that ended before the evaluation period begins
                train_tracks += [resample_track(tr, self.dt) for tr in rec.tracks.values() if float(tr.t[-1]) < t_split]
                if len(w) == 0:
                    continue
                full = torch.cat([w.obs, w.fut], 1)
                speed = polyline_length(full) / ((L - 1) * self.dt)
                first_obs = w.t0.numpy() - (self.obs_len - 1) * self.dt
                col = {a: j for j, a in enumerate(tab.grid.agents)}
                eligible = (speed >= self.min_speed).numpy() & (first_obs >= t_split - 1e-9)
                for i in np.nonzero(eligible)[0].tolist():
                    self._windows.append((ti, i, col[w.agent_ids[i]]))
            n = len(self._windows) - start
            keep = list(range(start, start + n))
            if self.max_episodes_per_scene is not None and n > self.max_episodes_per_scene:
                pick = np.unique(np.linspace(0, n - 1, self.max_episodes_per_scene).round().astype(np.int64))
                keep = [start + int(i) for i in pick]
            self._by_scene[scene] = keep
            if self.robot_goal == "destinations":
                train_tracks = [t for t in train_tracks if len(t) >= 2]
                if not train_tracks:
                    raise ValueError(
                        f"scene {scene!r}: no track ends within the first destination_split = {self.destination_split} "
                        "of the recording, so no destination can be learned; raise destination_split"
                    )
                if scene in self.known_destinations:
                    centres = torch.as_tensor(self.known_destinations[scene], dtype=torch.float64)
                    counts = torch.ones(centres.shape[0], dtype=torch.float64)
                else:
                    centres, counts = learn_destinations(train_tracks, num_destinations=self.num_destinations)
                kappa = fit_heading_concentration(train_tracks, centres, dt=self.dt, window=self.speed_window)
                self.destinations[scene] = DestinationPrior(centres, counts, kappa, len(train_tracks))

    def data_files(self) -> list[str]:
        """The recordings this scenario reads (for the run's fingerprint)."""
        from ...data import SCENES, data_root, scene_files
        from ...data.logs import expand_paths

        files = [str(p) for log in self.logs for p in expand_paths(log)]
        eth = [sc for sc in self.scenes if sc in SCENES]
        if eth:
            root = data_root(self.context.data_root)
            files += [str(p) for scene in eth for p in scene_files(scene, root)]
        return files

    def _key_info(self, wi: int) -> tuple[str, dict[str, Any]]:
        ti, i, a = self._windows[wi]
        tab = self.tables[ti]
        agent, t0 = tab.grid.agents[a], float(tab.windows.t0[i])
        scene_file = tab.grid.name  # e.g. "univ/students003"
        return f"{self.name}|{scene_file}|{agent}|{t0:.2f}", {
            "scenario": self.name,
            "scene": tab.scene,
            "recording": scene_file,
            "agent": agent,
            "t0": round(t0, 4),
            "cluster": f"{scene_file}/{agent}",
            "robot_goal": self.robot_goal,
            "crowd_forecast": self.crowd_forecast,
            "oracle": self.oracle,
        }

    def episodes(self) -> list[EpisodeSpec]:
        out = []
        for scene in self.scenes:
            for wi in self._by_scene[scene]:
                key, info = self._key_info(wi)
                out.append(EpisodeSpec(key, info, window=wi))
        return out

    # ------------------------------------------------------------------ batches
    def _gather(self, specs: Sequence[EpisodeSpec], steps: int) -> dict[str, torch.Tensor]:
        """Ego track ``(B x (obs_len + steps) x 2)``, people ``(B x (steps+2) x M x 2)`` from t0 - dt,
        the operator's destination ``(B x 2)`` (the end of their whole track) and each person's
        ``people_dest (B x M x 2)`` (for a simulated crowd)."""
        B, dtype = len(specs), self.context.dtype
        ego = np.zeros((B, self.obs_len + steps, 2))
        dest = np.zeros((B, 2))
        crowd_cols: list[np.ndarray] = []
        crowd_dest: list[np.ndarray] = []
        for b, sp in enumerate(specs):
            assert sp.window is not None
            ti, i, a = self._windows[sp.window]
            tab = self.tables[ti]
            grid, w = tab.grid, tab.windows
            ego[b, : self.obs_len] = w.obs[i].numpy()
            ego[b, self.obs_len :] = w.fut[i, :steps].numpy()
            dest[b] = grid.track_end[a]
            # t0 - dt, t0, ..., t0 + steps dt; every other agent, then those recorded from t0 on
            win, _ = grid.window(float(w.t0[i]), steps + 2, offset=-1, exclude=a, drop_absent=False)
            present = np.isfinite(win[1:, :, 0]).any(0)
            crowd_cols.append(win[:, present])
            crowd_dest.append(np.delete(grid.track_end, a, axis=0)[present])
        M = max((c.shape[1] for c in crowd_cols), default=0)
        people = np.full((B, steps + 2, M, 2), np.nan)
        people_dest = np.full((B, M, 2), np.nan)
        for i, c in enumerate(crowd_cols):
            people[i, :, : c.shape[1]] = c
            people_dest[i, : c.shape[1]] = crowd_dest[i]
        return {
            "ego": torch.as_tensor(ego, dtype=dtype),
            "people": torch.as_tensor(people, dtype=dtype),
            "destination": torch.as_tensor(dest, dtype=dtype),
            "people_dest": torch.as_tensor(people_dest, dtype=dtype),
        }

    def scene_obstacles(self, specs: Sequence[EpisodeSpec], dtype: torch.dtype) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """Static obstacles of each episode's scene: centres ``(B x N x 2)`` and radii ``(B x N)``
        (NaN rows pad scenes with fewer), or ``(None, None)`` when no scene of ``specs`` has any."""
        sets = [self.obstacle_map.get(sp.info["scene"]) for sp in specs]
        N = max((len(o) for o in sets if o is not None), default=0)
        if N == 0:
            return None, None
        out = np.full((len(specs), N, 3), np.nan)
        for b, o in enumerate(sets):
            if o is not None:
                out[b, : len(o)] = o
        t = torch.as_tensor(out, dtype=dtype)
        return t[..., :2], t[..., 2]

    def _forecast(self, people: torch.Tensor, horizon: int) -> torch.Tensor:
        """Crowd future ``(B x horizon x M x 2)`` given people ``(B x (≥2) x M x 2)`` from t0 - dt.

        Only ``people[:, :2]`` (``t0 - dt`` and ``t0``) is read, unless ``crowd_forecast`` is the
        ``"recorded"`` oracle.
        """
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
        d = point_segment_distance(crowd, start[:, None, None, :], goal[:, None, None, :], eps=1e-12)
        return (present & (d < self.planner_range)).any(1)

    def _operator_speed(self, history: torch.Tensor) -> torch.Tensor:
        """``(B)`` m/s over the last ``speed_window`` steps of ``history (B x L x 2)`` (NaN skipped)."""
        h = history[:, -(self.speed_window + 1) :]
        step = (h[:, 1:] - h[:, :-1]).norm(dim=-1)
        ok = torch.isfinite(step)
        n = ok.sum(-1).clamp_min(1)
        return torch.where(ok, step, torch.zeros_like(step)).sum(-1) / (n * self.dt)

    def _plan(
        self,
        start: torch.Tensor,
        goal: torch.Tensor,
        forecast: torch.Tensor,
        history: torch.Tensor | None = None,
        obstacles: torch.Tensor | None = None,
        radii: torch.Tensor | None = None,
        scene: str | None = None,
    ) -> GaussianMixture:
        """The robot model's belief towards one goal per problem: the scene's static obstacles
        (``(B x N x 2)``, NaN rows = none; ``None``: no obstacles), the relevant crowd's forecast.
        ``history (B x L x 2)``: the platform's past positions, for ``robot_speed = "operator"``;
        ``scene``: passed to a per-scene robot model
        (:class:`~gsc_torch.evaluation.LeaveOneSceneOutRobotModel`)."""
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
            kw: dict[str, Any] = {"crowd": crowd} if scene is None else {"crowd": crowd, "scene": scene}
            with torch.no_grad():
                if obstacles is None:
                    out = self.robot_model(start[part], goal[part], start.new_zeros(len(part), 0, 2), None, **kw)
                else:
                    assert radii is not None
                    out = self.robot_model(start[part], goal[part], obstacles[part], radii[part], **kw)
            parts.append(self._check(out, "robot_model", start.dtype))
        robot = cat_mixtures(parts, torch.argsort(order))
        if self.robot_speed == "operator" and history is not None:
            paths = unflatten_trajectory(robot.loc)
            loc = flatten_trajectory(retime(paths, start, self._operator_speed(history), self.dt))
            loc = torch.where(torch.isfinite(robot.logits)[..., None], loc, robot.loc)
            robot = GaussianMixture(robot.logits, loc, block_covariance=robot.block_covariance, validate_args=False)
        return robot

    def robot_goals(
        self,
        specs: Sequence[EpisodeSpec],
        start: torch.Tensor,
        history: torch.Tensor,
        destination: torch.Tensor,
        oracle_goal: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The robot's goals ``(B x G x 2)`` and their log prior weights ``(B x G)`` (``-inf`` = unused).

        ``history``: the platform's past positions (the operator's measurements), ``destination``:
        the operator's destination (read only by ``"destination_known"``), ``oracle_goal``: the
        recorded future position (read only by ``"recorded_future"``).
        """
        T, dt = self.horizon, self.dt
        v = recent_velocity(history, dt, self.speed_window)
        reach = v.norm(dim=-1).clamp_min(self.min_reach_speed) * (T * dt)
        zero = start.new_zeros(len(specs), 1)
        if self.robot_goal == "recorded_future":
            assert oracle_goal is not None
            return oracle_goal[:, None], zero
        if self.robot_goal == "constant_velocity":
            return (start + v * (T * dt))[:, None], zero
        if self.robot_goal == "destination_known":
            target = destination.clone()
            if self.goal_noise > 0:
                for i, sp in enumerate(specs):
                    g = torch.Generator().manual_seed(episode_seed(sp.key + "|goal", 0))
                    target[i] += self.goal_noise * torch.randn(2, generator=g, dtype=torch.float64).to(target.dtype)
            return sub_goal(start, target, reach)[:, None], zero
        # learned destinations of each episode's scene
        G = self.max_destinations
        goals = start[:, None].repeat(1, G, 1)
        logw = torch.full((len(specs), G), float("-inf"), dtype=start.dtype)
        scenes = [sp.info["scene"] for sp in specs]
        for sc in dict.fromkeys(scenes):
            idx = torch.tensor([i for i, s in enumerate(scenes) if s == sc])
            prior = self.destinations[sc]
            centres = prior.centres.to(start.dtype)
            lw = destination_log_weights(start[idx], v[idx], centres, prior.kappa)
            k = min(G, centres.shape[0])
            top, j = lw.topk(k, dim=-1)  # sorted, the most likely first
            keep = top.exp() >= self.min_destination_weight
            keep[:, 0] = True
            top = torch.where(keep, top, torch.full_like(top, float("-inf")))
            top = top - torch.logsumexp(top, -1, keepdim=True)
            goals[idx, :k] = sub_goal(start[idx, None].expand(-1, k, -1), centres[j], reach[idx, None].expand(-1, k))
            logw[idx, :k] = top
        return goals, logw

    def _robot(
        self,
        specs: Sequence[EpisodeSpec],
        start: torch.Tensor,
        history: torch.Tensor,
        forecast: torch.Tensor,
        destination: torch.Tensor,
        oracle_goal: torch.Tensor | None = None,
    ) -> tuple[GaussianMixture, torch.Tensor]:
        """The robot belief ``(B x G·P x D)`` over the goals of :meth:`robot_goals`, and the goals.

        Each used goal ``g`` gets the planner's homotopy modes ``j`` towards it, weighted
        ``w_g · w_{j|g}``; unused goals contribute ``-inf`` components.
        """
        goals, logw = self.robot_goals(specs, start, history, destination, oracle_goal)
        B, G = logw.shape
        used = torch.isfinite(logw)
        rows = used.flatten().nonzero().flatten()  # (b, g) pairs to plan, batch-major
        b_of = rows // G
        obst, radii = self.scene_obstacles(specs, start.dtype)
        groups: dict[str | None, list[int]] = {}
        per_scene = bool(getattr(self.robot_model, "per_scene", False))  # a model per scene: plan each scene's rows apart
        for i, b in enumerate(b_of.tolist()):
            groups.setdefault(specs[b].info["scene"] if per_scene else None, []).append(i)
        plans, plan_order = [], []
        for sc, idx_list in groups.items():
            idx = b_of[torch.tensor(idx_list, dtype=torch.long)]
            plans.append(
                self._plan(
                    start[idx],
                    goals.flatten(0, 1)[rows[idx_list]],
                    forecast[idx],
                    history[idx],
                    None if obst is None else obst[idx],
                    None if radii is None else radii[idx],
                    scene=sc,
                )
            )
            plan_order += idx_list
        part = plans[0] if len(plans) == 1 else cat_mixtures(plans, torch.argsort(torch.tensor(plan_order)))
        P, Dm = part.num_components, part.event_size
        logits = part.logits.new_full((B * G, P), float("-inf"))
        loc = part.loc.new_zeros(B * G, P, Dm)
        cov = part.block_covariance
        eye = torch.eye(cov.shape[-1], dtype=cov.dtype).expand(B * G, P, cov.shape[-3], -1, -1)
        full_cov = eye.clone()
        lse = torch.logsumexp(part.logits, -1, keepdim=True)
        within = torch.where(torch.isfinite(lse), part.logits - lse, torch.full_like(part.logits, float("-inf")))
        logits[rows] = within + logw.flatten()[rows, None]
        loc[rows] = part.loc
        full_cov[rows] = cov
        logits = logits.reshape(B, G * P)
        empty = ~torch.isfinite(logits).any(-1)
        if bool(empty.any()):
            bad = specs[int(empty.nonzero()[0])].key
            raise ValueError(f"robot_model returned no valid mode for episode {bad!r} (every class invalid)")
        # keep the max_robot_modes heaviest components (a stable sort: ties keep goal-major order)
        order = torch.sort(logits, dim=-1, descending=True, stable=True).indices
        K = max(1, min(self.max_robot_modes, int(torch.isfinite(logits).sum(-1).max())))
        order = order[:, :K]
        logits = logits.gather(1, order)
        logits = logits - torch.logsumexp(logits, -1, keepdim=True)
        loc = loc.reshape(B, G * P, Dm).gather(1, order[..., None].expand(-1, -1, Dm))
        full_cov = full_cov.reshape(B, G * P, *cov.shape[-3:])
        full_cov = full_cov.gather(1, order[:, :, None, None, None].expand(-1, -1, *cov.shape[-3:]))
        robot = GaussianMixture(logits, loc, block_covariance=full_cov, validate_args=False)
        return robot, goals

    def _human(self, obs: torch.Tensor, specs: Sequence[EpisodeSpec]) -> GaussianMixture:
        """The human model's belief; per scene with that scene's goal set where the model has one."""
        goals = getattr(self.human_model, "scene_goals", None) if self.scene_goals else None
        per_scene = bool(getattr(self.human_model, "per_scene", False))
        scenes = [sp.info["scene"] for sp in specs]
        groups: dict[str | None, list[int]] = {}
        for i, sc in enumerate(scenes):
            groups.setdefault(sc if per_scene or (goals and sc in goals) else None, []).append(i)
        parts, order = [], []
        model: Any = self.human_model
        with torch.no_grad():
            for sc, idx in groups.items():
                kw = {} if sc is None else {"scene": sc}
                out = model.predict(obs[idx], horizon=self.horizon, **kw)
                parts.append(self._check(out, "human_model", obs.dtype))
                order += idx
        if len(parts) == 1:
            return parts[0]
        return cat_mixtures(parts, torch.argsort(torch.tensor(order)))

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
        ego, people, dest = g["ego"], g["people"], g["destination"]
        obs = ego[:, : self.obs_len]
        start = obs[:, -1]
        reference = ego[:, self.obs_len - 1 : self.obs_len + T]
        seen = self._observe(specs, obs)
        human = self._human(seen, specs)
        oracle = reference[:, -1] if self.robot_goal == "recorded_future" else None
        robot, goals = self._robot(specs, start, obs, self._forecast(people, T), dest, oracle)
        obst, radii = self.scene_obstacles(specs, start.dtype)
        return EpisodeBatch(
            specs=list(specs),
            dt=self.dt,
            start=start,
            goal=dest,
            reference=reference,
            people=people[:, 1 : T + 2],
            obstacles=obst,
            obstacle_radii=radii,
            human=human,
            robot=robot,
            observed=seen,
            extra={"ego": ego, "people_all": people, "people_dest": g["people_dest"], "robot_goals": goals},
        )


def _points(value: Any, where: str, width: int) -> np.ndarray:
    """``value`` as a finite ``(n x width)`` float array (a named error otherwise)."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        a = np.zeros((0, 0))
    if a.ndim != 2 or a.shape[1] != width or a.shape[0] == 0 or not np.isfinite(a).all():
        shape = "[x, y, r]" if width == 3 else "[x, y]"
        raise ValueError(f"{where}: expected a non-empty list of finite {shape} in metres, got {value!r}")
    return a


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
                out.append(EpisodeSpec(f"{sp.key}|s{s}", info, window=sp.window, seed=s))
        return out

    def _observe(self, specs: Sequence[EpisodeSpec], obs: torch.Tensor) -> torch.Tensor:
        B, L = obs.shape[:2]
        keep = torch.ones(B, L, dtype=torch.bool)
        for i, sp in enumerate(specs):
            g = torch.Generator().manual_seed(episode_seed(sp.key, int(sp.seed)))  # type: ignore[arg-type]  # seed set by episodes()
            keep[i] = torch.rand(L, generator=g, dtype=torch.float64) >= self.dropout
        if self.delay:
            keep[:, L - self.delay :] = False
        newest = L - 1 - self.delay
        keep[:, newest] = True  # the newest arrived measurement defines the link's state
        older = keep[:, :newest].any(-1)
        keep[:, newest - 1] |= ~older  # at least two measurements to estimate a velocity
        return torch.where(keep[..., None], obs, torch.full_like(obs, float("nan")))
