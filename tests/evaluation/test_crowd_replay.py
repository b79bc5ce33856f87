"""Crowd replay on the real ETH/UCY recordings (skipped without them), and the closed-form models."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from gsc_torch.data import crowd_window, find_data_root, load_scene
from gsc_torch.evaluation import (
    ClosedLoopScenario,
    ConstantTurnHumanModel,
    CrowdReplayScenario,
    DegradedTeleopScenario,
    DetourRobotModel,
    RunContext,
)
from gsc_torch.evaluation.cli import main

REPO = Path(__file__).resolve().parents[2]
ROOT = find_data_root()
needs_data = pytest.mark.realdata  # skipped without the recordings (tests/conftest.py)


def test_constant_turn_model_runs_on_gaps():
    obs = torch.stack([torch.arange(8, dtype=torch.float64) * 0.4, torch.zeros(8, dtype=torch.float64)], -1)[None]
    gm = ConstantTurnHumanModel(dt=0.4).predict(obs, horizon=12)
    mean = gm.loc.reshape(1, 3, 2, 12)
    assert torch.allclose(mean[0, 1, 0], 2.8 + 0.4 * torch.arange(1, 13, dtype=torch.float64))  # straight on at 1 m/s
    assert float(mean[0, 0, 1, -1]) > 0 > float(mean[0, 2, 1, -1])  # left turns up, right turns down
    gappy = obs.clone()
    gappy[0, 5:] = float("nan")  # the last three measurements are late: extrapolate across them
    g2 = ConstantTurnHumanModel(dt=0.4).predict(gappy, horizon=12)
    assert torch.allclose(g2.loc.reshape(1, 3, 2, 12)[0, 1, 0], mean[0, 1, 0])


def test_detour_model_splits_around_a_blocker():
    start, goal = torch.zeros(1, 2, dtype=torch.float64), torch.tensor([[6.0, 0.0]], dtype=torch.float64)
    free = DetourRobotModel()(start, goal, torch.full((1, 1, 2), float("nan"), dtype=torch.float64))
    assert torch.isfinite(free.logits).sum() == 1
    gm = DetourRobotModel()(start, goal, torch.tensor([[[3.0, 0.1]]], dtype=torch.float64))
    paths = gm.loc.reshape(2, 2, 12)  # K C T
    assert torch.isfinite(gm.logits).all()
    assert float(paths[0, 1].max()) > 0.8 and float(paths[1, 1].min()) < -0.6  # left and right of it


def _crowd_table_matches_the_data_layer(root, episodes: int = 5):
    """The scenario's crowd (its scene table, gathered around t0) equals the data layer's
    :func:`crowd_window` of exact samples, on a recording annotated in phase (zara1)."""
    scen = CrowdReplayScenario(["zara1"], ConstantTurnHumanModel(), DetourRobotModel(), stride=25)
    scen.setup(RunContext(data_root=str(root)))
    specs = scen.episodes()[:episodes]
    assert len(specs) == episodes
    batch = scen.build(specs)
    rec = load_scene("zara1", root)[0]
    people = 0
    for i, sp in enumerate(specs):
        ref = crowd_window(rec, sp.info["agent"], sp.info["t0"], steps=13, dt=0.4, offset=0, tol=1e-3)
        people += ref.shape[1]
        got = batch.people[i]
        got = got[:, torch.isfinite(got).any(0).any(-1)]  # drop padding columns
        assert got.shape == ref.shape
        assert torch.allclose(got, ref, equal_nan=True)
        track = rec.tracks[sp.info["agent"]]
        k = int(abs(track.t - sp.info["t0"]).argmin())
        assert torch.allclose(batch.start[i], torch.tensor(track.xy[k]))
        assert torch.allclose(batch.reference[i, -1], torch.tensor(track.xy[k + 12]))
        assert torch.allclose(batch.goal[i], torch.tensor(track.xy[-1]))  # the destination: the track's end
    assert people > 0  # there is a crowd to compare


def test_crowd_table_matches_the_data_layer_synthetic(tmp_path):
    from .plaza import write_plaza

    _crowd_table_matches_the_data_layer(write_plaza(tmp_path / "plaza"), episodes=12)


@needs_data
def test_crowd_table_matches_the_data_layer():
    _crowd_table_matches_the_data_layer(ROOT)


@needs_data
def test_degraded_and_closed_loop_small(tmp_path):
    kw = dict(stride=40, max_episodes_per_scene=6)
    deg = DegradedTeleopScenario(["zara1"], ConstantTurnHumanModel(), DetourRobotModel(), dropout=0.5, delay=2, **kw)
    deg.setup(RunContext(data_root=str(ROOT), seeds=[0, 1]))
    eps = deg.episodes()
    assert len(eps) == 12 and eps[0].key.endswith("|s0")
    b = deg.build(eps)
    assert torch.isnan(b.observed[:, -2:]).all() and torch.isfinite(b.observed[:, -3]).all()  # delayed by 2
    again = deg.build(eps[::-1])
    assert torch.equal(torch.isnan(again.observed).flip(0), torch.isnan(b.observed))  # seeded per episode

    from gsc_torch import GSCArbiter

    cl = ClosedLoopScenario(["zara1"], ConstantTurnHumanModel(), DetourRobotModel(), steps=6, **kw)
    cl.setup(RunContext(data_root=str(ROOT)))
    batch = cl.build(cl.episodes())
    ro = cl.rollout(batch, GSCArbiter())
    assert ro.path.shape == (len(batch), 7, 2) and ro.calls == 6
    assert torch.isfinite(ro.path).all()


@needs_data
def test_small_real_crowd_replay_config_end_to_end(tmp_path, capsys):
    """The CI config: a real zara1 replay through the CLI, every output file."""
    run = tmp_path / "ci"
    assert (
        main(
            [
                "--config",
                str(REPO / "configs" / "ci_crowd_small.yaml"),
                "--run_dir",
                str(run),
                "--data_root",
                str(ROOT),
                "--progress",
                "false",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "| crowd_replay | zara1 | all | destinations | 96 (" in out
    recs = [json.loads(line) for line in (run / "episodes.jsonl").read_text().splitlines()]
    assert len(recs) == 96 * 4  # 3 arbiters + the recorded human path
    assert len({r["id"] for r in recs}) == len(recs)
    human = [r for r in recs if r["arbiter"] == "human_recorded"]
    assert all(r["mean_dist_human"] == 0.0 for r in human)
    assert all(math.isfinite(r["coef_ratio"]) for r in recs)
    assert (run / "plots" / "scene_crowd_replay_0.png").is_file() and (run / "summary.md").is_file()


def test_scene_grid_interpolates_people_annotated_off_phase():
    """ETH-style annotation: one walker on the 0.4 s grid, another shifted by 0.2 s, a third with a gap."""
    import numpy as np

    from gsc_torch.data import Recording, Track, scene_grid

    t = np.arange(10) * 0.4
    a = Track("a", t, np.stack([t, np.zeros(10)], 1))
    b = Track("b", t + 0.2, np.stack([t + 0.2, np.ones(10)], 1))  # x = time
    tc = np.array([0.0, 0.4, 2.0, 2.4])  # a 1.6 s gap: not bridged
    c = Track("c", tc, np.stack([tc, 2 * np.ones(4)], 1))
    tab = scene_grid(Recording("r", "r.txt", {"a": a, "b": b, "c": c}), 0.4)
    assert tab.sub == 2
    grid = tab.t_first + np.arange(tab.pos.shape[0]) * 0.2
    ok_b = np.isfinite(tab.pos[:, 1, 0])
    assert np.allclose(tab.pos[ok_b, 1, 0], grid[ok_b])  # linear motion is interpolated exactly
    assert ok_b.sum() == 19  # 0.2 .. 3.8 s, every 0.2 s
    ok_c = np.isfinite(tab.pos[:, 2, 0])
    assert np.allclose(grid[ok_c], [0.0, 0.2, 0.4, 2.0, 2.2, 2.4])  # nothing inside the gap


def test_retime_keeps_the_route_and_sets_the_speed():
    from gsc_torch.evaluation.scenarios import retime

    # an L-shaped route, planned fast: 2 m east then 2 m north in 4 steps
    path = torch.tensor([[[[1.0, 0.0], [2.0, 0.0], [2.0, 1.0], [2.0, 2.0]]]], dtype=torch.float64)
    out = retime(path, torch.zeros(1, 2, dtype=torch.float64), torch.tensor([1.25], dtype=torch.float64), dt=0.4)
    # 0.5 m per step along the polyline, stopping at its end (4 m)
    expected = torch.tensor([[0.5, 0.0], [1.0, 0.0], [1.5, 0.0], [2.0, 0.0]], dtype=torch.float64)
    assert torch.allclose(out[0, 0], expected)
    slow_end = retime(path, torch.zeros(1, 2, dtype=torch.float64), torch.tensor([10.0], dtype=torch.float64), dt=0.4)
    assert torch.allclose(slow_end[0, 0, -1], torch.tensor([2.0, 2.0], dtype=torch.float64))
