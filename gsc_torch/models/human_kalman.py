r"""Nearly-constant-velocity Kalman filter and its Gaussian-process twin, the integrated Wiener kernel.

Per channel (x and y independent) the state is position and velocity; velocity is a Wiener process
of intensity ``q`` (m²/s³, white acceleration), and every observation carries white noise of
variance ``r`` (m²). The filter starts at the first slot of the prefix, time ``t0``, from the
initial-state prior ``N((p_ref, 0), diag(pos_var, vel_var))`` with ``p_ref`` the first valid
observation (``pos_var`` large: nearly diffuse).

That model *is* a GP: the position has prior mean ``p_ref`` and covariance

.. math::
    k(t, t') = \text{pos\_var} + \text{vel\_var}\,(t - t_0)(t' - t_0)
    + q\left[\frac{m^3}{3} + |t - t'|\frac{m^2}{2}\right],\quad m = \min(t, t') - t_0,

the once-integrated Wiener process kernel (:class:`IntegratedWienerKernel`), so the filter's
prediction of the future equals GP regression with that kernel and noise ``r`` (tested to 1e-8 in
float64). :class:`KalmanFilterCV` is the recursion (any ``NaN`` row is a skipped update) with the
two noise parameters fitted by maximum likelihood of the true futures given the prefixes
(:meth:`KalmanFilterCV.fit`, full-batch L-BFGS). Its ``predict`` returns a one-component
:class:`~gsc_torch.GaussianMixture` over the future (block covariance, the joint ``T x T``
covariance of each channel, annotation noise ``r`` included), so it is scored exactly like the
learned models.

Shapes: ``obs (B x T_obs x 2)``, ``NaN`` rows missing; futures ``(B x T x 2)``.
"""

from __future__ import annotations

import math

import gpytorch
import torch
from torch import nn

from ..linalg import LOG_2PI, psd_safe_cholesky
from ..mixture import GaussianMixture
from .fitting import minimize

__all__ = ["integrated_wiener_covariance", "IntegratedWienerKernel", "KalmanFilterCV", "check_observations"]


def check_observations(obs: torch.Tensor) -> torch.Tensor:
    """Validate ``obs (B x T_obs x 2)`` (float, no inf, one valid row per agent); returns the valid mask."""
    if obs.dim() != 3 or obs.shape[-1] != 2:
        raise ValueError(f"obs must have shape (B x T_obs x 2), got {tuple(obs.shape)}")
    if not obs.is_floating_point():
        raise ValueError(f"obs must be a floating-point tensor (NaN marks a missing row), got {obs.dtype}")
    if bool(torch.isinf(obs).any()):
        bad = torch.isinf(obs).nonzero()[0].tolist()
        raise ValueError(f"obs contains inf at [agent {bad[0]}, step {bad[1]}]; mark a missing row with NaN")
    valid = ~torch.isnan(obs).any(-1)
    if obs.shape[0] and not bool(valid.any(-1).all()):
        row = int((~valid.any(-1)).nonzero()[0, 0])
        raise ValueError(f"obs[{row}] has no valid (finite) observation")
    return valid


def integrated_wiener_covariance(
    t1: torch.Tensor,
    t2: torch.Tensor,
    q: torch.Tensor | float,
    pos_var: torch.Tensor | float = 0.0,
    vel_var: torch.Tensor | float = 0.0,
    t0: torch.Tensor | float = 0.0,
) -> torch.Tensor:
    r"""``(... x n x m)`` covariance of positions at ``t1 (... x n)`` and ``t2 (... x m)`` (seconds).

    ``pos_var + vel_var (t1 - t0)(t2 - t0) + q [m^3/3 + |t1 - t2| m^2/2]``, ``m = min(t1, t2) - t0``
    (times before ``t0`` are treated as ``t0``). ``q``, ``pos_var``, ``vel_var`` broadcast over
    ``...`` (pass them as ``(... x 1 x 1)`` tensors for batched hyper-parameters).
    """
    a = (t1 - t0).clamp_min(0.0)[..., :, None]
    b = (t2 - t0).clamp_min(0.0)[..., None, :]
    lo, hi = torch.minimum(a, b), torch.maximum(a, b)
    return pos_var + vel_var * a * b + q * (lo.pow(3) / 3.0 + (hi - lo) * lo.pow(2) / 2.0)


