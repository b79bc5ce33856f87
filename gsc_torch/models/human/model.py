r"""The human intent model: a GP mixture over future trajectories (paper Eq. III.1, human part).

:class:`HumanIntentModel` turns an observed prefix of positions into
:math:`p(\mathbf h \mid \mathbf z^h_{1:t}) = \sum_k w_k(\mathbf z)\, \mathcal N(\mathbf h \mid \mu_k, \Sigma_k)`,
a :class:`~gsc_torch.GaussianMixture` over the next ``T`` positions, batched over agents.

**The base GP (the Kalman floor).** Per channel (x, y independent) the position is a GP in time with the nearly-constant-velocity
kernel (:class:`~gsc_torch.models.human_kalman.IntegratedWienerKernel`: a once-integrated Wiener
process of intensity ``q`` with the initial-state prior ``N((p_ref, 0), diag(pos_var, vel_var))``
at the first slot) and annotation noise ``r``: with one ``(q, r)`` this is exactly the Kalman
filter. Recordings differ by orders of magnitude in ``r`` (fitted on each ETH/UCY scene alone it
ranges from ~1e-6 m² on the spline-interpolated UCY tracks to ~2e-3 m² on ETH), so a filter fitted
on the training scenes is wrong on a new recording. Here ``r`` is unknown per track: a log-spaced
grid ``r_levels`` (default sd 1 mm to 51 cm: interpolated annotation to a people tracker's) with a
uniform prior, whose posterior is the exact GP evidence of the observed
prefix, ``p(j | z) ∝ N(z | p_ref, K + r_j I)``; ``q`` is one fitted value
(:func:`~gsc_torch.models.human.fitting.fit_base_noise`: maximum likelihood of the futures given
the prefixes under that level mixture). The base prediction is the level-averaged posterior,
moment-matched per channel (mean ``mu``, covariance ``C_c``, velocity ``v`` at the last slot).

**Intention modes (learned).** Mode ``k`` displaces the base mean in the heading frame of ``v`` by ``s R(theta) c_k(tau)``, ``s = |v|``
(offsets in seconds: a turn or a slow-down of a walker moves them in proportion to their speed),
scales the base covariance by ``g_k >= 1`` (the Kalman floor) and adds a random velocity change at the last slot,
``delta v ~ N(0, (a_k + b_k s²) I)``: ``Sigma_k = g_k C_c + (a_k + b_k s²) tau tau^T`` (uncertainty
growing with horizon and speed; wider modes give the mixture heavier tails). The
weights are a small linear head on prefix features (speed, speed², along- and cross-track
acceleration of a quadratic fit to the prefix): ``w = softmax(W phi + b)``. Offsets, kick
variances and the head are fitted together by the mixture NLL of the true futures given the
prefixes (:mod:`gsc_torch.models.human.fitting`, full-batch L-BFGS).

**The standing regime (``stationary=True``, the default).** Beside the moving GP, a second GP
explains the prefix: nearly constant *position* (the same initial position prior, a Wiener process
of intensity ``q_s`` instead of a random velocity, the same noise levels), the interacting-multiple-
model idea of target tracking. It adds one component: mean the current position, covariance the
level-averaged posterior of that GP (so a standing walker is not held to the moving GP's floor,
which at 4.8 s is metres wide). Its weight is the Bayesian comparison of the two GPs on the prefix,
``logit w_s = b + t (log p(z | standing) - log p(z | moving))`` with the levels marginalised; the
intention modes share ``1 - w_s``. ``q_s``, ``b`` and ``t`` (3 scalars) are fitted after the modes,
by the NLL of the whole mixture with the modes fixed, so the moving part of the model is the model
without the regime (:meth:`stationary_component`).

**Goal modes (off unless asked for).** With a goal set (``goals`` or a ``scene`` whose goals were stored), goal-directed modes are added
as before: moving at the current speed towards goal ``g`` (velocity blended with time constant
``goal_blend_time``), prior mass ``goal_rate`` and a von Mises heading likelihood of
concentration ``kappa``; they use the covariance of mode 0. On leave-one-scene-out ETH/UCY they
did not help, so the shipped checkpoints hold no goals and the harness calls the model without.

Shapes: ``obs (B x T_obs x 2)`` world positions in metres (``NaN`` rows = missing, ``inf`` an
error); output batch ``(B,)``, ``K <= max_modes`` components, event ``D = 2T`` channel-major,
block covariance ``(B x K x 2 x T x T)``. The GP math runs in float64; the mixture has the dtype
of ``obs``.
"""

from __future__ import annotations

import math
import os
from typing import Any, Callable, NamedTuple, Sequence

import torch
from torch import nn

from ...linalg import LOG_2PI, psd_safe_cholesky
from ...mixture import GaussianMixture
from ..human_kalman import IntegratedWienerKernel, check_observations, integrated_wiener_covariance
from ..human_kmeans import kmeans

__all__ = ["HumanIntentModel", "HumanFrame", "BasePrediction", "NUM_FEATURES"]

#: Prefix features of the weight head: speed, speed², tanh(along acc.), tanh(cross acc.), |tanh(cross acc.)|.
NUM_FEATURES = 5


class HumanFrame(NamedTuple):
    """The heading frame of each agent (from the base GP's velocity at the last slot).

    Attributes:
        p0: ``(B x 2)`` base posterior mean position at the last slot.
        velocity: ``(B x 2)`` base posterior mean velocity there.
        t_anchor: ``(B,)`` always 0 (kept for compatibility: the frame is at the last slot).
        speed: ``(B,)`` ``|velocity|``.
        rotation: ``(B x 2 x 2)`` heading rotation ``R(theta)`` (heading frame -> world).
        speed_bin: ``(B,)`` zeros (the model has no speed bins).
        valid: ``(B x T_obs)`` bool, observed rows.
    """

    p0: torch.Tensor
    velocity: torch.Tensor
    t_anchor: torch.Tensor
    speed: torch.Tensor
    rotation: torch.Tensor
    speed_bin: torch.Tensor
    valid: torch.Tensor


class BasePrediction(NamedTuple):
    """Level-averaged base GP prediction of every agent (float64, no fitted parameters).

    Attributes:
        mean: ``(B x T x 2)`` future mean; cov: ``(B x 2 x T x T)`` per-channel covariance
        (annotation noise included); frame: :class:`HumanFrame`; features: ``(B x F)`` head
        inputs; level_log_post: ``(B x J)`` log posterior over the noise levels; log_evidence:
        ``(B,)`` log evidence of the prefix under the moving model, levels marginalised (up to a
        constant shared with :meth:`HumanIntentModel.stationary_component`'s model).
    """

    mean: torch.Tensor
    cov: torch.Tensor
    frame: HumanFrame
    features: torch.Tensor
    level_log_post: torch.Tensor
    log_evidence: torch.Tensor | None = None


class _Prefix(NamedTuple):
    """A validated prefix, prepared once for both GPs' conditioning and the head features.

    Attributes:
        o: ``(B x T_obs x 2)`` the prefix in float64 (``NaN`` rows missing).
        valid: ``(B x T_obs)`` bool, observed rows.
        full: every row of every agent observed (the cached-solve path).
        ref: ``(B x 2)`` each agent's first observed position.
        z: ``(B x T_obs x 2)`` ``o - ref``, zero on missing rows.
        zr: ``(1 x T_obs x 2B)`` ``z`` as the right operand of the level products (:func:`_level_product`;
            when ``full`` and ``T_obs > 1``: einsum evaluates a single row differently).
    """

    o: torch.Tensor
    valid: torch.Tensor
    full: bool
    ref: torch.Tensor
    z: torch.Tensor
    zr: torch.Tensor | None


