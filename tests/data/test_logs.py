"""Your own logs: resampling onto the model's grid, gap splitting, unit checks, and a converted
real recording (zara1 as a 10 Hz millimetre CSV) giving the native episodes."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from gsc_torch.data import Recording, Track, find_data_root, load_scene
from gsc_torch.data.logs import LogSpec, load_logs
from gsc_torch.data.resample import RecordingWarning, check_walking_speeds, resample_recording, warn_short

from ..conversions import zara_as_lab_csv


def _rec(*tracks: Track) -> Recording:
    return Recording("r", "r.csv", {t.agent_id: t for t in tracks})


def test_resampling_puts_irregular_samples_on_the_global_grid_exactly_for_linear_motion():
    rng = np.random.default_rng(0)
    t = np.sort(0.35 + np.cumsum(rng.uniform(0.05, 0.15, 60)))  # ~10 Hz, jittery
    a = Track("a", t, np.stack([1.3 * t, 2.0 - 0.5 * t], 1))  # straight line at constant speed
    rec, summary = resample_recording(_rec(a), 0.4, max_gap=0.5)
    g = rec.tracks["a"]
    assert np.allclose(g.t / 0.4, np.round(g.t / 0.4)) and g.t[0] >= t[0] and g.t[-1] <= t[-1]
    assert np.allclose(g.xy, np.stack([1.3 * g.t, 2.0 - 0.5 * g.t], 1))
    assert summary.tracks_out == 1 and summary.gaps_split == 0 and summary.points_out == len(g.t)


def test_a_gap_longer_than_max_gap_splits_the_track_and_nothing_is_dropped_silently():
    t = np.r_[np.arange(0, 2.01, 0.1), np.arange(5.0, 7.01, 0.1)]
    a = Track("a", t, np.stack([t, np.zeros_like(t)], 1))
    blip = Track("b", np.array([0.05, 0.1]), np.zeros((2, 2)))  # between two grid points: no point
    rec, summary = resample_recording(_rec(a, blip), 0.4, max_gap=1.0)
    assert sorted(rec.tracks) == ["a", "a#2"] and summary.gaps_split == 1
    assert summary.tracks_without_grid_point == 1 and rec.meta["tracks_without_grid_point"] == 1
    assert rec.tracks["a#2"].t[0] == pytest.approx(5.2)
    bridged, s2 = resample_recording(_rec(a), 0.4, max_gap=5.0)
    assert list(bridged.tracks) == ["a"] and s2.gaps_split == 0


def test_units_that_make_walking_superhuman_are_a_clear_error():
    t = np.arange(0, 4, 0.1)
    mm = _rec(Track("a", t, np.stack([1300.0 * t, 0 * t], 1)))  # 1.3 m/s written in millimetres
    with pytest.raises(ValueError, match=r"1,300\.0 m/s.*unit_scale=0\.001"):
        check_walking_speeds(mm, where="lab.csv")
    assert check_walking_speeds(_rec(Track("a", t, np.stack([1.3 * t, 0 * t], 1)))) == pytest.approx(1.3)


def test_tracks_shorter_than_one_window_warn_naming_the_file():
    short = _rec(Track("a", np.arange(0, 2, 0.4), np.zeros((5, 2))))
    with pytest.warns(RecordingWarning, match=r"r\.csv: no track lasts one window"):
        warn_short(short, 7.6)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warn_short(short, 1.0)


def test_log_specs_check_their_settings_and_paths(tmp_path):
    with pytest.raises(ValueError, match="unit_scale"):
        LogSpec(path="x.csv", unit_scale=0.0)
    with pytest.raises(FileNotFoundError, match="no file matches"):
        load_logs([LogSpec(path=str(tmp_path / "*.csv"))], 0.4)
    with pytest.raises(FileNotFoundError, match="not found"):
        load_logs([LogSpec(path=str(tmp_path / "none.csv"))], 0.4)


@pytest.mark.realdata
def test_a_converted_real_recording_gives_the_native_episodes_and_beliefs(tmp_path):
    from gsc_torch.evaluation import ConstantTurnHumanModel, CrowdReplayScenario, DetourRobotModel, RunContext

    root = find_data_root()
    native_rec = load_scene("zara1", root)[0]
    csv = tmp_path / "lab.csv"
    zara_as_lab_csv(csv, native_rec)
    spec = {
        "path": str(csv),
        "name": "lab",
        "unit_scale": 0.001,
        "reader": {"columns": {"t": "stamp", "agent": "person", "x": "px_mm", "y": "py_mm"}},
    }
    kw = dict(stride=10, max_episodes_per_scene=None, robot_goal="destinations")
    native = CrowdReplayScenario(["zara1"], ConstantTurnHumanModel(), DetourRobotModel(), **kw)
    mine = CrowdReplayScenario([], ConstantTurnHumanModel(), DetourRobotModel(), logs=[spec], max_gap=0.45, **kw)
    native.setup(RunContext(data_root=str(root)))
    mine.setup(RunContext())
    a = {(sp.info["agent"], sp.info["t0"]): sp for sp in native.episodes()}
    b = {(sp.info["agent"].split("#")[0], sp.info["t0"]): sp for sp in mine.episodes()}
    assert len(a) > 100 and set(a) == set(b)
    assert torch.allclose(native.destinations["zara1"].centres, mine.destinations["lab"].centres, atol=1e-6)
    keys = sorted(a)[::25]
    ba, bb = native.build([a[k] for k in keys]), mine.build([b[k] for k in keys])
    assert torch.allclose(ba.observed, bb.observed, atol=1e-9) and torch.allclose(ba.reference, bb.reference, atol=1e-9)
    assert torch.allclose(ba.human.loc, bb.human.loc, atol=1e-8) and torch.allclose(ba.robot.loc, bb.robot.loc, atol=1e-6)
