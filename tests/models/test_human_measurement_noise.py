"""A shipped human model on a held-out ETH/UCY scene unlike its training recordings (real data).

``benchmarks/noise_robustness.py`` prints the full tables; these check its headlines on zara1 end
to end:

* measured by a noisy tracker (the ETH/UCY annotations carry millimetres to a few centimetres of
  noise, a user's people tracker decimetres): with 30 cm of white noise on every coordinate
  (prefix and the scored future), the shipped leave-one-scene-out model's 86 % regions still hold
  about 86 % of the noisy futures, and the same checkpoint without its two top noise levels (the
  grid before 0.3.0) does not;
* walkers twice as fast (every window scaled about its last observed position by 2: the same
  path shapes at twice the speed): the shipped model's mean lags and its regions are too narrow,
  and the same checkpoint over the intensity grid ``q x {1, 4, 16}``
  (``HumanIntentModel.with_intensity_levels``, nothing refitted) is near nominal and more
  accurate; at the recorded speed the grid changes ADE by little;
* the same grid with the future at the fitted intensity (``future_intensity="fitted"``) at the
  recorded speed: a better mean and likelihood than the shipped model;
* a track seen at two points, with the sensor's noise prior pooled from the windows recorded
  before it: closer to its future than under the uniform prior.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from gsc_torch.evaluation.calibration import coverage, summarise_scores, trajectory_scores
from gsc_torch.models import HumanIntentModel

pytestmark = pytest.mark.realdata  # skipped without the recordings (tests/conftest.py)
CHECKPOINT = Path(__file__).resolve().parents[2] / "checkpoints" / "human_loo_zara1.pt"


def _held_out() -> tuple[torch.Tensor, torch.Tensor, HumanIntentModel]:
    """zara1's held-out windows (prefixes, futures) and its shipped leave-one-scene-out model."""
    from gsc_torch.training import TrajectoryDataModule

    dm = TrajectoryDataModule(test_scene="zara1")
    dm.setup("fit")
    assert dm.test is not None
    return dm.test.obs, dm.test.fut, HumanIntentModel.from_checkpoint(CHECKPOINT)


def test_the_shipped_model_stays_calibrated_under_a_tracker_s_noise() -> None:
    obs, fut, model = _held_out()
    g = torch.Generator().manual_seed(1)
    obs = obs + 0.3 * torch.randn(obs.shape, generator=g, dtype=obs.dtype)
    fut = fut + 0.3 * torch.randn(fut.shape, generator=g, dtype=fut.dtype)
    assert max(model.r_levels) >= 0.09  # the shipped grid reaches the noise (sd 30 cm = 0.09 m²)
    covered = {}
    for name, m in (("shipped", model), ("grid to 1.6e-2", model.with_noise_levels(model.level_r[model.level_r <= 0.016]))):
        with torch.no_grad():
            s = trajectory_scores(m.predict(obs, fut.shape[1]), fut, mixture_levels=False)
        covered[name] = (coverage(s["ml_level"], 0.3935), coverage(s["ml_level"], 0.8647))
    (c39, c86), (o39, o86) = covered["shipped"], covered["grid to 1.6e-2"]
    # measured: 50.4 / 89.3 % against 24.2 / 63.3 % (benchmarks/noise_robustness.py, seed 1)
    assert 0.80 < c86 < 0.95 and 0.33 < c39 < 0.60, covered
    assert o86 < 0.75 and o39 < 0.33, covered


