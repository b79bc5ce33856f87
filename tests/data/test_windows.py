"""Observation / prediction windows and crowd look-ups."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gsc_torch.data import (
    TEST_SCENES,
    Recording,
    Track,
    TrajectoryWindows,
    concat_windows,
    crowd_window,
    extract_windows,
    find_data_root,
    load_scene,
    neighbours_at,
)

DATA_ROOT = find_data_root()


def line_track(agent: str, t: np.ndarray, v=(1.0, 0.5), p0=(0.0, 0.0)) -> Track:
    t = np.asarray(t, dtype=float)
    return Track(agent, t, np.asarray(p0) + t[:, None] * np.asarray(v))


def rec_of(*tracks: Track, name: str = "syn") -> Recording:
    return Recording(name=name, source=f"{name}.txt", tracks={tr.agent_id: tr for tr in tracks})


class TestExtractWindows:
    def test_regular_track(self):
        tr = line_track("a", 0.4 * np.arange(25))
        w = extract_windows(rec_of(tr))
        assert isinstance(w, TrajectoryWindows) and len(w) == 6
        assert w.obs.shape == (6, 8, 2) and w.fut.shape == (6, 12, 2)
        assert w.obs.dtype == torch.float64 and w.t0.dtype == torch.float64
        assert w.agent_ids == ["a"] * 6 and w.scene == "syn" and w.recordings == ["syn"] * 6
        np.testing.assert_allclose(w.t0.numpy(), 0.4 * (7 + np.arange(6)))
        np.testing.assert_allclose(w.obs[0].numpy(), tr.xy[:8])
        np.testing.assert_allclose(w.fut[0].numpy(), tr.xy[8:20])
        np.testing.assert_allclose(w.fut[5, -1].numpy(), tr.xy[24])
        assert w.stats.windows == 6 and w.stats.skipped_gaps == 0 and w.stats.gaps == 0
        assert not w.interpolated.any()

    def test_stride_dtype_and_short_tracks(self):
        rec = rec_of(line_track("a", 0.4 * np.arange(25)), line_track("b", 0.4 * np.arange(10)))
        w = extract_windows(rec, stride=2, dtype=torch.float32)
        assert len(w) == 3 and w.obs.dtype == torch.float32 and w.t0.dtype == torch.float64
        np.testing.assert_allclose(w.t0.numpy(), 0.4 * np.array([7, 9, 11]))
        assert (w.stats.tracks, w.stats.tracks_used, w.stats.tracks_too_short) == (2, 1, 1)
        w2 = extract_windows(rec, obs_len=3, horizon=2)
        assert len(w2) == 21 + 6 and w2.agent_ids[:21] == ["a"] * 21

    def test_gap_splits_track_and_is_counted(self):
        # 15 samples, gap of 1.2 s (2 missing samples), 15 samples: no 20-point window fits
        t = np.concatenate([0.4 * np.arange(15), 0.4 * np.arange(17, 32)])
        w = extract_windows(rec_of(line_track("a", t)))
        assert len(w) == 0 and w.obs.shape == (0, 8, 2)
        assert w.stats.gaps == 1 and w.stats.irregular_steps == 0
        assert w.stats.skipped_gaps == 32 - 20 + 1
        # shorter windows fit on both sides of the gap but none spans it
        w = extract_windows(rec_of(line_track("a", t)), obs_len=4, horizon=6)
        assert len(w) == 6 + 6
        t_first = w.t0.numpy() - 0.4 * 3
        t_last = w.t0.numpy() + 0.4 * 6
        assert np.all((t_last < 6.0) | (t_first > 6.4))
        assert w.stats.skipped_gaps == (32 - 10 + 1) - 12

    def test_max_gap_bridges_by_interpolation(self):
        t = np.concatenate([0.4 * np.arange(15), 0.4 * np.arange(17, 32)])
        tr = line_track("a", t)
        w = extract_windows(rec_of(tr), max_gap=1.25)
        assert len(w) == 32 - 20 + 1 and w.stats.bridged == 1 and w.stats.gaps == 0
        # the missing points lie on the straight line, and are flagged
        np.testing.assert_allclose(w.obs[8].numpy(), (0.4 * np.arange(8, 16))[:, None] * [1.0, 0.5])
        assert w.interpolated[0].tolist() == [False] * 15 + [True, True] + [False] * 3
        assert w.interpolated.sum() == 2 * len(w)
        # a gap longer than max_gap stays a break
        assert len(extract_windows(rec_of(tr), max_gap=0.8)) == 0

    def test_irregular_and_jittered_sampling(self):
        rng = np.random.default_rng(0)
        t = 0.4 * np.arange(30) + rng.uniform(-1e-4, 1e-4, 30)  # within 1e-3 relative tolerance
        assert len(extract_windows(rec_of(line_track("a", t)))) == 11
        t_fast = 0.1 * np.arange(100)  # sampled at 10 Hz: no spacing is 0.4 s
        w = extract_windows(rec_of(line_track("a", t_fast)))
        assert len(w) == 0 and w.stats.irregular_steps == 99 and w.stats.skipped_gaps > 0
        t_off = 0.4 * np.arange(30) + np.r_[np.zeros(15), np.full(15, 0.1)]
        w = extract_windows(rec_of(line_track("a", t_off)))
        assert len(w) == 0 and w.stats.gaps == 1 and w.stats.irregular_steps == 1

    def test_bad_arguments(self):
        rec = rec_of(line_track("a", 0.4 * np.arange(25)))
        for kw in ({"stride": 0}, {"dt": 0.0}, {"obs_len": 0}, {"max_gap": -1.0}):
            with pytest.raises(ValueError):
                extract_windows(rec, **kw)

    def test_indexing_concat_and_to(self):
        w1 = extract_windows(rec_of(line_track("a", 0.4 * np.arange(25)), name="s1"))
        w2 = extract_windows(rec_of(line_track("a", 0.4 * np.arange(22)), name="s2"))
        w = concat_windows([w1, w2])
        assert len(w) == 9 and w.scene == "s1+s2" and w.stats.windows == 9
        assert w.recordings == ["s1"] * 6 + ["s2"] * 3
        sub = w[torch.tensor([0, 7])]
        assert len(sub) == 2 and sub.recordings == ["s1", "s2"]
        assert len(w[2:4]) == 2 and len(w[0]) == 1
        assert w.to(torch.float32).fut.dtype == torch.float32
        with pytest.raises(ValueError):
            concat_windows([w1, extract_windows(rec_of(line_track("a", 0.4 * np.arange(25))), obs_len=4)])


class TestCrowd:
    def make(self) -> Recording:
        return rec_of(
            line_track("ego", 0.4 * np.arange(30)),
            line_track("b", 0.4 * np.arange(5, 12), p0=(0.0, 1.0)),
            line_track("c", 0.4 * np.arange(0, 30, 2), p0=(0.0, -1.0)),  # every other step
            line_track("d", 0.4 * np.arange(40, 50)),  # never overlaps the window
        )

    def test_neighbours_at(self):
        rec = self.make()
        pos, ids = neighbours_at(rec, 2.4, exclude_agent="ego", return_ids=True)
        assert ids == ["b", "c"] and pos.shape == (2, 2)
        np.testing.assert_allclose(pos.numpy(), [[2.4, 2.2], [2.4, 0.2]])
        pos, ids = neighbours_at(rec, 2.0, exclude_agent="ego", return_ids=True)
        assert ids == ["b"]  # c has no sample at 2.0 s; no interpolation
        assert neighbours_at(rec, 2.4 + 5e-5, "ego").shape == (2, 2)  # within tol
        assert neighbours_at(rec, 2.2, "ego").shape == (0, 2)
        assert neighbours_at(rec, 2.4).shape == (3, 2)

    def test_crowd_window(self):
        rec = self.make()
        w = extract_windows(rec)
        i = 0  # t0 = 2.8 s, future 3.2 .. 7.6 s
        assert float(w.t0[i]) == pytest.approx(2.8) and w.agent_ids[i] == "ego"
        crowd, ids = crowd_window(rec, w.agent_ids[i], float(w.t0[i]), 12, dt=w.dt, return_ids=True)
        assert crowd.shape == (12, 2, 2) and ids == ["b", "c"]
        b, c = crowd[:, 0], crowd[:, 1]
        times = 2.8 + 0.4 * np.arange(1, 13)
        b_ok = ~torch.isnan(b[:, 0])
        np.testing.assert_array_equal(b_ok.numpy(), times <= 4.4 + 1e-9)
        np.testing.assert_allclose(b[b_ok].numpy(), times[b_ok.numpy(), None] * [1.0, 0.5] + [0, 1])
        assert torch.isnan(c[1::2]).all() and not torch.isnan(c[0::2]).any()  # c at 3.2, 4.0, ...
        full = crowd_window(rec, "ego", float(w.t0[i]), 20, offset=-7)
        assert full.shape[0] == 20
        assert crowd_window(rec, "ego", 100.0, 5).shape == (5, 0, 2)


class TestRealWindows:
    pytestmark = pytest.mark.realdata  # skipped without the recordings (tests/conftest.py)

    # obs 8, pred 12, stride 1, one window per agent per start time
    EXPECTED = {"eth": 2614, "hotel": 1197, "univ": 24334, "zara1": 2356, "zara2": 5910}

    def test_standard_protocol_counts(self):
        counts = {}
        for scene in TEST_SCENES:
            w = concat_windows([extract_windows(r) for r in load_scene(scene, DATA_ROOT)])
            counts[scene] = len(w)
            assert w.stats.skipped_gaps == 0 and w.stats.irregular_steps == 0
            assert torch.isfinite(w.obs).all() and torch.isfinite(w.fut).all()
            step = torch.linalg.norm(torch.diff(torch.cat([w.obs, w.fut], 1), dim=1), dim=-1)
            assert float(step.max()) < 4.0  # < 10 m/s between 0.4 s samples: time base is right
        assert counts == self.EXPECTED
        assert counts["univ"] > 1000 and counts["zara2"] > 1000

    def test_crowd_matches_neighbours(self):
        rec = load_scene("zara1", DATA_ROOT)[0]
        w = extract_windows(rec, stride=50)
        for i in range(0, len(w), 7):
            t0, a = float(w.t0[i]), w.agent_ids[i]
            pos, ids = neighbours_at(rec, t0, a, return_ids=True)
            crowd, cids = crowd_window(rec, a, t0, 1, offset=0, return_ids=True)
            assert cids == ids
            torch.testing.assert_close(crowd[0], pos)
