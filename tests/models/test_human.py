"""Tests of the human intent model (GP mixture), its online tracker and its plain checkpoints."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from gsc_torch import GaussianMixture
from gsc_torch.models import (  # imports gpytorch quietly (see gsc_torch.models)
    CheckpointError,
    HumanIntentModel,
    HumanIntentTracker,
    kmeans,
    load_checkpoint,
    save_checkpoint,
    synthetic_walks,
)

import gpytorch  # noqa: E402  (after gsc_torch.models)

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "checkpoints" / "human_eth_ucy.pt"


@pytest.fixture(scope="module")
def fitted() -> HumanIntentModel:
    obs, fut = synthetic_walks(1500, generator=torch.Generator().manual_seed(1))
    m = HumanIntentModel()
    m.fit(obs, fut, max_iter=30)
    return m


def _randomise(m: HumanIntentModel, seed: int = 0) -> HumanIntentModel:
    g = torch.Generator().manual_seed(seed)
    M = m.num_modes
    with torch.no_grad():
        m.covar_module.base_kernel.lengthscale = (0.5 + 3 * torch.rand(M, generator=g, dtype=torch.float64)).reshape(M, 1, 1)
        m.covar_module.outputscale = 0.1 + torch.rand(M, generator=g, dtype=torch.float64)
        m.likelihood.noise = (0.01 + 0.05 * torch.rand(M, generator=g, dtype=torch.float64)).reshape(M, 1)
    return m


def _walker(speed: float, heading: float, n: int = 8, start=(0.0, 0.0), dt: float = 0.4) -> torch.Tensor:
    t = torch.arange(n, dtype=torch.float64) * dt
    d = torch.tensor([math.cos(heading), math.sin(heading)], dtype=torch.float64)
    return (torch.tensor(start, dtype=torch.float64) + speed * t[:, None] * d)[None]


@pytest.mark.parametrize("kernel", ["matern12", "matern52", "rbf"])
def test_condition_matches_dense_gaussian_conditioning(kernel: str) -> None:
    m = _randomise(HumanIntentModel(kernel=kernel), seed=3)
    B, To, T = 4, 8, 12
    g = torch.Generator().manual_seed(0)
    resid = torch.randn(B, To, 2, generator=g, dtype=torch.float64)
    valid = torch.ones(B, To, dtype=torch.bool)
    valid[1, 2] = valid[1, 5] = False
    valid[2, -1] = False
    valid[3, :6] = False
    idx = torch.randint(m.num_modes, (B, 3), generator=g)
    tau_o, tau_f = m.obs_times(To), m.future_times(T)
    mean, cov = m.condition(tau_o, tau_f, torch.where(valid[..., None], resid, torch.nan), valid, idx)
    hp = m.hyperparameters()
    nu = {"matern12": 0.5, "matern52": 2.5, "rbf": None}[kernel]
    t = torch.cat([tau_o, tau_f])
    for b in range(B):
        for j in range(3):
            k = int(idx[b, j])
            d = (t[:, None] - t[None, :]).abs() / hp["lengthscale"][k]
            if nu == 0.5:
                C = torch.exp(-d)
            elif nu == 2.5:
                C = (1 + math.sqrt(5) * d + 5 / 3 * d**2) * torch.exp(-math.sqrt(5) * d)
            else:
                C = torch.exp(-0.5 * d**2)
            S = hp["outputscale"][k] * C + hp["noise"][k] * torch.eye(To + T, dtype=torch.float64)
            o = torch.nonzero(valid[b]).flatten()
            f = torch.arange(To, To + T)
            Soo, Sfo, Sff = S[o][:, o], S[f][:, o], S[f][:, f]
            mu = Sfo @ torch.linalg.solve(Soo, resid[b, o])
            Sig = Sff - Sfo @ torch.linalg.solve(Soo, Sfo.T)
            torch.testing.assert_close(mean[b, j], mu, rtol=1e-7, atol=1e-9)
            torch.testing.assert_close(cov[b, j], Sig, rtol=1e-7, atol=1e-9)


def test_marginal_likelihood_matches_gpytorch_exact_mll() -> None:
    m = _randomise(HumanIntentModel(speed_edges=[0.5], modes_per_bin=2), seed=5)
    M, n = m.num_modes, m.obs_len + m.pred_len
    g = torch.Generator().manual_seed(2)
    series = [torch.randn(c, n, generator=g, dtype=torch.float64) for c in (3, 1, 4, 2)]
    S = torch.stack([r.T @ r for r in series])
    counts = torch.tensor([float(len(r)) for r in series], dtype=torch.float64)
    ours = m.marginal_log_likelihood(S, counts)

    t = torch.cat([m.obs_times(m.obs_len), m.future_times(m.pred_len)])[:, None]

    class GP(gpytorch.models.ExactGP):
        def __init__(self, x: torch.Tensor, y: torch.Tensor) -> None:
            super().__init__(x, y, m.likelihood)
            self.mean_module = gpytorch.means.ZeroMean(batch_shape=torch.Size([M]))
            self.covar_module = m.covar_module

        def forward(self, x: torch.Tensor) -> gpytorch.distributions.MultivariateNormal:
            return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))

    ref = torch.zeros(M, dtype=torch.float64)
    x = t.expand(M, n, 1)
    for i in range(max(len(r) for r in series)):
        y = torch.stack([r[min(i, len(r) - 1)] for r in series])
        use = torch.tensor([i < len(r) for r in series])
        gp = GP(x, y)
        gp.train()
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(m.likelihood, gp)
        ref = ref + torch.where(use, mll(gp(x), y) * n, torch.zeros(()))
    torch.testing.assert_close(ours, ref.detach(), rtol=1e-9, atol=1e-8)


def test_weights_normalised_and_padded_modes_are_neg_inf(fitted: HumanIntentModel) -> None:
    obs, _ = synthetic_walks(16, generator=torch.Generator().manual_seed(7))
    goals = torch.tensor([[30.0, 0.0], [0.0, 30.0], [-30.0, 0.0], [0.0, -30.0]])
    gm = fitted.predict(obs, goals=goals)
    assert isinstance(gm, GaussianMixture)
    assert gm.batch_shape == (16,) and gm.num_components == 5 and gm.event_size == 24
    torch.testing.assert_close(gm.weights.sum(-1), torch.ones(16, dtype=gm.dtype))
    # a high threshold prunes: fewer active modes, -inf logits, still a valid mixture
    strict = HumanIntentModel(**{**fitted.config(), "prune_threshold": 0.2})
    strict.load_state_dict(fitted.state_dict())
    gm2 = strict.predict(obs, goals=goals)
    assert bool((gm2.num_active < 5).any()) and bool((gm2.num_active >= 1).all())
    assert bool(torch.isneginf(gm2.logits).any())
    assert bool((torch.isneginf(gm2.logits) == (gm2.weights == 0)).all())
    torch.testing.assert_close(gm2.weights.sum(-1), torch.ones(16, dtype=gm2.dtype))
    x = gm2.loc[:, 0]
    assert bool(torch.isfinite(gm2.log_prob(x)).all())
    # at most max_modes
    small = HumanIntentModel(**{**fitted.config(), "max_modes": 3})
    small.load_state_dict(fitted.state_dict())
    assert small.predict(obs, goals=goals).num_components == 3


def test_straight_walker_top_mode_is_its_goal(fitted: HumanIntentModel) -> None:
    goals = torch.tensor([[12.0, 12.0], [15.0, 0.0], [-10.0, 3.0]], dtype=torch.float64)
    # walks at 1.3 m/s straight at goal 1, from (0, 0) along +x
    obs = _walker(1.3, 0.0)
    post = fitted.goal_log_posterior(obs, goals)
    assert int(post[0, :3].argmax()) == 1
    gm = fitted.predict(obs, goals=goals)
    top = int(gm.logits[0].argmax())
    mean = gm.loc[0, top].reshape(2, -1).T  # T x 2
    # the top component is the goal-directed mode towards (15, 0): straight along +x at the walking speed
    torch.testing.assert_close(mean[:, 1], torch.zeros(12, dtype=mean.dtype), atol=1e-6, rtol=0)
    torch.testing.assert_close(mean[:, 0], 3.64 + 1.3 * 0.4 * torch.arange(1, 13, dtype=mean.dtype), atol=1e-6, rtol=0)
    # walking towards the goal at (-10, 3) instead makes that one the top mode
    obs2 = _walker(1.3, math.atan2(3.0, -10.0))
    assert int(fitted.goal_log_posterior(obs2, goals)[0, :3].argmax()) == 2


def test_nan_rows_are_missing_observations(fitted: HumanIntentModel) -> None:
    obs = _walker(1.0, 0.3).repeat(3, 1, 1)
    obs[1, 2] = float("nan")
    obs[2, -1] = float("nan")  # last slot missing: anchor is the previous observation
    gm = fitted.predict(obs)
    assert bool(torch.isfinite(gm.loc).all()) and bool(torch.isfinite(gm.block_covariance).all())
    # a missing row in the middle does not change a constant-velocity walker's prediction much,
    # a missing last row keeps the motion: the prediction is still ahead of the last position
    top = gm.loc.reshape(3, gm.num_components, 2, 12)[torch.arange(3), gm.logits.argmax(-1)]
    assert torch.allclose(top[0], top[1], atol=0.05)
    assert torch.allclose(top[0], top[2], atol=0.05)
    bad = obs.clone()
    bad[1] = float("nan")
    with pytest.raises(ValueError, match=r"obs\[1\]"):
        fitted.predict(bad)
    # one valid point: a standing agent
    one = torch.full((1, 8, 2), float("nan"), dtype=torch.float64)
    one[0, 4] = torch.tensor([1.0, 2.0])
    assert bool(torch.isfinite(fitted.predict(one).loc).all())


def test_dtype_horizon_and_batch(fitted: HumanIntentModel) -> None:
    obs, _ = synthetic_walks(5, generator=torch.Generator().manual_seed(3))
    gm32 = fitted.predict(obs.float())
    assert gm32.dtype == torch.float32
    gm64 = fitted.predict(obs)
    torch.testing.assert_close(gm32.loc.double(), gm64.loc, atol=1e-4, rtol=1e-5)
    short = fitted.predict(obs, horizon=6)
    assert short.event_size == 12
    torch.testing.assert_close(short.loc.reshape(5, 5, 2, 6), gm64.loc.reshape(5, 5, 2, 12)[..., :6])
    long = fitted.predict(obs, horizon=16)
    assert long.event_size == 32 and bool(torch.isfinite(long.loc).all())
    # prediction of one agent does not depend on the batch it is in
    torch.testing.assert_close(fitted.predict(obs[2:3]).loc, gm64.loc[2:3])


def test_fit_is_deterministic_and_central_mode_is_median() -> None:
    obs, fut = synthetic_walks(600, generator=torch.Generator().manual_seed(4))
    a, b = HumanIntentModel(), HumanIntentModel()
    a.fit_modes(obs, fut)
    b.fit_modes(obs, fut)
    assert torch.equal(a.offsets, b.offsets) and torch.equal(a.log_prior, b.log_prior)
    fr, e, _ = a._egocentric_residuals(obs, fut)
    sel = fr.speed_bin == 2
    torch.testing.assert_close(a.offsets[2, 0].reshape(-1), e[sel].reshape(int(sel.sum()), -1).median(0).values)
    torch.testing.assert_close(a.log_prior.exp().sum(-1), torch.ones(3, dtype=torch.float64))


def test_kmeans_recovers_clusters_and_keeps_fixed_centres() -> None:
    g = torch.Generator().manual_seed(0)
    centres = torch.tensor([[0.0, 0.0], [5.0, 5.0], [-5.0, 5.0]], dtype=torch.float64)
    x = torch.cat([c + 0.1 * torch.randn(50, 2, generator=g, dtype=torch.float64) for c in centres])
    res = kmeans(x, 3)
    d = torch.cdist(res.centres, centres).min(-1).values
    assert float(d.max()) < 0.1 and int(res.counts.sum()) == 150
    fixed = torch.tensor([[1.0, 1.0]], dtype=torch.float64)
    res2 = kmeans(x, 3, fixed=fixed)
    assert torch.equal(res2.centres[0], fixed[0])


def test_tracker_matches_predict_and_handles_missing(fitted: HumanIntentModel) -> None:
    goals = torch.tensor([[15.0, 0.0], [0.0, 15.0], [-15.0, 0.0], [0.0, -15.0]])
    walk = torch.cat([_walker(1.2, 0.2, n=10), _walker(0.5, 2.0, n=10, start=(3.0, 1.0))])
    tr = HumanIntentTracker(fitted, num_agents=2, goals=goals, dtype=torch.float64)
    for t in range(10):
        gm = tr.update(walk[:, t])
    ref = fitted.predict(walk[:, 2:10], goals=goals)
    torch.testing.assert_close(gm.logits, ref.logits)
    torch.testing.assert_close(gm.loc, ref.loc)
    torch.testing.assert_close(gm.block_covariance, ref.block_covariance)
    gm2 = tr.update(torch.tensor([[float("nan"), float("nan")], [3.0, 6.0]]))  # agent 0 not seen this step
    assert gm2.batch_shape == (2,) and bool(torch.isfinite(gm2.loc).all())
    tr.reset()
    first = tr.update(walk[:, 0])  # a single observation: standing agents
    assert bool(torch.isfinite(first.loc).all())


def test_checkpoint_round_trip_is_exact(fitted: HumanIntentModel, tmp_path: Path) -> None:
    fitted.set_scene_goals("demo", torch.tensor([[1.0, 2.0], [3.0, 4.0]]), torch.tensor([3.0, 1.0]))
    p = save_checkpoint(fitted, tmp_path / "sub" / "human.pt", meta={"train_scenes": ["synthetic"]})
    assert p.is_file() and not list(p.parent.glob("*.tmp"))
    loaded = HumanIntentModel.from_checkpoint(p)
    assert loaded.config() == fitted.config()
    for k, v in fitted.state_dict().items():
        assert torch.equal(v, loaded.state_dict()[k]), k
    assert torch.equal(loaded.scene_goals["demo"][0], fitted.scene_goals["demo"][0])
    obs, _ = synthetic_walks(4, generator=torch.Generator().manual_seed(9))
    a, b = fitted.predict(obs, scene="demo"), loaded.predict(obs, scene="demo")
    assert torch.equal(a.loc, b.loc) and torch.equal(a.logits, b.logits)
    assert loaded.checkpoint_meta["train_scenes"] == ["synthetic"]
    data = torch.load(p, weights_only=True)
    assert data["version"] == 1 and data["format"] == "gsc_torch.human_intent"


def test_corrupt_checkpoints_raise_checkpoint_error(fitted: HumanIntentModel, tmp_path: Path) -> None:
    good = save_checkpoint(fitted, tmp_path / "good.pt")
    raw = good.read_bytes()
    trunc = tmp_path / "truncated.pt"
    trunc.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CheckpointError, match="truncated.pt.*cannot be read"):
        load_checkpoint(trunc)
    data = torch.load(good, weights_only=True)

    def write(name: str, d: object) -> Path:
        p = tmp_path / name
        torch.save(d, p)
        return p

    with pytest.raises(CheckpointError, match="missing key 'state'"):
        load_checkpoint(write("nokey.pt", {k: v for k, v in data.items() if k != "state"}))
    with pytest.raises(CheckpointError, match="unsupported version 99"):
        load_checkpoint(write("version.pt", {**data, "version": 99}))
    with pytest.raises(CheckpointError, match="format"):
        load_checkpoint(write("format.pt", {**data, "format": "something.else"}))
    st = dict(data["state"])
    st["offsets"] = st["offsets"][:, :2]
    with pytest.raises(CheckpointError, match="shape mismatch for 'offsets'"):
        load_checkpoint(write("shape.pt", {**data, "state": st}))
    st = {k: v for k, v in data["state"].items() if k != "kappa"}
    with pytest.raises(CheckpointError, match=r"missing key\(s\) in 'state'.*kappa"):
        load_checkpoint(write("state.pt", {**data, "state": st}))
    with pytest.raises(CheckpointError, match="invalid config"):
        load_checkpoint(write("config.pt", {**data, "config": {**data["config"], "kernel": "nope"}}))
    with pytest.raises(CheckpointError, match="no such file"):
        load_checkpoint(tmp_path / "absent.pt")
    assert issubclass(CheckpointError, ValueError)


def test_shipped_checkpoint_loads_and_is_small() -> None:
    if not SHIPPED.is_file():
        pytest.skip("checkpoints/human_eth_ucy.pt not built yet (gsc-train fit --config training/human_eth_ucy.yaml)")
    assert SHIPPED.stat().st_size < 1_000_000
    m = HumanIntentModel.from_checkpoint(SHIPPED)
    assert bool(m.fitted)
    assert set(m.checkpoint_meta["train_scenes"]) == {"eth", "hotel", "univ", "zara1", "zara2", "zara3", "uni_examples"}
    assert set(m.scene_goals) == set(m.checkpoint_meta["train_scenes"])
    gm = m.predict(_walker(1.2, 0.5).float(), scene="zara1")
    assert gm.dtype == torch.float32 and bool(torch.isfinite(gm.loc).all())


def test_predict_rejects_inf_and_integer_obs():
    from gsc_torch.models import HumanIntentModel

    model = HumanIntentModel.from_checkpoint(Path(__file__).resolve().parents[2] / "checkpoints" / "human_eth_ucy.pt")
    obs = torch.stack([torch.zeros(8), torch.linspace(0.0, 2.8, 8)], -1)[None].repeat(2, 1, 1)
    obs[1, 3, 0] = float("inf")
    with pytest.raises(ValueError, match=r"inf at \[agent 1, step 3\]"):
        model.predict(obs)
    with pytest.raises(ValueError, match="floating-point"):
        model.predict(obs.long())
