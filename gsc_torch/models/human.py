r"""The human intent model: a GP mixture over future trajectories (paper Eq. III.1, human part).

:class:`HumanIntentModel` turns an observed prefix of positions into
:math:`p(\mathbf h \mid \mathbf z^h_{1:t}) = \sum_i w_i \mathcal N(\mathbf h \mid \mu_i, \Sigma_i)`,
a :class:`~gsc_torch.GaussianMixture` over the next ``T`` positions, batched over agents.

Intentions
----------
Two families of intentions share one Gaussian-process machinery.

* **Egocentric intention modes** (always present; they are also the *fallback* for intentions
  outside any goal set). The agent's frame is anchored at its last valid observation ``p0``
  with the velocity ``v`` of its last two valid observations (heading ``theta``, speed ``s``).
  Agents are binned by speed (``speed_edges``); in every bin the model holds ``modes_per_bin``
  offset trajectories ``c_k (T x 2)`` in the heading-aligned frame, learned by k-means over
  training windows of ``R(theta)^T (future - constant-velocity prediction)``. The first mode of
  every bin is fixed at the coordinate-wise median of those residuals: the *central* mode, a
  constant-velocity GP mode that the others refine (turns, slowing down, speeding up).
  The modes are egocentric, so they transfer across scenes (leave-one-scene-out).
* **Goal intentions** (when a goal set ``goals (G x 2)`` is given, or stored for a scene). Mode
  ``g`` moves at the current speed from ``p0`` towards goal ``g``, its velocity blended from the
  current one with time constant ``goal_blend_time``, and stops at the goal.

The GP of each mode
-------------------
``x`` and ``y`` are independent GPs in time ``tau`` (seconds, ``0`` = the last observation slot,
observations at ``-(T_obs-1)dt .. 0``, predictions at ``dt .. T dt``). Mode ``i`` has the prior
mean ``m_i(tau)`` = the constant-velocity line through the anchors, plus (for ``tau > 0``) the
mode's offset ``R(theta) c_k(tau)`` (egocentric) or goal-directed displacement (goal), and the
residual kernel ``ScaleKernel(MaternKernel(nu) | RBFKernel)`` plus Gaussian noise, one set of
hyper-parameters per egocentric mode (goal modes use the central mode's kernel of their speed
bin). Conditioning on the prefix is the exact GP posterior over the future times given the
observed positions (:meth:`HumanIntentModel.condition`): ``mu_f = m_f + K_fo K_oo^{-1} (z_o - m_o)``,
``Sigma_f = K_ff - K_fo K_oo^{-1} K_of`` (+ observation noise), batched with torch Cholesky
factors; missing observations (``NaN`` rows) are masked out exactly.

The kernel hyper-parameters are learned by the exact marginal likelihood (GPyTorch kernels,
likelihood and linear operators, :meth:`HumanIntentModel.marginal_log_likelihood`) of the
training windows' residuals under their assigned mode. Default kernel: Matern-1/2 (an OU
residual); smoother kernels extrapolate the prefix residual and were worse on
leave-one-scene-out ETH/UCY (see ``models/human_eth_ucy.md``).

Weights
-------
``p(intention | prefix) ∝ p(intention) p(prefix | intention)``: the goal family has prior mass
``goal_rate`` (learned: fraction of training windows whose track ends at a goal of its scene),
split by the goals' prior (learned per scene: how many tracks end there; uniform for a given
goal set), and the prefix likelihood is the agreement of the heading with the direction to the
goal, a von Mises density with concentration ``kappa`` learned by maximum likelihood (uniform
``1/2pi`` for the fallback family, and for everybody slower than ``min_speed``). The fallback mass
is split over the egocentric modes by their learned frequencies in the agent's speed bin.
Modes with weight below ``prune_threshold`` are pruned (``-inf`` logits), and at most
``max_modes`` are kept, so the number of modes varies per agent and over time.
"""

from __future__ import annotations

import math
import os
from typing import Any, NamedTuple, Sequence

import gpytorch
import torch
from torch import nn

from ..linalg import psd_safe_cholesky
from ..mixture import GaussianMixture, flatten_trajectory
from .human_kmeans import kmeans

__all__ = [
    "HumanIntentModel",
    "HumanIntentTracker",
    "HumanFrame",
    "KERNELS",
    "synthetic_walks",
]

#: Residual kernels: name -> Matern smoothness ``nu`` (``None`` = RBF).
KERNELS: dict[str, float | None] = {"matern12": 0.5, "matern32": 1.5, "matern52": 2.5, "rbf": None}

_LOG_2PI = math.log(2.0 * math.pi)


class HumanFrame(NamedTuple):
    """The egocentric frame of each agent, from its last two valid observations.

    Attributes:
        p0: ``(B x 2)`` anchor position (last valid observation).
        velocity: ``(B x 2)`` velocity of the last two valid observations (zero with one).
        t_anchor: ``(B,)`` time of the anchor relative to the last slot (``<= 0``), seconds.
        speed: ``(B,)`` ``|velocity|``.
        rotation: ``(B x 2 x 2)`` heading rotation ``R(theta)`` (egocentric -> world).
        speed_bin: ``(B,)`` int64 speed bin.
        valid: ``(B x T_obs)`` bool, observed (non-NaN) rows.
    """

    p0: torch.Tensor
    velocity: torch.Tensor
    t_anchor: torch.Tensor
    speed: torch.Tensor
    rotation: torch.Tensor
    speed_bin: torch.Tensor
    valid: torch.Tensor


def _rotation(theta: torch.Tensor) -> torch.Tensor:
    c, s = theta.cos(), theta.sin()
    return torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)


