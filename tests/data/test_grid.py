"""The scene grid and the crowd windows read from it, against brute-force look-ups of the tracks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gsc_torch.data import Recording, SceneGrid, Track, crowd_window, scene_grid

DT = 0.4


def _recording(seed: int = 0) -> Recording:
    """Walkers on the 0.4 s grid, others off phase by 0.2 s or 0.1333 s, gaps, single samples."""
    rng = np.random.default_rng(seed)
    tracks = {}
    for k in range(12):
        phase = [0.0, 0.2, DT / 3][k % 3]
        start = phase + DT * int(rng.integers(0, 20))
        n = int(rng.integers(1, 25))
        t = start + DT * np.arange(n)
        if n > 6 and k % 2:  # a gap: drop 1 to 4 consecutive samples
            a = int(rng.integers(2, n - 3))
            t = np.delete(t, np.arange(a, min(a + int(rng.integers(1, 5)), n - 1)))
        xy = rng.normal(size=(len(t), 2)).cumsum(0)
        tracks[f"p{k}"] = Track(f"p{k}", t, xy)
    return Recording("synthetic", "synthetic.txt", tracks)


def _brute_samples(rec: Recording, times: np.ndarray, exclude: str | None, tol: float) -> tuple[np.ndarray, list[str]]:
    cols, ids = [], []
    for a, tr in rec.tracks.items():
        if a == exclude:
            continue
        col = np.full((len(times), 2), np.nan)
        for k, t in enumerate(times):
            d = np.abs(tr.t - t)
            if d.min() <= tol:
                col[k] = tr.xy[int(d.argmin())]
        if np.isfinite(col).any():
            cols.append(col)
            ids.append(a)
    return (np.stack(cols, 1) if cols else np.zeros((len(times), 0, 2))), ids


def _brute_interpolated(tr: Track, t: float, max_gap: float) -> np.ndarray:
    if t < tr.t[0] - 1e-9 or t > tr.t[-1] + 1e-9:
        return np.full(2, np.nan)
    j = int(np.searchsorted(tr.t, t + 1e-9))
    if abs(tr.t[j - 1] - t) < 1e-9:
        return tr.xy[j - 1]
    if tr.t[j] - tr.t[j - 1] > max_gap + 1e-9:
        return np.full(2, np.nan)
    u = (t - tr.t[j - 1]) / (tr.t[j] - tr.t[j - 1])
    return (1 - u) * tr.xy[j - 1] + u * tr.xy[j]


def test_grid_step_is_the_coarsest_that_holds_every_sample():
    grid = scene_grid(_recording(), DT)
    assert grid.sub == 6  # phases 0, 1/2 and 1/3 of dt
    assert np.isclose(grid.step, DT / 6)
    rec = Recording("r", "r.txt", {"a": Track("a", DT * np.arange(5), np.zeros((5, 2)))})
    assert scene_grid(rec, DT).sub == 1


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_crowd_window_equals_a_brute_force_lookup_of_the_samples(seed):
    rec = _recording(seed)
    grid = scene_grid(rec, DT)
    rng = np.random.default_rng(seed + 10)
    agents = list(rec.tracks)
    for _ in range(40):
        ego = agents[int(rng.integers(len(agents)))]
        tr = rec.tracks[ego]
        t0 = float(tr.t[int(rng.integers(len(tr)))]) if rng.random() < 0.8 else float(rng.uniform(-1, 12))
        steps, offset = int(rng.integers(0, 15)), int(rng.integers(-8, 3))
        times = t0 + (offset + np.arange(steps)) * DT
        ref, ref_ids = _brute_samples(rec, times, ego, 1e-4)
        for source in (rec, grid):
            got, ids = crowd_window(source, ego, t0, steps, DT, offset=offset, return_ids=True)
            assert ids == ref_ids
            assert torch.equal(got.nan_to_num(-99.0), torch.as_tensor(ref).nan_to_num(-99.0))


def test_the_interpolating_view_bridges_short_gaps_only():
    rec = _recording(3)
    grid = scene_grid(rec, DT)
    checked = 0
    for t0 in np.arange(-0.4, 12.0, DT / 6):
        win, ids = grid.window(float(t0), 3, offset=0, drop_absent=False)
        assert ids == list(rec.tracks)
        for k in range(3):
            for a, tr in enumerate(rec.tracks.values()):
                ref = _brute_interpolated(tr, float(t0) + k * DT, 1.5 * DT)
                np.testing.assert_allclose(win[k, a], ref, atol=1e-12)
                checked += int(np.isfinite(ref[0]))
    assert checked > 500


def test_both_views_agree_on_a_recording_annotated_in_phase_without_gaps():
    rng = np.random.default_rng(4)
    tracks = {f"a{k}": Track(f"a{k}", DT * (k + np.arange(10)), rng.normal(size=(10, 2))) for k in range(6)}
    grid = scene_grid(Recording("r", "r.txt", tracks), DT)
    for t0 in DT * np.arange(-2, 20):
        exact, ids_e = grid.window(float(t0), 6, offset=-2, exclude="a1", samples_only=True)
        interp, ids_i = grid.window(float(t0), 6, offset=-2, exclude="a1")
        assert ids_e == ids_i and "a1" not in ids_e
        np.testing.assert_array_equal(exact, interp)


def test_time_stamps_off_every_grid_are_named():
    tr = Track("a", np.array([0.0, 0.4, 0.8137]), np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"recording 'jitter'.*dt / k.*resample"):
        scene_grid(Recording("jitter", "j.csv", {"a": tr}), DT)
    grid = scene_grid(Recording("r", "r.txt", {"a": Track("a", DT * np.arange(4), np.zeros((4, 2)))}), DT)
    with pytest.raises(ValueError, match=r"dt = 0.1 s, but the grid of 'r' was built for dt = 0.4 s"):
        crowd_window(grid, None, 0.0, 3, dt=0.1)
    with pytest.raises(ValueError, match="holds no track"):
        scene_grid(Recording("empty", "e.csv", {}), DT)
    assert isinstance(scene_grid(Recording("r", "r.csv", {"a": Track("a", [0.0], [[1.0, 2.0]])}), DT), SceneGrid)


def test_resample_track_puts_a_whole_walk_on_its_own_grid():
    from gsc_torch.data import resample_track

    t = np.array([0.1, 0.2, 0.5, 2.1, 2.3])  # irregular, with a 1.6 s gap (bridged)
    xy = np.stack([t, t**2], 1)
    got = resample_track(Track("a", t, xy), DT)
    grid = 0.1 + DT * np.arange(6)  # 0.1 .. 2.1
    np.testing.assert_allclose(got, np.stack([np.interp(grid, t, xy[:, 0]), np.interp(grid, t, xy[:, 1])], 1), atol=1e-12)
    np.testing.assert_array_equal(resample_track(Track("b", [3.0], [[1.0, 2.0]]), DT), [[1.0, 2.0]])