class IntegratedWienerKernel(gpytorch.kernels.Kernel):
    r"""GPyTorch kernel of the nearly-constant-velocity model (see :func:`integrated_wiener_covariance`).

    Args:
        origin: time ``t0`` of the initial-state prior (s).
        pos_var, vel_var: initial position (m²) and velocity ((m/s)²) prior variances (fixed).
        batch_shape: GPyTorch batch shape of the learnable intensity ``q`` (m²/s³).

    Inputs are ``(... x n x 1)`` times, as for every GPyTorch kernel.
    """

    is_stationary = False

    def __init__(self, origin: float = 0.0, pos_var: float = 100.0, vel_var: float = 4.0, **kwargs) -> None:
        super().__init__(**kwargs)
        self.origin, self.pos_var, self.vel_var = float(origin), float(pos_var), float(vel_var)
        self.register_parameter("raw_q", nn.Parameter(torch.zeros(*self.batch_shape, 1, 1)))
        self.register_constraint("raw_q", gpytorch.constraints.Positive())

    @property
    def q(self) -> torch.Tensor:
        return self.raw_q_constraint.transform(self.raw_q)

    @q.setter
    def q(self, value: torch.Tensor | float) -> None:
        v = torch.as_tensor(value, dtype=self.raw_q.dtype, device=self.raw_q.device)
        self.initialize(raw_q=self.raw_q_constraint.inverse_transform(v.expand_as(self.raw_q)))

    def forward(self, x1: torch.Tensor, x2: torch.Tensor, diag: bool = False, **params) -> torch.Tensor:
        K = integrated_wiener_covariance(x1[..., 0], x2[..., 0], self.q, self.pos_var, self.vel_var, self.origin)
        return K.diagonal(dim1=-2, dim2=-1) if diag else K


