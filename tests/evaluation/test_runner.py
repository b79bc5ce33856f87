"""The run: CLI on the shipped Fig. 5 config, resume after a kill, several processes, bad configs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gsc_torch import GSCArbiter, MixtureLinearBlendArbiter, SwitchingArbiter
from gsc_torch.evaluation import Evaluation, ObstacleForkScenario, RecordStore
from gsc_torch.evaluation.cli import main

REPO = Path(__file__).resolve().parents[2]
TIMING = {"time_per_problem_s"}  # measured, not reproducible


def _strip(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in records]


def _fork_eval(run_dir: Path, **kw) -> Evaluation:
    """10 jittered Fig. 5 episodes in chunks of 3 (4 chunks)."""
    return Evaluation(
        [ObstacleForkScenario(jitter=0.3)],
        {"gsc": GSCArbiter(), "csc": MixtureLinearBlendArbiter(), "switch": SwitchingArbiter()},
        seeds=list(range(10)),
        run_dir=str(run_dir),
        chunk_size=3,
        plots=False,
        progress=False,
        **kw,
    )


def test_cli_fig5_config_end_to_end(tmp_path, capsys):
    run = tmp_path / "fig5"
    assert main(["--config", str(REPO / "configs" / "fig5.yaml"), "--run_dir", str(run), "--timing_repeats", "1"]) == 0
    out = capsys.readouterr().out
    assert "paired on the same episodes" in out and "| fig5 | fork | all | – | 1 (1) | 100.0 | 0.0 |" in out  # CSC fails, GSC not
    for f in (
        "config.yaml",
        "episodes.jsonl",
        "summary.md",
        "summary.json",
        "run.json",
        "plots/scene_fig5_0.png",
        "plots/metrics_fig5.png",
    ):
        assert (run / f).is_file(), f
    assert (run / "plots" / "scene_fig5_0.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    recs = {r["arbiter"]: r for r in map(json.loads, (run / "episodes.jsonl").read_text().splitlines())}
    assert not recs["gsc"]["collision"] and recs["csc_mixture_blend"]["collision"]
    import yaml

    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["arbiters"]["gsc"]["class_path"] == "gsc_torch.GSCArbiter" and cfg["metrics"]["person_radius"] == 0.35


def test_print_config(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--config", str(REPO / "configs" / "irreconcilable.yaml"), "--print_config"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "human_weights:" in out and "agreement_level: 0.0001" in out


def test_resume_after_kill_loses_and_duplicates_nothing(tmp_path, monkeypatch):
    ref = _fork_eval(tmp_path / "ref").run()["records"]

    calls = {"n": 0}
    real = Evaluation.run_chunk

    def dying(self, scenario, specs):
        if calls["n"] == 2:
            raise KeyboardInterrupt("killed")  # the process dies after two chunks
        calls["n"] += 1
        return real(self, scenario, specs)

    monkeypatch.setattr(Evaluation, "run_chunk", dying)
    run = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        _fork_eval(run).run()
    assert len(list((run / "records").glob("*.jsonl"))) == 2
    (run / "records" / ".fig5.000002.jsonl.999.tmp").write_text('{"id": "torn')  # a torn write

    monkeypatch.setattr(Evaluation, "run_chunk", real)
    done = []
    monkeypatch.setattr(RecordStore, "write_chunk", lambda self, s, i, r, _w=RecordStore.write_chunk: done.append(i) or _w(self, s, i, r))
    recs = _fork_eval(run).run()["records"]
    assert done == [2, 3]  # only the missing chunks are computed
    ids = [r["id"] for r in recs]
    assert len(ids) == len(set(ids)) == 10 * 4  # 10 episodes x (3 arbiters + human reference)
    assert _strip(recs) == _strip(ref)
    assert not list((run / "records").glob(".*.tmp"))


def test_resume_refuses_another_config(tmp_path):
    _fork_eval(tmp_path / "run").run()
    ev = Evaluation(
        [ObstacleForkScenario(jitter=0.5)], {"gsc": GSCArbiter()}, seeds=[0], run_dir=str(tmp_path / "run"), plots=False, progress=False
    )
    with pytest.raises(RuntimeError, match="another run: config changed"):
        ev.run()


def test_two_processes_give_the_records_of_one(tmp_path):
    one = _fork_eval(tmp_path / "one").run()["records"]
    two = _fork_eval(tmp_path / "two", num_processes=2).run()["records"]
    assert _strip(two) == _strip(one)


def _write(tmp_path: Path, text: str) -> str:
    p = tmp_path / "c.yaml"
    p.write_text(text)
    return str(p)


BASE = """
run_dir: {run}
scenarios:
  - class_path: gsc_torch.evaluation.ObstacleForkScenario
arbiters:
  gsc: {{class_path: gsc_torch.GSCArbiter}}
"""


@pytest.mark.parametrize(
    "extra, message",
    [
        ("chunk_sise: 3", "chunk_sise"),  # unknown key
        ("chunk_size: many", "chunk_size"),  # wrong type
        ("metrics: {person_radius: -1}", "person_radius"),
    ],
)
def test_bad_config_names_the_key(tmp_path, capsys, extra, message):
    cfg = _write(tmp_path, BASE.format(run=tmp_path / "r") + extra + "\n")
    try:
        code = main(["--config", cfg])
    except SystemExit as e:
        code = e.code
    assert code != 0
    assert message in capsys.readouterr().err


def test_bad_scenario_argument_names_it(tmp_path, capsys):
    cfg = _write(
        tmp_path,
        BASE.format(run=tmp_path / "r").replace("ObstacleForkScenario", "ObstacleForkScenario\n    init_args: {humn_weights: [0.8, 0.2]}"),
    )
    with pytest.raises(SystemExit):
        main(["--config", cfg])
    assert "humn_weights" in capsys.readouterr().err


def test_missing_data_folder_is_a_clear_error(tmp_path, capsys):
    cfg = _write(
        tmp_path,
        f"""
run_dir: {tmp_path / "r"}
data_root: {tmp_path / "no_data_here"}
scenarios:
  - class_path: gsc_torch.evaluation.CrowdReplayScenario
    init_args:
      scenes: [zara1]
      human_model: {{class_path: gsc_torch.evaluation.ConstantTurnHumanModel}}
      robot_model: {{class_path: gsc_torch.evaluation.DetourRobotModel}}
arbiters:
  gsc: {{class_path: gsc_torch.GSCArbiter}}
""",
    )
    assert main(["--config", cfg]) == 2
    err = capsys.readouterr().err
    assert "data_root=" in err and "no_data_here" in err and "eth_ucy" in err
