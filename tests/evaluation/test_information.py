"""The information rule: no position recorded after an episode's t0 reaches a belief or a command.

Every recorded position after ``t0`` (the operator's and the crowd's, and every track's end) is
perturbed; both beliefs and every arbiter's command must stay bit-identical. The oracle variants
are the positive controls: they *do* change, so the test can fail.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from gsc_torch import (
    GSCArbiter,
    LinearBlendArbiter,
    MixtureLinearBlendArbiter,
    PolicyBlendArbiter,
    SwitchingArbiter,
)
from gsc_torch.data import find_data_root
from gsc_torch.evaluation import ConstantTurnHumanModel, CrowdReplayScenario, DegradedTeleopScenario, HumanCheckpoint, RunContext
from gsc_torch.models import HomotopyPlanner, RobotIntentModel

from .plaza import write_plaza

REPO = Path(__file__).resolve().parents[2]
ARBITERS = {
    "gsc": GSCArbiter(),
    "gsc_paper": GSCArbiter(argmax="coefficient", coefficient="paper"),
    "mixture_blend": MixtureLinearBlendArbiter(),
    "linear_blend": LinearBlendArbiter(),
    "switching": SwitchingArbiter(),
    "policy_blend": PolicyBlendArbiter(),
}


def _robot() -> RobotIntentModel:
    return RobotIntentModel(HomotopyPlanner(horizon=12, dt=0.4, max_speed=1.8, num_candidates=8, iterations=10), noise=0.0025)


def _perturb_after_t0(scen: CrowdReplayScenario, spec, rng: np.random.Generator) -> list:
    """Add noise to every position of the episode's recording after its t0; returns an undo list."""
    ti, i, _ = scen._windows[spec.window]
    tab = scen.tables[ti]
    grid, w = tab.grid, tab.windows
    t0 = float(w.t0[i])
    f0 = int(grid.index(t0))
    undo = [(grid, "pos", grid.pos), (grid, "track_end", grid.track_end), (w, "obs", w.obs), (w, "fut", w.fut)]
    pos = grid.pos.copy()
    pos[f0 + 1 :] += rng.normal(0.0, 1.0, pos[f0 + 1 :].shape)
    grid.pos = pos
    grid.track_end = grid.track_end + rng.normal(0.0, 1.0, grid.track_end.shape)
    L, dt = scen.obs_len, scen.dt
    t_obs = w.t0[:, None] - (L - 1 - torch.arange(L, dtype=torch.float64)) * dt
    t_fut = w.t0[:, None] + (torch.arange(w.fut.shape[1], dtype=torch.float64) + 1) * dt
    obs, fut = w.obs.clone(), w.fut.clone()
    obs[t_obs > t0 + 1e-6] += torch.as_tensor(rng.normal(0.0, 1.0, obs[t_obs > t0 + 1e-6].shape))
    fut[t_fut > t0 + 1e-6] += torch.as_tensor(rng.normal(0.0, 1.0, fut[t_fut > t0 + 1e-6].shape))
    object.__setattr__(w, "obs", obs)
    object.__setattr__(w, "fut", fut)
    return undo


def _undo(undo: list) -> None:
    for obj, name, value in undo:
        object.__setattr__(obj, name, value)


def _same(a: torch.Tensor, b: torch.Tensor) -> bool:
    """Bit-identical, NaN where NaN (a dropped measurement)."""
    return torch.equal(torch.isnan(a), torch.isnan(b)) and torch.equal(torch.nan_to_num(a, nan=0.0), torch.nan_to_num(b, nan=0.0))


def _mixtures_equal(a, b) -> bool:
    return all(torch.equal(x, y) for x, y in ((a.logits, b.logits), (a.loc, b.loc), (a.block_covariance, b.block_covariance)))


def _check(scen: CrowdReplayScenario, specs, *, expect_same: bool) -> None:
    rng = np.random.default_rng(0)
    changed = 0
    for sp in specs:
        base = scen.build([sp])
        cmds = {n: scen.rollout(base, a).path for n, a in ARBITERS.items()} if expect_same else {}
        undo = _perturb_after_t0(scen, sp, rng)
        try:
            moved = scen.build([sp])
            assert not torch.equal(moved.reference[:, 1:], base.reference[:, 1:])  # the future did change
            assert _same(moved.observed, base.observed)
            if expect_same:
                assert _mixtures_equal(moved.human, base.human), sp.key
                assert _mixtures_equal(moved.robot, base.robot), sp.key
                for n, a in ARBITERS.items():
                    assert torch.equal(scen.rollout(moved, a).path, cmds[n]), (sp.key, n)
            else:
                changed += not _mixtures_equal(moved.robot, base.robot)
        finally:
            _undo(undo)
    if not expect_same:
        assert changed == len(specs)  # the positive control: an oracle belief sees the perturbation


@pytest.fixture(scope="module")
def plaza(tmp_path_factory) -> Path:
    return write_plaza(tmp_path_factory.mktemp("plaza"))


