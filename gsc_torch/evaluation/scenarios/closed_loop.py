"""Beyond the paper: the platform executes the shared command and replans every step.

:class:`ClosedLoopScenario` runs the loop against either the recorded crowd (``crowd =
"replay"``: people move as recorded, whatever the platform does) or a crowd that reacts
(``crowd = "social_force"``: the people present at ``t0`` are simulated by the ``socialforce``
package, Helbing & Molnár's social force model in PyTorch, from their recorded positions,
velocities and destinations, with the platform as one more agent they avoid).
"""

from __future__ import annotations

from typing import Any, Literal, Sequence

import torch

from ... import Arbiter, flatten_trajectory, unflatten_trajectory
from ...geometry import point_at_arc_length, polyline_length, project_onto_polyline
from .base import EpisodeBatch, EpisodeSpec, Rollout, _arbitrate, check_numbers, episode_seed
from .crowd import CrowdReplayScenario

__all__ = ["ClosedLoopScenario", "SocialForceCrowd"]

CrowdModel = Literal["replay", "social_force"]
_MIN_SPEED = 1e-3  # preferred speeds below this (m/s) are raised to it: the simulator divides by them


class SocialForceCrowd:
    """A batch of independent social-force scenes, one per episode (``socialforce.Simulator``).

    Scene ``b`` holds the platform (agent 0) and the people present at ``t0``. Each
    :meth:`step` advances every scene by ``dt`` (the simulator's ``oversampling`` sub-steps):
    the people walk towards their destinations avoiding each other and the platform; agent 0
    walks as the *operator* would, towards ``aim`` at ``speed``, avoiding the people (its new
    position is the operator's command). The caller then places agent 0 where the platform
    actually went (:meth:`place_platform`).

    Args:
        people: ``(B x 2 x M x 2)`` positions at ``t0 - dt`` and ``t0`` (NaN = absent; people
            absent at ``t0`` are not simulated).
        destinations: ``(B x M x 2)`` where each person is going.
        platform: ``(B x 2)`` the platform at ``t0``; ``platform_velocity`` ``(B x 2)``.
        dt: step (s). tau: relaxation time (s). oversampling: sub-steps per step.
        v0, sigma: the pedestrian-pedestrian potential (m²/s², m), the package's defaults.
    """

    def __init__(
        self,
        people: torch.Tensor,
        destinations: torch.Tensor,
        platform: torch.Tensor,
        platform_velocity: torch.Tensor,
        *,
        dt: float,
        tau: float = 0.5,
        oversampling: int = 10,
        v0: float = 2.1,
        sigma: float = 0.3,
        default_speed: float = 1.2,
    ) -> None:
        import socialforce  # the crowd simulator (an install requirement)

        self.dtype = torch.float64
        self.sim = socialforce.Simulator(
            ped_ped=socialforce.potentials.PedPedPotential(v0=v0, sigma=sigma),
            delta_t=dt,
            tau=tau,
            oversampling=oversampling,
            dtype=self.dtype,
        )
        self.dt = dt
        B, _, M, _ = people.shape
        self.B, self.M = B, M
        now, before = people[:, 1].to(self.dtype), people[:, 0].to(self.dtype)
        self.present = torch.isfinite(now).all(-1)  # B M
        vel = torch.where(torch.isfinite(before).all(-1, keepdim=True), (now - before) / dt, torch.zeros_like(now))
        speed = vel.norm(dim=-1)
        speed = torch.where(torch.isfinite(before).all(-1), speed, torch.full_like(speed, default_speed))
        self.states: list[torch.Tensor] = []
        for b in range(B):
            idx = self.present[b].nonzero().flatten()
            n = len(idx) + 1
            s = torch.zeros(n, 10, dtype=self.dtype)
            s[0, 0:2], s[0, 2:4] = platform[b].to(self.dtype), platform_velocity[b].to(self.dtype)
            s[0, 6:8], s[0, 8], s[0, 9] = platform[b].to(self.dtype), tau, 0.0
            s[1:, 0:2], s[1:, 2:4] = now[b, idx], vel[b, idx]
            s[1:, 6:8] = destinations[b, idx].to(self.dtype)
            s[1:, 8], s[1:, 9] = tau, speed[b, idx].clamp_min(_MIN_SPEED)
            self.states.append(s)

    def positions(self) -> torch.Tensor:
        """``(B x M x 2)`` the people's current positions (NaN where not simulated)."""
        out = torch.full((self.B, self.M, 2), float("nan"), dtype=self.dtype)
        for b, s in enumerate(self.states):
            out[b, self.present[b]] = s[1:, 0:2]
        return out

    def step(self, aim: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        """Advance every scene by ``dt``; returns the operator's command ``(B x 2)``.

        ``aim (B x 2)``: the operator's destination this step; ``speed (B)``: their preferred
        speed (m/s).
        """
        cmd = torch.empty(self.B, 2, dtype=self.dtype)
        with torch.no_grad():
            for b in range(self.B):
                s = self.states[b].clone()
                s[0, 6:8], s[0, 9] = aim[b].to(self.dtype), max(float(speed[b]), _MIN_SPEED)
                s = self.sim(s).detach()
                self.states[b] = s
                cmd[b] = s[0, 0:2]
        return cmd

    def place_platform(self, position: torch.Tensor, velocity: torch.Tensor) -> None:
        """Put agent 0 where the platform is (``(B x 2)`` each)."""
        for b, s in enumerate(self.states):
            s[0, 0:2], s[0, 2:4] = position[b].to(self.dtype), velocity[b].to(self.dtype)
            s[0, 4:6] = 0.0


class ClosedLoopScenario(CrowdReplayScenario):
    """Beyond the paper: the platform executes the shared command and replans every step.

    Episodes are crowd-replay windows with ``max(steps, horizon)`` recorded annotations after
    ``t0``. At each step ``k`` the human model sees the operator's last ``obs_len`` commands, the
    robot model plans from the platform's position ``p_k`` (its goals by ``robot_goal``, from
    the platform's own past; the crowd forecast from the people's last two positions), the
    arbiter fuses both, and the platform moves to the first waypoint of the shared command, at
    most ``platform_max_speed`` (it stays where the arbiter stops).

    The simulated operator wants their own route, on their chosen side: every step they aim at
    the point ``lookahead`` metres ahead, along their recorded path, of the point of it closest
    to the platform (pure pursuit; so they react to where the platform actually is and correct a
    drift), at their recorded speed. With ``crowd = "replay"`` their command is that move; with
    ``crowd = "social_force"`` the operator is a social-force agent walking towards that aim
    point among the simulated people (their command is where that agent would go). The
    operator's recorded route is the simulated human's intent, never given to a belief.
    ``operator_noise`` (m) adds seeded Gaussian jitter to the commands.

    Metrics use the executed path (``steps + 1`` points) against the recorded one, and the
    crowd as it moved in *that* rollout. With ``crowd = "social_force"`` the human's reference
    rollout is the operator driving alone (every command executed): excess collisions are
    collisions that the unassisted operator did not have in the same simulated crowd.

    Args:
        steps: executed steps per episode.
        lookahead: pure-pursuit look-ahead along the recorded path (m).
        operator_noise: standard deviation of the operator's command jitter (m).
        crowd: ``"replay"`` or ``"social_force"`` (above).
        social_force: keyword arguments of :class:`SocialForceCrowd` (``tau``, ``oversampling``,
            ``v0``, ``sigma``).
        platform_max_speed: the platform moves at most this fast (m/s): it executes the first
            waypoint of the shared command as far as its drive allows.
        (others: see :class:`CrowdReplayScenario`)
    """

    name = "closed_loop"

    def __init__(
        self,
        *args: Any,
        steps: int = 12,
        lookahead: float = 1.0,
        operator_noise: float = 0.0,
        crowd: CrowdModel = "replay",
        social_force: dict[str, float] | None = None,
        platform_max_speed: float = 2.0,
        **kwargs: Any,
    ) -> None:
        kwargs.setdefault("crowd_forecast", "constant_velocity")
        super().__init__(*args, **kwargs)
        if not isinstance(steps, int) or steps < 1:
            raise ValueError(f"steps must be an int >= 1, got {steps!r}")
        check_numbers(
            positive=dict(lookahead=lookahead, platform_max_speed=platform_max_speed), nonnegative=dict(operator_noise=operator_noise)
        )
        if crowd not in ("replay", "social_force"):
            raise ValueError(f"crowd must be 'replay' or 'social_force', got {crowd!r}")
        if crowd == "social_force" and self.crowd_forecast == "recorded":
            raise ValueError("crowd_forecast 'recorded' has no meaning with a simulated crowd")
        sf: dict[str, Any] = dict(social_force or {})
        unknown = set(sf) - {"tau", "oversampling", "v0", "sigma", "default_speed"}
        if unknown:
            raise ValueError(f"social_force: unknown keys {sorted(unknown)}")
        self.steps, self.lookahead, self.operator_noise = steps, lookahead, operator_noise
        self.platform_max_speed = float(platform_max_speed)
        self.crowd, self.social_force = crowd, sf
        # future annotations needed: the operator's route over the executed steps, and the
        # oracle goal one horizon after the last step where that ablation is asked for
        need = steps + self.horizon if self.robot_goal == "recorded_future" else max(steps, self.horizon)
        self._extra_future = need - self.horizon

    def episodes(self) -> list[EpisodeSpec]:
        base = super().episodes()
        for sp in base:
            sp.info["crowd"] = self.crowd
        if self.operator_noise == 0:
            return base
        return [EpisodeSpec(f"{sp.key}|s{s}", dict(sp.info, seed=s), window=sp.window, seed=s) for sp in base for s in self.context.seeds]

    def build(self, specs: Sequence[EpisodeSpec]) -> EpisodeBatch:
        S = self.steps
        batch = super().build(specs)
        ego, people = batch.extra["ego"], batch.extra["people_all"]
        batch.reference = ego[:, self.obs_len - 1 : self.obs_len + S]
        batch.people = people[:, 1 : S + 2]
        route = ego[:, self.obs_len - 1 :]  # recorded path from t0
        batch.extra["route"] = route
        batch.extra["speed"] = polyline_length(route[:, : S + 1]) / S  # metres per step
        if self.operator_noise > 0:
            noise = torch.zeros(len(specs), S, 2, dtype=ego.dtype)
            for i, sp in enumerate(specs):
                g = torch.Generator().manual_seed(episode_seed(sp.key, int(sp.seed)))  # type: ignore[arg-type]  # seed set by episodes()
                noise[i] = self.operator_noise * torch.randn(S, 2, generator=g, dtype=torch.float64).to(ego.dtype)
            batch.extra["noise"] = noise
        return batch

    def _aim(self, p: torch.Tensor, route: torch.Tensor, S: int) -> torch.Tensor:
        """The operator's pure-pursuit aim point ``(B x 2)`` on their recorded route, from ``p``."""
        pts = route[:, : S + 1]  # the recorded path to the goal
        s_here = project_onto_polyline(p, pts, eps=1e-12).arc_length
        return point_at_arc_length(pts, (s_here + self.lookahead)[:, None], eps=1e-12).squeeze(1)

    def _operator(self, p: torch.Tensor, route: torch.Tensor, speed: torch.Tensor, S: int) -> torch.Tensor:
        """The operator's commanded next position ``(B x 2)`` from platform position ``p`` (replay crowd)."""
        step = self._aim(p, route, S) - p
        n = step.norm(dim=-1, keepdim=True)
        return p + step / n.clamp_min(1e-9) * torch.minimum(n, speed[:, None])

    def _crowd_sim(self, batch: EpisodeBatch) -> SocialForceCrowd:
        people = batch.extra["people_all"]
        v0 = (batch.extra["ego"][:, self.obs_len - 1] - batch.extra["ego"][:, self.obs_len - 2]) / self.dt
        kw: dict[str, Any] = dict(self.social_force)
        return SocialForceCrowd(people[:, :2], batch.extra["people_dest"], batch.start, v0, dt=self.dt, **kw)

    def reference_rollout(self, batch: EpisodeBatch) -> Rollout:
        """The human's reference: the recorded path (replay), or the operator driving alone (social force)."""
        if self.crowd == "replay":
            return super().reference_rollout(batch)
        return self._loop(batch, None)

    def rollout(self, batch: EpisodeBatch, arbiter: Arbiter) -> Rollout:
        return self._loop(batch, arbiter)

    def _loop(self, batch: EpisodeBatch, arbiter: Arbiter | None) -> Rollout:
        """Run the loop; ``arbiter = None``: every operator command is executed (teleoperation)."""
        S, T, L = self.steps, self.horizon, self.obs_len
        route, speed, people = batch.extra["route"], batch.extra["speed"], batch.extra["people_all"]
        dtype = batch.start.dtype
        assert batch.observed is not None
        cmds = batch.observed.clone()  # the operator's inputs so far (the recorded past)
        p = batch.start.clone()
        path = [p]
        hist_ego = batch.extra["ego"][:, :L]
        sim = self._crowd_sim(batch) if self.crowd == "social_force" else None
        crowd_hist = [people[:, 0], people[:, 1]]
        sim_people: list[torch.Tensor] = []
        if sim is not None:  # people not simulated (absent at t0) are absent throughout
            sim_people.append(torch.where(sim.present[..., None], people[:, 1], torch.full_like(people[:, 1], float("nan"))))
        stop_any = torch.zeros(len(batch), dtype=torch.bool)
        seconds, first, pruned = 0.0, None, torch.zeros(len(batch), dtype=dtype)
        human, robot = batch.human, batch.robot
        for k in range(S):
            if arbiter is not None:
                if k > 0:
                    human = self._human(cmds[:, -L:], batch.specs)
                    hist = torch.cat([hist_ego, torch.stack(path[1:], 1)], 1)[:, -L:]
                    recent = torch.stack(crowd_hist[-2:], 1)  # the crowd at the last two steps
                    oracle = route[:, k + T] if self.robot_goal == "recorded_future" else None
                    if self.crowd_forecast == "recorded":
                        recent = people[:, k : k + 2 + T]
                    robot, _ = self._robot(batch.specs, p, hist, self._forecast(recent, T), batch.goal, oracle)
                hold = flatten_trajectory(p[:, None].expand(-1, T, 2))
                out, sec = _arbitrate(arbiter, human, robot, hold, self.context.timing_repeats)
                seconds += sec
                if first is None:
                    first = out
                stop_any |= out.stop
                pruned += out.pruned_mass
            # the operator's input at step k, from where the platform is now: where they want it
            # to be at step k + 1 (the newest "measurement" of the human model at that step)
            if sim is None:
                c = self._operator(p, route, speed, S)
            else:
                c = sim.step(self._aim(p, route, S), speed / self.dt).to(dtype)
            if "noise" in batch.extra:
                c = c + batch.extra["noise"][:, k]
            cmds = torch.cat([cmds, c[:, None]], 1)
            target = c if arbiter is None else unflatten_trajectory(out.command)[:, 0]
            step = target - p
            n = step.norm(dim=-1, keepdim=True)
            limit = self.platform_max_speed * self.dt
            p_next = torch.where(n > limit, p + step * (limit / n.clamp_min(1e-12)), target)
            if sim is not None:
                sim.place_platform(p_next, (p_next - p) / self.dt)
                now = sim.positions().to(dtype)
                sim_people.append(now)
                crowd_hist.append(now)
            else:
                crowd_hist.append(people[:, k + 2])
            p = p_next
            path.append(p)
        crowd = torch.stack(sim_people, 1) if sim_people else None
        if arbiter is None:
            return Rollout(torch.stack(path, 1), stop_any, float("nan"), 0, None, None, people=crowd)
        return Rollout(torch.stack(path, 1), stop_any, seconds, S, first, pruned / S, people=crowd)
