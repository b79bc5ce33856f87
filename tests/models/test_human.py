"""Tests of the human intent model (noise-adaptive GP mixture), its fitting, online tracker and checkpoints."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from gsc_torch import GaussianMixture
from gsc_torch.data import synthetic_walks
from gsc_torch.models import (  # imports gpytorch quietly (see gsc_torch.models)
    CheckpointError,
    HumanIntentModel,
    HumanIntentTracker,
    integrated_wiener_covariance,
    kmeans,
    load_checkpoint,
    save_checkpoint,
)
from gsc_torch.models.human import init_modes, mixture_nll, precompute

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "checkpoints" / "human_eth_ucy.pt"


@pytest.fixture(scope="module")
def fitted() -> HumanIntentModel:
    obs, fut = synthetic_walks(1500, generator=torch.Generator().manual_seed(1))
    m = HumanIntentModel()
    m.fit(obs, fut, max_iter=30)
    return m


def _walker(speed: float, heading: float, n: int = 8, start=(0.0, 0.0), dt: float = 0.4) -> torch.Tensor:
    t = torch.arange(n, dtype=torch.float64) * dt
    d = torch.tensor([math.cos(heading), math.sin(heading)], dtype=torch.float64)
    return (torch.tensor(start, dtype=torch.float64) + speed * t[:, None] * d)[None]


def _piecewise_iwp(
    t: torch.Tensor, s: torch.Tensor, t0: float, pos_var: float, vel_var: float, q_before: float, q_after: float
) -> torch.Tensor:
    """Position covariance of white acceleration of intensity ``q_before`` up to time 0 (the last slot)
    and ``q_after`` from it, from the definition ``pos_var + vel_var (t - t0)(s - t0) + int_t0^min(t, s)
    q(u) (t - u)(s - u) du``, the integral in closed form: independent of the model's kernel code."""
    a, b = t[:, None], s[None, :]
    lo = torch.minimum(a, b)

    def F(u: torch.Tensor | float) -> torch.Tensor:  # an antiderivative of (t - u)(s - u) in u
        return a * b * u - (a + b) * u**2 / 2 + u**3 / 3  # type: ignore[operator]

    before = F(torch.clamp(lo, max=0.0)) - F(t0)
    after = torch.where(lo > 0, F(lo) - F(0.0), torch.zeros_like(lo))
    return pos_var + vel_var * (a - t0) * (b - t0) + q_before * before + q_after * after


def _dense_level(m: HumanIntentModel, j: int, o: torch.Tensor, T: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, float]:
    """Dense GP regression of one agent under level j: future mean, covariance (+ r), velocity, evidence.
    With ``future_intensity="fitted"`` the future block is that of the two-intensity process."""
    To = o.shape[0]
    tau_o, tau_f = m.obs_times(To), m.future_times(T)
    q, r = float(m.level_q[j].detach()), float(m.level_noise[j])
    ok = ~torch.isnan(o).any(-1)
    t_o = tau_o[ok]
    ref = o[ok][0]
    Koo = integrated_wiener_covariance(t_o, t_o, q, m.pos_var, m.vel_var, tau_o[0]) + r * torch.eye(len(t_o), dtype=torch.float64)
    Kfo = integrated_wiener_covariance(tau_f, t_o, q, m.pos_var, m.vel_var, tau_o[0])
    Kff = integrated_wiener_covariance(tau_f, tau_f, q, m.pos_var, m.vel_var, tau_o[0])
    if m.future_intensity == "fitted":
        Kff = _piecewise_iwp(tau_f, tau_f, float(tau_o[0]), m.pos_var, m.vel_var, q, float(m.kernel.q.detach()))
    # Cov(velocity at 0, position at s) by a central finite difference of the kernel in its first argument
    h = 1e-5
    kp = integrated_wiener_covariance(torch.tensor([h], dtype=torch.float64), t_o, q, m.pos_var, m.vel_var, tau_o[0])
    km = integrated_wiener_covariance(torch.tensor([-h], dtype=torch.float64), t_o, q, m.pos_var, m.vel_var, tau_o[0])
    kvo = ((kp - km) / (2 * h))[0]
    z = o[ok] - ref
    mean = ref + Kfo @ torch.linalg.solve(Koo, z)
    cov = Kff - Kfo @ torch.linalg.solve(Koo, Kfo.T) + r * torch.eye(T, dtype=torch.float64)
    vel = kvo @ torch.linalg.solve(Koo, z)
    mvn = torch.distributions.MultivariateNormal(torch.zeros(len(t_o), dtype=torch.float64), Koo)
    ev = float(mvn.log_prob(z[:, 0]) + mvn.log_prob(z[:, 1]))
    return mean, cov, vel, ev