class KalmanFilterCV(nn.Module):
    """Nearly-constant-velocity Kalman filter with two fitted noise parameters (a baseline).

    Args:
        dt: seconds between steps.
        q: initial white-acceleration intensity (m²/s³).
        r: initial observation-noise variance (m²).
        pos_var, vel_var: initial-state prior variances at the first slot (m², (m/s)²).

    ``log_q`` and ``log_r`` are the learnable parameters; everything runs in float64 and the
    mixture has the dtype of ``obs``.
    """

    def __init__(self, dt: float = 0.4, q: float = 0.05, r: float = 1e-3, pos_var: float = 100.0, vel_var: float = 4.0) -> None:
        super().__init__()
        if not (dt > 0 and q > 0 and r > 0 and pos_var > 0 and vel_var > 0):
            raise ValueError(f"dt, q, r, pos_var, vel_var must be positive, got {dt}, {q}, {r}, {pos_var}, {vel_var}")
        self.dt, self.pos_var, self.vel_var = float(dt), float(pos_var), float(vel_var)
        self.log_q = nn.Parameter(torch.tensor(math.log(q), dtype=torch.float64))
        self.log_r = nn.Parameter(torch.tensor(math.log(r), dtype=torch.float64))

    @property
    def q(self) -> torch.Tensor:
        return self.log_q.exp()

    @property
    def r(self) -> torch.Tensor:
        return self.log_r.exp()

    def filter(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Filtered state at the last slot: mean ``(B x 2 x 2)`` ([position, velocity] x channel)
        and covariance ``(B x 2 x 2)`` (shared by the channels)."""
        valid = check_observations(obs)
        o = obs.to(torch.float64)
        B, To, _ = o.shape
        dt, q, r = self.dt, self.q, self.r
        first = valid.to(torch.int64).argmax(-1)
        p_ref = o[torch.arange(B, device=o.device), first]  # B 2
        x = torch.stack([p_ref, torch.zeros_like(p_ref)], 1)  # B 2(state) 2(channel)
        P = torch.diag(torch.tensor([self.pos_var, self.vel_var], dtype=torch.float64, device=o.device))
        P = P.expand(B, 2, 2).clone()
        F = torch.tensor([[1.0, dt], [0.0, 1.0]], dtype=torch.float64, device=o.device)
        Q = q * torch.tensor([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]], dtype=torch.float64, device=o.device)
        for i in range(To):
            if i:
                x = F @ x
                P = F @ P @ F.T + Q
            z = torch.nan_to_num(o[:, i])  # B 2
            S = P[:, 0, 0] + r  # B
            gain = P[:, :, 0] / S[:, None]  # B 2
            innov = z - x[:, 0]  # B 2
            ok = valid[:, i]
            x = torch.where(ok[:, None, None], x + gain[:, :, None] * innov[:, None, :], x)
            P = torch.where(ok[:, None, None], P - gain[:, :, None] * gain[:, None, :] * S[:, None, None], P)
        return x, 0.5 * (P + P.transpose(-1, -2))

    def future(self, obs: torch.Tensor, horizon: int, include_noise: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        """Predicted future: mean ``(B x T x 2)`` and per-channel covariance ``(B x T x T)`` of the
        positions at ``dt .. T dt`` after the last slot (``+ r I`` with ``include_noise``)."""
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        x, P = self.filter(obs)
        tau = torch.arange(1, horizon + 1, dtype=torch.float64, device=x.device) * self.dt
        H = torch.stack([torch.ones_like(tau), tau], -1)  # T 2
        mean = x[:, :1] + tau[None, :, None] * x[:, 1:2]  # B T 2
        cov = H @ P @ H.T + integrated_wiener_covariance(tau, tau, self.q)
        if include_noise:
            cov = cov + self.r * torch.eye(horizon, dtype=torch.float64, device=x.device)
        return mean, 0.5 * (cov + cov.transpose(-1, -2))

    def predict(self, obs: torch.Tensor, horizon: int = 12, **_: object) -> GaussianMixture:
        """One-component mixture over the next ``horizon`` positions (dtype of ``obs``)."""
        mean, cov = self.future(obs, horizon)
        logits = torch.zeros(mean.shape[0], 1, dtype=torch.float64, device=mean.device)
        gm = GaussianMixture.from_trajectories(logits.to(obs.dtype), mean[:, None].to(obs.dtype), cov[:, None].to(obs.dtype))
        return gm

    forward = predict

    def future_log_prob(self, obs: torch.Tensor, fut: torch.Tensor) -> torch.Tensor:
        """``(B,)`` log density of the true futures ``fut (B x T x 2)`` given the prefixes."""
        mean, cov = self.future(obs, fut.shape[1])
        L = psd_safe_cholesky(cov, name="Kalman predictive covariance")
        e = torch.linalg.solve_triangular(L, (fut.to(torch.float64) - mean), upper=False)  # B T 2
        T = fut.shape[1]
        return -0.5 * e.pow(2).sum((-1, -2)) - 2.0 * L.diagonal(dim1=-2, dim2=-1).log().sum(-1) - T * LOG_2PI

    def fit(self, obs: torch.Tensor, fut: torch.Tensor, max_iter: int = 100) -> list[float]:
        """Maximum likelihood of ``fut`` given ``obs`` over ``(log q, log r)`` (full-batch L-BFGS).

        Returns the loss (negative log-likelihood per window and step) at every evaluation.
        """
        n = float(obs.shape[0] * fut.shape[1])
        return minimize(lambda: -self.future_log_prob(obs, fut).sum() / n, [self.log_q, self.log_r], max_iter=max_iter)

    def extra_repr(self) -> str:
        return (
            f"dt={self.dt}, q={float(self.q.detach()):.4g}, r={float(self.r.detach()):.4g}, pos_var={self.pos_var}, vel_var={self.vel_var}"
        )