def test_the_intensity_grid_keeps_a_fitted_model_calibrated_at_twice_the_speed() -> None:
    obs1, fut1, model = _held_out()
    assert model.q_levels == [1.0]  # the shipped checkpoints have one intensity
    grid = model.with_intensity_levels([1.0, 4.0, 16.0])
    ref = obs1[:, -1:]
    scores = {}
    for speed in (1.0, 2.0):
        obs, fut = ref + speed * (obs1 - ref), ref + speed * (fut1 - ref)
        for name, m in (("shipped", model), ("grid", grid)):
            with torch.no_grad():
                scores[name, speed] = summarise_scores(trajectory_scores(m.predict(obs, fut.shape[1]), fut, mixture_levels=False))
    s2, g2 = scores["shipped", 2.0], scores["grid", 2.0]
    # measured (benchmarks/noise_robustness.py --sigmas 0 --speeds 1 2 --q-levels 1 4 16):
    # ML 86 % region 73.7 % shipped, 87.5 % over the grid; ADE 1.012 against 0.881 m
    assert s2["ml_cov86"] < 0.80 and 0.82 < g2["ml_cov86"] < 0.95, (s2, g2)
    assert g2["ade"] < 0.92 * s2["ade"], (s2, g2)
    # at the recorded speed: ADE 0.453 and 0.439 m
    assert abs(scores["grid", 1.0]["ade"] - scores["shipped", 1.0]["ade"]) < 0.05 * scores["shipped", 1.0]["ade"], scores


def test_the_grid_with_the_fitted_future_improves_the_mean_and_the_likelihood() -> None:
    """``with_intensity_levels([1/4, 1, 4, 16], "fitted")`` on the shipped checkpoint at the recorded
    speed: the grid's mean and a future at the fitted intensity beat the shipped model in ADE and
    NLL; the same grid with each level's own future is the ablation, worse in NLL than either."""
    obs, fut, model = _held_out()
    scores = {}
    for name, future in (("fitted", "fitted"), ("levels", "levels")):
        m = model.with_intensity_levels([0.25, 1.0, 4.0, 16.0], future)
        with torch.no_grad():
            scores[name] = summarise_scores(trajectory_scores(m.predict(obs, fut.shape[1]), fut, mixture_levels=False))
    with torch.no_grad():
        scores["shipped"] = summarise_scores(trajectory_scores(model.predict(obs, fut.shape[1]), fut, mixture_levels=False))
    # measured (benchmarks/noise_robustness.py --scenes zara1 --sigmas 0 --q-levels 0.25 1 4 16 --future-intensity fitted):
    # ADE 0.439 against 0.453 m; NLL/step -4.22 fitted, -4.14 shipped, -3.84 with each level's own future
    assert scores["fitted"]["ade"] < 0.98 * scores["shipped"]["ade"], scores
    assert scores["fitted"]["nll"] < scores["shipped"]["nll"] < scores["levels"]["nll"], scores


def test_a_noise_prior_from_earlier_windows_helps_a_new_track() -> None:
    """The sensor's prior pooled from the windows recorded before (``WindowSet.t0``, as a running
    tracker has them) predicts two-point prefixes of the later windows better than the uniform prior."""
    from gsc_torch.training import TrajectoryDataModule

    dm = TrajectoryDataModule(test_scene="zara1")
    dm.setup("fit")
    test = dm.test
    assert test is not None and test.t0 is not None and test.recording is not None
    model = HumanIntentModel.from_checkpoint(CHECKPOINT)
    cut = test.t0.median()
    before, after = test.t0 < cut, test.t0 >= cut
    prior = model.noise_posterior(test.obs[before]).mean(0)
    obs = test.obs[after].clone()
    obs[:, :-2] = float("nan")  # new tracks: two points
    fut = test.fut[after]
    ade = {}
    for name, m in (("uniform", model), ("earlier", model.with_noise_prior(prior))):
        with torch.no_grad():
            ade[name] = summarise_scores(trajectory_scores(m.predict(obs, fut.shape[1]), fut, mixture_levels=False))["ade"]
    # measured: ADE 0.430 against 0.538 m (with 10 time chunks, the first uniform, over every window:
    # 0.447 against 0.543, benchmarks/noise_robustness.py --scenes zara1 --sigmas 0 --prefix 2 --causal-prior)
    assert ade["earlier"] < 0.9 * ade["uniform"], ade