def test_the_two_intensity_covariance_is_the_kernel_for_one_intensity() -> None:
    m = HumanIntentModel()
    t = torch.cat([m.obs_times(8), m.future_times(5)])
    torch.testing.assert_close(
        _piecewise_iwp(t, t, float(t[0]), 100.0, 4.0, 0.05, 0.05),
        integrated_wiener_covariance(t, t, 0.05, 100.0, 4.0, t[0]),
        rtol=0,
        atol=1e-12,
    )


GRIDS = [((1.0,), "levels"), ((0.25, 1.0, 4.0), "levels"), ((0.25, 1.0, 4.0), "fitted")]


@pytest.mark.parametrize(("q_levels", "future"), GRIDS)
def test_level_conditioning_matches_dense_gp_regression(q_levels: tuple[float, ...], future: str) -> None:
    m = HumanIntentModel(q=0.05, r_levels=(1e-4, 4e-3), q_levels=q_levels, future_intensity=future)
    assert m.num_levels == 2 * len(q_levels)
    g = torch.Generator().manual_seed(0)
    B, To, T = 4, 8, 6
    t = m.obs_times(To)[:, None]
    obs = torch.randn(B, 1, 2, generator=g, dtype=torch.float64) + t * torch.randn(B, 1, 2, generator=g, dtype=torch.float64)
    obs = obs + 0.05 * torch.randn(B, To, 2, generator=g, dtype=torch.float64)
    obs[1, 2] = obs[1, 5] = float("nan")
    obs[2, -1] = float("nan")
    obs[3, :5] = float("nan")
    for batch in (obs, obs[:1]):  # masked path and the cached fully observed path
        with torch.no_grad():
            mean, cov, vel, ll, _ = m.condition(batch, T)
        for b in range(batch.shape[0]):
            evs = []
            for j in range(m.num_levels):
                mu, C, v, ev = _dense_level(m, j, batch[b], T)
                torch.testing.assert_close(mean[b, j], mu, rtol=0, atol=1e-8)
                torch.testing.assert_close(cov[b, j], C, rtol=0, atol=1e-8)
                torch.testing.assert_close(vel[b, j], v, rtol=0, atol=1e-5)
                evs.append(ev)
            # evidence up to a constant shared by the levels
            ref = torch.tensor(evs, dtype=torch.float64)
            torch.testing.assert_close(ll[b] - ll[b, 0], ref - ref[0], rtol=0, atol=1e-7)


@pytest.mark.parametrize(("q_levels", "future"), GRIDS)
def test_base_is_the_moment_matched_level_posterior(q_levels: tuple[float, ...], future: str) -> None:
    m = HumanIntentModel(q=0.05, r_levels=(1e-4, 4e-3), q_levels=q_levels, future_intensity=future)
    obs, _ = synthetic_walks(3, generator=torch.Generator().manual_seed(2))
    T = 5
    with torch.no_grad():
        b = m.base(obs, T)
        mean, cov, _, ll, _ = m.condition(obs, T)
    w = torch.softmax(ll, -1)
    for i in range(3):
        mu = (w[i, :, None, None] * mean[i]).sum(0)
        torch.testing.assert_close(b.mean[i], mu)
        for c in range(2):
            second = sum(float(w[i, j]) * (cov[i, j] + torch.outer(mean[i, j, :, c], mean[i, j, :, c])) for j in range(m.num_levels))
            torch.testing.assert_close(b.cov[i, c], second - torch.outer(mu[:, c], mu[:, c]), rtol=1e-9, atol=1e-10)
    torch.testing.assert_close(b.level_log_post.exp().sum(-1), torch.ones(3, dtype=torch.float64))


