"""The nearly-constant-velocity Kalman filter equals GP regression with the integrated Wiener kernel."""

from __future__ import annotations

import math

import pytest
import torch

from gsc_torch.models import IntegratedWienerKernel, KalmanFilterCV, integrated_wiener_covariance


def _gp_prediction(obs: torch.Tensor, horizon: int, kf: KalmanFilterCV) -> tuple[torch.Tensor, torch.Tensor]:
    """Dense GP regression, one agent at a time, with the GPyTorch kernel (same initial-state prior)."""
    To, dt = obs.shape[1], kf.dt
    tau_o = (torch.arange(To, dtype=torch.float64) - (To - 1)) * dt
    tau_f = torch.arange(1, horizon + 1, dtype=torch.float64) * dt
    k = IntegratedWienerKernel(origin=float(tau_o[0]), pos_var=kf.pos_var, vel_var=kf.vel_var).double()
    k.q = kf.q.detach()
    means, covs = [], []
    for o in obs:
        ok = ~torch.isnan(o).any(-1)
        ref = o[ok][0]
        t_o = tau_o[ok]
        Koo = k(t_o[:, None]).to_dense().detach() + kf.r.detach() * torch.eye(len(t_o), dtype=torch.float64)
        Kfo = k(tau_f[:, None], t_o[:, None]).to_dense().detach()
        Kff = k(tau_f[:, None]).to_dense().detach()
        means.append(ref + Kfo @ torch.linalg.solve(Koo, o[ok] - ref))
        covs.append(Kff - Kfo @ torch.linalg.solve(Koo, Kfo.T) + kf.r.detach() * torch.eye(horizon, dtype=torch.float64))
    return torch.stack(means), torch.stack(covs)


@pytest.mark.parametrize("q, r", [(0.05, 1e-3), (0.7, 0.02), (0.003, 1e-5)])
def test_kalman_prediction_equals_integrated_wiener_gp(q: float, r: float) -> None:
    g = torch.Generator().manual_seed(0)
    B, To, T = 6, 8, 12
    t = torch.arange(To, dtype=torch.float64)[:, None] * 0.4
    obs = torch.randn(B, 1, 2, generator=g, dtype=torch.float64) * 5 + t * torch.randn(B, 1, 2, generator=g, dtype=torch.float64)
    obs = obs + 0.1 * torch.randn(B, To, 2, generator=g, dtype=torch.float64)
    obs[1, 3] = float("nan")  # missing rows: skipped updates / dropped GP rows
    obs[2, 0] = float("nan")
    obs[3, -1] = float("nan")
    obs[4, :6] = float("nan")
    kf = KalmanFilterCV(dt=0.4, q=q, r=r, pos_var=25.0, vel_var=2.0)
    with torch.no_grad():
        mean, cov = kf.future(obs, T)
    ref_mean, ref_cov = _gp_prediction(obs, T, kf)
    torch.testing.assert_close(mean, ref_mean, rtol=0, atol=1e-8)
    torch.testing.assert_close(cov, ref_cov, rtol=0, atol=1e-8)


def test_integrated_wiener_covariance_closed_form_and_psd() -> None:
    t = torch.tensor([0.0, 0.5, 1.0, 2.5], dtype=torch.float64)
    K = integrated_wiener_covariance(t, t, 2.0)
    # Var of the integral of a Wiener process of intensity q over [0, t]: q t^3 / 3; Cov(s<t): q (s^2 t / 2 - s^3 / 6)
    torch.testing.assert_close(K.diagonal(), 2.0 * t**3 / 3)
    assert float(K[1, 3]) == pytest.approx(2.0 * (0.5**2 * 2.5 / 2 - 0.5**3 / 6))
    assert float(torch.linalg.eigvalsh(K[1:, 1:]).min()) > 0
    # brute force: Monte Carlo-free check by the integral representation, Cov = q * int_0^min (s-u)(t-u) du
    s_, t_ = 0.7, 1.9
    u = torch.linspace(0, s_, 200001, dtype=torch.float64)
    integrand = (s_ - u) * (t_ - u)
    integral = float(torch.trapezoid(integrand, u))
    assert float(integrated_wiener_covariance(torch.tensor([s_]), torch.tensor([t_]), 1.0)) == pytest.approx(integral, rel=1e-8)


def test_kalman_fit_recovers_simulated_noise() -> None:
    g = torch.Generator().manual_seed(1)
    N, L, dt, q, r = 3000, 20, 0.4, 0.2, 0.01
    # simulate the exact discrete model
    F = torch.tensor([[1.0, dt], [0.0, 1.0]], dtype=torch.float64)
    Q = q * torch.tensor([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]], dtype=torch.float64)
    LQ = torch.linalg.cholesky(Q)
    x = torch.zeros(N, 2, 2, dtype=torch.float64)
    x[:, 1] = torch.randn(N, 2, generator=g, dtype=torch.float64)
    pos = []
    for _ in range(L):
        pos.append(x[:, 0] + math.sqrt(r) * torch.randn(N, 2, generator=g, dtype=torch.float64))
        x = F @ x + LQ @ torch.randn(N, 2, 2, generator=g, dtype=torch.float64)
    traj = torch.stack(pos, 1)
    kf = KalmanFilterCV(dt=dt, q=0.05, r=1e-3)
    kf.fit(traj[:, :8], traj[:, 8:])
    assert float(kf.q.detach()) == pytest.approx(q, rel=0.1) and float(kf.r.detach()) == pytest.approx(r, rel=0.15)
    gm = kf.predict(traj[:, :8].float(), 12)
    assert gm.dtype == torch.float32 and gm.num_components == 1 and gm.event_size == 24


def test_kalman_rejects_bad_input() -> None:
    kf = KalmanFilterCV()
    obs = torch.zeros(2, 8, 2)
    obs[1, 2, 0] = float("inf")
    with pytest.raises(ValueError, match=r"inf at \[agent 1, step 2\]"):
        kf.predict(obs)
    with pytest.raises(ValueError, match="floating-point"):
        kf.predict(torch.zeros(2, 8, 2, dtype=torch.long))
    with pytest.raises(ValueError, match=r"obs\[0\] has no valid"):
        kf.predict(torch.full((1, 8, 2), float("nan")))
    with pytest.raises(ValueError, match="positive"):
        KalmanFilterCV(q=-1.0)