@pytest.mark.parametrize("cls", [CrowdReplayScenario, DegradedTeleopScenario])
def test_beliefs_and_commands_are_blind_to_the_future_synthetic(plaza, cls):
    kw = dict(dropout=0.3) if cls is DegradedTeleopScenario else {}
    scen = cls(["zara1"], ConstantTurnHumanModel(), _robot(), stride=6, max_episodes_per_scene=8, **kw)
    scen.setup(RunContext(data_root=str(plaza)))
    specs = scen.episodes()
    assert len(specs) == 8
    assert scen.destinations["zara1"].num_destinations >= 2
    _check(scen, specs, expect_same=True)


@pytest.mark.parametrize("goal", ["destination_known", "recorded_future"])
def test_the_labelled_variants_do_see_the_future(plaza, goal):
    scen = CrowdReplayScenario(["zara1"], ConstantTurnHumanModel(), _robot(), stride=6, max_episodes_per_scene=4, robot_goal=goal)
    scen.setup(RunContext(data_root=str(plaza)))
    assert scen.oracle == (goal == "recorded_future")
    assert all(sp.info["robot_goal"] == goal for sp in scen.episodes())
    _check(scen, scen.episodes(), expect_same=False)


@pytest.mark.realdata
def test_beliefs_and_commands_are_blind_to_the_future_real_zara1():
    """The real recording with the shipped leave-one-scene-out human model."""
    human = HumanCheckpoint(str(REPO / "checkpoints" / "human_loo_zara1.pt"))
    scen = CrowdReplayScenario(["zara1"], human, _robot(), stride=10, max_episodes_per_scene=6)
    scen.setup(RunContext(data_root=str(find_data_root())))
    _check(scen, scen.episodes(), expect_same=True)


def test_destinations_are_learned_only_from_tracks_that_ended_before_the_evaluation_period(plaza):
    scen = CrowdReplayScenario(["zara1"], ConstantTurnHumanModel(), _robot(), stride=6, max_episodes_per_scene=4)
    scen.setup(RunContext(data_root=str(plaza)))
    grid = scen.tables[0].grid
    t_split = grid.t_first + scen.destination_split * (grid.pos.shape[0] - 1) * grid.step
    first_t0 = min(sp.info["t0"] for sp in CrowdReplayScenario.episodes(scen)) - (scen.obs_len - 1) * scen.dt
    assert first_t0 >= t_split - 1e-6  # no episode starts in the training split
    # rewriting every position after the split leaves the learned destinations unchanged
    from gsc_torch.data import load_scene, resample_track

    rec = load_scene("zara1", plaza)[0]
    from gsc_torch.evaluation.beliefs import learn_destinations

    train = [resample_track(tr, 0.4) for tr in rec.tracks.values() if float(tr.t[-1]) < t_split]
    centres, _ = learn_destinations(train, num_destinations=scen.num_destinations)
    assert torch.equal(centres, scen.destinations["zara1"].centres)


def test_gsc_eval_runs_on_a_csv_log(tmp_path, capsys):
    """A user's own log (a CSV at 10 Hz in millimetres) through the CLI, no ETH/UCY folder needed."""
    from gsc_torch.data import read_eth_ucy
    from gsc_torch.evaluation.cli import main

    root = write_plaza(tmp_path / "plaza", walkers=60)
    rec = read_eth_ucy(root / "eth_ucy" / "processed" / "crowds_zara01.txt", seconds_per_frame=0.04)
    lines = ["time,who,x_mm,y_mm"]
    for aid, tr in rec.tracks.items():
        for k in range(len(tr.t) - 1):
            for f in (0.0, 0.25, 0.5, 0.75):
                p = tr.xy[k] + f * (tr.xy[k + 1] - tr.xy[k])
                lines.append(f"{tr.t[k] + f * 0.4:.4f},{aid},{1000 * p[0]:.3f},{1000 * p[1]:.3f}")
    (tmp_path / "lab.csv").write_text("\n".join(lines) + "\n")
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"""
run_dir: {tmp_path / "run"}
progress: false
plots: false
scenarios:
  - class_path: gsc_torch.evaluation.CrowdReplayScenario
    init_args:
      scenes: []
      logs:
        - {{path: {tmp_path / "lab.csv"}, unit_scale: 0.001, reader: {{columns: {{t: time, agent: who, x: x_mm, y: y_mm}}}}}}
      stride: 6
      max_episodes_per_scene: 10
      human_model: {{class_path: gsc_torch.evaluation.ConstantTurnHumanModel}}
      robot_model:
        class_path: gsc_torch.models.RobotIntentModel
        init_args:
          planner: {{class_path: gsc_torch.models.HomotopyPlanner, init_args: {{num_candidates: 8, iterations: 10}}}}
arbiters:
  gsc: {{class_path: gsc_torch.GSCArbiter}}
  csc: {{class_path: gsc_torch.MixtureLinearBlendArbiter}}
""")
    assert main(["--config", str(cfg)]) == 0
    out = capsys.readouterr().out
    assert "| crowd_replay | lab | all | destinations | 10 (" in out
    bad = cfg.read_text().replace("unit_scale: 0.001", "unit_scale: 1.0")
    (tmp_path / "bad.yaml").write_text(bad.replace(str(tmp_path / "run"), str(tmp_path / "run2")))
    assert main(["--config", str(tmp_path / "bad.yaml")]) == 2
    assert "lab.csv: the median walking speed" in capsys.readouterr().err
