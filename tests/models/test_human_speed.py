"""A shipped human model on a held-out ETH/UCY scene whose walkers move twice as fast (real data).

``benchmarks/noise_robustness.py --speeds`` prints the full table; this checks its headline on
zara1 end to end: every held-out window scaled about its last observed position by 2 (the same
path shapes at twice the speed), the shipped leave-one-scene-out model's mean lags and its
regions are too narrow, and the same checkpoint over the intensity grid ``q x {1, 4, 16}``
(``HumanIntentModel.with_intensity_levels``, nothing refitted) is near nominal and more accurate;
at the recorded speed the grid changes ADE by little.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from gsc_torch.evaluation.calibration import summarise_scores, trajectory_scores
from gsc_torch.models import HumanIntentModel

pytestmark = pytest.mark.realdata  # skipped without the recordings (tests/conftest.py)
CHECKPOINT = Path(__file__).resolve().parents[2] / "checkpoints" / "human_loo_zara1.pt"


def test_the_intensity_grid_keeps_a_fitted_model_calibrated_at_twice_the_speed() -> None:
    from gsc_torch.training import TrajectoryDataModule

    dm = TrajectoryDataModule(test_scene="zara1")
    dm.setup("fit")
    assert dm.test is not None
    model = HumanIntentModel.from_checkpoint(CHECKPOINT)
    assert model.q_levels == [1.0]  # the shipped checkpoints have one intensity
    grid = model.with_intensity_levels([1.0, 4.0, 16.0])
    ref = dm.test.obs[:, -1:]
    scores = {}
    for speed in (1.0, 2.0):
        obs, fut = ref + speed * (dm.test.obs - ref), ref + speed * (dm.test.fut - ref)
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
