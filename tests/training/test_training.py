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
from gsc_torch.training import (
    ExportHumanModel,
    HumanIntentLightningModule,
    TrajectoryDataModule,
    constant_velocity,
    fit_human_model,
    main,
    mixture_metrics,
)

# Lightning 2.6 builds torch pytree LeafSpec objects, which torch 2.13 deprecates (FutureWarning).
pytestmark = pytest.mark.filterwarnings(r"ignore:`isinstance\(treespec, LeafSpec\)` is deprecated:FutureWarning")

REPO = Path(__file__).resolve().parents[2]
RECIPE_LOO = REPO / "training" / "human_loo.yaml"
RECIPE_ALL = REPO / "training" / "human_eth_ucy.yaml"
DATA = find_data_root()
needs_data = pytest.mark.skipif(DATA is None, reason="ETH/UCY data not found: set GSC_DATA_ROOT")

QUIET = dict(enable_progress_bar=False)


@pytest.fixture(autouse=True)
def _plain_argv(monkeypatch: pytest.MonkeyPatch) -> None:
    # LightningCLI(args=...) warns when sys.argv (here: pytest's) also has arguments
    monkeypatch.setattr(sys, "argv", ["gsc-train"])


def test_synthetic_fit_in_process_and_export(tmp_path: Path) -> None:
    dm = TrajectoryDataModule(source="synthetic", synthetic_size=1200, test_scene=None)
    model, seconds = fit_human_model(dm, max_epochs=2, trainer_kwargs=QUIET)
    hp = model.hyperparameters()
    assert all(bool(torch.isfinite(v).all()) and bool((v > 0).all()) for v in hp.values())
    assert "synthetic" in model.scene_goals and 0 < float(model.goal_rate) < 1 and float(model.kappa) > 0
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
    assert torch.equal(loaded.offsets, module.model.offsets)
    assert loaded.checkpoint_meta["train_windows"] == 1200


def test_loss_is_full_batch_marginal_likelihood() -> None:
    dm = TrajectoryDataModule(source="synthetic", synthetic_size=600, test_scene=None)
    dm.setup("fit")
    module = HumanIntentLightningModule()
    module.fit_statistics(dm)
    S, c = module.model.residual_statistics(dm.train_obs, dm.train_fut)
    full = module.model.marginal_log_likelihood(S, c).sum()
    # two shards (every other window): statistics add up, so the shard losses add up to the full one
    parts = [module.model.residual_statistics(dm.train_obs[r::2], dm.train_fut[r::2]) for r in (0, 1)]
    torch.testing.assert_close(parts[0][0] + parts[1][0], S)
    halves = sum(module.model.marginal_log_likelihood(*p).sum() for p in parts)
    torch.testing.assert_close(halves, full)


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
    ]
    one = tmp_path / "one"
    main(common + [f"--trainer.logger.init_args.save_dir={one}"])
    two = tmp_path / "two"
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    cmd = [sys.executable, "-m", "gsc_torch.training.cli"] + common + [
        f"--trainer.logger.init_args.save_dir={two}",
        "--trainer.strategy=ddp",
        "--trainer.devices=2",
    ]
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    a = HumanIntentModel.from_checkpoint(next(one.rglob("human_model.pt")))
    b = HumanIntentModel.from_checkpoint(next(two.rglob("human_model.pt")))
    assert b.checkpoint_meta["world_size"] == 2 and a.checkpoint_meta["world_size"] == 1
    assert torch.equal(a.offsets, b.offsets) and torch.equal(a.log_prior, b.log_prior)
    for k, v in a.hyperparameters().items():
        torch.testing.assert_close(b.hyperparameters()[k], v, rtol=1e-5, atol=1e-8, msg=k)


def test_print_config(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["fit", "--config", str(RECIPE_ALL), "--print_config"])
    assert e.value.code in (0, None)
    out = capsys.readouterr().out
    assert "gsc_torch.training.checkpoint.ExportHumanModel" in out and "test_scene: null" in out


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
def test_real_data_tiny_split_beats_constant_velocity() -> None:
    dm = TrajectoryDataModule(test_scene="univ", max_train_windows=4000, max_eval_windows=8000)
    model, seconds = fit_human_model(dm, max_epochs=1, trainer_kwargs=QUIET)
    assert dm.test is not None
    with torch.no_grad():
        m = mixture_metrics(model.predict(dm.test.obs), dm.test.fut)
    cv = (constant_velocity(dm.test.obs, 12) - dm.test.fut).norm(dim=-1)
    assert float(m["ade"].mean()) < float(cv.mean()), (float(m["ade"].mean()), float(cv.mean()))
    assert float(m["min_ade"].mean()) < 0.8 * float(cv.mean())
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
    assert "zara1" not in model.scene_goals and "univ" in model.scene_goals
    assert "val_min_ade" in (run / "metrics.csv").read_text()
