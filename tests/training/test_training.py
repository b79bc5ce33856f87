"""Tests of the Lightning training of the human intent model: data module, module, CLI, DDP."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from gsc_torch.data import find_data_root
from gsc_torch.models import HumanIntentModel
from gsc_torch.models.human import mixture_nll, precompute
from gsc_torch.training import (
    ExportHumanModel,
    HumanIntentLightningModule,
    TrajectoryDataModule,
    main,
    mixture_metrics,
    train_human_model,
)

# Lightning 2.6 builds torch pytree LeafSpec objects, which torch 2.13 deprecates (FutureWarning).
pytestmark = pytest.mark.filterwarnings(r"ignore:`isinstance\(treespec, LeafSpec\)` is deprecated:FutureWarning")

REPO = Path(__file__).resolve().parents[2]
RECIPE_LOO = REPO / "training" / "human_loo.yaml"
RECIPE_ALL = REPO / "training" / "human_eth_ucy.yaml"
RECIPE_ROBOT_LOO = REPO / "training" / "robot_loo.yaml"
DATA = find_data_root()
needs_data = pytest.mark.realdata  # skipped without the recordings (tests/conftest.py)

QUIET = dict(enable_progress_bar=False)


@pytest.fixture(autouse=True)
def _plain_argv(monkeypatch: pytest.MonkeyPatch) -> None:
    # LightningCLI(args=...) warns when sys.argv (here: pytest's) also has arguments
    monkeypatch.setattr(sys, "argv", ["gsc-train"])


def test_synthetic_fit_in_process_and_export(tmp_path: Path) -> None:
    dm = TrajectoryDataModule(source="synthetic", synthetic_size=1200, test_scene=None)
    model, seconds = train_human_model(dm, max_epochs=2, trainer_kwargs=QUIET)
    hp = model.hyperparameters()
    assert all(bool(torch.isfinite(v).all()) for v in hp.values())
    assert bool((hp["kick_a"] > 0).all()) and bool((hp["kick_b"] > 0).all()) and bool(model.fitted)
    assert model.scene_goals == {}  # goal modes are off by default (num_goals=0)
    goals_dm = TrajectoryDataModule(source="synthetic", synthetic_size=600, test_scene=None)
    with_goals, _ = train_human_model(goals_dm, max_epochs=1, trainer_kwargs=QUIET, num_goals=4, lbfgs_max_iter=5)
    assert "synthetic" in with_goals.scene_goals and 0 < float(with_goals.goal_rate) < 1 and float(with_goals.kappa) > 0
    # the export callback writes the plain checkpoint at the end of fit
    import lightning.pytorch as pl

    module = HumanIntentLightningModule(lbfgs_max_iter=5)
    cb = ExportHumanModel()
    trainer = pl.Trainer(
        max_epochs=1,
        accelerator="cpu",
        devices=1,
        logger=False,
        enable_checkpointing=False,
        enable_model_summary=False,
        enable_progress_bar=False,
        num_sanity_val_steps=0,
        default_root_dir=tmp_path,
        callbacks=[cb],
    )
    trainer.fit(module, datamodule=dm)
    assert cb.last_path == tmp_path / "human_model.pt" and cb.last_path.is_file()
    loaded = HumanIntentModel.from_checkpoint(cb.last_path)
    assert torch.equal(loaded.offsets, module.model.offsets) and torch.equal(loaded.head_weight, module.model.head_weight)
    assert loaded.checkpoint_meta["train_windows"] == 1200


def test_loss_is_the_full_batch_mixture_nll_and_shards_add_up() -> None:
    dm = TrajectoryDataModule(source="synthetic", synthetic_size=600, test_scene=None)
    dm.setup("fit")
    module = HumanIntentLightningModule(lbfgs_max_iter=5)
    module.fit_statistics(dm)
    m = module.model
    with torch.no_grad():
        full = mixture_nll(m, precompute(m, dm.train_obs, dm.train_fut)).sum()
        # two shards (every other window): per-window terms, so the shard sums add up to the full one
        halves = sum(mixture_nll(m, precompute(m, dm.train_obs[r::2], dm.train_fut[r::2])).sum() for r in (0, 1))
        # and the training NLL is the model's own mixture density of the futures
        gm = HumanIntentModel(**{**m.config(), "prune_threshold": 0.0, "max_modes": m.num_modes + 1})  # every component
        gm.load_state_dict(m.state_dict())
        flat = torch.cat([dm.train_fut[..., 0], dm.train_fut[..., 1]], -1)
        ref = -gm.predict(dm.train_obs).log_prob(flat).sum()
    torch.testing.assert_close(halves, full)
    torch.testing.assert_close(full, ref, rtol=1e-9, atol=1e-6)


def test_ddp_two_processes_match_one(tmp_path: Path) -> None:
    """``strategy="ddp"`` on 2 CPU processes (gloo) gives the model of 1 process."""
    common = [
        "fit",
        "--config",
        str(RECIPE_LOO),
        "--data.source=synthetic",
        "--data.synthetic_size=1500",
        "--data.test_scene=null",
        "--trainer.max_epochs=2",
        "--trainer.enable_progress_bar=false",
        "--trainer.check_val_every_n_epoch=2",
        "--model.lbfgs_max_iter=10",
    ]
    one = tmp_path / "one"
    main(common + [f"--trainer.logger.init_args.save_dir={one}"])
    two = tmp_path / "two"
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    cmd = (
        [sys.executable, "-m", "gsc_torch.training.cli"]
        + common
        + [
            f"--trainer.logger.init_args.save_dir={two}",
            "--trainer.strategy=ddp",
            "--trainer.devices=2",
        ]
    )
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    a = HumanIntentModel.from_checkpoint(next(one.rglob("human_model.pt")))
    b = HumanIntentModel.from_checkpoint(next(two.rglob("human_model.pt")))
    assert b.checkpoint_meta["world_size"] == 2 and a.checkpoint_meta["world_size"] == 1
    torch.testing.assert_close(a.kernel.raw_q.detach(), b.kernel.raw_q.detach(), rtol=1e-9, atol=1e-12)  # fitted in setup, on every rank
    # the full-batch gradient is the same, so L-BFGS takes the same path (up to float round-off,
    # which it amplifies a little in flat directions): same parameters to 1e-3, same loss to 1e-6
    for k, v in a.hyperparameters().items():
        d = float((b.hyperparameters()[k] - v).abs().max())
        assert d < 1e-3 * max(1.0, float(v.abs().max())), (k, d)
    dm = TrajectoryDataModule(source="synthetic", synthetic_size=1500, test_scene=None)
    dm.setup("fit")
    with torch.no_grad():
        la, lb = (float(mixture_nll(m, precompute(m, dm.train_obs, dm.train_fut)).mean()) for m in (a, b))
    assert abs(la - lb) < 1e-6 * abs(la), (la, lb)


def test_print_config(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["fit", "--config", str(RECIPE_ALL), "--print_config"])
    assert e.value.code in (0, None)
    out = capsys.readouterr().out
    assert "gsc_torch.training.checkpoint.ExportHumanModel" in out and "test_scene: null" in out
    # the human model's settings live once, in the model (obs_len, horizon, dt linked from data)
    assert "class_path: gsc_torch.models.HumanIntentModel" in out and "num_modes: 5" in out
    model_part = out.split("\nmodel:\n", 1)[1].split("\ndata:\n", 1)[0]
    assert "obs_len" not in model_part and "horizon" not in model_part


def test_module_wraps_the_model_and_keeps_only_training_settings() -> None:
    model = HumanIntentModel(num_modes=3, horizon=10)
    module = HumanIntentLightningModule(model, lbfgs_max_iter=7)
    assert module.model is model
    assert dict(module.hparams) == {
        "num_goals": 0,
        "goal_radius": 2.0,
        "lbfgs_max_iter": 7,
        "kmeans_restarts": 3,
        "kmeans_weighting": "metres",
        "seed": 0,
    }
    dm = TrajectoryDataModule(source="synthetic", synthetic_size=300, test_scene=None, horizon=10)
    fitted, _ = train_human_model(dm, max_epochs=1, trainer_kwargs=QUIET, num_modes=3, lbfgs_max_iter=3)
    assert fitted.num_modes == 3 and fitted.horizon == 10  # model arguments by name, horizon from the data


def test_robot_recipe_parses(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["fit", "--config", str(RECIPE_ROBOT_LOO), "--print_config"])
    out = capsys.readouterr().out
    assert "gsc_torch.training.robot_module.RobotIntentLightningModule" in out and "ExportRobotModel" in out
    assert "max_problems: 500" in out and "test_scene: eth" in out


def _crowd_problems(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``n`` problems: start 0, goal 6 m ahead, one standing person near the straight line."""
    g = torch.Generator().manual_seed(seed)
    start = torch.zeros(n, 2, dtype=torch.float64)
    goal = torch.tensor([6.0, 0.0], dtype=torch.float64).expand(n, 2).clone()
    person = torch.stack([torch.full((n,), 3.0, dtype=torch.float64), 0.6 * torch.rand(n, generator=g, dtype=torch.float64) - 0.3], -1)
    return start, goal, person[:, None, None, :].expand(n, 12, 1, 2).clone()


