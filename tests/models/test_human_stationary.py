"""The human model's standing regime (``stationary=True``): a nearly-constant-position GP beside the
moving one, weighted by the Bayesian comparison of the two on the prefix."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from gsc_torch.data import synthetic_walks
from gsc_torch.models import HumanIntentModel, integrated_wiener_covariance, load_checkpoint, save_checkpoint
from gsc_torch.models.human import mixture_nll, precompute
from gsc_torch.models.human.fitting import _stationary_log_density

F64 = torch.float64


def _model(**kw) -> HumanIntentModel:
    m = HumanIntentModel(stationary=True, max_modes=6, prune_threshold=0.0, **kw)
    g = torch.Generator().manual_seed(3)
    with torch.no_grad():
        m.offsets.copy_(0.3 * torch.randn(m.offsets.shape, generator=g, dtype=F64))
        m.head_weight.copy_(torch.randn(m.head_weight.shape, generator=g, dtype=F64))
        m.stationary_bias.fill_(0.4)
        m.log_stationary_q.fill_(math.log(2e-3))
        m.log_stationary_temp.fill_(math.log(0.7))
    return m


def _windows(n: int, seed: int, standing: float = 0.5) -> tuple[torch.Tensor, torch.Tensor]:
    """Synthetic walks, a share of them standing (1 cm jitter)."""
    g = torch.Generator().manual_seed(seed)
    obs, fut = synthetic_walks(n, generator=g)
    k = int(n * standing)
    here = obs[:k, -1:].clone()
    obs[:k] = here + 0.01 * torch.randn(k, obs.shape[1], 2, generator=g, dtype=F64)
    fut[:k] = here + 0.01 * torch.randn(k, fut.shape[1], 2, generator=g, dtype=F64)
    return obs, fut


def _dense_moving_evidence(m: HumanIntentModel, j: int, o: torch.Tensor) -> float:
    """The moving GP's log evidence of one agent's prefix at its level j (intensity and noise)."""
    tau_o = m.obs_times(o.shape[0])
    q, r = float(m.level_q[j].detach()), float(m.level_noise[j])
    ok = ~torch.isnan(o).any(-1)
    t_o, z = tau_o[ok], o[ok] - o[ok][0]
    Kcv = integrated_wiener_covariance(t_o, t_o, q, m.pos_var, m.vel_var, tau_o[0]) + r * torch.eye(len(t_o), dtype=F64)
    mvn = torch.distributions.MultivariateNormal(torch.zeros(len(t_o), dtype=F64), Kcv)
    return float(mvn.log_prob(z[:, 0]) + mvn.log_prob(z[:, 1]))


def _dense_standing(m: HumanIntentModel, j: int, o: torch.Tensor, T: int) -> tuple[torch.Tensor, torch.Tensor, float, float]:
    """Dense GP regression of one agent under both GPs at level j: the standing one's future mean and
    covariance (+ r), and the two log evidences."""
    To = o.shape[0]
    tau_o, tau_f = m.obs_times(To), m.future_times(T)
    qs, q, r = float(m.log_stationary_q.detach().exp()), float(m.level_q[j].detach()), float(m.level_r[j])
    ok = ~torch.isnan(o).any(-1)
    t_o = tau_o[ok]
    ref, z = o[ok][0], o[ok] - o[ok][0]

    def wiener(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:  # written from the definition, not the package
        return m.pos_var + qs * torch.minimum(a[:, None] - tau_o[0], b[None, :] - tau_o[0])

    Koo = wiener(t_o, t_o) + r * torch.eye(len(t_o), dtype=F64)
    Kfo = wiener(tau_f, t_o)
    mean = ref + Kfo @ torch.linalg.solve(Koo, z)
    cov = wiener(tau_f, tau_f) - Kfo @ torch.linalg.solve(Koo, Kfo.T) + r * torch.eye(T, dtype=F64)
    zero = torch.zeros(len(t_o), dtype=F64)
    mvn_s = torch.distributions.MultivariateNormal(zero, Koo)
    Kcv = integrated_wiener_covariance(t_o, t_o, q, m.pos_var, m.vel_var, tau_o[0]) + r * torch.eye(len(t_o), dtype=F64)
    mvn_m = torch.distributions.MultivariateNormal(zero, Kcv)
    return mean, cov, float(mvn_s.log_prob(z[:, 0]) + mvn_s.log_prob(z[:, 1])), float(mvn_m.log_prob(z[:, 0]) + mvn_m.log_prob(z[:, 1]))


@pytest.mark.parametrize("q_levels", [(1.0,), (0.25, 1.0, 4.0)])
def test_standing_conditioning_and_weight_match_dense_gp_regression(q_levels: tuple[float, ...]) -> None:
    m = _model(r_levels=(1e-4, 4e-3), q_levels=q_levels)
    obs, _ = _windows(4, seed=0)
    obs[1, 2] = obs[1, 5] = float("nan")
    obs[3, :5] = float("nan")
    T = 6
    for batch in (obs, obs[:1]):  # masked path and the cached fully observed path
        with torch.no_grad():
            mean, cov, vel, _, _ = m.condition(batch, T, kind="stationary")
            base = m.base(batch, T)
            odds, _, _ = m.stationary_component(batch, base.log_evidence, T)
        assert torch.equal(vel, torch.zeros_like(vel))
        for b in range(batch.shape[0]):
            ev_s = []
            assert mean.shape[1] == len(m.r_levels)  # the standing GP has no intensity grid
            for j in range(len(m.r_levels)):
                mu, C, es, _ = _dense_standing(m, j, batch[b], T)
                torch.testing.assert_close(mean[b, j], mu, rtol=0, atol=1e-8)
                torch.testing.assert_close(cov[b, j], C, rtol=0, atol=1e-8)
                ev_s.append(es)
            ev_m = [_dense_moving_evidence(m, j, batch[b]) for j in range(m.num_levels)]
            # log odds = b + t (log mean_j p(z | standing, j) - log mean_j p(z | moving, j)), uniform level priors
            lse = lambda ev: torch.logsumexp(torch.tensor(ev, dtype=F64), 0) - math.log(len(ev))  # noqa: E731
            bf = lse(ev_s) - lse(ev_m)
            torch.testing.assert_close(odds[b], 0.4 + 0.7 * bf, rtol=0, atol=1e-7)
    # the standing regime predicts a constant position
    torch.testing.assert_close(mean[..., :1, :].expand_as(mean), mean, rtol=0, atol=1e-12)


def test_training_nll_with_the_standing_regime_equals_the_mixture_log_density() -> None:
    m = _model()
    obs, fut = _windows(48, seed=1)
    stats = precompute(m, obs, fut)
    with torch.no_grad():
        nll = mixture_nll(m, stats)
        gm = m.predict(obs)
    assert gm.num_components == m.num_modes + 1
    flat = torch.cat([fut[..., 0], fut[..., 1]], -1)
    torch.testing.assert_close(nll, -gm.log_prob(flat), rtol=1e-9, atol=1e-8)
    # the O(T) structured density of fully observed prefixes equals a factorisation per window
    with torch.no_grad():
        odds, lc = _stationary_log_density(m, obs, fut, stats.moving_evidence)
        odds2, mean, cov = m.stationary_component(obs, stats.moving_evidence, fut.shape[1])
    L = torch.linalg.cholesky(cov)
    e = torch.linalg.solve_triangular(L, (fut - mean).transpose(-1, -2)[..., None], upper=False)[..., 0]
    dense = -0.5 * e.pow(2).sum((-1, -2)) - L.diagonal(dim1=-2, dim2=-1).log().sum((-1, -2)) - fut.shape[1] * math.log(2 * math.pi)
    torch.testing.assert_close(lc, dense, rtol=1e-10, atol=1e-8)
    assert torch.equal(odds, odds2)


def test_standing_walkers_get_the_standing_regime_and_walkers_do_not() -> None:
    m = _model()
    with torch.no_grad():
        m.log_stationary_temp.zero_()  # exact Bayes, even prior odds
        m.stationary_bias.zero_()
    t = m.obs_times(8)[:, None]
    g = torch.Generator().manual_seed(5)
    jitter = 0.01 * torch.randn(2, 8, 2, generator=g, dtype=F64)
    standing = torch.tensor([3.0, -2.0], dtype=F64) + jitter[0]
    walking = torch.tensor([3.0, -2.0], dtype=F64) + t * torch.tensor([1.2, 0.3], dtype=F64) + jitter[1]
    obs = torch.stack([standing, walking])
    with torch.no_grad():
        odds, mean, _ = m.stationary_component(obs, m.base(obs, 12).log_evidence, 12)
    w_standing = torch.sigmoid(odds)
    assert w_standing[0] > 0.99 and w_standing[1] < 1e-6
    # predict() holds that component (weights sorted): the standing walker's top component is a constant position
    gm = m.predict(obs)
    top = gm.loc[0, 0].reshape(2, -1)
    torch.testing.assert_close(top, mean[0].T, rtol=0, atol=1e-12)
    torch.testing.assert_close(gm.logits[0, 0].exp(), w_standing[0])


def test_the_fit_learns_the_standing_regime_where_people_stand() -> None:
    obs, fut = _windows(300, seed=2, standing=0.3)
    test_obs, test_fut = _windows(300, seed=3, standing=0.3)
    flat = torch.cat([test_fut[..., 0], test_fut[..., 1]], -1)
    held_out = {}
    for stationary in (False, True):
        m = HumanIntentModel(stationary=stationary, max_modes=6)
        m.fit(obs, fut, max_iter=15)
        held_out[stationary] = float(-m.predict(test_obs).log_prob(flat).mean())
        if stationary:
            assert float(m.hyperparameters()["stationary_q"]) < m.q_init  # a standing walker drifts far less
    assert held_out[True] < held_out[False] - 2.0, held_out


def test_standing_checkpoint_round_trip_and_older_configs_load(tmp_path: Path) -> None:
    m = _model()
    path = tmp_path / "m.pt"
    save_checkpoint(m, path)
    back = load_checkpoint(path)
    assert back.stationary and back.config() == m.config()
    obs, _ = _windows(5, seed=4)
    a, b = m.predict(obs), back.predict(obs)
    assert torch.equal(a.logits, b.logits) and torch.equal(a.loc, b.loc)
    # a checkpoint written before the option existed has no "stationary" key: it loads without the regime
    ck = torch.load(path, weights_only=True)
    for k in ("stationary", "stationary_q"):
        ck["config"].pop(k)
    for k in ("log_stationary_q", "stationary_bias", "log_stationary_temp"):
        ck["state"].pop(k)
    torch.save(ck, tmp_path / "old.pt")
    assert not load_checkpoint(tmp_path / "old.pt").stationary


def test_the_regime_is_on_by_default_and_can_be_turned_off() -> None:
    assert HumanIntentModel().stationary and HumanIntentModel().parameter_count() == 169
    m = HumanIntentModel(stationary=False)
    assert not m.stationary and m.parameter_count() == 166 and m.standing_parameters() == []
    with pytest.raises(RuntimeError, match="stationary=False"):
        m.stationary_kernels(8, 12)
    with pytest.raises(ValueError, match="stationary_q"):
        HumanIntentModel(stationary=True, stationary_q=0.0)