def test_training_nll_equals_mixture_log_density(fitted: HumanIntentModel) -> None:
    obs, fut = synthetic_walks(40, generator=torch.Generator().manual_seed(8))
    full = HumanIntentModel(**{**fitted.config(), "prune_threshold": 0.0, "max_modes": fitted.num_modes + 1})  # every component
    full.load_state_dict(fitted.state_dict())
    stats = precompute(full, obs, fut)
    with torch.no_grad():
        nll = mixture_nll(full, stats)
    gm = full.predict(obs)
    flat = torch.cat([fut[..., 0], fut[..., 1]], -1)
    torch.testing.assert_close(nll, -gm.log_prob(flat), rtol=1e-9, atol=1e-8)


def test_fit_lowers_the_nll_and_is_deterministic() -> None:
    obs, fut = synthetic_walks(600, generator=torch.Generator().manual_seed(4))
    a, b = HumanIntentModel(), HumanIntentModel()
    la = a.fit(obs, fut, max_iter=15)
    lb = b.fit(obs, fut, max_iter=15)
    assert la == lb and la[-1] < la[0]
    for k, v in a.state_dict().items():
        assert torch.equal(v, b.state_dict()[k]), k
    # mode 0 starts at the median heading-frame residual per unit speed
    c = HumanIntentModel()
    st = precompute(c, obs, fut)
    init_modes(c, st)
    mv = st.speed > c.min_speed
    x = (st.heading_resid[mv] / st.speed[mv, None, None]).reshape(int(mv.sum()), -1)
    torch.testing.assert_close(c.offsets[0].detach().reshape(-1), x.median(0).values)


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
    torch.testing.assert_close(mean[:, 1], torch.zeros(12, dtype=mean.dtype), atol=1e-3, rtol=0)
    torch.testing.assert_close(mean[:, 0], 3.64 + 1.3 * 0.4 * torch.arange(1, 13, dtype=mean.dtype), atol=1e-3, rtol=0)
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


@pytest.mark.parametrize("weighting", ["metres", "unit_speed"])
def test_mode_initialisation_centres_are_the_weighted_means_of_their_windows(weighting: str) -> None:
    # converged k-means: every free centre is the weighted mean of the windows assigned to it, the
    # weight the squared speed (the offset s c in metres) or one; the first centre is the median
    obs, fut = synthetic_walks(800, generator=torch.Generator().manual_seed(6))
    m = HumanIntentModel()
    st = precompute(m, obs, fut)
    assign = init_modes(m, st, weighting=weighting)
    mv = st.speed > m.min_speed
    x = (st.heading_resid[mv] / st.speed[mv, None, None]).reshape(int(mv.sum()), -1)
    w = st.speed[mv].pow(2) if weighting == "metres" else torch.ones_like(st.speed[mv])
    centres = m.offsets.detach().reshape(m.num_modes, -1)
    torch.testing.assert_close(centres[0], x.median(0).values)
    for j in range(1, m.num_modes):
        sel = assign == j
        assert int(sel.sum()) > 0
        torch.testing.assert_close(centres[j], (w[sel, None] * x[sel]).sum(0) / w[sel].sum(), rtol=1e-10, atol=1e-12)
    # the assignment is the nearest centre either way
    assert torch.equal(assign, torch.cdist(x, centres).argmin(-1))


def test_the_two_mode_initialisations_differ_and_a_bad_name_is_an_error() -> None:
    obs, fut = synthetic_walks(800, generator=torch.Generator().manual_seed(6))
    a, b = HumanIntentModel(), HumanIntentModel()
    st = precompute(a, obs, fut)
    init_modes(a, st, weighting="metres")
    init_modes(b, st, weighting="unit_speed")
    assert not torch.allclose(a.offsets, b.offsets)
    with pytest.raises(ValueError, match="weighting must be one of"):
        init_modes(a, st, weighting="metre")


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