def _anchored_residuals(times: torch.Tensor, n: int, ls: float, os_: float, noise: float, seed: int) -> torch.Tensor:
    from gsc_torch.models import rbf_time_covariance

    L = torch.linalg.cholesky(rbf_time_covariance(times, ls, os_, noise, condition_on_start=True))
    z = torch.randn(n, 2, times.shape[0], 1, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return (L @ z).squeeze(-1).transpose(1, 2)  # n T 2


def test_robot_module_recovers_known_parameters_on_synthetic_paths() -> None:
    from gsc_torch.models import HomotopyPlanner, RobotIntentModel
    from gsc_torch.training.robot_module import RobotIntentLightningModule, RobotProblems, _retime

    planner = HomotopyPlanner(horizon=12, dt=0.4, max_speed=1.8, num_candidates=8, iterations=10)
    module = RobotIntentLightningModule(RobotIntentModel(planner), batch_size=1000, seed=0)
    start, goal, crowd = _crowd_problems(500, seed=4)
    speed = torch.full((500,), 1.2, dtype=torch.float64)
    dummy = RobotProblems(start, goal, torch.zeros(500, 12, 2, dtype=torch.float64), crowd, speed, torch.zeros(500, dtype=torch.long))
    plan, _ = module._plan(dummy)  # the plan fit_robot will make (same seed, same batches)
    true_tau, ls, os_, noise = 0.3, 1.2, 0.02, 5e-4
    chosen = torch.multinomial(module.model.class_logits(plan, true_tau).exp(), 1, generator=torch.Generator().manual_seed(5)).squeeze(-1)
    path = plan.paths[torch.arange(500), chosen]
    future = _retime(path, start, speed, 0.4) + _anchored_residuals(planner.times, 500, ls, os_, noise, seed=6)
    module.problems = dummy._replace(future=future)
    fit = module.fit_robot()
    assert fit["matched_rate"] > 0.95
    assert abs(fit["lengthscale"] - ls) < 0.15 * ls and abs(fit["outputscale"] - os_) < 0.25 * os_, fit
    assert abs(fit["temperature"] - true_tau) < 0.3 * true_tau, fit


@needs_data
@pytest.mark.filterwarnings("ignore:`LightningModule.configure_optimizers` returned `None`:UserWarning")
def test_robot_cli_fit_writes_a_leave_one_scene_out_checkpoint(tmp_path: Path) -> None:
    from gsc_torch.models import RobotIntentModel

    main(
        [
            "fit",
            "--config",
            str(RECIPE_ROBOT_LOO),
            "--data.test_scene=hotel",
            "--model.init_args.max_problems=15",
            f"--trainer.logger.init_args.save_dir={tmp_path}",
        ]
    )
    path = next(tmp_path.rglob("robot_model.pt"))
    robot = RobotIntentModel(checkpoint=path)
    meta = robot.checkpoint_meta
    assert meta["test_scenes"] == ["hotel"] and "hotel" not in meta["train_scenes"]
    assert meta["fit"]["problems"] == 15 * len(meta["train_scenes"])
    assert 0 < float(robot.temperature) and 0 < float(robot.noise) < float(robot.outputscale)
    assert "robot_lengthscale" in (path.parent / "metrics.csv").read_text()


@pytest.mark.parametrize("scene", ["eth", "hotel", "univ", "zara1", "zara2"])
def test_shipped_robot_checkpoints_never_saw_their_test_scene(scene: str) -> None:
    from gsc_torch.models.robot_checkpoint import read_robot_checkpoint

    data = read_robot_checkpoint(REPO / "checkpoints" / f"robot_loo_{scene}.pt")
    assert data["meta"]["test_scenes"] == [scene] and scene not in data["meta"]["train_scenes"]
    assert data["planner"]["horizon"] == 12 and data["planner"]["dt"] == 0.4
    full = read_robot_checkpoint(REPO / "checkpoints" / "robot_eth_ucy.pt")
    assert full["meta"]["test_scenes"] == []


@needs_data
def test_leave_one_scene_out_split() -> None:
    dm = TrajectoryDataModule(test_scene="hotel")
    assert dm.split_scenes() == (["eth", "univ", "zara1", "zara2", "zara3", "uni_examples"], ["hotel"])
    dm.setup("fit")
    assert dm.train is not None and dm.test is not None
    assert dm.test.scenes == ["hotel"] and "hotel" not in dm.train.scenes
    assert dm.train.obs.shape[1:] == (8, 2) and dm.train.fut.shape[1:] == (12, 2)
    assert set(dm.scene_endpoints) == set(dm.train.scenes)
    batch = next(iter(dm.train_dataloader()))
    assert int(batch["num_windows"]) == len(dm.train) == batch["obs"].shape[0]


@needs_data
def test_real_data_tiny_split_beats_the_kalman_filter() -> None:
    from gsc_torch.models import KalmanFilterCV

    dm = TrajectoryDataModule(test_scene="univ", max_train_windows=4000, max_eval_windows=8000)
    model, seconds = train_human_model(dm, max_epochs=1, trainer_kwargs=QUIET, lbfgs_max_iter=30)
    assert dm.test is not None and dm.train is not None
    kf = KalmanFilterCV(dt=dm.dt)
    kf.fit(dm.train.obs, dm.train.fut)
    with torch.no_grad():
        m = mixture_metrics(model.predict(dm.test.obs), dm.test.fut)
        k = mixture_metrics(kf.predict(dm.test.obs), dm.test.fut)
    # the learned mixture explains unseen futures better than the fitted filter, and its modes differ
    assert float(m["nll"].mean()) < float(k["nll"].mean()), (float(m["nll"].mean()), float(k["nll"].mean()))
    assert float(m["ade"].mean()) < 1.02 * float(k["ade"].mean())
    assert float(m["min_ade"].mean()) < 0.95 * float(m["ade"].mean())
    assert bool(torch.isfinite(m["nll"]).all())


@needs_data
def test_cli_fit_end_to_end_writes_checkpoint(tmp_path: Path) -> None:
    main(
        [
            "fit",
            "--config",
            str(RECIPE_LOO),
            "--trainer.max_epochs=1",
            "--trainer.enable_progress_bar=false",
            "--trainer.check_val_every_n_epoch=1",
            "--data.test_scene=zara1",
            "--data.max_train_windows=3000",
            "--data.max_eval_windows=1000",
            f"--trainer.logger.init_args.save_dir={tmp_path}",
        ]
    )
    run = next(tmp_path.rglob("human_model.pt")).parent
    assert (run / "config.yaml").is_file() and (run / "metrics.csv").is_file()
    assert list((run / "checkpoints").glob("*.ckpt"))
    model = HumanIntentModel.from_checkpoint(run / "human_model.pt")
    assert model.checkpoint_meta["test_scenes"] == ["zara1"]
    assert model.scene_goals == {}
    assert "val_min_ade" in (run / "metrics.csv").read_text()


def test_lightning_fit_with_the_standing_regime_keeps_the_modes_and_fits_the_regime() -> None:
    dm = TrajectoryDataModule(source="synthetic", synthetic_size=400, test_scene=None)
    plain, _ = train_human_model(dm, max_epochs=1, trainer_kwargs=QUIET, lbfgs_max_iter=10, stationary=False)
    standing, _ = train_human_model(dm, max_epochs=1, trainer_kwargs=QUIET, lbfgs_max_iter=10)
    for a, b in zip(plain.mode_parameters(), standing.mode_parameters()):
        assert torch.equal(a, b)  # the regime is fitted after the modes and does not move them
    hp = standing.hyperparameters()
    assert float(hp["stationary_bias"]) != -1.0 and float(hp["stationary_temperature"]) != 1.0  # moved from the initial values
    flat = torch.cat([dm.train.fut[..., 0], dm.train.fut[..., 1]], -1)
    nll = [float(-m.predict(dm.train.obs).log_prob(flat).mean()) for m in (plain, standing)]
    assert nll[1] < nll[0]
