"""Run folders that cannot mix, errors as one clear line, shards that balance, torchrun, SIGKILL."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gsc_torch import GSCArbiter, MixtureLinearBlendArbiter
from gsc_torch.evaluation import Evaluation, ObstacleForkScenario
from gsc_torch.evaluation.cli import main
from gsc_torch.evaluation.records import RunFolderError, RunLock

REPO = Path(__file__).resolve().parents[2]

FORK = """
run_dir: {run}
seeds: {seeds}
chunk_size: {chunk}
plots: false
progress: false
scenarios:
  - class_path: gsc_torch.evaluation.ObstacleForkScenario
    init_args: {{jitter: 0.3{extra}}}
arbiters:
  gsc: {{class_path: gsc_torch.GSCArbiter}}
  csc: {{class_path: gsc_torch.MixtureLinearBlendArbiter}}
baseline: csc
gsc: gsc
"""


def _cfg(tmp_path: Path, run: Path, seeds: int = 6, chunk: int = 2, extra: str = "", name: str = "c.yaml") -> str:
    p = tmp_path / name
    p.write_text(FORK.format(run=run, seeds=list(range(seeds)), chunk=chunk, extra=extra))
    return str(p)


def _records(run: Path) -> list[dict]:
    recs = [json.loads(line) for line in (run / "episodes.jsonl").read_text().splitlines()]
    for r in recs:
        r.pop("time_per_problem_s", None)
    return recs


def _ev(run: Path, **kw) -> Evaluation:
    return Evaluation(
        [ObstacleForkScenario(jitter=0.3)],
        {"gsc": GSCArbiter(), "csc": MixtureLinearBlendArbiter()},
        seeds=list(range(6)),
        run_dir=str(run),
        chunk_size=2,
        plots=False,
        progress=False,
        **kw,
    )


def test_a_second_run_on_a_locked_folder_refuses_at_once_naming_the_holder(tmp_path, capsys):
    run = tmp_path / "run"
    with RunLock(run):
        t = time.perf_counter()
        with pytest.raises(RunFolderError, match=rf"in use by gsc-eval pid {os.getpid()}"):
            _ev(run).run()
        assert time.perf_counter() - t < 30
        assert main(["--config", _cfg(tmp_path, run)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "in use" in err and "--run_dir" in err and "Traceback" not in err
    _ev(run).run()  # released: the folder works again


def test_every_fingerprint_part_refuses_a_resume(tmp_path, monkeypatch):
    import gsc_torch

    run = tmp_path / "run"
    ev = _ev(run)
    fp = ev.fingerprint()
    assert set(fp) == {"config", "files", "data", "version"}
    ev.run()
    # the package version
    monkeypatch.setattr(gsc_torch, "__version__", "9.9.9")
    with pytest.raises(RunFolderError, match="version changed"):
        _ev(run).run()
    monkeypatch.undo()
    # records without run.json
    (run / "run.json").unlink()
    with pytest.raises(RunFolderError, match="no run.json"):
        _ev(run).run()
    # a corrupt run.json
    (run / "run.json").write_text("{not json")
    with pytest.raises(RunFolderError, match="corrupt"):
        _ev(run).run()


def test_a_swapped_checkpoint_and_a_touched_data_file_refuse_a_resume(tmp_path):
    """The files a config names are hashed; data files read by a scenario are sized and dated."""
    ck = tmp_path / "model.pt"
    shutil.copy(REPO / "checkpoints" / "human_loo_zara1.pt", ck)
    run = tmp_path / "run"
    ev = _ev(run)
    ev.config = {"scenarios": "fork", "ckpt": str(ck)}
    fp = ev.fingerprint()
    assert str(ck) in fp["files"]
    ev.run()
    ck.write_bytes(ck.read_bytes() + b"\0")  # another model at the same path
    ev2 = _ev(run)
    ev2.config = {"scenarios": "fork", "ckpt": str(ck)}
    with pytest.raises(RunFolderError, match=r"files .*model\.pt.* changed"):
        ev2.run()

    class WithData(ObstacleForkScenario):
        def data_files(self):
            return [str(tmp_path / "log.csv")]

    (tmp_path / "log.csv").write_text("a")

    def mk():
        return Evaluation(
            [WithData(jitter=0.3)],
            {"gsc": GSCArbiter()},
            seeds=[0],
            run_dir=str(tmp_path / "r2"),  # noqa: E731
            plots=False,
            progress=False,
        )

    mk().run()
    (tmp_path / "log.csv").write_text("ab")
    with pytest.raises(RunFolderError, match="data .*log.csv.* changed"):
        mk().run()


@pytest.mark.parametrize("extra, key", [(", horizon: 0", "horizon"), (", human_sigma: -0.4", "human_sigma")])
def test_bad_values_are_one_line_naming_the_key(tmp_path, capsys, extra, key):
    code = main(["--config", _cfg(tmp_path, tmp_path / "run", extra=extra)])
    err = capsys.readouterr().err
    assert code == 2 and key in err and "Traceback" not in err and err.count("\n") == 1


def test_debug_flag_shows_the_traceback(tmp_path):
    with pytest.raises(ValueError, match="horizon"):
        main(["--config", _cfg(tmp_path, tmp_path / "run", extra=", horizon: 0"), "--debug"])


def test_read_only_run_folder_is_one_line(tmp_path, capsys):
    if os.geteuid() == 0:
        pytest.skip("root ignores file permissions")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        assert main(["--config", _cfg(tmp_path, ro / "run")]) == 2
    finally:
        ro.chmod(0o700)
    assert "--run_dir" in capsys.readouterr().err


def test_shards_balance_across_processes(tmp_path):
    ev = _ev(tmp_path / "run")
    ev.setup()
    chunks = ev.chunks()
    for world in (2, 3, 4):
        sizes = [sum(len(c[2]) for k, c in enumerate(chunks) if k % world == r) for r in range(world)]
        assert max(sizes) - min(sizes) <= ev.chunk_size


def test_sigkill_mid_run_loses_at_most_one_chunk_and_resumes_exactly(tmp_path):
    # enough chunks that the kill lands mid-run: a fork chunk takes milliseconds, so with few chunks
    # the whole run could finish between two polls of the loop below
    ref = tmp_path / "ref"
    assert main(["--config", _cfg(tmp_path, ref, seeds=80, chunk=2, name="ref.yaml")]) == 0
    run = tmp_path / "run"
    cfg = _cfg(tmp_path, run, seeds=80, chunk=2, name="run.yaml")
    p = subprocess.Popen(
        [sys.executable, "-m", "gsc_torch.evaluation.cli", "--config", cfg],
        cwd=str(tmp_path),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 120
    while time.time() < deadline and len(list((run / "records").glob("*.jsonl"))) < 3:
        time.sleep(0.005)
    p.send_signal(signal.SIGKILL)
    p.wait()
    kept = len(list((run / "records").glob("*.jsonl")))
    assert kept >= 3 and not (run / "episodes.jsonl").exists()
    assert main(["--config", cfg]) == 0  # the same command resumes (the dead holder's lock is gone)
    assert _records(run) == _records(ref)


@pytest.mark.skipif(
    shutil.which("torchrun") is None and not (Path(sys.executable).parent / "torchrun").exists(), reason="torchrun not installed"
)
def test_torchrun_two_processes_equal_one(tmp_path):
    one = tmp_path / "one"
    assert main(["--config", _cfg(tmp_path, one, seeds=10, chunk=2, name="one.yaml")]) == 0
    two = tmp_path / "two"
    cfg = _cfg(tmp_path, two, seeds=10, chunk=2, name="two.yaml")
    torchrun = shutil.which("torchrun") or str(Path(sys.executable).parent / "torchrun")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    out = subprocess.run(
        [torchrun, "--standalone", "--nproc_per_node", "2", "-m", "gsc_torch.evaluation.cli", "--config", cfg],
        cwd=str(tmp_path),
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert _records(two) == _records(one)
    assert out.stdout.count("paired on the same episodes") == 1  # rank 0 alone summarises