def _level_product(rows: torch.Tensor, shape: Sequence[int], zr: torch.Tensor) -> torch.Tensor:
    """``einsum("j...o,boc->bj...c", m, z)`` for ``m (J x ... x T_obs)`` of ``shape`` (without its last
    dimension) given as ``rows = m.reshape(1, -1, T_obs)``, and ``zr`` of :class:`_Prefix`: the ``bmm``
    ``torch.einsum`` makes of it (the same operands and result layout, so the same bits), without
    its per-call equation parsing and operand copies."""
    return torch.bmm(rows, zr).view(*shape, zr.shape[-1] // 2, 2).movedim(-2, 0)


def _normalised_prior(weights: Sequence[float], levels: int) -> list[float]:
    """``noise_prior`` checked (one positive finite weight per noise level) and normalised."""
    prior = [float(x) for x in weights]
    if len(prior) != levels or any(not (x > 0 and math.isfinite(x)) for x in prior):
        raise ValueError(f"noise_prior must hold one positive finite weight per noise level ({levels}), got {prior}")
    return [x / math.fsum(prior) for x in prior]


def _rotate_offsets(rotation: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """``einsum("bij,ktj->bkti", rotation, offsets)``: ``(B x 2 x 2)`` rotations of ``(K x T x 2)``
    offsets, by the ``bmm`` ``torch.einsum`` makes of it (its operand order depends on whether
    ``B`` is 1; the same operands and result layout, so the same bits), without its equation parsing."""
    B = rotation.shape[0]
    K, T, _ = offsets.shape
    if B == 1:
        return torch.bmm(offsets.reshape(1, K * T, 2), rotation.transpose(1, 2)).view(1, K, T, 2)
    out = torch.bmm(rotation.reshape(1, 2 * B, 2), offsets.permute(2, 0, 1).reshape(1, 2, K * T))
    return out.view(B, 2, K, T).permute(0, 2, 3, 1)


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


def _rotation_from_heading(h: torch.Tensor) -> torch.Tensor:
    """``(B x 2)`` unit headings -> ``(B x 2 x 2)`` rotations."""
    c, s = h[:, 0], h[:, 1]
    return torch.stack([c, -s, s, c], -1).view(-1, 2, 2)


class HumanIntentModel(nn.Module):
    """GP mixture over a human's future trajectory, conditioned on the observed prefix.

    Args:
        obs_len: observed steps of a training window (any number works at inference).
        horizon: predicted steps the modes were learned for (shorter horizons truncate the
            offsets, longer ones extrapolate them linearly).
        dt: seconds between steps.
        num_modes: intention modes ``K`` (mode 0 starts at the median offset, or is the base
            prediction: ``base_mode``).
        q: initial white-acceleration intensity of the base GP (m²/s³), fitted by
            :func:`~gsc_torch.models.human.fitting.fit_base_noise`.
        r_levels: the grid of measurement-noise variances (m²), uniform prior; it should span the
            noise of the recordings the model will see (a level far below a track's noise
            makes the prediction overconfident, ``benchmarks/noise_robustness.py``).
        q_levels: factors of the fitted ``q``: the moving GP runs over every intensity ``q x f``
            with every noise level (a uniform prior; each track's posterior from its prefix, as
            for ``r``). The default ``(1.0,)`` is one intensity, as every shipped checkpoint. A
            log-spaced grid keeps the predictions nearly equivariant when speeds scale (a path
            of the same shape covered twice as fast has twice the acceleration, four times the
            variance ``q`` describes: with one ``q`` the prefix's evidence moves to the noise
            levels and the mean lags; ``benchmarks/noise_robustness.py --speeds``), at the cost
            of one conditioning per level. Meant for a model fitted with one intensity and
            used on faster recordings (:meth:`with_intensity_levels`): fitted under the grid
            with each level's own future, the ETH/UCY models' regions came out far too wide
            (the model card, "Speed"); with ``future_intensity="fitted"`` they did not.
        future_intensity: the intensity after the last observation. ``"levels"`` (the default):
            each level's own ``q x f``, the track keeps the roughness its prefix showed (what
            faster movers need). ``"fitted"``: the fitted ``q`` for every level, the grid then
            only estimates the track's current state (its position and velocity, from a prefix
            whose roughness is unknown) and the future's spread is the population's, learned by
            the likelihood of the futures. The process is white acceleration of intensity
            ``q x f`` up to the last slot and ``q`` after it, an exact GP: the future block of
            the covariance gains ``(q - q f) W``, ``W`` the unit-intensity IWP from the last
            slot. Equal to ``"levels"`` for the single intensity ``(1.0,)``.
        base_mode: mode 0 is the base GP's own prediction (its offset zero, not fitted; the
            other modes are offsets from it), instead of a fitted offset that starts at the
            training windows' median.
        noise_prior: prior weights of the noise levels (one per ``r_levels`` entry, normalised;
            ``None``: uniform). Noise is a property of the sensor, shared by its tracks: a prefix
            too short to tell the levels apart (two points) is otherwise decided by the uniform
            prior. :meth:`noise_posterior` pooled over a recording's prefixes estimates it;
            :meth:`with_noise_prior` sets it on a fitted model.
        pos_var, vel_var: initial-state prior variances at the first slot (m², (m/s)²).
        max_modes: at most this many components are returned (modes + goals).
        prune_threshold: components with weight below it are pruned (``-inf`` logits).
        min_speed: below this speed (m/s) the heading says nothing about goals, and walkers
            below it do not shape the mode offsets at initialisation.
        goal_blend_time: seconds over which a goal mode turns towards its goal.
        stationary: the standing regime (one more component; see the module docstring);
            ``False`` gives the model without it (checkpoints written before it existed).
        stationary_q: initial intensity ``q_s`` of its Wiener process (m²/s), fitted.

    Example:
        >>> import torch
        >>> from gsc_torch.models import HumanIntentModel
        >>> model = HumanIntentModel()
        >>> obs = torch.stack([torch.linspace(0.0, 2.8, 8), torch.zeros(8)], -1)[None]
        >>> model.predict(obs, horizon=12).event_size
        24
    """

    kappa: torch.Tensor
    goal_rate: torch.Tensor
    fitted: torch.Tensor
    level_r: torch.Tensor
    level_qscale: torch.Tensor
    noise_log_prior: torch.Tensor
    checkpoint_meta: dict[str, Any]  # set when loaded from a checkpoint (human_checkpoint.model_from_dict)

    def __init__(
        self,
        obs_len: int = 8,
        horizon: int = 12,
        dt: float = 0.4,
        num_modes: int = 5,
        q: float = 0.03,
        r_levels: Sequence[float] = (1e-6, 1e-4, 1e-3, 4e-3, 1.6e-2, 6.4e-2, 2.56e-1),
        q_levels: Sequence[float] = (1.0,),
        future_intensity: str = "levels",
        base_mode: bool = False,
        noise_prior: Sequence[float] | None = None,
        pos_var: float = 100.0,
        vel_var: float = 4.0,
        max_modes: int = 5,
        prune_threshold: float = 1e-3,
        min_speed: float = 0.2,
        goal_blend_time: float = 1.5,
        stationary: bool = True,
        stationary_q: float = 1e-3,
    ) -> None:
        super().__init__()
        if obs_len < 2 or horizon < 1 or num_modes < 1 or max_modes < 1:
            raise ValueError(
                f"need obs_len >= 2, horizon >= 1, num_modes >= 1, max_modes >= 1; got {obs_len}, {horizon}, {num_modes}, {max_modes}"
            )
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be positive, got {dt}")
        rs = [float(x) for x in r_levels]
        if not (q > 0 and math.isfinite(q)) or not rs or any(not (x > 0 and math.isfinite(x)) for x in rs):
            raise ValueError(f"q must be positive and r_levels non-empty and positive, got {q}, {rs}")
        qs = [float(x) for x in q_levels]
        if not qs or any(not (x > 0 and math.isfinite(x)) for x in qs) or len(set(qs)) != len(qs):
            raise ValueError(f"q_levels must be non-empty, positive, finite and distinct, got {qs}")
        if future_intensity not in ("levels", "fitted"):
            raise ValueError(f"future_intensity must be 'levels' or 'fitted', got {future_intensity!r}")
        prior = None if noise_prior is None else _normalised_prior(noise_prior, len(rs))
        if not (pos_var > 0 and vel_var > 0):
            raise ValueError(f"pos_var and vel_var must be positive, got {pos_var}, {vel_var}")
        if not 0.0 <= prune_threshold < 1.0:
            raise ValueError(f"prune_threshold must be in [0, 1), got {prune_threshold}")
        if not (stationary_q > 0 and math.isfinite(stationary_q)):
            raise ValueError(f"stationary_q must be positive, got {stationary_q}")
        self.obs_len, self.horizon, self.dt = int(obs_len), int(horizon), float(dt)
        self.num_modes, self.max_modes, self.prune_threshold = int(num_modes), int(max_modes), float(prune_threshold)
        self.q_init, self.r_levels, self.q_levels = float(q), rs, qs
        self.future_intensity, self.base_mode = str(future_intensity), bool(base_mode)
        self.noise_prior = prior
        self.pos_var, self.vel_var = float(pos_var), float(vel_var)
        self.min_speed, self.goal_blend_time = float(min_speed), float(goal_blend_time)
        self.stationary, self.stationary_q_init = bool(stationary), float(stationary_q)
        f64 = torch.float64
        K = self.num_modes
        self.offsets = nn.Parameter(torch.zeros(K, self.horizon, 2, dtype=f64))
        self.log_kick = nn.Parameter(torch.tensor([[math.log(1e-3), math.log(1e-2)]], dtype=f64).repeat(K, 1))
        self.log_scale = nn.Parameter(torch.full((K,), -3.0, dtype=f64))  # g_k = 1 + exp(log_scale_k) >= 1
        self.head_weight = nn.Parameter(torch.zeros(NUM_FEATURES, K, dtype=f64))
        self.head_bias = nn.Parameter(torch.zeros(K, dtype=f64))
        self.register_buffer("kappa", torch.tensor(2.0, dtype=f64))
        self.register_buffer("goal_rate", torch.tensor(0.5, dtype=f64))
        self.register_buffer("fitted", torch.tensor(False))
        self.register_buffer("level_r", torch.tensor(rs, dtype=f64))
        # the intensity grid's factors (of the fitted q); from the configuration, not the state
        self.register_buffer("level_qscale", torch.tensor(qs, dtype=f64), persistent=False)
        lp = torch.zeros(0, dtype=f64) if self.noise_prior is None else torch.tensor(self.noise_prior, dtype=f64).log()
        self.register_buffer("noise_log_prior", lp, persistent=False)  # empty: uniform
        if self.stationary:
            # the standing regime: log q_s (m²/s), log prior odds, log temperature of the evidence ratio
            self.log_stationary_q = nn.Parameter(torch.tensor(math.log(self.stationary_q_init), dtype=f64))
            self.stationary_bias = nn.Parameter(torch.tensor(-1.0, dtype=f64))
            self.log_stationary_temp = nn.Parameter(torch.tensor(0.0, dtype=f64))
        self.kernel = IntegratedWienerKernel(pos_var=self.pos_var, vel_var=self.vel_var).to(f64)
        self.kernel.q = self.q_init
        #: scene name -> (goals (G x 2), log prior (G,)), float64; see :meth:`set_scene_goals`.
        self.scene_goals: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
        self._solve_cache: dict[str, tuple[tuple[int, int, float], dict[str, torch.Tensor]]] = {}
        #: small constant tensors (times, design matrices, ...) keyed by what they depend on; never returned.
        self._const_cache: dict[tuple[Any, ...], torch.Tensor] = {}

    # ------------------------------------------------------------------ configuration
    @property
    def num_levels(self) -> int:
        """``J``: the moving GP's levels, every (intensity, noise) pair of the two grids."""
        return int(self.level_qscale.numel() * self.level_r.numel())

    @property
    def level_q(self) -> torch.Tensor:
        """``(J,)`` the intensity of each level: the fitted ``q`` times its factor in ``q_levels``
        (intensity-major: level ``i J_r + j`` is factor ``i`` with noise level ``j``)."""
        return (self.kernel.q.reshape(()) * self.level_qscale).repeat_interleave(self.level_r.numel())

    @property
    def level_noise(self) -> torch.Tensor:
        """``(J,)`` the measurement-noise variance of each level (``level_r`` per intensity)."""
        return self.level_r.repeat(self.level_qscale.numel())

    def _level_count(self, kind: str) -> int:
        """Levels of the ``kind`` GP: the standing regime has no intensity grid."""
        return self.num_levels if kind == "moving" else int(self.level_r.numel())

    def _noise(self, kind: str) -> torch.Tensor:
        return self.level_noise if kind == "moving" else self.level_r

    def level_log_prior(self, kind: str = "moving") -> torch.Tensor | None:
        """``(J,)`` the log prior over the ``kind`` GP's levels: ``noise_prior`` per noise level,
        uniform over the intensities; ``None`` when both are uniform (the default)."""
        if self.noise_log_prior.numel() == 0:
            return None
        if kind != "moving":
            return self.noise_log_prior
        Jq = self.level_qscale.numel()
        return self.noise_log_prior.repeat(Jq) - math.log(Jq)

    def config(self) -> dict[str, Any]:
        """The constructor arguments as plain values (for checkpoints and Lightning).

        ``stationary_q`` is included only when the standing regime is on."""
        cfg = dict(
            obs_len=self.obs_len,
            horizon=self.horizon,
            dt=self.dt,
            num_modes=self.num_modes,
            q=self.q_init,
            r_levels=list(self.r_levels),
            pos_var=self.pos_var,
            vel_var=self.vel_var,
            max_modes=self.max_modes,
            prune_threshold=self.prune_threshold,
            min_speed=self.min_speed,
            goal_blend_time=self.goal_blend_time,
        )
        if self.q_levels != [1.0]:  # (absent: the single intensity of checkpoints before the grid)
            cfg["q_levels"] = list(self.q_levels)
        if self.future_intensity != "levels":  # (absent: each level's own intensity)
            cfg["future_intensity"] = self.future_intensity
        if self.base_mode:  # (absent: every offset fitted)
            cfg["base_mode"] = True
        if self.noise_prior is not None:  # (absent: uniform)
            cfg["noise_prior"] = list(self.noise_prior)
        cfg["stationary"] = self.stationary
        if self.stationary:
            cfg["stationary_q"] = self.stationary_q_init
        return cfg

    def with_noise_levels(self, levels: Sequence[float] | torch.Tensor) -> HumanIntentModel:
        """A copy on another noise grid (``r_levels``), every fitted value and scene goal kept.

        For ablations of the grid (``benchmarks/noise_robustness.py --max-level``): ``q`` and the
        modes were fitted under this model's grid, so the copy is not the model a fit on
        ``levels`` would give."""
        rs = [float(r) for r in levels]
        state = {"level_r": torch.tensor(rs, dtype=self.level_r.dtype, device=self.level_r.device)}
        return self._with_config({"r_levels": rs, "noise_prior": None}, state)  # a prior belongs to its grid

    def with_intensity_levels(self, factors: Sequence[float] | torch.Tensor, future_intensity: str | None = None) -> HumanIntentModel:
        """A copy whose moving GP runs over the intensities ``q x factors`` (``q_levels``; each with
        every noise level, uniform prior) and, if given, with ``future_intensity``, every fitted
        value and scene goal kept: the same caveat as :meth:`with_noise_levels`
        (``benchmarks/noise_robustness.py --q-levels``)."""
        changes: dict[str, Any] = {"q_levels": [float(f) for f in factors]}
        if future_intensity is not None:
            changes["future_intensity"] = future_intensity
        return self._with_config(changes, {})

    def with_noise_prior(self, weights: Sequence[float] | torch.Tensor | None) -> HumanIntentModel:
        """A copy with the prior ``weights`` over the noise levels (``noise_prior``; ``None``:
        uniform), every fitted value and scene goal kept, e.g. a sensor's pooled
        :meth:`noise_posterior`."""
        w = None if weights is None else [float(x) for x in torch.as_tensor(weights, dtype=torch.float64).reshape(-1)]
        return self._with_config({"noise_prior": w}, {})

    def _set_noise_prior(self, weights: torch.Tensor) -> None:
        """Set ``noise_prior`` in place, as the constructor does (for the tracker's learned prior on
        its own copy; the cached solves do not depend on it)."""
        self.noise_prior = _normalised_prior(weights.reshape(-1).tolist(), len(self.r_levels))
        self.noise_log_prior = torch.tensor(self.noise_prior, dtype=torch.float64, device=self.level_r.device).log()

    def noise_posterior(self, obs: torch.Tensor) -> torch.Tensor:
        """``(B x J_r)`` each prefix's posterior over the noise levels (the intensities marginalised)
        under this model's prior. Averaged over a recording's prefixes (long ones: they tell the
        levels apart), it is the sensor's noise distribution, a ``noise_prior`` for its tracks."""
        with torch.no_grad():
            post = self.base(obs, 1).level_log_post.exp()
        return post.reshape(post.shape[0], self.level_qscale.numel(), self.level_r.numel()).sum(1)

    def _with_config(self, changes: dict[str, Any], state_changes: dict[str, torch.Tensor]) -> HumanIntentModel:
        copy = type(self)(**{**self.config(), **changes}).to(self.level_r.device)
        copy.load_state_dict({**self.state_dict(), **state_changes})
        copy.scene_goals = dict(self.scene_goals)
        return copy.train(self.training)

    def hyperparameters(self) -> dict[str, torch.Tensor]:
        """Learned values (detached): ``kick_a``, ``kick_b``, ``scale`` ``(K,)``, ``offsets (K x T x 2)``, head."""
        k = self.log_kick.detach().exp()
        out = {
            "kick_a": k[:, 0].clone(),
            "kick_b": k[:, 1].clone(),
            "scale": self.covariance_scale().detach().clone(),
            "offsets": self.mode_offsets(self.horizon).detach().clone(),
            "head_weight": self.head_weight.detach().clone(),
            "head_bias": self.head_bias.detach().clone(),
        }
        if self.stationary:
            out["stationary_q"] = self.log_stationary_q.detach().exp().clone()
            out["stationary_bias"] = self.stationary_bias.detach().clone()
            out["stationary_temperature"] = self.log_stationary_temp.detach().exp().clone()
        return out

    def mode_parameters(self) -> list[nn.Parameter]:
        """The parameters of the intention modes, fitted by the modes' mixture NLL (offsets, kick
        variances, covariance scales, weight head)."""
        return [self.offsets, self.log_kick, self.log_scale, self.head_weight, self.head_bias]

    def standing_parameters(self) -> list[nn.Parameter]:
        """The standing regime's intensity, prior odds and evidence temperature (empty without it),
        fitted after the modes, which stay fixed (:func:`~gsc_torch.models.human.fit_standing_regime`)."""
        return [self.log_stationary_q, self.stationary_bias, self.log_stationary_temp] if self.stationary else []

    def parameter_count(self) -> int:
        """Fitted scalars: ``q`` plus :meth:`mode_parameters` plus :meth:`standing_parameters`."""
        fixed = self.offsets[0].numel() if self.base_mode else 0  # mode 0's offsets: zero, not fitted
        return 1 + sum(p.numel() for p in self.mode_parameters() + self.standing_parameters()) - fixed

    def _apply(self, fn, recurse=True):  # type: ignore[no-untyped-def]
        self._solve_cache, self._const_cache = {}, {}
        return super()._apply(fn, recurse)

    def load_state_dict(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        self._solve_cache, self._const_cache = {}, {}
        return super().load_state_dict(*args, **kwargs)

    def _constant(self, key: tuple[Any, ...], make: Callable[[], torch.Tensor]) -> torch.Tensor:
        """``make()`` cached under ``key`` (which must name everything it depends on besides the device;
        the cache is cleared on device / dtype moves and state loads). For tensors that take no
        gradient and are only read, never handed out."""
        t = self._const_cache.get(key)
        if t is None:
            if len(self._const_cache) >= 64:  # e.g. many batch sizes: start over rather than grow
                self._const_cache.clear()
            t = self._const_cache[key] = make()
        return t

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
        """Learn the goals of ``scene`` by k-means over where its tracks end (``endpoints (P x 2)``)."""
        e = torch.as_tensor(endpoints, dtype=torch.float64).reshape(-1, 2)
        e = e[torch.isfinite(e).all(-1)]
        k = max(1, min(int(num_goals), e.shape[0]))
        res = kmeans(e, k, generator=generator if generator is not None else torch.Generator().manual_seed(0))
        self.set_scene_goals(scene, res.centres, res.counts.to(torch.float64) + 1.0)
        return res.centres

    def _resolve_goals(
        self, goals: torch.Tensor | None, goal_prior: torch.Tensor | None, scene: str | None
    ) -> tuple[torch.Tensor, torch.Tensor] | None:
        dev = self.level_r.device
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
            return g.to(dev), lp.to(dev)
        if scene is not None:
            if scene not in self.scene_goals:
                raise KeyError(f"no goals stored for scene {scene!r}; stored: {sorted(self.scene_goals)}")
            g, lp = self.scene_goals[scene]
            return g.to(dev), lp.to(dev)
        return None

    # ------------------------------------------------------------------ times
    def obs_times(self, t_obs: int) -> torch.Tensor:
        """``(T_obs,)`` observation times ``-(T_obs-1) dt .. 0``."""
        return (torch.arange(t_obs, dtype=torch.float64, device=self.level_r.device) - (t_obs - 1)) * self.dt

    def future_times(self, horizon: int) -> torch.Tensor:
        """``(T,)`` prediction times ``dt .. T dt``."""
        return torch.arange(1, horizon + 1, dtype=torch.float64, device=self.level_r.device) * self.dt

    # ------------------------------------------------------------------ the base GP
    def level_kernels(self, t_obs: int, horizon: int) -> dict[str, torch.Tensor]:
        """Gram blocks (noise-free; differentiable in ``q``), one per level of the intensity grid
        (``L = 1`` with a single intensity, else ``L = J``: broadcast against the noise levels):
        ``Koo (L x To x To)``, ``Kfo (L x T x To)``, ``Kff (L x T x T)``, and ``kvo (L x To)`` =
        Cov(velocity at the last slot, observations)."""
        tau_o, tau_f = self.obs_times(t_obs), self.future_times(horizon)
        k = self.kernel
        k.origin = float(tau_o[0])
        t = torch.cat([tau_o, tau_f])[:, None]
        To = t_obs
        a = tau_o - tau_o[0]
        # one Gram matrix per intensity of the grid: the kernel's own formula, batched over q
        q = k.q.reshape(()) * self.level_qscale  # Q
        Kall = integrated_wiener_covariance(t[:, 0], t[:, 0], q[:, None, None], self.pos_var, self.vel_var, k.origin)
        # d/dt k(t, s) at t = 0 (the last slot, after every observation time s <= 0)
        kvo = self.vel_var * a[None] + q[:, None] * a.pow(2)[None] / 2.0
        Kff = Kall[:, To:, To:]
        if self.future_intensity == "fitted":  # (a factor 1 adds exactly zero)
            # white acceleration of intensity q x f before the last slot and the fitted q after it:
            # the future block gains (q - q f) W, W the unit-intensity IWP from the last slot (the
            # cross block is unchanged: the past does not see the noise that comes after it)
            W = integrated_wiener_covariance(tau_f, tau_f, 1.0, 0.0, 0.0, 0.0)
            Kff = Kff + (k.q.reshape(()) - q)[:, None, None] * W
        Jr = self.level_r.numel()
        if self.level_qscale.numel() > 1:  # intensity-major, as level_q (one intensity broadcasts)
            Kall, kvo, Kff = Kall.repeat_interleave(Jr, 0), kvo.repeat_interleave(Jr, 0), Kff.repeat_interleave(Jr, 0)
        return {"Koo": Kall[:, :To, :To], "Kfo": Kall[:, To:, :To], "Kff": Kff, "kvo": kvo}

    def stationary_kernels(self, t_obs: int, horizon: int) -> dict[str, torch.Tensor]:
        """Gram blocks of the standing regime (noise-free; differentiable in ``q_s``): position =
        ``N(p_ref, pos_var)`` at the first slot plus a Wiener process of intensity ``q_s``,
        ``k(t, t') = pos_var + q_s (min(t, t') - t_0)`` (the nearly-constant-position model)."""
        if not self.stationary:
            raise RuntimeError("this model has no standing regime (stationary=False)")
        tau_o, tau_f = self.obs_times(t_obs), self.future_times(horizon)
        t = torch.cat([tau_o, tau_f]) - tau_o[0]
        Kall = (self.pos_var + self.log_stationary_q.exp() * torch.minimum(t[:, None], t[None, :]))[None]
        To = t_obs
        return {"Koo": Kall[:, :To, :To], "Kfo": Kall[:, To:, :To], "Kff": Kall[:, To:, To:]}

    def _kernels(self, kind: str, t_obs: int, horizon: int) -> dict[str, torch.Tensor]:
        return self.level_kernels(t_obs, horizon) if kind == "moving" else self.stationary_kernels(t_obs, horizon)

    def _kernel_key(self, kind: str) -> float:
        return float(self.kernel.raw_q.detach()) if kind == "moving" else float(self.log_stationary_q.detach())

    def _solves(self, t_obs: int, horizon: int, kind: str = "moving") -> dict[str, torch.Tensor]:
        """Per-level solves for a fully observed prefix (they depend on the layout and the kernel's
        intensity only); cached per ``kind`` when no gradient is needed."""
        key = (int(t_obs), int(horizon), self._kernel_key(kind))
        use_cache = not torch.is_grad_enabled()
        hit = self._solve_cache.get(kind) if use_cache else None
        c = hit[1] if hit is not None and hit[0] == key else None
        if c is None:
            k = self._kernels(kind, t_obs, horizon)
            r, J = self._noise(kind), self._level_count(kind)
            eye_o = torch.eye(t_obs, dtype=torch.float64, device=self.level_r.device)
            Koo = k["Koo"] + r[:, None, None] * eye_o
            L = psd_safe_cholesky(Koo, name="prefix covariance")
            KfoT = k["Kfo"].transpose(-1, -2)
            A = torch.cholesky_solve(KfoT.expand(J, -1, -1), L).transpose(-1, -2)  # J T To
            eye_f = torch.eye(horizon, dtype=torch.float64, device=self.level_r.device)
            P = k["Kff"] - A @ KfoT + r[:, None, None] * eye_f
            Linv = torch.linalg.solve_triangular(L, eye_o.expand_as(L), upper=False)
            half_logdet = L.diagonal(dim1=-2, dim2=-1).log().sum(-1)
            c = {
                "L": L,
                "Linv": Linv,
                "A": A,
                "P": 0.5 * (P + P.transpose(-1, -2)),
                "half_logdet": half_logdet,
                # for condition(): the left operands of its level products (_level_product) and the
                # log determinant term (1 x J) of the prefix likelihood
                "A_rows": A.reshape(1, -1, t_obs),
                "Linv_rows": Linv.reshape(1, -1, t_obs),
                "logdet": 2.0 * half_logdet[None],
            }
            if "kvo" in k:
                c["av"] = torch.cholesky_solve(k["kvo"][:, :, None].expand(J, -1, -1), L)[..., 0]  # J To
                c["av_rows"] = c["av"].reshape(1, -1, t_obs)
            if use_cache:
                self._solve_cache[kind] = (key, c)
        return c

    def _prefix(self, obs: torch.Tensor) -> _Prefix:
        """Validate ``obs`` (:func:`~gsc_torch.models.human_kalman.check_observations`) and prepare it
        (:class:`_Prefix`). A finite prefix is recognised by one test: a sum is finite only if every
        entry is (one that overflows takes the checked path)."""
        if obs.dim() == 3 and obs.shape[-1] == 2 and obs.shape[1] > 0 and obs.is_floating_point() and math.isfinite(float(obs.sum())):
            o = obs.to(torch.float64)
            B, To, _ = o.shape
            ref = o[:, 0]
            z = o - ref[:, None]
            valid = torch.ones(B, To, dtype=torch.bool, device=o.device)
            full = True
        else:
            valid = check_observations(obs)
            o = obs.to(torch.float64)
            B, To, _ = o.shape
            first = valid.to(torch.int64).argmax(-1)
            ref = o[torch.arange(B, device=o.device), first]  # B 2
            z = torch.where(valid[..., None], o - ref[:, None], torch.zeros((), dtype=torch.float64, device=o.device))
            full = bool(valid.all())
        return _Prefix(o, valid, full, ref, z, z.permute(1, 0, 2).reshape(1, To, 2 * B) if full and To > 1 else None)

    def condition(
        self, obs: torch.Tensor, horizon: int, kind: str = "moving"
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Exact GP conditioning of every level on the prefix.

        Args:
            obs: ``(B x T_obs x 2)`` float64, ``NaN`` rows missing (validated).
            horizon: ``T``.
            kind: ``"moving"`` (the base GP, nearly constant velocity) or ``"stationary"`` (the
                standing regime, nearly constant position; velocity zero).

        Returns:
            ``mean (B x J x T x 2)``, ``cov (B x J x T x T)`` (shared by the channels, noise
            included), ``velocity (B x J x 2)`` at the last slot, ``prefix log-likelihood
            (B x J)`` (both channels, up to ``-T_obs log 2 pi``, a constant common to the levels
            and the two kinds), ``valid (B x T_obs)``.
        """
        if kind not in ("moving", "stationary"):
            raise ValueError(f"kind must be 'moving' or 'stationary', got {kind!r}")
        p = self._prefix(obs)
        mean, cov, vel, ll = self._condition(p, horizon, kind)
        if vel is None:
            vel = torch.zeros(p.o.shape[0], self._level_count(kind), 2, dtype=torch.float64, device=p.o.device)
        return mean, cov, vel, ll, p.valid

    def _condition(self, p: _Prefix, horizon: int, kind: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """:meth:`condition` of a prepared prefix: ``mean``, ``cov``, ``velocity`` (``None`` for the
        standing regime, whose velocity is zero) and the prefix log-likelihood ``ll``."""
        B, To, _ = p.o.shape
        if p.full:
            c, zr, J = self._solves(To, horizon, kind), p.zr, self._level_count(kind)
            if zr is not None:
                mean = p.ref[:, None, None] + _level_product(c["A_rows"], (J, horizon), zr)
                vel = _level_product(c["av_rows"], (J,), zr) if "av" in c else None
                w = _level_product(c["Linv_rows"], (J, To), zr)
            else:  # a single row: einsum multiplies instead of a bmm (another result layout)
                mean = p.ref[:, None, None] + torch.einsum("jfo,boc->bjfc", c["A"], p.z)
                vel = torch.einsum("jo,boc->bjc", c["av"], p.z) if "av" in c else None
                w = torch.einsum("jst,btc->bjsc", c["Linv"], p.z)
            ll = -0.5 * w.pow(2).sum((-1, -2)) - c["logdet"]
            cov = c["P"][None].expand(B, -1, -1, -1)
            return mean, cov, vel, ll
        valid, z = p.valid, p.z
        k = self._kernels(kind, To, horizon)
        r, J = self._noise(kind), self._level_count(kind)
        eye_o = torch.eye(To, dtype=torch.float64, device=z.device)
        m2 = valid[:, None, :, None] & valid[:, None, None, :]
        Koo = torch.where(m2, (k["Koo"] + r[:, None, None] * eye_o)[None], eye_o)  # B J To To
        vm = valid[:, None, None, :].to(torch.float64)
        Kfo = k["Kfo"][None] * vm  # B L T To
        L = psd_safe_cholesky(Koo, name="prefix covariance")
        A = torch.cholesky_solve(Kfo.transpose(-1, -2), L).transpose(-1, -2)
        vel = None
        if "kvo" in k:
            kvo = k["kvo"][None] * valid[:, None, :].to(torch.float64)  # B L To
            av = torch.cholesky_solve(kvo[..., None], L)[..., 0]
            vel = torch.einsum("bjo,boc->bjc", av, z)
        mean = p.ref[:, None, None] + torch.einsum("bjfo,boc->bjfc", A, z)
        w = torch.linalg.solve_triangular(L, z[:, None].expand(-1, J, -1, -1), upper=False)
        ll = -0.5 * w.pow(2).sum((-1, -2)) - 2.0 * L.diagonal(dim1=-2, dim2=-1).log().sum(-1)
        eye_f = torch.eye(horizon, dtype=torch.float64, device=z.device)
        P = k["Kff"][None] - A @ Kfo.transpose(-1, -2) + r[None, :, None, None] * eye_f
        return mean, 0.5 * (P + P.transpose(-1, -2)), vel, ll

    @staticmethod
    def level_posterior(ll: torch.Tensor, log_prior: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``log posterior (B x J)`` and ``log evidence (B,)`` of the levels from their prefix
        log-likelihoods ``ll (B x J)`` and ``log_prior (J,)`` (normalised; ``None``: uniform)."""
        if log_prior is None:
            return torch.log_softmax(ll, -1), torch.logsumexp(ll, -1) - math.log(ll.shape[-1])
        return torch.log_softmax(ll + log_prior, -1), torch.logsumexp(ll + log_prior, -1)

    @staticmethod
    def _level_average(
        ll: torch.Tensor, mean_j: torch.Tensor, cov_j: torch.Tensor, log_prior: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, ...]:
        """Moment-match the level mixture (:meth:`level_posterior`): ``log posterior (B x J)``,
        ``log evidence (B,)``, ``mean (B x T x 2)``, per-channel ``cov (B x 2 x T x T)``, the
        posterior weights ``(B x J)``."""
        lp, evidence = HumanIntentModel.level_posterior(ll, log_prior)
        w = lp.exp()
        B, J, T, _ = mean_j.shape
        # the level sums as batched products: the bmm calls matmul makes (the same bits), fewer dispatches
        wr = w[:, None, :]  # B 1 J
        mean = torch.bmm(wr, mean_j.reshape(B, J, T * 2)).view(B, T, 2)
        d = mean_j - mean[:, None]
        dw = (d * w.view(B, J, 1, 1)).permute(0, 3, 2, 1)  # B 2 T J
        spread = torch.bmm(dw.reshape(B * 2, T, J), d.permute(0, 3, 1, 2).reshape(B * 2, J, T)).view(B, 2, T, T)
        cov = torch.bmm(wr, cov_j.reshape(B, J, T * T)).view(B, 1, T, T) + spread
        return lp, evidence, mean, 0.5 * (cov + cov.transpose(-1, -2)), w

    def base(self, obs: torch.Tensor, horizon: int | None = None) -> BasePrediction:
        """The level-averaged base prediction (:class:`BasePrediction`) of ``obs (B x T_obs x 2)``."""
        T = self.horizon if horizon is None else int(horizon)
        if T < 1:
            raise ValueError(f"horizon must be >= 1, got {T}")
        return self._base(self._prefix(obs), T)

    def _base(self, p: _Prefix, T: int) -> BasePrediction:
        """:meth:`base` of a prepared prefix."""
        mean_j, cov_j, vel_j, ll = self._condition(p, T, "moving")
        assert vel_j is not None
        lp, evidence, mean, cov, w = self._level_average(ll, mean_j, cov_j, self.level_log_prior("moving"))
        vel = torch.bmm(w[:, None, :], vel_j)[:, 0]
        speed = torch.linalg.vector_norm(vel, dim=-1)  # what Tensor.norm(dim=-1) calls
        dev = vel.device
        x_axis = self._constant(("x_axis",), lambda: torch.tensor([1.0, 0.0], dtype=torch.float64, device=dev))
        h = torch.where((speed > 0)[:, None], vel / speed.clamp_min(1e-300)[:, None], x_axis)
        B = p.o.shape[0]
        # the posterior mean position at the last slot: mean at tau=dt minus dt times the velocity (exact for the IWP mean)
        p0 = mean[:, 0] - self.dt * vel
        zeros = torch.zeros(B, dtype=torch.float64, device=dev)
        frame = HumanFrame(p0, vel, zeros, speed, _rotation_from_heading(h), torch.zeros(B, dtype=torch.int64, device=dev), p.valid)
        feats = self._features(p, speed, h)
        return BasePrediction(mean, cov, frame, feats, lp, evidence)

    def frame(self, obs: torch.Tensor) -> HumanFrame:
        """The heading frame of ``obs (B x T_obs x 2)`` (see :class:`HumanFrame`)."""
        return self.base(obs, 1).frame

    def _design(self, t_obs: int) -> torch.Tensor:
        """``(T_obs x 3)`` the quadratic's design matrix ``[1, t, t²/2]`` at the observation times (cached)."""

        def make() -> torch.Tensor:
            t = self.obs_times(t_obs)
            return torch.stack([torch.ones_like(t), t, 0.5 * t.pow(2)], -1)

        return self._constant(("design", t_obs, self.dt), make)

    def _features(self, p: _Prefix, speed: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """``(B x F)`` head inputs: speed, speed², tanh of the along / cross-track acceleration of a
        least-squares quadratic through the valid prefix rows (zero with fewer than 3), |tanh cross|."""
        B, To, _ = p.o.shape
        X = self._design(To)
        if p.full:
            # every weight is 1: the normal matrix depends on the layout only (formed as below, once per
            # batch size), and X^T W z is the bmm the einsum below makes, with its left operand X^T * 1
            # laid out as einsum lays it out: the same products and sums
            dev = p.o.device

            def normal_matrix() -> torch.Tensor:
                W = torch.ones(B, To, dtype=torch.float64, device=dev)
                return torch.einsum("ti,bt,tj->bij", X, W, X) + 1e-9 * torch.eye(3, dtype=torch.float64, device=dev)

            XtWX = self._constant(("normal", To, B, self.dt), normal_matrix)
            Xt = self._constant(("design_t", To, B, self.dt), lambda: X.expand(B, -1, -1).contiguous().transpose(1, 2))
            coef = torch.linalg.solve(XtWX, torch.bmm(Xt, p.o))  # B 3 2
            acc = coef[:, 2] if To >= 3 else torch.zeros_like(coef[:, 2])
        else:
            o = torch.nan_to_num(p.o)
            W = p.valid.to(torch.float64)
            XtWX = torch.einsum("ti,bt,tj->bij", X, W, X) + 1e-9 * torch.eye(3, dtype=torch.float64, device=o.device)
            XtWz = torch.einsum("ti,bt,btc->bic", X, W, o)
            coef = torch.linalg.solve(XtWX, XtWz)  # B 3 2
            acc = torch.where((W.sum(-1) >= 3)[:, None], coef[:, 2], torch.zeros_like(coef[:, 2]))
        a_al = (acc * h).sum(-1)
        a_lat = h[:, 0] * acc[:, 1] - h[:, 1] * acc[:, 0]
        lat = torch.tanh(a_lat)
        return torch.stack([speed, speed.pow(2), torch.tanh(a_al), lat, lat.abs()], -1)

    # ------------------------------------------------------------------ modes
    def mode_offsets(self, horizon: int) -> torch.Tensor:
        """``(K x horizon x 2)`` heading-frame offsets per unit speed (seconds; truncated or linearly
        extrapolated beyond ``horizon``)."""
        c: torch.Tensor = self.offsets
        if self.base_mode:  # mode 0 is the base GP's own prediction
            c = torch.cat([torch.zeros_like(c[:1]), c[1:]])
        if horizon <= self.horizon:
            return c[:, :horizon]
        prev = c[:, -2] if self.horizon > 1 else torch.zeros_like(c[:, -1])
        rate = c[:, -1] - prev
        extra = torch.arange(1, horizon - self.horizon + 1, dtype=c.dtype, device=c.device)
        return torch.cat([c, c[:, -1:, :] + extra[:, None] * rate[:, None, :]], 1)

    def mode_logits(self, features: torch.Tensor) -> torch.Tensor:
        """``(B x K)`` normalised log weights of the intention modes."""
        return torch.log_softmax(features @ self.head_weight + self.head_bias, -1)

    def covariance_scale(self) -> torch.Tensor:
        """``(K,)`` factors ``g_k = 1 + exp(log_scale_k)`` of the base covariance: the Kalman floor is never undercut."""
        return 1.0 + self.log_scale.exp()

    def kick_variance(self, speed: torch.Tensor) -> torch.Tensor:
        """``(B x K)`` variance of the velocity change at the last slot, ``a_k + b_k s²`` ((m/s)²)."""
        k = self.log_kick.exp()
        return k[:, 0] + k[:, 1] * speed[:, None].pow(2)

    def mode_means(self, base: BasePrediction, horizon: int) -> torch.Tensor:
        """``(B x K x T x 2)`` mode means: base mean plus ``s R(theta) c_k``."""
        off = _rotate_offsets(base.frame.rotation, self.mode_offsets(horizon))
        return base.mean.unsqueeze(1) + base.frame.speed.reshape(-1, 1, 1, 1) * off

    def components(self, base: BasePrediction, horizon: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``logits (B x K)``, ``mean (B x K x T x 2)``, ``cov (B x K x 2 x T x T)`` of the intention modes
        (``g_k C + (a_k + b_k s²) tau tau^T``)."""
        every = torch.arange(self.num_modes, device=base.cov.device).expand(base.cov.shape[0], -1)
        return self.mode_logits(base.features), self.mode_means(base, horizon), self._kept_covariances(base, every, horizon, None)

    # ------------------------------------------------------------------ the standing regime
    def stationary_component(
        self, obs: torch.Tensor, moving_evidence: torch.Tensor, horizon: int
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        r"""The standing regime: ``log odds (B,)``, ``mean (B x T x 2)``, ``cov (B x 2 x T x T)``.

        A second GP explains the prefix: nearly constant *position* (a Wiener process of intensity
        ``q_s``, the same annotation-noise levels, level-averaged like the base). Its weight is a
        Bayesian model comparison of the two GPs on the prefix,
        ``logit w_s = b + t (log p(z | standing) - log p(z | moving))``, the exact evidences with
        the noise levels marginalised; ``q_s``, the prior odds ``b`` and the temperature ``t`` are
        fitted by the mixture NLL of the futures with the modes fixed (``t = 1`` is exact Bayes with
        prior odds ``e^b``).

        Args:
            obs: ``(B x T_obs x 2)`` the prefix (``NaN`` rows missing).
            moving_evidence: ``(B,)`` :attr:`BasePrediction.log_evidence` of the same prefix.
            horizon: ``T``.
        """
        return self._stationary_component(self._prefix(obs), moving_evidence, horizon)

    def _stationary_component(
        self, p: _Prefix, moving_evidence: torch.Tensor, horizon: int
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """:meth:`stationary_component` of a prepared prefix."""
        mean_j, cov_j, _, ll = self._condition(p, horizon, "stationary")
        _, evidence, mean, cov, _ = self._level_average(ll, mean_j, cov_j, self.level_log_prior("stationary"))
        return self.standing_log_odds(evidence, moving_evidence), mean, cov

    def standing_log_odds(self, evidence: torch.Tensor, moving_evidence: torch.Tensor) -> torch.Tensor:
        """``logit w_s = b + t (evidence - moving_evidence)`` from the two GPs' log evidences ``(B,)``."""
        return self.stationary_bias + self.log_stationary_temp.exp() * (evidence - moving_evidence)

    @staticmethod
    def with_standing_weight(mode_terms: torch.Tensor, log_odds: torch.Tensor, standing_term: torch.Tensor) -> torch.Tensor:
        """``(B x (K+1))``: the modes' log terms ``(B x K)`` scaled by ``1 - w_s``, then the standing
        component's ``(B,)`` scaled by ``w_s`` (log weights, or log weights plus log densities)."""
        f = torch.nn.functional.logsigmoid
        return torch.cat([mode_terms + f(-log_odds)[:, None], (f(log_odds) + standing_term)[:, None]], -1)

    # ------------------------------------------------------------------ goals
    def _goal_means(self, fr: HumanFrame, goals: torch.Tensor, tau_fut: torch.Tensor) -> torch.Tensor:
        """``(B x G x T x 2)`` goal-directed means from the frame's position and velocity."""
        d = goals[None] - fr.p0[:, None]
        dist = d.norm(dim=-1).clamp_min(1e-9)
        u = d / dist[..., None]
        s = fr.speed[:, None, None, None]
        tb = max(self.goal_blend_time, 1e-6)
        el = tau_fut[None, :].expand(fr.p0.shape[0], -1)
        w = tb * (1 - torch.exp(-el / tb))
        disp = w[:, None, :, None] * fr.velocity[:, None, None, :] + (el - w)[:, None, :, None] * s * u[:, :, None, :]
        along = (disp * u[:, :, None, :]).sum(-1)
        pos = fr.p0[:, None, None, :] + disp
        return torch.where((along >= dist[..., None])[..., None], goals[None, :, None, :].expand_as(pos), pos)

    def goal_log_posterior(
        self, obs: torch.Tensor, goals: torch.Tensor, goal_prior: torch.Tensor | None = None, frame: HumanFrame | None = None
    ) -> torch.Tensor:
        """``(B x (G+1))`` log posterior over the goals and (last column) the egocentric modes.

        ``log p(g | prefix) = log goal_rate + log prior_g + kappa cos(heading - dir_g) - log(2 pi I0(kappa))``;
        fallback ``log(1 - goal_rate) - log 2 pi``; agents slower than ``min_speed`` get the prior.
        """
        resolved = self._resolve_goals(goals, goal_prior, None)
        if resolved is None:
            raise ValueError("goal_log_posterior needs a non-empty goal set")
        fr = self.frame(obs) if frame is None else frame
        return self._goal_log_posterior(fr, *resolved)

    def _goal_log_posterior(self, fr: HumanFrame, g: torch.Tensor, lp: torch.Tensor) -> torch.Tensor:
        d = g[None] - fr.p0[:, None]
        dn = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        h = fr.velocity / fr.speed.clamp_min(1e-12)[:, None]
        cos = (dn * h[:, None]).sum(-1)
        kappa = self.kappa.clamp_min(0.0)
        moving = (fr.speed >= self.min_speed)[:, None]
        log_vm = kappa * cos - (torch.log(torch.special.i0e(kappa)) + kappa) - LOG_2PI
        log_vm = torch.where(moving, log_vm, torch.full_like(log_vm, -LOG_2PI))
        rate = self.goal_rate.clamp(1e-6, 1 - 1e-6)
        lg = rate.log() + lp[None] + log_vm
        lf = (1 - rate).log() - LOG_2PI + torch.zeros_like(lg[:, :1])
        return torch.log_softmax(torch.cat([lg, lf], -1), -1)

    @torch.no_grad()
    def fit_goal_statistics(self, obs: torch.Tensor, goal_xy: torch.Tensor) -> tuple[float, float]:
        """Learn ``goal_rate`` and the von Mises ``kappa`` from training prefixes and the goal
        ``goal_xy (N x 2)`` each track ends at (``NaN`` where none)."""
        has = torch.isfinite(goal_xy).all(-1)
        rate = float(has.to(torch.float64).mean()) if has.numel() else 0.5
        fr = self.frame(obs)
        mv = has & (fr.speed >= self.min_speed)
        kappa = float(self.kappa)
        if bool(mv.any()):
            d = goal_xy[mv].to(torch.float64) - fr.p0[mv]
            far = d.norm(dim=-1) > 1e-6
            cos = (d[far] / d[far].norm(dim=-1, keepdim=True) * fr.velocity[mv][far] / fr.speed[mv][far, None]).sum(-1)
            if cos.numel():
                kappa = _von_mises_kappa(float(cos.mean()))
        self.goal_rate.fill_(min(max(rate, 1e-3), 1 - 1e-3))
        self.kappa.fill_(kappa)
        return float(self.goal_rate), float(self.kappa)

    # ------------------------------------------------------------------ prediction
    def predict(
        self,
        obs: torch.Tensor,
        horizon: int | None = None,
        goals: torch.Tensor | None = None,
        *,
        goal_prior: torch.Tensor | None = None,
        scene: str | None = None,
        validate_args: bool = True,
    ) -> GaussianMixture:
        """The GP mixture over the next ``horizon`` positions of every agent.

        Args:
            obs: ``(B x T_obs x 2)`` observed world positions (metres), ``NaN`` rows = missing;
                at least one valid row per agent.
            horizon: ``T`` steps ahead (default ``horizon``).
            goals: ``(G x 2)`` goal set for this call (adds goal modes); else the goals stored
                for ``scene``; else only the intention modes.
            goal_prior: ``(G,)`` prior weights of ``goals`` (default uniform).
            scene: name of a scene whose stored goals (:meth:`set_scene_goals`) to use.
            validate_args: check the mixture's parameters (``False`` skips checks that hold by
                construction: the online tracker's hot path; ``obs`` is validated either way).

        Returns:
            :class:`~gsc_torch.GaussianMixture`: batch ``(B,)``, ``K`` components (pruned ones
            ``-inf``), channel-major means ``(B x K x 2T)``, block covariance ``(B x K x 2 x T x T)``.
        """
        logits, loc, cov = self._predict(obs, horizon, goals, goal_prior, scene)
        return GaussianMixture(
            logits.to(obs.dtype),
            loc.to(obs.dtype),
            block_covariance=cov.to(obs.dtype),
            validate_args=validate_args,
        )

    forward = predict

    def _predict(
        self,
        obs: torch.Tensor,
        horizon: int | None,
        goals: torch.Tensor | None,
        goal_prior: torch.Tensor | None,
        scene: str | None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """float64 ``logits (B x M)``, channel-major ``loc (B x M x 2T)`` and ``block covariance
        (B x M x 2 x T x T)`` of the kept components."""
        T = self.horizon if horizon is None else int(horizon)
        resolved = self._resolve_goals(goals, goal_prior, scene)
        if T < 1:
            raise ValueError(f"horizon must be >= 1, got {T}")
        with torch.no_grad():
            p = self._prefix(obs)  # validated and prepared once for both GPs
            base = self._base(p, T)
            logw, mean = self.mode_logits(base.features), self.mode_means(base, T)
            c_s = None
            if self.stationary:
                assert base.log_evidence is not None
                odds, m_s, c_s = self._stationary_component(p, base.log_evidence, T)
                logw = self.with_standing_weight(logw, odds, torch.zeros_like(odds))
                mean = torch.cat([mean, m_s[:, None]], 1)
            if resolved is not None:
                g, lp = resolved
                post = self._goal_log_posterior(base.frame, g, lp)
                G = g.shape[0]
                gm = self._goal_means(base.frame, g, self.future_times(T))
                mean = torch.cat([mean, gm], 1)
                logw = torch.cat([logw + post[:, -1:], post[:, :G]], -1)
            logits, keep = self._prune(logw)
            B = mean.shape[0]
            # gathered channel-major: the flat means are a view of the gather (no copy to flatten)
            loc = mean.transpose(-1, -2).gather(1, keep[..., None, None].expand(B, -1, 2, T)).view(B, keep.shape[1], 2 * T)
            cov = self._kept_covariances(base, keep, T, c_s)
        return logits, loc, cov

    def _kept_covariances(self, base: BasePrediction, keep: torch.Tensor, horizon: int, standing: torch.Tensor | None) -> torch.Tensor:
        """``(B x M x 2 x T x T)`` covariances of the kept components ``keep (B x M)`` only (the
        same elementwise arithmetic as :meth:`components`, without forming the others): intention
        mode ``k < K``: ``g_k C + beta_k tau tau^T``; ``K`` with the standing regime: its covariance;
        goal modes: mode 0's."""
        K = self.num_modes
        mode = keep.masked_fill(keep >= K, 0)  # goal modes use mode 0's covariance

        def tau_outer() -> torch.Tensor:
            tau = self.future_times(horizon)
            return tau[:, None] * tau[None, :]

        per_component = keep.shape + (1, 1, 1)  # broadcast over the blocks (B x M x 1 x 1 x 1)
        scale = self.covariance_scale()[mode].reshape(per_component)
        beta = self.kick_variance(base.frame.speed).gather(1, mode).reshape(per_component)
        # one buffer for the (B x M x 2 x T x T) result (at large B the time is memory traffic): the
        # product, the kick added in place, the standing component written into its slots only; the
        # in-place steps are differentiable (the product's backward reads its inputs, not its output)
        cov = scale * base.cov.unsqueeze(1)
        cov.add_(beta * self._constant(("tau_outer", horizon, self.dt), tau_outer))
        if standing is not None:
            at = (keep == K).nonzero(as_tuple=True)
            cov[at] = standing[at[0]]
        return cov

    def _prune(self, logw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalise, prune below ``prune_threshold``, keep the top ``max_modes``."""
        lw = torch.log_softmax(logw, -1)
        k = min(self.max_modes, lw.shape[-1])
        top, keep = lw.topk(k, dim=-1)
        thr = math.log(self.prune_threshold) if self.prune_threshold > 0 else -math.inf

        def thresholds() -> torch.Tensor:  # the top component is never dropped
            return torch.tensor([-math.inf] + [thr] * (k - 1), dtype=lw.dtype, device=lw.device)

        drop = top < self._constant(("prune", k, thr, lw.dtype), thresholds)
        return torch.log_softmax(top.masked_fill(drop, -math.inf), -1), keep

    # ------------------------------------------------------------------ fitting / persistence
    def fit(
        self,
        obs: torch.Tensor,
        fut: torch.Tensor,
        max_iter: int = 30,
        steps: int = 1,
        generator: torch.Generator | None = None,
        weighting: str = "metres",
    ) -> list[float]:
        """Plain-torch fit (no Lightning): see :func:`gsc_torch.models.human.fitting.fit_human_model`."""
        from .fitting import fit_human_model

        return fit_human_model(self, obs, fut, max_iter=max_iter, steps=steps, generator=generator, weighting=weighting)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the plain checkpoint (:func:`~gsc_torch.models.human_checkpoint.save_checkpoint`)."""
        from ..human_checkpoint import save_checkpoint

        save_checkpoint(self, path)

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike[str], map_location: str | torch.device = "cpu") -> "HumanIntentModel":
        """Load a model written by :meth:`save` (no Lightning needed)."""
        from ..human_checkpoint import load_checkpoint

        return load_checkpoint(path, map_location=map_location)

    def extra_repr(self) -> str:
        return (
            f"num_modes={self.num_modes}, q={float(self.kernel.q.detach()):.4g}, r_levels={len(self.r_levels)}, "
            f"q_levels={len(self.q_levels)}, max_modes={self.max_modes}, "
            f"stationary={self.stationary}, "
            f"scenes_with_goals={sorted(self.scene_goals)}"
        )
