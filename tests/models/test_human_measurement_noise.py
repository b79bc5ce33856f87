"""A shipped human model on a held-out ETH/UCY scene measured by a noisy tracker (real data).

The ETH/UCY annotations carry millimetres to a few centimetres of noise; a user's people tracker
decimetres. ``benchmarks/noise_robustness.py`` prints the full table; this checks its headline on
zara1 end to end: with 30 cm of white noise on every coordinate (prefix and the scored future),
the shipped leave-one-scene-out model's 86 % regions still hold about 86 % of the noisy futures,
and the same checkpoint without its two top noise levels (the grid before 0.3.0) does not.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from gsc_torch.evaluation.calibration import coverage, trajectory_scores
from gsc_torch.models import HumanIntentModel

pytestmark = pytest.mark.realdata  # skipped without the recordings (tests/conftest.py)
CHECKPOINT = Path(__file__).resolve().parents[2] / "checkpoints" / "human_loo_zara1.pt"


def test_the_shipped_model_stays_calibrated_under_a_tracker_s_noise() -> None:
    from gsc_torch.training import TrajectoryDataModule

    dm = TrajectoryDataModule(test_scene="zara1")
    dm.setup("fit")
    assert dm.test is not None
    g = torch.Generator().manual_seed(1)
    obs = dm.test.obs + 0.3 * torch.randn(dm.test.obs.shape, generator=g, dtype=dm.test.obs.dtype)
    fut = dm.test.fut + 0.3 * torch.randn(dm.test.fut.shape, generator=g, dtype=dm.test.fut.dtype)
    model = HumanIntentModel.from_checkpoint(CHECKPOINT)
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
