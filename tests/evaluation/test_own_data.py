"""The README's "Your own data" walk-through end to end, on synthetic plazas written as a lab's
10 Hz millimetre CSV export: train with the shipped recipe, predict, evaluate with the shipped
config — the same files and commands a user runs, with smaller settings."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import yaml

from gsc_torch.data import read_eth_ucy

from .plaza import write_plaza

REPO = Path(__file__).resolve().parents[2]

# Lightning 2.6 builds torch pytree LeafSpec objects, which torch 2.13 deprecates (FutureWarning).
pytestmark = pytest.mark.filterwarnings(r"ignore:`isinstance\(treespec, LeafSpec\)` is deprecated:FutureWarning")


def _lab_csv_module():
    spec = importlib.util.spec_from_file_location("lab_csv", REPO / "benchmarks" / "lab_csv.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_readme_own_data_walkthrough(tmp_path, monkeypatch, capsys):
    from gsc_torch.evaluation.cli import main as gsc_eval
    from gsc_torch.evaluation.predict import main as gsc_predict
    from gsc_torch.models import HumanIntentModel
    from gsc_torch.training.cli import main as gsc_train

    lab = tmp_path / "lab"
    lab.mkdir()
    write_lab_csv = _lab_csv_module().write_lab_csv
    for k in range(2):
        root = write_plaza(tmp_path / f"plaza{k}", walkers=40, seed=k)
        rec = read_eth_ucy(root / "eth_ucy" / "processed" / "crowds_zara01.txt", seconds_per_frame=0.04, name=f"day{k}")
        assert write_lab_csv(rec, lab / f"day{k}.csv") > 1000
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("sys.argv", ["gsc-train"])

    # 1. train with the shipped recipe (its logs: lab/*.csv with the lab's columns and millimetres)
    gsc_train(["fit", f"--config={REPO / 'training' / 'human_logs.yaml'}", "--data.test_logs=[day1]",
               "--model.lbfgs_max_iter=5", "--model.kmeans_restarts=1", "--trainer.logger=false", "--trainer.enable_progress_bar=false"])
    ckpt = tmp_path / "runs" / "human_logs" / "human_model.pt"
    model = HumanIntentModel.from_checkpoint(ckpt)
    card = ckpt.with_suffix(".md").read_text()
    assert "| day1 | day1.csv | day1 | test |" in card and "| Kalman filter" in card

    # 2. predict on the held-out log
    assert gsc_predict(["--model", str(ckpt), "--log", "lab/day1.csv", "--unit_scale", "0.001",
                        "--columns", "{t: stamp, agent: person, x: px_mm, y: py_mm}", "--max_gap", "0.45",
                        "--out", "runs/pred/day1.ndjson", "--plot_agents", "[3]"]) in (0, None)
    lines = (tmp_path / "runs" / "pred" / "day1.ndjson").read_text().splitlines()
    first = json.loads(lines[0])
    assert len(lines) > 100 and first["horizon"] == model.horizon and (tmp_path / "runs" / "pred" / "agent_3.png").is_file()

    # 3. evaluate on it with the shipped config, pointed at this log
    cfg = yaml.safe_load((REPO / "configs" / "crowd_logs.yaml").read_text())
    sc = cfg["scenarios"][0]["init_args"]
    assert sc["human_model"]["init_args"]["path"] == "runs/human_logs/human_model.pt"
    sc["logs"][0]["path"] = "lab/day1.csv"
    sc["max_episodes_per_scene"] = 12
    cfg.update(progress=False, plots=False)
    (tmp_path / "eval.yaml").write_text(yaml.safe_dump(cfg))
    capsys.readouterr()
    assert gsc_eval(["--config", "eval.yaml"]) == 0
    assert "| crowd_replay | day1 | all | destinations | 12 (" in capsys.readouterr().out
