"""``benchmarks/intent_bounds.py``'s arithmetic: its best of K, computed from the heading-frame residuals
of the training statistics, equals brute force over the model's own world-frame mode means; the oracle
offsets recover planted modes; the binned oracle fits each bin on its own windows."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
import torch

from gsc_torch.models import HumanIntentModel
from gsc_torch.models.human.fitting import precompute

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "checkpoints" / "human_loo_zara1.pt"


@pytest.fixture(scope="module")
def bounds():
    sys.path.insert(0, str(REPO / "benchmarks"))  # the script imports its sibling modules
    try:
        spec = importlib.util.spec_from_file_location("intent_bounds", REPO / "benchmarks" / "intent_bounds.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    finally:
        sys.path.remove(str(REPO / "benchmarks"))
    return mod


def _walks(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    v = torch.randn(n, 1, 2, generator=g, dtype=torch.float64)
    turn = 0.3 * torch.randn(n, 1, 1, generator=g, dtype=torch.float64)
    t = torch.arange(20, dtype=torch.float64)[None, :, None]
    ang = turn * torch.relu(t - 7) * 0.4
    c, s = torch.cos(ang), torch.sin(ang)
    step = 0.4 * torch.cat([v[..., :1] * c - v[..., 1:] * s, v[..., :1] * s + v[..., 1:] * c], -1)
    xy = torch.cumsum(step, 1) + 0.01 * torch.randn(n, 20, 2, generator=g, dtype=torch.float64)
    return xy[:, :8], xy[:, 8:]


def test_best_of_k_equals_brute_force_over_the_model_mode_means(bounds) -> None:
    model = HumanIntentModel.from_checkpoint(SHIPPED)
    obs, fut = _walks(300, 0)
    stats = precompute(model, obs, fut)
    with torch.no_grad():
        means = model.mode_means(model.base(obs, 12), 12)  # B K T 2, world frame
        ade, fde = bounds.best_of_k(model.mode_offsets(12), stats.heading_resid, stats.speed)
    err = (means - fut[:, None]).norm(dim=-1)
    torch.testing.assert_close(ade, err.mean(-1).min(-1).values, rtol=0, atol=1e-9)
    torch.testing.assert_close(fde, err[..., -1].min(-1).values, rtol=0, atol=1e-9)
    # one offset set per window gives the same numbers when every window has the model's
    per_window = model.mode_offsets(12).detach().expand(300, -1, -1, -1)
    a2, f2 = bounds.best_of_k(per_window, stats.heading_resid, stats.speed)
    torch.testing.assert_close(a2, ade, rtol=0, atol=1e-12)
    torch.testing.assert_close(f2, fde, rtol=0, atol=1e-12)


def test_oracle_offsets_recover_planted_modes(bounds) -> None:
    g = torch.Generator().manual_seed(1)
    T, K, N = 12, 3, 3000
    tau = 0.4 * torch.arange(1, T + 1, dtype=torch.float64)
    centres = torch.stack([torch.zeros(T, 2, dtype=torch.float64)] + [torch.stack([0 * tau, a * tau], -1) for a in (0.8, -0.8)])
    label = torch.randint(0, K, (N,), generator=g)
    speed = 0.5 + torch.rand(N, generator=g, dtype=torch.float64)
    resid = speed[:, None, None] * centres[label] + 1e-3 * torch.randn(N, T, 2, generator=g, dtype=torch.float64)
    off = bounds.fitted_offsets(resid, speed, K, min_speed=0.2)
    ade, _ = bounds.best_of_k(off, resid, speed)
    assert float(ade.max()) < 1e-2  # every window lies on a recovered mode
    # too few walkers above min_speed: the base mean alone (zero offsets), not a failed k-means
    assert torch.equal(bounds.fitted_offsets(resid[:4], speed[:4], K, min_speed=0.2), torch.zeros(K, T, 2, dtype=torch.float64))


def test_binned_oracle_is_no_worse_than_one_bin_in_squared_metres(bounds) -> None:
    model = HumanIntentModel.from_checkpoint(SHIPPED)
    obs, fut = _walks(2000, 2)
    stats = precompute(model, obs, fut)

    def sq_error(off: torch.Tensor) -> float:  # the k-means objective: squared metres of the nearest mode
        o = off if off.dim() == 4 else off[None]
        e = (stats.heading_resid[:, None] - stats.speed[:, None, None, None] * o).pow(2).sum((-1, -2))
        return float(e.min(-1).values[stats.speed > model.min_speed].sum())

    one = bounds.binned_offsets(stats, 5, model.min_speed, 1)
    assert torch.equal(one, bounds.fitted_offsets(stats.heading_resid, stats.speed, 5, model.min_speed).expand_as(one))
    four = bounds.binned_offsets(stats, 5, model.min_speed, 2)
    assert sq_error(four) < sq_error(one[0])  # separate offsets per acceleration bin fit the turning walks better
