"""Training from a user's own logs: the same windows and the same fitted model as from the native
files, the splits, the generated model card, and every mismatch a clear message naming the file."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from gsc_torch.data import LogSpec, RecordingWarning, find_data_root, load_scene
from gsc_torch.training import TrajectoryDataModule, train_human_model

from ..conversions import as_trajnetpp, zara_as_lab_csv

# Lightning 2.6 builds torch pytree LeafSpec objects, which torch 2.13 deprecates (FutureWarning).
pytestmark = pytest.mark.filterwarnings(r"ignore:`isinstance\(treespec, LeafSpec\)` is deprecated:FutureWarning")

needs_data = pytest.mark.skipif(find_data_root() is None, reason="ETH/UCY data not found: set GSC_DATA_ROOT")

LAB_COLUMNS = {"t": "stamp", "agent": "person", "x": "px_mm", "y": "py_mm"}


def _csv_log(path, t, xy, agents, header="t,agent,x,y"):
    with open(path, "w") as f:
        f.write(header + "\n")
        for ti, a, (x, y) in zip(t, agents, xy):
            f.write(f"{ti:.4f},{a},{x:.5f},{y:.5f}\n")


def _walkers(n: int, duration: float, rate: float, speed: float = 1.2, seed: int = 0):
    """``n`` people walking straight lines with a little wobble, sampled at ``rate`` Hz."""
    rng = np.random.default_rng(seed)
    rows_t, rows_a, rows_xy = [], [], []
    for i in range(n):
        start = rng.uniform(0, 5)
        t = np.arange(start, start + duration, 1.0 / rate)
        h = rng.uniform(0, 2 * np.pi)
        d = np.stack([np.cos(h), np.sin(h)])
        xy = rng.uniform(-5, 5, 2) + speed * (t - start)[:, None] * d + 0.05 * np.sin(t)[:, None]
        rows_t += list(t)
        rows_a += [f"p{i}"] * len(t)
        rows_xy += list(xy)
    order = np.argsort(rows_t, kind="stable")
    return np.asarray(rows_t)[order], [rows_a[k] for k in order], np.asarray(rows_xy)[order]


@pytest.fixture(scope="module")
def lab_logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("lab")
    for k in range(3):
        t, a, xy = _walkers(6, 20.0, 10.0, seed=k)
        _csv_log(d / f"day{k}.csv", t, xy, a)
    return d


# ------------------------------------------------------------------ the native files, converted
@needs_data
@pytest.mark.parametrize("fmt", ["csv_10hz_mm", "trajnetpp"])
def test_a_converted_recording_trains_on_the_native_windows_and_fits_the_native_model(tmp_path, fmt):
    rec = load_scene("zara1")[0]
    if fmt == "csv_10hz_mm":
        path = tmp_path / "lab.csv"
        zara_as_lab_csv(path, rec)
        spec = LogSpec(path=str(path), unit_scale=0.001, reader={"columns": LAB_COLUMNS})
    else:
        path = tmp_path / "zara1.ndjson"
        as_trajnetpp(path, rec)
        spec = LogSpec(path=str(path))
    native = TrajectoryDataModule(test_scene=None, train_scenes=["zara1"])
    mine = TrajectoryDataModule(logs=[spec], max_gap=0.45)  # bridge nothing: the native windows break at every gap
    native.setup()
    mine.setup()
    assert len(native.train) > 2000 and len(mine.train) == len(native.train)
    # the same windows in the same order (positions to the CSV's micrometre), so the same fitted model
    assert torch.allclose(mine.train.obs, native.train.obs, atol=1e-6, rtol=0)
    assert torch.allclose(mine.train.fut, native.train.fut, atol=1e-6, rtol=0)
    assert torch.allclose(mine.train.track_end, native.train.track_end, atol=1e-6, rtol=0)
    kw = dict(max_epochs=1, lbfgs_max_iter=15, kmeans_restarts=1)
    m_native, _ = train_human_model(native, **kw)
    m_mine, _ = train_human_model(mine, **kw)
    sa, sb = m_native.state_dict(), m_mine.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.allclose(sa[k].to(torch.float64), sb[k].to(torch.float64), rtol=1e-5, atol=1e-7), k
    obs = native.train.obs[::97]
    assert torch.allclose(m_native.predict(obs).loc, m_mine.predict(obs).loc, atol=1e-5)


# ------------------------------------------------------------------ splits
def test_leave_one_recording_out_and_given_lists(lab_logs):
    spec = LogSpec(path=str(lab_logs / "*.csv"))
    dm = TrajectoryDataModule(logs=[spec], test_logs=["day1"], horizon=6)
    dm.setup()
    roles = {r["name"]: r["split"] for r in dm.recordings}
    assert roles == {"day0": "train", "day1": "test", "day2": "train"}
    per = {r["name"]: r["windows"] for r in dm.recordings}
    assert len(dm.train) == per["day0"] + per["day2"] and len(dm.test) == per["day1"] > 0
    assert dm.train.scenes == ["day0", "day2"] and set(dm.scene_endpoints) == {"day0", "day2"}
    lists = TrajectoryDataModule(logs=[spec], split="lists", train_logs=["day0"], test_logs=["day2"], horizon=6)
    lists.setup()
    assert {r["name"]: r["split"] for r in lists.recordings} == {"day0": "train", "day1": "unused", "day2": "test"}
    assert len(lists.train) == per["day0"] and len(lists.test) == per["day2"]
    # a glob spec with a name is one group of recordings: patterns match the group too
    grouped = TrajectoryDataModule(
        logs=[LogSpec(path=str(lab_logs / "day[01].csv"), name="week1"), str(lab_logs / "day2.csv")], test_logs=["week1"], horizon=6
    )
    grouped.setup()
    assert {r["name"]: r["split"] for r in grouped.recordings} == {"week1/day0": "test", "week1/day1": "test", "day2": "train"}


def test_time_split_holds_out_the_end_of_every_recording_and_no_window_straddles_the_cut(lab_logs):
    dm = TrajectoryDataModule(logs=[str(lab_logs / "*.csv")], split="time", test_fraction=0.25, horizon=6)
    dm.setup()
    total = sum(r["windows"] for r in dm.recordings)
    assert all(r["split"] == "time" and r["train_windows"] > 0 and r["test_windows"] > 0 for r in dm.recordings)
    assert len(dm.train) + len(dm.test) + dm.dropped_at_cut == total and dm.dropped_at_cut > 0
    # recompute the cut from the files: every training window ends before it, every test window starts after it
    from gsc_torch.data import extract_windows, load_logs

    for (rec, _), r in zip(load_logs([LogSpec(path=str(lab_logs / "*.csv"))], 0.4), dm.recordings):
        w = extract_windows(rec, 8, 6, 0.4)
        t_min = min(tr.t[0] for tr in rec.tracks.values())
        t_max = max(tr.t[-1] for tr in rec.tracks.values())
        cut = t_min + 0.75 * (t_max - t_min)
        ends, starts = w.t0 + 6 * 0.4, w.t0 - 7 * 0.4
        assert int((ends <= cut + 1e-9).sum()) == r["train_windows"] and int((starts >= cut - 1e-9).sum()) == r["test_windows"]


# ------------------------------------------------------------------ what a user must be told
def test_mismatches_are_clear_errors_or_warnings_naming_the_file(tmp_path, lab_logs):
    t, a, xy = _walkers(4, 20.0, 30.0)
    _csv_log(tmp_path / "cam30hz.csv", t, xy, a)
    with pytest.raises(ValueError, match=r"cam30hz\.csv: samples are 0\.0333 s apart but dt is 0\.4 s and resample is off"):
        TrajectoryDataModule(logs=[{"path": str(tmp_path / "cam30hz.csv"), "resample": False}]).setup()
    _csv_log(tmp_path / "mm.csv", t, 1000 * xy, a)
    with pytest.raises(ValueError, match=r"mm\.csv: the median walking speed is 1,\d{3}\.\d m/s.*unit_scale=0\.001"):
        TrajectoryDataModule(logs=[str(tmp_path / "mm.csv")]).setup()
    ts, as_, xys = _walkers(3, 3.0, 10.0)  # 3 s tracks: shorter than one 8 + 12 window (7.6 s)
    _csv_log(tmp_path / "short.csv", ts, xys, as_)
    with pytest.warns(RecordingWarning, match=r"short\.csv: no track lasts one window"):
        dm = TrajectoryDataModule(logs=[str(tmp_path / "short.csv"), str(lab_logs / "day0.csv")])
        dm.setup()
    assert {r["name"]: r["windows"] for r in dm.recordings}["short"] == 0 and len(dm.train) > 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingWarning)
        with pytest.raises(ValueError, match=r"no training windows of 20 points.*short\.csv: 3 tracks, 0 windows"):
            TrajectoryDataModule(logs=[str(tmp_path / "short.csv")]).setup()
    spec = str(lab_logs / "*.csv")
    with pytest.raises(ValueError, match=r"test_logs: 'day9' matches no recording; recordings: \['day0', 'day1', 'day2'\]"):
        TrajectoryDataModule(logs=[spec], test_logs=["day9"]).setup()
    with pytest.raises(ValueError, match="in both the training and the test patterns"):
        TrajectoryDataModule(logs=[spec], split="lists", train_logs=["day*"], test_logs=["day1"]).setup()
    with pytest.raises(ValueError, match="split 'lists' needs both"):
        TrajectoryDataModule(logs=[spec], split="lists", test_logs=["day1"])
    with pytest.raises(ValueError, match=r"test_fraction must be in \(0, 1\)"):
        TrajectoryDataModule(logs=[spec], split="time", test_fraction=1.0)
    with pytest.raises(ValueError, match=r"data.logs\[0\]: unknown key\(s\) \['unit'\]"):
        TrajectoryDataModule(logs=[{"path": spec, "unit": 0.001}])
    with pytest.raises(FileNotFoundError, match="no file matches"):
        TrajectoryDataModule(logs=[str(tmp_path / "none*.csv")]).setup()


# ------------------------------------------------------------------ gsc-train fit --data.logs, the card
def test_gsc_train_fit_on_logs_writes_the_checkpoint_and_a_model_card(lab_logs, tmp_path, monkeypatch):
    from gsc_torch.models import HumanIntentModel
    from gsc_torch.training import build_cli

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("sys.argv", ["gsc-train"])
    monkeypatch.setenv(
        "JSONARGPARSE_DEPRECATION_WARNINGS", "off"
    )  # as gsc-train's main() sets it  # LightningCLI(args=...) warns when sys.argv has pytest's arguments
    out = tmp_path / "model.pt"
    recipe = Path(__file__).resolve().parents[2] / "training" / "human_logs.yaml"
    build_cli(
        [
            "fit",
            f"--config={recipe}",
            f"--data.logs=[{{path: {lab_logs}/*.csv}}]",
            "--data.test_logs=[day2]",
            "--data.horizon=6",
            "--trainer.logger=false",
            "--trainer.enable_progress_bar=false",
            f"--trainer.callbacks.path={out}",
            "--model.lbfgs_max_iter=5",
            "--model.kmeans_restarts=1",
        ]
    )
    model = HumanIntentModel.from_checkpoint(out)
    assert model.horizon == 6
    card = out.with_suffix(".md").read_text()
    for needle in (
        "Source `logs`",
        "Split: `leave_one_out`, leave out ['day2']",
        "| day0 |",
        "| day2 |",
        "| this model (most likely mode) |",
        "| Kalman filter",
        "| constant velocity |",
    ):
        assert needle in card, needle
    meta = torch.load(out, weights_only=True)["meta"]
    assert meta["source"] == "logs" and [r["split"] for r in meta["recordings"]] == ["train", "train", "test"]
    # the card's figures are the model's own on the held-out recording
    dm = TrajectoryDataModule(logs=[f"{lab_logs}/*.csv"], test_logs=["day2"], horizon=6)
    dm.setup()
    from gsc_torch.training import mixture_metrics

    ade = float(mixture_metrics(model.predict(dm.test.obs, 6), dm.test.fut)["ade"].mean())
    assert f"| this model (most likely mode) | {ade:.3f} |" in card


@pytest.mark.filterwarnings("ignore:`LightningModule.configure_optimizers` returned `None`:UserWarning")  # the fit is its own
def test_the_robot_belief_trains_on_logs_too_and_never_sees_the_test_part(lab_logs, tmp_path, monkeypatch):
    from gsc_torch.models.robot_checkpoint import read_robot_checkpoint
    from gsc_torch.training import build_cli

    dm = TrajectoryDataModule(logs=[str(lab_logs / "*.csv")], split="time", test_fraction=0.25, horizon=6)
    dm.setup()
    recs = dm.training_recordings()
    assert list(recs) == ["day0", "day1", "day2"]
    for (name, [rec]), r in zip(recs.items(), dm.recordings):
        t_min = min(tr.t[0] for tr in rec.tracks.values())
        assert max(tr.t[-1] for tr in rec.tracks.values()) <= rec.meta["cut_at"] + 1e-9 and rec.meta["cut_at"] > t_min
    loo = TrajectoryDataModule(logs=[str(lab_logs / "*.csv")], test_logs=["day2"])
    loo.setup()
    assert list(loo.training_recordings()) == ["day0", "day1"]

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("sys.argv", ["gsc-train"])
    monkeypatch.setenv("JSONARGPARSE_DEPRECATION_WARNINGS", "off")
    recipe = Path(__file__).resolve().parents[2] / "training" / "robot_loo.yaml"
    out = tmp_path / "robot.pt"
    build_cli(
        [
            "fit",
            f"--config={recipe}",
            f"--data.logs=[{lab_logs}/*.csv]",
            "--data.test_logs=[day2]",
            "--trainer.logger=false",
            f"--trainer.callbacks.path={out}",
            "--model.max_problems=40",
        ]
    )
    ck = read_robot_checkpoint(out)
    assert ck["meta"]["train_scenes"] == ["day0", "day1"] and ck["meta"]["test_scenes"] == ["day2"]
    assert all(v > 0 for v in ck["fitted"].values())


def test_window_sets_know_their_recording_and_time(lab_logs):
    """``WindowSet.t0`` / ``recording``: each window's last observed time and its recording, carried
    through the concatenation of the split's recordings and through ``subset`` (a running tracker's
    order: ``benchmarks/noise_robustness.py --causal-prior``)."""
    from gsc_torch.data.logs import load_logs

    spec = LogSpec(path=str(lab_logs / "*.csv"))
    dm = TrajectoryDataModule(logs=[spec], test_logs=["day1"], horizon=6)
    dm.setup()
    per = {r["name"]: r["windows"] for r in dm.recordings}
    tr = dm.train
    assert tr.t0 is not None and tr.recording is not None and tr.t0.dtype == torch.float64
    assert sorted(tr.recordings) == ["day0", "day2"]
    counts = torch.bincount(tr.recording, minlength=len(tr.recordings)).tolist()
    assert {n: c for n, c in zip(tr.recordings, counts)} == {"day0": per["day0"], "day2": per["day2"]}
    recs = {rec.name: rec for rec, _ in load_logs([spec], dm.dt)}
    for i in range(0, len(tr), 37):  # the last observed point is a sample of the window's recording at t0
        rec = recs[tr.recordings[int(tr.recording[i])]]
        found = False
        for tk in rec.tracks.values():
            k = np.flatnonzero(np.abs(np.asarray(tk.t, dtype=np.float64) - float(tr.t0[i])) < 1e-6)
            found |= bool(k.size) and np.allclose(np.asarray(tk.xy, dtype=np.float64)[k[0]], tr.obs[i, -1].numpy(), atol=1e-6)
        assert found, i
    sub = tr.subset(torch.tensor([3, 1]))
    assert sub.t0 is not None and sub.recording is not None
    assert torch.equal(sub.t0, tr.t0[[3, 1]]) and torch.equal(sub.recording, tr.recording[[3, 1]]) and sub.recordings == tr.recordings
    assert dm.test is not None and dm.test.recordings == ["day1"] and bool((dm.test.recording == 0).all())
