"""The README's "Your own data" walk-through end to end, on synthetic plazas written as a lab's
10 Hz millimetre CSV export: train with the shipped recipe, predict, evaluate with the shipped
config — the same files and commands a user runs, with smaller settings."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch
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
    gsc_train(
        [
            "fit",
            f"--config={REPO / 'training' / 'human_logs.yaml'}",
            "--data.test_logs=[day1]",
            "--model.lbfgs_max_iter=5",
            "--model.kmeans_restarts=1",
            "--trainer.logger=false",
            "--trainer.enable_progress_bar=false",
        ]
    )
    ckpt = tmp_path / "runs" / "human_logs" / "human_model.pt"
    model = HumanIntentModel.from_checkpoint(ckpt)
    card = ckpt.with_suffix(".md").read_text()
    assert "| day1 | day1.csv | day1 | test |" in card and "| Kalman filter" in card

    # 2. predict on the held-out log
    assert gsc_predict(
        [
            "--model",
            str(ckpt),
            "--log",
            "lab/day1.csv",
            "--unit_scale",
            "0.001",
            "--columns",
            "{t: stamp, agent: person, x: px_mm, y: py_mm}",
            "--max_gap",
            "0.45",
            "--out",
            "runs/pred/day1.ndjson",
            "--plot_agents",
            "[3]",
        ]
    ) in (0, None)
    lines = (tmp_path / "runs" / "pred" / "day1.ndjson").read_text().splitlines()
    first = json.loads(lines[0])
    assert len(lines) > 100 and first["horizon"] == model.horizon and (tmp_path / "runs" / "pred" / "agent_3.png").is_file()

    # 3. evaluate on it with the shipped config, pointed at this log
    cfg = yaml.safe_load((REPO / "configs" / "crowd_logs.yaml").read_text())
    sc = cfg["scenarios"][0]["init_args"]
    assert sc["human_model"]["init_args"]["path"] == "runs/human_logs/human_model.pt"
    sc["logs"][0]["path"] = "lab/day1.csv"
    sc["robot_model"]["init_args"]["checkpoint"] = str(REPO / sc["robot_model"]["init_args"]["checkpoint"])  # run from tmp_path
    sc["max_episodes_per_scene"] = 12
    cfg.update(progress=False, plots=False)
    (tmp_path / "eval.yaml").write_text(yaml.safe_dump(cfg))
    capsys.readouterr()
    assert gsc_eval(["--config", "eval.yaml"]) == 0
    assert "| crowd_replay | day1 | all | destinations | 12 (" in capsys.readouterr().out


# ------------------------------------------------------------------ obstacle maps and known destinations
def _plaza_scenario(root, **kw):
    from gsc_torch.evaluation import ConstantTurnHumanModel, CrowdReplayScenario
    from gsc_torch.models import HomotopyPlanner, RobotIntentModel

    log = {
        "path": str(root / "eth_ucy" / "processed" / "crowds_zara01.txt"),
        "format": "eth_ucy",
        "name": "plaza",
        "reader": {"seconds_per_frame": 0.04},
    }
    robot = RobotIntentModel(HomotopyPlanner(horizon=12, dt=0.4, max_speed=1.8, num_candidates=8, iterations=10), noise=0.0025)
    return CrowdReplayScenario([], ConstantTurnHumanModel(), robot, logs=[log], stride=6, max_episodes_per_scene=8, **kw)


def test_an_obstacle_map_reaches_the_robot_belief_and_the_metrics_and_known_destinations_replace_learned_ones(tmp_path):
    from gsc_torch.evaluation import RunContext
    from gsc_torch.evaluation.metrics import obstacle_clearance
    from gsc_torch.mixture import unflatten_trajectory

    root = write_plaza(tmp_path, walkers=40)
    free = _plaza_scenario(root)
    free.setup(RunContext())
    spec = free.episodes()[3]
    b0 = free.build([spec])
    assert b0.obstacles is None
    paths = unflatten_trajectory(b0.robot.loc)[0]  # K T 2
    best = paths[int(b0.robot.logits[0].argmax())]
    pillar = best[6].tolist()  # on the robot's preferred path, half a horizon ahead
    walled = _plaza_scenario(root, obstacles={"plaza": [[pillar[0], pillar[1], 0.4]]}, destinations={"plaza": [[0.0, 0.0], [9.0, 9.0]]})
    walled.setup(RunContext())
    b1 = walled.build([spec])
    assert torch.equal(b1.obstacles, torch.tensor([[pillar]], dtype=b1.obstacles.dtype)) and float(b1.obstacle_radii) == 0.4
    # every mode of the robot belief now passes the pillar; before, the best one went through it
    modes = unflatten_trajectory(b1.robot.loc)[0][torch.isfinite(b1.robot.logits[0])]
    assert float(obstacle_clearance(best[None], b1.obstacles, b1.obstacle_radii, platform_radius=0.0)) < 0
    assert (
        float(
            obstacle_clearance(
                modes, b1.obstacles.expand(len(modes), -1, -1), b1.obstacle_radii.expand(len(modes), -1), platform_radius=0.0
            ).min()
        )
        > 0
    )
    assert torch.equal(walled.destinations["plaza"].centres, torch.tensor([[0.0, 0.0], [9.0, 9.0]], dtype=torch.float64))
    assert free.destinations["plaza"].centres.shape[0] > 2


def test_obstacle_and_destination_settings_are_checked_by_name(tmp_path):
    from gsc_torch.evaluation import RunContext

    root = write_plaza(tmp_path, walkers=20)
    with pytest.raises(ValueError, match=r"obstacles\['plaza'\]: expected a non-empty list of finite \[x, y, r\]"):
        _plaza_scenario(root, obstacles={"plaza": [[1.0, 2.0]]})
    with pytest.raises(ValueError, match=r"obstacles\['plaza'\]: every radius must be > 0 m"):
        _plaza_scenario(root, obstacles={"plaza": [[1.0, 2.0, 0.0]]})
    with pytest.raises(ValueError, match=r"destinations\['plaza'\]: expected a non-empty list of finite \[x, y\]"):
        _plaza_scenario(root, destinations={"plaza": [[1.0, float("nan")]]})
    scen = _plaza_scenario(root, obstacles={"hall": [[1.0, 2.0, 0.3]]})
    with pytest.raises(ValueError, match=r"obstacles: \['hall'\] name no scene or log of this scenario; its scenes and logs: \['plaza'\]"):
        scen.setup(RunContext())


def test_a_robot_model_per_scene_dispatches_to_the_scenes_fitted_values(tmp_path):
    from gsc_torch.evaluation import ConstantTurnHumanModel, CrowdReplayScenario, LeaveOneSceneOutRobotModel, RunContext
    from gsc_torch.models import HomotopyPlanner, RobotIntentModel

    a, b = write_plaza(tmp_path / "a", walkers=30, seed=0), write_plaza(tmp_path / "b", walkers=30, seed=1)
    logs = [
        {
            "path": str(r / "eth_ucy" / "processed" / "crowds_zara01.txt"),
            "format": "eth_ucy",
            "name": n,
            "reader": {"seconds_per_frame": 0.04},
        }
        for r, n in ((a, "hall"), (b, "yard"))
    ]
    planner = HomotopyPlanner(horizon=12, dt=0.4, max_speed=1.8, num_candidates=8, iterations=10)
    ck = {"hall": str(REPO / "checkpoints" / "robot_loo_zara1.pt"), "yard": str(REPO / "checkpoints" / "robot_loo_eth.pt")}
    kw = dict(stride=6, max_episodes_per_scene=4)
    loo = CrowdReplayScenario([], ConstantTurnHumanModel(), LeaveOneSceneOutRobotModel(planner, ck), logs=logs, **kw)
    loo.setup(RunContext())
    specs = loo.episodes()
    got = loo.build(specs).robot
    for (scene, path), log in zip(ck.items(), logs):
        # the scene alone with its own model: the same planning batch, so the same belief bit for bit
        alone = CrowdReplayScenario([], ConstantTurnHumanModel(), RobotIntentModel(planner, checkpoint=path), logs=[log], **kw)
        alone.setup(RunContext())
        mine = alone.episodes()
        assert [sp.key for sp in mine] == [sp.key for sp in specs if sp.info["scene"] == scene]
        ref = alone.build(mine).robot
        rows = torch.tensor([i for i, sp in enumerate(specs) if sp.info["scene"] == scene])
        k = ref.num_components
        live = torch.isfinite(ref.logits)  # padded (-inf) components carry no mean
        assert torch.equal(got.logits[rows, :k], ref.logits) and torch.equal(got.loc[rows, :k][live], ref.loc[live])
    other = RobotIntentModel(planner, checkpoint=ck["yard"])
    assert not torch.equal(other.noise, RobotIntentModel(planner, checkpoint=ck["hall"]).noise)  # the two fits differ
    with pytest.raises(ValueError, match=r"no robot model for scene 'yard'; it has \['hall'\]"):
        half = CrowdReplayScenario([], ConstantTurnHumanModel(), LeaveOneSceneOutRobotModel(planner, {"hall": ck["hall"]}), logs=logs, **kw)
        half.setup(RunContext())
        half.build(half.episodes())