def test_tracker_equals_batch_conditioning(fitted: HumanIntentModel) -> None:
    goals = torch.tensor([[15.0, 0.0], [0.0, 15.0], [-15.0, 0.0], [0.0, -15.0]])
    walk = torch.cat([_walker(1.2, 0.2, n=12), _walker(0.5, 2.0, n=12, start=(3.0, 1.0))])
    walk[0, 9] = float("nan")  # agent 0 not measured at step 9
    for g in (None, goals):
        tr = HumanIntentTracker(fitted, num_agents=2, goals=g, dtype=torch.float64)
        for t in range(12):
            gm = tr.update(walk[:, t])
            lo = max(0, t + 1 - fitted.obs_len)
            window = walk[:, lo : t + 1]
            if window.shape[1] < fitted.obs_len:  # the tracker pads the first steps with missing rows
                pad = torch.full((2, fitted.obs_len - window.shape[1], 2), float("nan"), dtype=torch.float64)
                window = torch.cat([pad, window], 1)
            ref = fitted.predict(window, goals=g)
            torch.testing.assert_close(gm.logits, ref.logits, rtol=0, atol=0)
            torch.testing.assert_close(gm.loc, ref.loc, rtol=0, atol=0)
            torch.testing.assert_close(gm.block_covariance, ref.block_covariance, rtol=0, atol=0)
    tr.reset()
    first = tr.update(walk[:, 0])  # a single observation: standing agents
    assert bool(torch.isfinite(first.loc).all())
    with pytest.raises(ValueError, match="inf"):
        tr.update(torch.tensor([[float("inf"), 0.0], [0.0, 0.0]]))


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
    assert data["version"] == 2 and data["format"] == "gsc_torch.human_intent"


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
        load_checkpoint(write("config.pt", {**data, "config": {**data["config"], "num_modes": 0}}))
    with pytest.raises(CheckpointError, match="no such file"):
        load_checkpoint(tmp_path / "absent.pt")
    assert issubclass(CheckpointError, ValueError)
    # NaN parameters (a diverged fit) are refused at load, naming the file and the tensor
    st = dict(data["state"])
    name = next(k for k, v in st.items() if v.is_floating_point() and not k.endswith("_bound"))
    st[name] = torch.full_like(st[name], float("nan"))
    with pytest.raises(CheckpointError, match=rf"nan.pt.*tensor '{name}' holds NaN"):
        load_checkpoint(write("nan.pt", {**data, "state": st}))
    # random bytes, and a pickle of an arbitrary object: a named error that never advises
    # loading with weights_only=False
    junk = tmp_path / "junk.pt"
    junk.write_bytes(bytes(range(256)) * 8)
    for bad in (junk, trunc, write("object.pt", {**data, "extra": Path("x")})):
        with pytest.raises(CheckpointError) as info:
            load_checkpoint(bad)
        assert "weights_only" not in str(info.value) and bad.name in str(info.value)


def test_shipped_checkpoint_loads_and_is_small() -> None:
    if not SHIPPED.is_file():
        pytest.skip("checkpoints/human_eth_ucy.pt not built yet (gsc-train fit --config training/human_eth_ucy.yaml)")
    assert SHIPPED.stat().st_size < 1_000_000
    m = HumanIntentModel.from_checkpoint(SHIPPED)
    assert bool(m.fitted)
    assert set(m.checkpoint_meta["train_scenes"]) == {"eth", "hotel", "univ", "zara1", "zara2", "zara3", "uni_examples"}
    assert m.scene_goals == {}  # goal modes are off in the shipped model
    gm = m.predict(_walker(1.2, 0.5).float())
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