def _von_mises_kappa(mean_cos: float) -> float:
    """Maximum-likelihood von Mises concentration for a known mean direction (Best & Fisher)."""
    r = min(max(mean_cos, 1e-6), 1.0 - 1e-6)
    if r < 0.53:
        k = 2 * r + r**3 + 5 * r**5 / 6
    elif r < 0.85:
        k = -0.4 + 1.39 * r + 0.43 / (1 - r)
    else:
        k = 1 / (r**3 - 4 * r**2 + 3 * r)
    kt = torch.tensor(k, dtype=torch.float64)
    for _ in range(20):  # Newton on A1(k) = I1(k)/I0(k) = r
        a = torch.special.i1e(kt) / torch.special.i0e(kt)
        da = 1 - a / kt - a * a
        kt = (kt - (a - r) / da).clamp_min(1e-6)
    return float(kt)


class HumanIntentModel(nn.Module):
    """GP mixture over a human's future trajectory, conditioned on the observed prefix.

    Args:
        obs_len: observed steps of a training window (any number works at inference).
        pred_len: predicted steps the modes were learned for (shorter horizons truncate, longer
            ones extrapolate the mode offsets linearly).
        dt: seconds between steps.
        speed_edges: increasing speeds (m/s) separating the speed bins of the egocentric modes.
        modes_per_bin: egocentric modes per speed bin (the first is the fixed central mode).
        kernel: residual kernel, one of :data:`KERNELS`.
        max_modes: at most this many components are returned.
        prune_threshold: components with weight below it are pruned (``-inf`` logits).
        min_speed: below this speed (m/s) the heading is not informative about goals.
        goal_blend_time: seconds over which a goal mode turns from the current velocity to the
            goal direction.
        noise_floor: lower bound of the GP observation-noise variance (m^2).

    Shapes: ``obs (B x T_obs x 2)`` world positions in metres, ``NaN`` rows = missing;
    ``goals (G x 2)``; output :class:`~gsc_torch.GaussianMixture` with batch ``(B,)``,
    ``K = min(max_modes, modes_per_bin + G)`` components, event ``D = 2 T`` (channel-major).
    The GP math runs in float64; the mixture has the dtype of ``obs``.
    """

    def __init__(
        self,
        obs_len: int = 8,
        pred_len: int = 12,
        dt: float = 0.4,
        speed_edges: Sequence[float] = (0.3, 0.9),
        modes_per_bin: int = 5,
        kernel: str = "matern12",
        max_modes: int = 5,
        prune_threshold: float = 1e-3,
        min_speed: float = 0.2,
        goal_blend_time: float = 1.5,
        noise_floor: float = 1e-4,
    ) -> None:
        super().__init__()
        if kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {list(KERNELS)}, got {kernel!r}")
        edges = [float(e) for e in speed_edges]
        if any(b <= a for a, b in zip(edges, edges[1:])) or any(e <= 0 for e in edges):
            raise ValueError(f"speed_edges must be positive and increasing, got {edges}")
        if obs_len < 2 or pred_len < 1 or modes_per_bin < 1 or max_modes < 1:
            raise ValueError(
                f"need obs_len >= 2, pred_len >= 1, modes_per_bin >= 1, max_modes >= 1; got "
                f"{obs_len}, {pred_len}, {modes_per_bin}, {max_modes}"
            )
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be positive, got {dt}")
        if not 0.0 <= prune_threshold < 1.0:
            raise ValueError(f"prune_threshold must be in [0, 1), got {prune_threshold}")
        self.obs_len, self.pred_len, self.dt = int(obs_len), int(pred_len), float(dt)
        self.modes_per_bin, self.kernel_name = int(modes_per_bin), kernel
        self.max_modes, self.prune_threshold = int(max_modes), float(prune_threshold)
        self.min_speed, self.goal_blend_time = float(min_speed), float(goal_blend_time)
        self.noise_floor = float(noise_floor)
        nb = len(edges) + 1
        M = nb * self.modes_per_bin
        f64 = torch.float64
        self.register_buffer("speed_edges", torch.tensor(edges, dtype=f64))
        self.register_buffer("offsets", torch.zeros(nb, self.modes_per_bin, self.pred_len, 2, dtype=f64))
        self.register_buffer("log_prior", torch.full((nb, self.modes_per_bin), -math.log(self.modes_per_bin), dtype=f64))
        self.register_buffer("kappa", torch.tensor(2.0, dtype=f64))
        self.register_buffer("goal_rate", torch.tensor(0.5, dtype=f64))
        self.register_buffer("fitted", torch.tensor(False))
        nu = KERNELS[kernel]
        bs = torch.Size([M])
        base = gpytorch.kernels.RBFKernel(batch_shape=bs) if nu is None else gpytorch.kernels.MaternKernel(nu=nu, batch_shape=bs)
        self.covar_module = gpytorch.kernels.ScaleKernel(base, batch_shape=bs)
        self.likelihood = gpytorch.likelihoods.GaussianLikelihood(
            batch_shape=bs, noise_constraint=gpytorch.constraints.GreaterThan(self.noise_floor)
        )
        self.to(f64)
        self.reset_hyperparameters()
        #: scene name -> (goals (G x 2), log prior (G,)), float64; see :meth:`set_scene_goals`.
        self.scene_goals: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}

    # ------------------------------------------------------------------ configuration
    @property
    def num_speed_bins(self) -> int:
        return int(self.speed_edges.numel()) + 1

    @property
    def num_modes(self) -> int:
        """Egocentric modes over all speed bins (= GP hyper-parameter sets)."""
        return self.num_speed_bins * self.modes_per_bin

    def config(self) -> dict[str, Any]:
        """The constructor arguments as plain values (for checkpoints and Lightning)."""
        return dict(
            obs_len=self.obs_len,
            pred_len=self.pred_len,
            dt=self.dt,
            speed_edges=[float(e) for e in self.speed_edges.tolist()],
            modes_per_bin=self.modes_per_bin,
            kernel=self.kernel_name,
            max_modes=self.max_modes,
            prune_threshold=self.prune_threshold,
            min_speed=self.min_speed,
            goal_blend_time=self.goal_blend_time,
            noise_floor=self.noise_floor,
        )

    def reset_hyperparameters(self, lengthscale: float = 5.0, outputscale: float = 0.25, noise: float = 1e-3) -> None:
        """Set every mode's kernel hyper-parameters (seconds, m^2, m^2)."""
        with torch.no_grad():
            self.covar_module.base_kernel.lengthscale = torch.full_like(self.covar_module.base_kernel.lengthscale, lengthscale)
            self.covar_module.outputscale = torch.full_like(self.covar_module.outputscale, outputscale)
            self.likelihood.noise = torch.full_like(self.likelihood.noise, max(noise, 2 * self.noise_floor))

    def hyperparameters(self) -> dict[str, torch.Tensor]:
        """``{"lengthscale", "outputscale", "noise"}``, each ``(M,)`` float64 (detached)."""
        return {
            "lengthscale": self.covar_module.base_kernel.lengthscale.detach().reshape(-1).clone(),
            "outputscale": self.covar_module.outputscale.detach().reshape(-1).clone(),
            "noise": self.likelihood.noise.detach().reshape(-1).clone(),
        }

    # ------------------------------------------------------------------ scene goals
    def set_scene_goals(self, scene: str, goals: torch.Tensor, prior: torch.Tensor | None = None) -> None:
        """Store the goal set of ``scene``: ``goals (G x 2)``, optional ``prior (G,)`` weights."""
        g = torch.as_tensor(goals, dtype=torch.float64).reshape(-1, 2)
        if g.shape[0] == 0 or not bool(torch.isfinite(g).all()):
            raise ValueError(f"goals of scene {scene!r} must be a non-empty finite (G x 2) tensor")
        if prior is None:
            lp = torch.full((g.shape[0],), -math.log(g.shape[0]), dtype=torch.float64)
        else:
            p = torch.as_tensor(prior, dtype=torch.float64).reshape(-1)
            if p.shape[0] != g.shape[0] or bool((p < 0).any()) or float(p.sum()) <= 0:
                raise ValueError(f"prior of scene {scene!r} must be (G,) non-negative with a positive sum")
            lp = (p / p.sum()).log()
        self.scene_goals[str(scene)] = (g.clone(), lp)

    def fit_scene_goals(
        self, scene: str, endpoints: torch.Tensor, num_goals: int = 6, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Learn the goals of ``scene`` by k-means over where its tracks end (``endpoints (P x 2)``).

        Returns the goals ``(G x 2)``; the prior is the fraction of tracks ending at each.
        """
        e = torch.as_tensor(endpoints, dtype=torch.float64).reshape(-1, 2)
        e = e[torch.isfinite(e).all(-1)]
        k = max(1, min(int(num_goals), e.shape[0]))
        res = kmeans(e, k, generator=generator if generator is not None else torch.Generator().manual_seed(0))
        self.set_scene_goals(scene, res.centres, res.counts.to(torch.float64) + 1.0)
        return res.centres

    def _resolve_goals(
        self, goals: torch.Tensor | None, goal_prior: torch.Tensor | None, scene: str | None
    ) -> tuple[torch.Tensor, torch.Tensor] | None:
        if goals is not None:
            g = torch.as_tensor(goals).to(torch.float64).reshape(-1, 2)
            if g.shape[0] == 0:
                return None
            if not bool(torch.isfinite(g).all()):
                raise ValueError("goals must be finite")
            if goal_prior is None:
                lp = torch.full((g.shape[0],), -math.log(g.shape[0]), dtype=torch.float64)
            else:
                p = torch.as_tensor(goal_prior).to(torch.float64).reshape(-1)
                if p.shape[0] != g.shape[0] or bool((p < 0).any()) or float(p.sum()) <= 0:
                    raise ValueError("goal_prior must be (G,) non-negative with a positive sum")
                lp = (p / p.sum()).log()
            return g.to(self.offsets.device), lp.to(self.offsets.device)
        if scene is not None:
            if scene not in self.scene_goals:
                raise KeyError(f"no goals stored for scene {scene!r}; stored: {sorted(self.scene_goals)}")
            g, lp = self.scene_goals[scene]
            return g.to(self.offsets.device), lp.to(self.offsets.device)
        return None

    # ------------------------------------------------------------------ frame and times
    def obs_times(self, t_obs: int) -> torch.Tensor:
        """``(T_obs,)`` observation times ``-(T_obs-1) dt .. 0``."""
        return (torch.arange(t_obs, dtype=torch.float64, device=self.offsets.device) - (t_obs - 1)) * self.dt

    def future_times(self, horizon: int) -> torch.Tensor:
        """``(T,)`` prediction times ``dt .. T dt``."""
        return torch.arange(1, horizon + 1, dtype=torch.float64, device=self.offsets.device) * self.dt

    def frame(self, obs: torch.Tensor) -> HumanFrame:
        """The egocentric frame of ``obs (B x T_obs x 2)`` (float64); NaN rows are missing.

        Raises:
            ValueError: an agent has no valid observation (names the first such index).
        """
        if obs.dim() != 3 or obs.shape[-1] != 2:
            raise ValueError(f"obs must have shape (B x T_obs x 2), got {tuple(obs.shape)}")
        if not obs.is_floating_point():
            raise ValueError(f"obs must be a floating-point tensor (NaN marks a missing row), got {obs.dtype}")
        if bool(torch.isinf(obs).any()):
            bad = torch.isinf(obs).nonzero()[0].tolist()
            raise ValueError(f"obs contains inf at [agent {bad[0]}, step {bad[1]}]; mark a missing row with NaN")
        o = obs.to(torch.float64)
        B, To, _ = o.shape
        valid = ~torch.isnan(o).any(-1)
        if not bool(valid.any(-1).all()):
            bad = int((~valid.any(-1)).nonzero()[0, 0])
            raise ValueError(f"obs[{bad}] has no valid (finite) observation")
        ar = torch.arange(To, device=o.device)
        last = torch.where(valid, ar, -1).amax(-1)
        prev = torch.where(valid & (ar < last[:, None]), ar, -1).amax(-1)
        bi = torch.arange(B, device=o.device)
        p0 = o[bi, last]
        has_prev = prev >= 0
        pp = o[bi, prev.clamp_min(0)]
        gap = ((last - prev).clamp_min(1)).to(torch.float64) * self.dt
        v = torch.where(has_prev[:, None], (p0 - pp) / gap[:, None], torch.zeros_like(p0))
        speed = v.norm(dim=-1)
        theta = torch.where(speed > 0, torch.atan2(v[:, 1], v[:, 0]), torch.zeros_like(speed))
        t_anchor = (last - (To - 1)).to(torch.float64) * self.dt
        sbin = torch.bucketize(speed, self.speed_edges)
        return HumanFrame(p0, v, t_anchor, speed, _rotation(theta), sbin, valid)

    def mode_offsets(self, horizon: int) -> torch.Tensor:
        """``(n_bins x modes_per_bin x horizon x 2)`` heading-frame offsets (truncated / linearly
        extrapolated beyond ``pred_len``)."""
        c = self.offsets
        if horizon <= self.pred_len:
            return c[:, :, :horizon]
        prev = c[:, :, -2] if self.pred_len > 1 else torch.zeros_like(c[:, :, -1])
        rate = c[:, :, -1] - prev
        extra = torch.arange(1, horizon - self.pred_len + 1, dtype=c.dtype, device=c.device)
        ext = c[:, :, -1:, :] + extra[:, None] * rate[:, :, None, :]
        return torch.cat([c, ext], 2)

    # ------------------------------------------------------------------ GP pieces
    def kernel_matrices(self, times: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Noise-free residual covariances ``(M x n x n)`` of every mode at ``times (n,)``, and
        the noise variances ``(M,)``."""
        K = self.covar_module(times.to(torch.float64)[:, None]).to_dense()
        return K, self.likelihood.noise.reshape(-1)

    def condition(
        self,
        tau_obs: torch.Tensor,
        tau_fut: torch.Tensor,
        resid_obs: torch.Tensor,
        valid: torch.Tensor,
        mode_index: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Batched GP posterior of the future residual given the observed residual.

        Args:
            tau_obs: ``(T_obs,)`` observation times; tau_fut: ``(T,)`` prediction times.
            resid_obs: ``(B x T_obs x 2)`` observed positions minus the prior mean (any value
                where missing).
            valid: ``(B x T_obs)`` bool, observed rows.
            mode_index: ``(B x K)`` int64 GP (hyper-parameter set) of each component.

        Returns:
            ``mean (B x K x T x 2)`` posterior mean of the future residual and ``cov (B x K x T x T)``
            its covariance per channel, observation noise included.
        """
        To, T = tau_obs.shape[0], tau_fut.shape[0]
        Kall, noise = self.kernel_matrices(torch.cat([tau_obs, tau_fut]))
        eye_o = torch.eye(To, dtype=Kall.dtype, device=Kall.device)
        eye_f = torch.eye(T, dtype=Kall.dtype, device=Kall.device)
        Koo = Kall[:, :To, :To] + noise[:, None, None] * eye_o
        Kfo = Kall[:, To:, :To]
        Kff = Kall[:, To:, To:] + noise[:, None, None] * eye_f
        r = torch.where(valid[..., None], resid_obs.to(Kall.dtype), torch.zeros((), dtype=Kall.dtype))
        if bool(valid.all()):
            L = psd_safe_cholesky(Koo, name="prefix covariance")
            A = torch.cholesky_solve(Kfo.transpose(-1, -2), L).transpose(-1, -2)  # (M x T x To)
            P = Kff - A @ Kfo.transpose(-1, -2)
            A_b, P_b = A[mode_index], P[mode_index]
        else:
            m2 = valid[:, None, :, None] & valid[:, None, None, :]
            Koo_b = torch.where(m2, Koo[mode_index], eye_o)
            Kfo_b = Kfo[mode_index] * valid[:, None, None, :].to(Kall.dtype)
            L = psd_safe_cholesky(Koo_b, name="prefix covariance")
            A_b = torch.cholesky_solve(Kfo_b.transpose(-1, -2), L).transpose(-1, -2)
            P_b = Kff[mode_index] - A_b @ Kfo_b.transpose(-1, -2)
        mean = torch.einsum("bkfo,boc->bkfc", A_b, r)
        P_b = 0.5 * (P_b + P_b.transpose(-1, -2))
        return mean, P_b

    def _goal_means(self, fr: HumanFrame, goals: torch.Tensor, tau_fut: torch.Tensor) -> torch.Tensor:
        """``(B x G x T x 2)`` goal-directed prior means."""
        d = goals[None] - fr.p0[:, None]  # B G 2
        dist = d.norm(dim=-1).clamp_min(1e-9)
        u = d / dist[..., None]
        s = fr.speed[:, None, None, None]
        tb = max(self.goal_blend_time, 1e-6)
        el = (tau_fut[None, :] - fr.t_anchor[:, None]).clamp_min(0.0)  # B T: time since the anchor
        w = tb * (1 - torch.exp(-el / tb))  # B T
        disp = w[:, None, :, None] * fr.velocity[:, None, None, :] + (el - w)[:, None, :, None] * s * u[:, :, None, :]
        along = (disp * u[:, :, None, :]).sum(-1)  # B G T
        arrived = along >= dist[..., None]
        pos = fr.p0[:, None, None, :] + disp
        return torch.where(arrived[..., None], goals[None, :, None, :].expand_as(pos), pos)

    def goal_log_posterior(
        self, obs: torch.Tensor, goals: torch.Tensor, goal_prior: torch.Tensor | None = None, frame: HumanFrame | None = None
    ) -> torch.Tensor:
        """``(B x (G+1))`` log posterior over the goals and (last column) the fallback intention.

        ``log p(g | prefix) = log goal_rate + log prior_g + kappa cos(heading - dir_g) - log(2 pi I0(kappa))``;
        fallback: ``log(1 - goal_rate) - log 2 pi``; agents slower than ``min_speed`` get the
        prior. Normalised over the ``G + 1`` entries.
        """
        resolved = self._resolve_goals(goals, goal_prior, None)
        if resolved is None:
            raise ValueError("goal_log_posterior needs a non-empty goal set")
        g, lp = resolved
        fr = self.frame(obs) if frame is None else frame
        return self._goal_log_posterior(fr, g, lp)

    def _goal_log_posterior(self, fr: HumanFrame, g: torch.Tensor, lp: torch.Tensor) -> torch.Tensor:
        d = g[None] - fr.p0[:, None]
        dn = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        h = fr.velocity / fr.speed.clamp_min(1e-12)[:, None]
        cos = (dn * h[:, None]).sum(-1)
        kappa = self.kappa.clamp_min(0.0)
        moving = (fr.speed >= self.min_speed)[:, None]
        log_vm = kappa * cos - (torch.log(torch.special.i0e(kappa)) + kappa) - _LOG_2PI
        log_vm = torch.where(moving, log_vm, torch.full_like(log_vm, -_LOG_2PI))
        rate = self.goal_rate.clamp(1e-6, 1 - 1e-6)
        lg = rate.log() + lp[None] + log_vm
        lf = (1 - rate).log() - _LOG_2PI + torch.zeros_like(lg[:, :1])
        return torch.log_softmax(torch.cat([lg, lf], -1), -1)

    # ------------------------------------------------------------------ prediction
    def predict(
        self,
        obs: torch.Tensor,
        horizon: int | None = None,
        goals: torch.Tensor | None = None,
        *,
        goal_prior: torch.Tensor | None = None,
        scene: str | None = None,
    ) -> GaussianMixture:
        """The GP mixture over the next ``horizon`` positions of every agent.

        Args:
            obs: ``(B x T_obs x 2)`` observed world positions (metres), ``NaN`` rows = missing;
                at least one valid row per agent, two for a velocity (one gives a standing agent).
            horizon: ``T`` steps ahead (default ``pred_len``).
            goals: ``(G x 2)`` goal set for this call (adds goal intentions); else the goals
                stored for ``scene``; else only the egocentric modes.
            goal_prior: ``(G,)`` prior weights of ``goals`` (default uniform).
            scene: name of a scene whose stored goals (:meth:`set_scene_goals`) to use.

        Returns:
            :class:`~gsc_torch.GaussianMixture` with batch ``(B,)``, ``K`` components (pruned
            ones have ``-inf`` logits), means ``(B x K x 2T)`` channel-major, block covariance
            ``(B x K x 2 x T x T)``, dtype of ``obs``.
        """
        out = self._predict(obs, horizon, goals, goal_prior, scene)
        logits, mean, cov = out
        return GaussianMixture.from_trajectories(logits.to(obs.dtype), mean.to(obs.dtype), cov.to(obs.dtype))

    forward = predict

    def _predict(
        self,
        obs: torch.Tensor,
        horizon: int | None,
        goals: torch.Tensor | None,
        goal_prior: torch.Tensor | None,
        scene: str | None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        T = self.pred_len if horizon is None else int(horizon)
        if T < 1:
            raise ValueError(f"horizon must be >= 1, got {T}")
        resolved = self._resolve_goals(goals, goal_prior, scene)
        fr = self.frame(obs)
        o = obs.to(torch.float64)
        B, To, _ = o.shape
        tau_o, tau_f = self.obs_times(To), self.future_times(T)
        kpb = self.modes_per_bin
        idx = fr.speed_bin[:, None] * kpb + torch.arange(kpb, device=o.device)  # B x kpb
        cv_o = fr.p0[:, None] + (tau_o[None, :, None] - fr.t_anchor[:, None, None]) * fr.velocity[:, None]
        cv_f = fr.p0[:, None] + (tau_f[None, :, None] - fr.t_anchor[:, None, None]) * fr.velocity[:, None]
        off = self.mode_offsets(T)[fr.speed_bin]  # B kpb T 2
        ego_mean = cv_f[:, None] + torch.einsum("bij,bktj->bkti", fr.rotation, off)
        corr, cov = self.condition(tau_o, tau_f, o - cv_o, fr.valid, idx)
        ego_mean = ego_mean + corr
        logw = self.log_prior[fr.speed_bin]  # B kpb
        means, covs = [ego_mean], [cov]
        if resolved is not None:
            g, lp = resolved
            post = self._goal_log_posterior(fr, g, lp)  # B (G+1)
            G = g.shape[0]
            gm = self._goal_means(fr, g, tau_f) + corr[:, :1]
            means.append(gm)
            covs.append(cov[:, :1].expand(B, G, T, T))
            logw = torch.cat([logw + post[:, -1:], post[:, :G]], -1)
        mean = torch.cat(means, 1)
        cov = torch.cat(covs, 1)
        logits, keep = self._prune(logw)
        mean = mean.gather(1, keep[..., None, None].expand(-1, -1, T, 2))
        cov = cov.gather(1, keep[..., None, None].expand(-1, -1, T, T))
        return logits, mean, cov

    def _prune(self, logw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalise, prune below ``prune_threshold``, keep the top ``max_modes``."""
        lw = torch.log_softmax(logw, -1)
        k = min(self.max_modes, lw.shape[-1])
        top, keep = lw.topk(k, dim=-1)
        thr = math.log(self.prune_threshold) if self.prune_threshold > 0 else -math.inf
        drop = top < thr
        drop[:, 0] = False
        top = top.masked_fill(drop, -math.inf)
        return torch.log_softmax(top, -1), keep

    # ------------------------------------------------------------------ learning
    def _egocentric_residuals(self, obs: torch.Tensor, fut: torch.Tensor) -> tuple[HumanFrame, torch.Tensor, torch.Tensor]:
        fr = self.frame(obs)
        o = obs.to(torch.float64)
        T = fut.shape[1]
        tau_o, tau_f = self.obs_times(o.shape[1]), self.future_times(T)
        cv = fr.p0[:, None] + (torch.cat([tau_o, tau_f])[None, :, None] - fr.t_anchor[:, None, None]) * fr.velocity[:, None]
        e = torch.einsum("bji,btj->bti", fr.rotation, fut.to(torch.float64) - cv[:, o.shape[1]:])
        return fr, e, cv

    @torch.no_grad()
    def fit_modes(
        self, obs: torch.Tensor, fut: torch.Tensor, generator: torch.Generator | None = None, restarts: int = 3
    ) -> torch.Tensor:
        """Learn the egocentric modes and their frequencies from training windows.

        Args:
            obs: ``(N x T_obs x 2)`` fully observed prefixes; fut: ``(N x pred_len x 2)`` futures.
            generator: seeds the k-means (default seed 0): same data -> same modes.
            restarts: k-means restarts per speed bin.

        Returns:
            ``(N,)`` int64 assigned mode (global index ``bin * modes_per_bin + k``) per window.
        """
        if fut.shape[1] != self.pred_len:
            raise ValueError(f"fut has {fut.shape[1]} steps, the model predicts pred_len={self.pred_len}")
        if not bool(torch.isfinite(obs).all()) or not bool(torch.isfinite(fut).all()):
            raise ValueError("fit_modes needs fully observed (finite) training windows")
        g = generator if generator is not None else torch.Generator().manual_seed(0)
        fr, e, _ = self._egocentric_residuals(obs, fut)
        kpb, T = self.modes_per_bin, self.pred_len
        assign = torch.zeros(e.shape[0], dtype=torch.long, device=e.device)
        for b in range(self.num_speed_bins):
            sel = fr.speed_bin == b
            x = e[sel].reshape(-1, 2 * T)
            if x.shape[0] == 0:
                self.offsets[b] = 0.0
                self.log_prior[b] = -math.log(kpb)
                continue
            central = x.median(0).values
            res = kmeans(x, kpb, fixed=central[None], generator=g, restarts=restarts)
            self.offsets[b] = res.centres.reshape(kpb, T, 2)
            counts = res.counts.to(torch.float64) + 1.0
            self.log_prior[b] = (counts / counts.sum()).log()
            assign[sel] = res.assignment + b * kpb
        self.fitted.fill_(True)
        return assign

    @torch.no_grad()
    def assign_modes(self, obs: torch.Tensor, fut: torch.Tensor) -> torch.Tensor:
        """``(N,)`` the egocentric mode nearest to each training window's future."""
        fr, e, _ = self._egocentric_residuals(obs, fut)
        c = self.offsets[fr.speed_bin].reshape(e.shape[0], self.modes_per_bin, -1)  # N kpb 2T
        d = (c - e.reshape(e.shape[0], 1, -1)).pow(2).sum(-1)
        return fr.speed_bin * self.modes_per_bin + d.argmin(-1)

    @torch.no_grad()
    def fit_goal_statistics(self, obs: torch.Tensor, goal_xy: torch.Tensor) -> tuple[float, float]:
        """Learn ``goal_rate`` and the von Mises ``kappa`` of heading-to-goal agreement.

        Args:
            obs: ``(N x T_obs x 2)`` training prefixes.
            goal_xy: ``(N x 2)`` the goal each window's track ends at, ``NaN`` where it ends at
                none of its scene's goals.

        Returns:
            ``(goal_rate, kappa)``.
        """
        has = torch.isfinite(goal_xy).all(-1)
        rate = float(has.to(torch.float64).mean()) if has.numel() else 0.5
        fr = self.frame(obs)
        mv = has & (fr.speed >= self.min_speed)
        if bool(mv.any()):
            d = goal_xy[mv].to(torch.float64) - fr.p0[mv]
            far = d.norm(dim=-1) > 1e-6
            cos = (d[far] / d[far].norm(dim=-1, keepdim=True) * fr.velocity[mv][far] / fr.speed[mv][far, None]).sum(-1)
            kappa = _von_mises_kappa(float(cos.mean())) if cos.numel() else float(self.kappa)
        else:
            kappa = float(self.kappa)
        self.goal_rate.fill_(min(max(rate, 1e-3), 1 - 1e-3))
        self.kappa.fill_(kappa)
        return float(self.goal_rate), float(self.kappa)

    @torch.no_grad()
    def residual_statistics(
        self, obs: torch.Tensor, fut: torch.Tensor, assignment: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Sufficient statistics of the training residuals for :meth:`marginal_log_likelihood`.

        Each window's residual ``r = [obs; fut] - m_k`` under its assigned mode ``k`` (a series of
        ``n = T_obs + T`` points per channel) is accumulated per mode.

        Returns:
            ``S (M x n x n)`` = sum over the mode's series of ``r r^T`` and ``counts (M,)`` series
            per mode (two per window), float64.
        """
        a = self.assign_modes(obs, fut) if assignment is None else assignment
        fr, _, cv = self._egocentric_residuals(obs, fut)
        To = obs.shape[1]
        m = cv.clone()
        m[:, To:] += torch.einsum("bij,btj->bti", fr.rotation, self.offsets.reshape(self.num_modes, self.pred_len, 2)[a])
        r = torch.cat([obs, fut], 1).to(torch.float64) - m  # N n 2
        n = r.shape[1]
        S = torch.zeros(self.num_modes, n, n, dtype=torch.float64, device=r.device)
        counts = torch.zeros(self.num_modes, dtype=torch.float64, device=r.device)
        for k in torch.unique(a).tolist():
            rk = r[a == k]  # c n 2
            rk = torch.cat([rk[..., 0], rk[..., 1]])  # 2c n
            S[k] = rk.T @ rk
            counts[k] = rk.shape[0]
        return S, counts

    def marginal_log_likelihood(self, S: torch.Tensor, counts: torch.Tensor, times: torch.Tensor | None = None) -> torch.Tensor:
        """Exact GP log marginal likelihood of the residual series, summed per mode: ``(M,)``.

        ``sum_series log N(r | 0, K_m + noise_m I) = -1/2 [tr((K+s I)^{-1} S) + c logdet(K+s I) + c n log 2 pi]``,
        evaluated with the GPyTorch kernel, Gaussian likelihood and linear-operator
        ``inv_quad_logdet`` (``tr(K^{-1} S) = sum_j u_j^T K^{-1} u_j`` with ``S = U U^T``). It equals
        GPyTorch's ``ExactMarginalLogLikelihood`` times ``n`` summed over the series.

        Args:
            S, counts: from :meth:`residual_statistics`.
            times: ``(n,)`` times of the series (default ``obs_len + pred_len`` window times).
        """
        n = S.shape[-1]
        if times is None:
            times = torch.cat([self.obs_times(n - self.pred_len), self.future_times(self.pred_len)])
        prior = gpytorch.distributions.MultivariateNormal(
            torch.zeros(self.num_modes, n, dtype=torch.float64, device=S.device), self.covar_module(times[:, None])
        )
        marginal = self.likelihood(prior)
        with torch.no_grad():
            evals, evecs = torch.linalg.eigh(S)
            U = evecs * evals.clamp_min(0.0).sqrt()[..., None, :]
        inv_quad, logdet = marginal.lazy_covariance_matrix.inv_quad_logdet(inv_quad_rhs=U, logdet=True)
        return -0.5 * (inv_quad + counts * logdet + counts * n * _LOG_2PI)

    def fit(
        self,
        obs: torch.Tensor,
        fut: torch.Tensor,
        max_iter: int = 100,
        generator: torch.Generator | None = None,
    ) -> list[float]:
        """Plain-torch fit (no Lightning): modes, then hyper-parameters by L-BFGS on the exact MLL.

        Returns the loss (negative MLL per point) at every evaluation.
        """
        assign = self.fit_modes(obs, fut, generator=generator)
        S, c = self.residual_statistics(obs, fut, assign)
        denom = float(c.sum()) * S.shape[-1]
        opt = torch.optim.LBFGS(self.parameters(), lr=1.0, max_iter=max_iter, line_search_fn="strong_wolfe")
        losses: list[float] = []

        def closure() -> torch.Tensor:
            opt.zero_grad()
            loss = -self.marginal_log_likelihood(S, c).sum() / denom
            loss.backward()
            losses.append(float(loss.detach()))
            return loss

        opt.step(closure)
        return losses

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the plain checkpoint (:func:`~gsc_torch.models.human_checkpoint.save_checkpoint`)."""
        from .human_checkpoint import save_checkpoint

        save_checkpoint(self, path)

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike[str], map_location: str | torch.device = "cpu") -> "HumanIntentModel":
        """Load a model written by :meth:`save` (no Lightning needed)."""
        from .human_checkpoint import load_checkpoint

        return load_checkpoint(path, map_location=map_location)

    def extra_repr(self) -> str:
        return (
            f"kernel={self.kernel_name}, speed_bins={self.num_speed_bins}, modes_per_bin={self.modes_per_bin}, "
            f"max_modes={self.max_modes}, scenes_with_goals={sorted(self.scene_goals)}"
        )


class HumanIntentTracker:
    """Per-agent online state: append one measurement per step, get the updated mixture.

    Holds the last ``window`` positions of ``num_agents`` agents (``NaN`` until observed). For
    a full window the GP solves are cached per mode (``K_fo K_oo^{-1}`` and the Cholesky factor
    of the posterior covariance depend only on the window size), so an update costs
    ``O(T_obs T)`` per component plus the frame and goal arithmetic; windows with missing rows
    take the general path of :meth:`HumanIntentModel.predict`.

    Args:
        model: a fitted :class:`HumanIntentModel` (used without gradients).
        num_agents: ``B``.
        window: observation window (default ``model.obs_len``).
        horizon: ``T`` (default ``model.pred_len``).
        goals, goal_prior, scene: as in :meth:`HumanIntentModel.predict`.
    """

    def __init__(
        self,
        model: HumanIntentModel,
        num_agents: int = 1,
        window: int | None = None,
        horizon: int | None = None,
        goals: torch.Tensor | None = None,
        goal_prior: torch.Tensor | None = None,
        scene: str | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        self.model = model
        self.window = model.obs_len if window is None else int(window)
        self.horizon = model.pred_len if horizon is None else int(horizon)
        self.dtype = dtype
        self.goals = goals
        self.goal_prior = goal_prior
        self.scene = scene
        self._resolved = model._resolve_goals(goals, goal_prior, scene)
        self.buffer = torch.full((num_agents, self.window, 2), float("nan"), dtype=torch.float64, device=model.offsets.device)
        self._cache: dict[str, torch.Tensor] | None = None
        self.steps = 0

    def reset(self) -> None:
        """Forget every agent's history."""
        self.buffer.fill_(float("nan"))
        self.steps = 0

    @torch.no_grad()
    def _build_cache(self) -> dict[str, torch.Tensor]:
        m = self.model
        To, T = self.window, self.horizon
        tau_o, tau_f = m.obs_times(To), m.future_times(T)
        Kall, noise = m.kernel_matrices(torch.cat([tau_o, tau_f]))
        Koo = Kall[:, :To, :To] + noise[:, None, None] * torch.eye(To, dtype=Kall.dtype)
        Kfo = Kall[:, To:, :To]
        Kff = Kall[:, To:, To:] + noise[:, None, None] * torch.eye(T, dtype=Kall.dtype)
        L = psd_safe_cholesky(Koo, name="prefix covariance")
        A = torch.cholesky_solve(Kfo.transpose(-1, -2), L).transpose(-1, -2)
        P = Kff - A @ Kfo.transpose(-1, -2)
        LP = psd_safe_cholesky(0.5 * (P + P.transpose(-1, -2)), name="posterior covariance")
        tb = max(m.goal_blend_time, 1e-6)
        w = tb * (1 - torch.exp(-tau_f / tb))
        kappa = m.kappa.clamp_min(0.0)
        rate = m.goal_rate.clamp(1e-6, 1 - 1e-6)
        cache = {
            "tau_o": tau_o[None, :, None],
            "tau_f": tau_f[None, :, None],
            "A": A,
            "LP": LP.to(self.dtype),
            "offsets": m.mode_offsets(T),
            "arange": torch.arange(m.modes_per_bin, device=tau_o.device),
            "w_v": w[None, None, :, None],
            "w_g": (tau_f - w)[None, None, :, None],
            "kappa": kappa,
            "log_norm": torch.log(torch.special.i0e(kappa)) + kappa + _LOG_2PI,
            "log_rate": rate.log(),
            "log_fallback": (1 - rate).log() - _LOG_2PI,
            "x_axis": torch.tensor([1.0, 0.0], dtype=torch.float64, device=tau_o.device),
        }
        return cache

    @torch.no_grad()
    def update(self, xy: torch.Tensor) -> GaussianMixture:
        """Append ``xy (B x 2)`` (``NaN`` row = no measurement this step) and predict.

        Returns the mixture of :meth:`HumanIntentModel.predict` over the current window (the
        same numbers; a full window takes the cached fast path).
        """
        xy = torch.as_tensor(xy).to(torch.float64).reshape(self.buffer.shape[0], 2)
        self.buffer = torch.cat([self.buffer[:, 1:], xy[:, None]], 1)
        self.steps += 1
        if not bool(torch.isfinite(self.buffer).all()):
            return self.model.predict(
                self.buffer.to(self.dtype), self.horizon, self.goals, goal_prior=self.goal_prior, scene=self.scene
            )
        if self._cache is None:
            self._cache = self._build_cache()
        c, m, buf = self._cache, self.model, self.buffer
        B, T = buf.shape[0], self.horizon
        p0 = buf[:, -1]
        v = (p0 - buf[:, -2]) / m.dt
        s = v.norm(dim=-1, keepdim=True)  # B 1
        h = torch.where(s > 0, v / s.clamp_min(1e-300), c["x_axis"])  # unit heading
        b = torch.bucketize(s[:, 0], m.speed_edges)
        off = c["offsets"][b]  # B kpb T 2
        hc, hs = h[:, 0, None, None], h[:, 1, None, None]
        rot = torch.stack([hc * off[..., 0] - hs * off[..., 1], hs * off[..., 0] + hc * off[..., 1]], -1)
        idx = b[:, None] * m.modes_per_bin + c["arange"]
        r = buf - (p0[:, None] + c["tau_o"] * v[:, None])
        corr = c["A"][idx] @ r[:, None]  # B kpb T 2
        mean = (p0[:, None] + c["tau_f"] * v[:, None])[:, None] + rot + corr
        LP = c["LP"][idx]
        logw = m.log_prior[b]
        if self._resolved is not None:
            g, lp = self._resolved
            G = g.shape[0]
            d = g[None] - p0[:, None]  # B G 2
            dist = d.norm(dim=-1, keepdim=True).clamp_min(1e-9)
            u = d / dist
            cos = (u * h[:, None]).sum(-1)
            lvm = torch.where(s >= m.min_speed, c["kappa"] * cos - c["log_norm"], torch.full_like(cos, -_LOG_2PI))
            lg = c["log_rate"] + lp + lvm
            lf = c["log_fallback"]
            norm = torch.logsumexp(torch.cat([lg, lf.expand(B, 1)], -1), -1, keepdim=True)
            disp = c["w_v"] * v[:, None, None, :] + c["w_g"] * s[:, :, None, None] * u[:, :, None, :]
            arrived = (disp * u[:, :, None, :]).sum(-1, keepdim=True) >= dist[..., None]
            gpos = torch.where(arrived, g[None, :, None, :], p0[:, None, None, :] + disp) + corr[:, :1]
            mean = torch.cat([mean, gpos], 1)
            LP = torch.cat([LP, LP[:, :1].expand(B, G, T, T)], 1)
            logw = torch.cat([logw + (lf - norm), lg - norm], -1)
        logits, keep = m._prune(logw)
        mean = mean.gather(1, keep[..., None, None].expand(-1, -1, T, 2)).to(self.dtype)
        LP = LP.gather(1, keep[..., None, None].expand(-1, -1, T, T))
        return GaussianMixture(
            logits.to(self.dtype),
            flatten_trajectory(mean),
            block_scale_tril=LP[:, :, None].expand(-1, -1, 2, T, T),
            validate_args=False,
        )


def synthetic_walks(
    n: int,
    obs_len: int = 8,
    pred_len: int = 12,
    dt: float = 0.4,
    noise: float = 0.02,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float64,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Synthetic pedestrian windows for tests and demos (not data: no recording is involved).

    Each walker starts at a random position with speed 0..1.8 m/s and heading uniform, and then
    walks straight (50 %), turns at +-0.35 rad/s (30 %) or slows down to a stop (20 %), with
    Gaussian position noise ``noise`` (m).

    Returns:
        ``obs (n x obs_len x 2)``, ``fut (n x pred_len x 2)``.
    """
    g = generator if generator is not None else torch.Generator().manual_seed(0)
    L = obs_len + pred_len
    t = torch.arange(L, dtype=torch.float64) * dt
    p0 = (torch.rand(n, 2, generator=g, dtype=torch.float64) - 0.5) * 20
    speed = torch.rand(n, generator=g, dtype=torch.float64) * 1.8
    th0 = torch.rand(n, generator=g, dtype=torch.float64) * 2 * math.pi
    kind = torch.rand(n, generator=g, dtype=torch.float64)
    turn = torch.where(kind < 0.5, 0.0, torch.where(torch.rand(n, generator=g, dtype=torch.float64) < 0.5, 0.35, -0.35))
    turn = torch.where(kind >= 0.8, 0.0, turn)
    t_turn = obs_len * dt - dt
    theta = th0[:, None] + turn[:, None] * (t[None] - t_turn).clamp_min(0.0)
    decel = torch.where(kind >= 0.8, speed / 3.0, torch.zeros_like(speed))
    sp = (speed[:, None] - decel[:, None] * (t[None] - t_turn).clamp_min(0.0)).clamp_min(0.0)
    vel = torch.stack([sp * theta.cos(), sp * theta.sin()], -1)
    pos = p0[:, None] + torch.cumsum(vel * dt, 1) - vel[:, :1] * dt
    pos = pos + noise * torch.randn(pos.shape, generator=g, dtype=torch.float64)
    pos = pos.to(dtype)
    return pos[:, :obs_len].contiguous(), pos[:, obs_len:].contiguous()