def _base_coverage(model: HumanIntentModel, r_true: float, n: int = 3000) -> list[float]:
    """Coverage of the base GP's per-step 39 / 86 % regions of noisy futures drawn from the model's own
    kernel (intensity 0.05, initial-state variances 1) with measurement noise ``r_true`` (m²)."""
    To, T = 8, 12
    t = torch.cat([model.obs_times(To), model.future_times(T)])
    K = integrated_wiener_covariance(t, t, 0.05, 1.0, 1.0, t[0]) + r_true * torch.eye(To + T, dtype=torch.float64)
    z = torch.randn(n, 2, To + T, 1, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    x = (torch.linalg.cholesky(K) @ z).squeeze(-1).transpose(1, 2)  # n x (To + T) x 2
    with torch.no_grad():
        b = model.base(x[:, :To], T)
    d2 = ((x[:, To:] - b.mean) ** 2 / b.cov.diagonal(dim1=-2, dim2=-1).transpose(1, 2)).sum(-1)
    return [float((d2 <= -2 * math.log(1 - p)).double().mean()) for p in (0.3935, 0.8647)]


@pytest.mark.parametrize("r_true", [1e-4, 4e-3, 0.09])
def test_the_default_noise_grid_is_calibrated_from_annotation_noise_to_a_tracker_s(r_true: float) -> None:
    """Tracks from the model's own kernel with measurement-noise sd 1 cm, 6 cm and 30 cm: the base GP's
    regions hold their nominal share (the level posterior finds the noise); a grid ending at 1.6e-2 m²
    (sd 12.6 cm, the grid before 0.3.0) holds far too little of the 30 cm tracks (positive control)."""
    cov39, cov86 = _base_coverage(HumanIntentModel(q=0.05), r_true)
    assert abs(cov39 - 0.3935) < 0.03 and abs(cov86 - 0.8647) < 0.03, (cov39, cov86)
    if r_true > 0.05:
        old39, old86 = _base_coverage(HumanIntentModel(q=0.05, r_levels=(1e-6, 1e-4, 1e-3, 4e-3, 1.6e-2)), r_true)
        assert old39 < 0.3 and old86 < 0.7, (old39, old86)


def test_the_base_covariance_is_the_state_uncertainty_plus_q_times_the_future_wiener_kernel() -> None:
    """The base GP is Markov: its future covariance is the propagated uncertainty of the current state
    (the Kalman floor, PSD) plus exactly ``q W``, ``W`` the integrated-Wiener kernel from the last slot."""
    m = HumanIntentModel(q=0.05)
    obs, _ = synthetic_walks(6, generator=torch.Generator().manual_seed(12))
    tau = m.future_times(12)
    W = integrated_wiener_covariance(tau, tau, 1.0)
    with torch.no_grad():
        b = m.base(obs, 12)
    assert float(torch.linalg.eigvalsh(b.cov - 0.05 * W).min()) > 0.0
    assert float(torch.linalg.eigvalsh(b.cov - 0.06 * W).min()) < 0.0  # and no more than q W


def test_futures_drawn_from_the_models_own_mixture_have_nominal_coverage(fitted: HumanIntentModel) -> None:
    """The calibration code scores the model's own samples as calibrated: mixture HDR levels for draws
    from the mixture, ML-component levels for draws from that component (4 binomial standard errors)."""
    from gsc_torch.evaluation.calibration import NOMINAL, binomial_tolerance, coverage, trajectory_scores

    B = 400
    obs, _ = synthetic_walks(B, generator=torch.Generator().manual_seed(14))
    with torch.no_grad():
        gm = fitted.predict(obs)
        torch.manual_seed(15)
        fut = gm.sample().reshape(B, 2, 12).transpose(1, 2)
        s = trajectory_scores(gm, fut, generator=torch.Generator().manual_seed(16))
        one = gm.select(gm.logits.argmax(-1)[:, None])
        s1 = trajectory_scores(one, one.sample().reshape(B, 2, 12).transpose(1, 2))
    for p in NOMINAL:
        tol = binomial_tolerance(p, B)  # the steps of one window are correlated: count windows, not points
        assert abs(coverage(s["mix_level"], p) - p) < tol, (p, coverage(s["mix_level"], p))
        assert abs(coverage(s1["ml_level"], p) - p) < tol, (p, coverage(s1["ml_level"], p))
    # and a belief twice too wide is caught
    wide = GaussianMixture(one.logits, one.loc, block_covariance=4.0 * one.block_covariance)
    s4 = trajectory_scores(wide, one.sample().reshape(B, 2, 12).transpose(1, 2))
    assert coverage(s4["ml_level"], NOMINAL[0]) - NOMINAL[0] > binomial_tolerance(NOMINAL[0], B)


def test_with_noise_levels_copies_the_fitted_model_onto_another_grid(fitted: HumanIntentModel) -> None:
    obs, _ = synthetic_walks(50, generator=torch.Generator().manual_seed(21))
    same = fitted.with_noise_levels(fitted.r_levels)
    with torch.no_grad():
        a, b = fitted.predict(obs), same.predict(obs)
    assert torch.equal(a.loc, b.loc) and torch.equal(a.logits, b.logits) and torch.equal(a.block_covariance, b.block_covariance)
    fewer = fitted.with_noise_levels(fitted.r_levels[:2])
    assert fewer.r_levels == fitted.r_levels[:2] and fewer.level_r.tolist() == fitted.r_levels[:2]
    assert torch.equal(fewer.offsets, fitted.offsets) and fewer.offsets.data_ptr() != fitted.offsets.data_ptr()
    with torch.no_grad():
        assert not torch.equal(fewer.predict(obs).block_covariance, a.block_covariance)  # the grid is used


def test_with_intensity_levels_and_its_checkpoint_round_trip(fitted: HumanIntentModel, tmp_path: Path) -> None:
    obs, _ = synthetic_walks(50, generator=torch.Generator().manual_seed(22))
    grid = fitted.with_intensity_levels([0.25, 1.0, 4.0])
    assert grid.q_levels == [0.25, 1.0, 4.0] and grid.num_levels == 3 * fitted.num_levels
    assert torch.equal(grid.offsets, fitted.offsets) and torch.equal(grid.kernel.q, fitted.kernel.q)
    torch.testing.assert_close(
        grid.level_q,
        fitted.kernel.q.reshape(()) * torch.tensor([0.25, 1.0, 4.0], dtype=torch.float64).repeat_interleave(len(fitted.r_levels)),
    )
    assert torch.equal(grid.level_noise, fitted.level_r.repeat(3))
    with torch.no_grad():
        a, g = fitted.predict(obs), grid.predict(obs)
    assert not torch.allclose(a.loc, g.loc)  # the grid is used
    # the single factor 1 is the model itself, bit for bit
    one = grid.with_intensity_levels([1.0])
    with torch.no_grad():
        b = one.predict(obs)
    assert torch.equal(a.loc, b.loc) and torch.equal(a.block_covariance, b.block_covariance)
    assert "q_levels" not in one.config() and grid.config()["q_levels"] == [0.25, 1.0, 4.0]
    path = tmp_path / "grid.pt"
    save_checkpoint(grid, path)
    back = load_checkpoint(path)
    assert back.q_levels == grid.q_levels
    with torch.no_grad():
        c = back.predict(obs)
    assert torch.equal(c.loc, g.loc) and torch.equal(c.block_covariance, g.block_covariance)


@pytest.mark.parametrize("bad", [(), (0.0, 1.0), (1.0, float("inf")), (1.0, 1.0)])
def test_bad_intensity_levels_are_refused(bad: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match="q_levels"):
        HumanIntentModel(q_levels=bad)
    with pytest.raises(ValueError, match="future_intensity"):
        HumanIntentModel(future_intensity="past")


def test_fitted_future_intensity(fitted: HumanIntentModel, tmp_path: Path) -> None:
    """``future_intensity="fitted"``: the grid's means are the grid's (the state estimate), the future's
    spread the fitted intensity's: narrower than each level's own for the higher factors, wider for the
    lower; a single intensity is the model itself bit for bit; it survives a checkpoint."""
    obs, _ = synthetic_walks(30, generator=torch.Generator().manual_seed(24))
    grid = fitted.with_intensity_levels([0.25, 1.0, 4.0])
    both = grid._with_config({"future_intensity": "fitted"}, {})
    with torch.no_grad():
        mean_g, cov_g, _, ll_g, _ = grid.condition(obs, 12)
        mean_f, cov_f, _, ll_f, _ = both.condition(obs, 12)
    assert torch.equal(mean_g, mean_f) and torch.equal(ll_g, ll_f)  # the past is the grid's
    Jr = len(fitted.r_levels)
    end_var = lambda c: c[:, :, -1, -1]  # noqa: E731
    assert bool((end_var(cov_f)[:, :Jr] > end_var(cov_g)[:, :Jr]).all())  # factor 0.25: the fitted q is rougher
    torch.testing.assert_close(cov_f[:, Jr : 2 * Jr], cov_g[:, Jr : 2 * Jr], rtol=0, atol=1e-12)  # factor 1
    assert bool((end_var(cov_f)[:, 2 * Jr :] < end_var(cov_g)[:, 2 * Jr :]).all())  # factor 4
    one = fitted._with_config({"future_intensity": "fitted"}, {})
    with torch.no_grad():
        a, b = fitted.predict(obs), one.predict(obs)
    assert torch.equal(a.loc, b.loc) and torch.equal(a.block_covariance, b.block_covariance)
    assert both.config()["future_intensity"] == "fitted" and "future_intensity" not in grid.config()
    path = tmp_path / "fitted.pt"
    save_checkpoint(both, path)
    back = load_checkpoint(path)
    assert back.future_intensity == "fitted"
    with torch.no_grad():
        assert torch.equal(back.predict(obs).block_covariance, both.predict(obs).block_covariance)


def test_base_mode_is_the_base_prediction(tmp_path: Path) -> None:
    """``base_mode``: mode 0's mean is the base GP's mean exactly, before and after fitting (its
    offsets are not fitted and not counted); the other modes are fitted; it survives a checkpoint."""
    obs, fut = synthetic_walks(600, generator=torch.Generator().manual_seed(25))
    m = HumanIntentModel(base_mode=True)
    plain = HumanIntentModel()
    assert m.parameter_count() == plain.parameter_count() - 2 * m.horizon
    m.fit(obs, fut, max_iter=15)
    with torch.no_grad():
        base = m.base(obs[:20], 12)
        means = m.mode_means(base, 12)
    assert torch.equal(means[:, 0], base.mean)
    offsets = m.hyperparameters()["offsets"]
    assert torch.equal(offsets[0], torch.zeros_like(offsets[0])) and float(offsets[1:].abs().max()) > 0
    assert m.config()["base_mode"] is True and "base_mode" not in plain.config()
    path = tmp_path / "base_mode.pt"
    save_checkpoint(m, path)
    back = load_checkpoint(path)
    assert back.base_mode
    with torch.no_grad():
        assert torch.equal(back.predict(obs[:20]).loc, m.predict(obs[:20]).loc)


def test_intensity_grid_keeps_the_mean_when_speeds_scale() -> None:
    """A path of the same shape covered S times as fast: with one intensity the prefix's evidence
    moves to the noise levels and the mean lags; a log-spaced intensity grid (factor 4 = S²) keeps
    the mean close to S times the original one. Tracks drawn from the base GP itself."""
    m = HumanIntentModel(q=0.05, r_levels=(1e-4, 1e-3, 4e-3, 1.6e-2, 6.4e-2))
    grid = m.with_intensity_levels([1 / 16, 1 / 4, 1.0, 4.0, 16.0])
    To, T, B = 8, 12, 400
    t = torch.cat([m.obs_times(To), m.future_times(T)])
    K = integrated_wiener_covariance(t, t, 0.05, 0.0, 1.0, t[0]) + 1e-9 * torch.eye(To + T, dtype=torch.float64)
    g = torch.Generator().manual_seed(5)
    paths = (torch.linalg.cholesky(K) @ torch.randn(B, To + T, 2, generator=g, dtype=torch.float64)) + 1e-2 * torch.randn(
        B, To + T, 2, generator=g, dtype=torch.float64
    )
    obs, fut = paths[:, :To], paths[:, To:]
    S = 2.0

    def lag(model: HumanIntentModel) -> tuple[float, float]:
        with torch.no_grad():
            mu1, mu2 = model.base(obs, T).mean, model.base(S * obs, T).mean
        ade = lambda mu, f: float((mu - f).norm(dim=-1).mean())  # noqa: E731
        return ade(mu2 / S, mu1) / ade(mu1, fut), ade(mu2, S * fut) / (S * ade(mu1, fut))

    one_shift, one_ratio = lag(m)
    grid_shift, grid_ratio = lag(grid)
    # the grid's mean moves less under the scaling (relative to its own error) ...
    assert grid_shift < 0.25 * one_shift, (grid_shift, one_shift)
    # ... and its error scales nearly by S, where one intensity's grows faster
    assert grid_ratio < 1.05 and one_ratio > grid_ratio + 0.02, (grid_ratio, one_ratio)


def test_noise_prior_weighs_the_levels(fitted: HumanIntentModel, tmp_path: Path) -> None:
    """``noise_prior``: a prior on one level is the model on that level alone (moving GP and
    standing regime); a uniform one is the default; it survives a checkpoint; it belongs to its grid."""
    obs, _ = synthetic_walks(40, generator=torch.Generator().manual_seed(23))
    obs[3, :6] = float("nan")  # a two-point prefix (the masked path)
    J = len(fitted.r_levels)
    with torch.no_grad():
        a = fitted.predict(obs)
        u = fitted.with_noise_prior([1.0] * J).predict(obs)
        torch.testing.assert_close(u.loc, a.loc, rtol=0, atol=1e-12)
        torch.testing.assert_close(u.block_covariance, a.block_covariance, rtol=0, atol=1e-12)
        for j in (0, J - 1):
            w = [1e-200] * J
            w[j] = 1.0
            one = fitted.with_noise_prior(w).predict(obs)
            single = fitted.with_noise_levels([fitted.r_levels[j]]).predict(obs)
            torch.testing.assert_close(one.loc, single.loc, rtol=0, atol=1e-9)
            torch.testing.assert_close(one.block_covariance, single.block_covariance, rtol=0, atol=1e-9)
            torch.testing.assert_close(one.logits, single.logits, rtol=0, atol=1e-9)
    m = fitted.with_noise_prior([2.0] + [1.0] * (J - 1))
    assert m.noise_prior is not None and abs(sum(m.noise_prior) - 1.0) < 1e-15 and m.config()["noise_prior"] == m.noise_prior
    assert "noise_prior" not in fitted.config() and m.with_noise_levels(fitted.r_levels[:2]).noise_prior is None
    path = tmp_path / "prior.pt"
    save_checkpoint(m, path)
    with torch.no_grad():
        assert torch.equal(load_checkpoint(path).predict(obs).loc, m.predict(obs).loc)
    with pytest.raises(ValueError, match="noise_prior"):
        HumanIntentModel(noise_prior=[1.0, 2.0])  # not one weight per level
    with pytest.raises(ValueError, match="noise_prior"):
        fitted.with_noise_prior([0.0] + [1.0] * (J - 1))


def test_pooled_noise_posterior_finds_the_sensor_and_helps_a_two_point_prefix() -> None:
    """Tracks drawn from the base GP with noise sd 1 cm: the posterior pooled over their full
    prefixes puts its mass at and below 1 cm, and with it as the prior a two-point prefix of a new
    track is predicted closer to its future than under the uniform prior (four of whose seven
    levels are sd 6 cm and more)."""
    m = HumanIntentModel(q=0.05, stationary=False)
    To, T, B = 8, 12, 600
    t = torch.cat([m.obs_times(To), m.future_times(T)])
    K = integrated_wiener_covariance(t, t, 0.05, 0.0, 1.0, t[0]) + 1e-9 * torch.eye(To + T, dtype=torch.float64)
    g = torch.Generator().manual_seed(6)
    clean = torch.linalg.cholesky(K) @ torch.randn(2 * B, To + T, 2, generator=g, dtype=torch.float64)
    noisy = clean + 0.01 * torch.randn(clean.shape, generator=g, dtype=torch.float64)
    calib, new = noisy[:B], noisy[B:]
    prior = m.noise_posterior(calib[:, :To]).mean(0)
    torch.testing.assert_close(prior.sum(), torch.tensor(1.0, dtype=torch.float64))
    r = torch.tensor(m.r_levels, dtype=torch.float64)
    assert float(prior[r <= 1e-4].sum()) > 0.8, prior  # sd <= 1 cm
    obs = new[:, :To].clone()
    obs[:, : To - 2] = float("nan")
    fut = clean[B:, To:]
    with torch.no_grad():
        err_u = (m.base(obs, T).mean - fut).norm(dim=-1).mean()
        err_p = (m.with_noise_prior(prior).base(obs, T).mean - fut).norm(dim=-1).mean()
    assert float(err_p) < 0.96 * float(err_u), (float(err_p), float(err_u))  # measured 0.789 against 0.846
