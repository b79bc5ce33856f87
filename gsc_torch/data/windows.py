"""Fixed-length observation / prediction windows cut from a :class:`Recording`, and crowd look-ups.

:func:`extract_windows` cuts every track into ``obs_len + horizon`` consecutive points spaced
``dt`` apart (the usual ETH/UCY protocol is 8 observed and 12 predicted steps at 0.4 s). Only real
samples are used: a window never spans a gap unless ``max_gap`` allows linear interpolation across
short gaps, and windows lost to gaps are counted in :class:`WindowStats`.

:func:`neighbours_at` gives the other agents' positions at one exact sample time; crowds over a
window of times are views of the recording's grid (:mod:`gsc_torch.data.grid`:
:func:`~gsc_torch.data.grid.crowd_window`, :class:`~gsc_torch.data.grid.SceneGrid`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace

import numpy as np
import torch

from .tracks import Recording, Track

__all__ = [
    "TrajectoryWindows",
    "WindowStats",
    "extract_windows",
    "concat_windows",
    "neighbours_at",
]


@dataclass(frozen=True)
class WindowStats:
    """Bookkeeping of :func:`extract_windows`.

    Attributes:
        tracks: tracks examined.
        tracks_used: tracks that gave at least one window.
        tracks_too_short: tracks whose whole time span is shorter than one window,
            ``(obs_len + horizon - 1) * dt``.
        windows: windows produced.
        skipped_gaps: windows lost to gaps: for each track, the windows its time span would hold on a
            gap-free ``dt`` grid (with the same stride) minus the windows it gave, summed (never negative).
        gaps: breaks between consecutive samples that no window may span: spacings that are not ``dt``
            and were not bridged.
        bridged: gaps of a whole number of steps, at most ``max_gap`` seconds, filled by interpolation.
        irregular_steps: spacings that are not a whole multiple of ``dt`` within tolerance (for example a
            track sampled at another rate); each is also counted in ``gaps``.
    """

    tracks: int = 0
    tracks_used: int = 0
    tracks_too_short: int = 0
    windows: int = 0
    skipped_gaps: int = 0
    gaps: int = 0
    bridged: int = 0
    irregular_steps: int = 0

    def __add__(self, other: WindowStats) -> WindowStats:
        return WindowStats(**{f.name: getattr(self, f.name) + getattr(other, f.name) for f in fields(self)})


@dataclass
class TrajectoryWindows:
    """A batch of observation / prediction windows.

    Attributes:
        obs: ``(N x obs_len x 2)`` observed positions, metres.
        fut: ``(N x horizon x 2)`` future positions to predict, metres.
        agent_ids: agent of each window, length N.
        t0: ``(N)`` time of the last observed point of each window, seconds, float64.
            ``obs[i, k]`` is at ``t0[i] - (obs_len - 1 - k) * dt`` and ``fut[i, k]`` at
            ``t0[i] + (k + 1) * dt``.
        scene: name of the recording (or ``"a+b"`` for :func:`concat_windows`).
        dt: step between points, seconds.
        stats: counts of tracks, windows, gaps.
        interpolated: ``(N x (obs_len + horizon))`` bool: True where a point was filled across a gap
            (only with ``max_gap``); all False otherwise.
        recordings: name of the recording each window came from, length N (agent ids are unique only
            within a recording).
    """

    obs: torch.Tensor
    fut: torch.Tensor
    agent_ids: list[str]
    t0: torch.Tensor
    scene: str
    dt: float
    stats: WindowStats
    interpolated: torch.Tensor
    recordings: list[str]

    def __len__(self) -> int:
        return int(self.obs.shape[0])

    @property
    def obs_len(self) -> int:
        return int(self.obs.shape[1])

    @property
    def horizon(self) -> int:
        return int(self.fut.shape[1])

    def to(self, dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> TrajectoryWindows:
        """Copy with ``obs`` and ``fut`` cast to ``dtype`` and every tensor moved to ``device``."""
        return replace(
            self,
            obs=self.obs.to(device=device, dtype=dtype),
            fut=self.fut.to(device=device, dtype=dtype),
            t0=self.t0.to(device=device),
            interpolated=self.interpolated.to(device=device),
        )

    def __getitem__(self, index: int | slice | torch.Tensor | Sequence[int]) -> TrajectoryWindows:
        """Select windows (an int keeps the leading dimension)."""
        if isinstance(index, int):
            index = [index]
        if isinstance(index, slice):
            ids = self.agent_ids[index]
            recs = self.recordings[index]
        else:
            idx = torch.as_tensor(index)
            if idx.dtype == torch.bool:
                idx = torch.nonzero(idx).flatten()
            index = idx
            ids = [self.agent_ids[int(i)] for i in idx]
            recs = [self.recordings[int(i)] for i in idx]
        return replace(
            self,
            obs=self.obs[index],
            fut=self.fut[index],
            t0=self.t0[index],
            interpolated=self.interpolated[index],
            agent_ids=ids,
            recordings=recs,
        )

    def __repr__(self) -> str:
        return (
            f"TrajectoryWindows(scene={self.scene!r}, n={len(self)}, obs_len={self.obs_len}, "
            f"horizon={self.horizon}, dt={self.dt}, dtype={self.obs.dtype})"
        )


def _track_grid_segments(
    tr: Track, dt: float, rtol: float, max_gap: float | None
) -> tuple[list[tuple[np.ndarray, np.ndarray, np.ndarray]], int, int, int]:
    """Split a track into runs on a ``dt`` grid.

    Returns:
        ``(segments, gaps, bridged, irregular)`` where each segment is
        ``(t (n), xy (n x 2), interpolated (n))``.
    """
    t, xy = tr.t, tr.xy
    if t.shape[0] == 1:
        return [(t, xy, np.zeros(1, dtype=bool))], 0, 0, 0
    d = np.diff(t)
    k = np.rint(d / dt)
    on_grid = (k >= 1) & (np.abs(d - k * dt) <= rtol * dt)
    step = on_grid & (k == 1)
    bridge = np.zeros_like(step)
    if max_gap is not None:
        bridge = on_grid & (k >= 2) & (d <= max_gap + rtol * dt)
    joined = step | bridge
    breaks = np.flatnonzero(~joined)
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks + 1, [t.shape[0]]])
    segments = []
    for a, b in zip(starts, ends):
        if b - a == 1 or not np.any(bridge[a : b - 1]):
            segments.append((t[a:b], xy[a:b], np.zeros(b - a, dtype=bool)))
            continue
        c = np.concatenate([[0.0], np.cumsum(k[a : b - 1])])  # grid index of each sample
        g = np.arange(int(c[-1]) + 1, dtype=np.float64)
        tg = np.interp(g, c, t[a:b])
        xg = np.stack([np.interp(g, c, xy[a:b, 0]), np.interp(g, c, xy[a:b, 1])], axis=1)
        filled = np.ones(g.shape[0], dtype=bool)
        filled[c.astype(np.int64)] = False
        segments.append((tg, xg, filled))
    return segments, int(breaks.size), int(bridge.sum()), int((~on_grid).sum())


def extract_windows(
    recording: Recording,
    obs_len: int = 8,
    horizon: int = 12,
    dt: float = 0.4,
    stride: int = 1,
    max_gap: float | None = None,
    dtype: torch.dtype = torch.float64,
    rtol: float = 1e-3,
) -> TrajectoryWindows:
    """Cut every track of a recording into observation / prediction windows.

    A window is ``obs_len + horizon`` consecutive samples of one agent, each spaced ``dt`` from
    the previous within ``rtol * dt``. Nothing is resampled where there are no samples: a track
    breaks wherever a spacing is not ``dt`` (a gap, or sampling at another rate), and no window
    spans a break. Within each unbroken run, windows start at its first point and every ``stride``
    points after.

    Args:
        recording: source tracks.
        obs_len, horizon: observed and predicted points per window (8 and 12 in the ETH/UCY protocol).
        dt: step between points, seconds.
        stride: points between the starts of successive windows of one run.
        max_gap: if given, a gap of a whole number of steps ``k * dt`` (k >= 2) no longer than
            ``max_gap`` seconds is bridged by linear interpolation of the ``k - 1`` missing points
            (flagged in ``interpolated``). Default: never interpolate.
        dtype: dtype of ``obs`` and ``fut`` (``t0`` is always float64).
        rtol: relative tolerance on the spacing.

    Returns:
        ``obs (N x obs_len x 2)``, ``fut (N x horizon x 2)``, ``t0 (N)``, ``agent_ids``; windows are
        ordered by agent (recording order), then time. ``stats`` counts windows lost to gaps.
    """
    if obs_len < 1 or horizon < 0:
        raise ValueError(f"need obs_len >= 1 and horizon >= 0, got {obs_len}, {horizon}")
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be positive and finite, got {dt}")
    if max_gap is not None and not max_gap >= 0:
        raise ValueError(f"max_gap must be >= 0 seconds or None, got {max_gap}")
    L = obs_len + horizon
    obs_chunks: list[np.ndarray] = []
    fut_chunks: list[np.ndarray] = []
    t0_chunks: list[np.ndarray] = []
    filled_chunks: list[np.ndarray] = []
    agent_ids: list[str] = []
    n_tracks = used = too_short = skipped = n_gaps = n_bridged = n_irreg = 0
    for tr in recording.tracks.values():
        n_tracks += 1
        n_ideal = int(math.floor(tr.duration / dt + rtol)) + 1
        ideal = (n_ideal - L) // stride + 1 if n_ideal >= L else 0
        if n_ideal < L:
            too_short += 1
        segments, g, b, irr = _track_grid_segments(tr, dt, rtol, max_gap)
        n_gaps += g
        n_bridged += b
        n_irreg += irr
        produced = 0
        for tg, xg, filled in segments:
            n = tg.shape[0]
            if n < L:
                continue
            starts = np.arange(0, n - L + 1, stride)
            win = np.lib.stride_tricks.sliding_window_view(xg, L, axis=0)  # [n-L+1, 2, L]
            win = np.moveaxis(win[starts], 1, 2)  # [W, L, 2]
            obs_chunks.append(win[:, :obs_len])
            fut_chunks.append(win[:, obs_len:])
            t0_chunks.append(tg[starts + obs_len - 1])
            filled_chunks.append(np.lib.stride_tricks.sliding_window_view(filled, L)[starts])
            produced += starts.shape[0]
        agent_ids.extend([tr.agent_id] * produced)
        used += produced > 0
        skipped += max(0, ideal - produced)
    n = len(agent_ids)
    if n:
        obs = torch.as_tensor(np.concatenate(obs_chunks), dtype=dtype)
        fut = torch.as_tensor(np.concatenate(fut_chunks), dtype=dtype)
        t0 = torch.as_tensor(np.concatenate(t0_chunks), dtype=torch.float64)
        filled_t = torch.as_tensor(np.concatenate(filled_chunks))
    else:
        obs = torch.zeros(0, obs_len, 2, dtype=dtype)
        fut = torch.zeros(0, horizon, 2, dtype=dtype)
        t0 = torch.zeros(0, dtype=torch.float64)
        filled_t = torch.zeros(0, L, dtype=torch.bool)
    stats = WindowStats(
        tracks=n_tracks,
        tracks_used=int(used),
        tracks_too_short=too_short,
        windows=n,
        skipped_gaps=skipped,
        gaps=n_gaps,
        bridged=n_bridged,
        irregular_steps=n_irreg,
    )
    return TrajectoryWindows(
        obs=obs.contiguous(),
        fut=fut.contiguous(),
        agent_ids=agent_ids,
        t0=t0,
        scene=recording.name,
        dt=float(dt),
        stats=stats,
        interpolated=filled_t.contiguous(),
        recordings=[recording.name] * n,
    )


def concat_windows(parts: Sequence[TrajectoryWindows]) -> TrajectoryWindows:
    """Concatenate window batches (same ``obs_len``, ``horizon``, ``dt`` and dtype).

    The scene becomes the distinct scene names joined by ``"+"``; stats are summed.
    """
    if not parts:
        raise ValueError("concat_windows needs at least one TrajectoryWindows")
    first = parts[0]
    for p in parts[1:]:
        if (p.obs_len, p.horizon) != (first.obs_len, first.horizon) or not math.isclose(p.dt, first.dt):
            raise ValueError(
                f"cannot concatenate windows of (obs_len, horizon, dt) = "
                f"{(p.obs_len, p.horizon, p.dt)} and {(first.obs_len, first.horizon, first.dt)}"
            )
        if p.obs.dtype != first.obs.dtype:
            raise ValueError(f"cannot concatenate dtypes {p.obs.dtype} and {first.obs.dtype}")
    scenes: list[str] = []
    for p in parts:
        for s in p.scene.split("+"):
            if s not in scenes:
                scenes.append(s)
    stats = WindowStats()
    for p in parts:
        stats = stats + p.stats
    return TrajectoryWindows(
        obs=torch.cat([p.obs for p in parts]),
        fut=torch.cat([p.fut for p in parts]),
        agent_ids=[a for p in parts for a in p.agent_ids],
        t0=torch.cat([p.t0 for p in parts]),
        scene="+".join(scenes),
        dt=first.dt,
        stats=stats,
        interpolated=torch.cat([p.interpolated for p in parts]),
        recordings=[r for p in parts for r in p.recordings],
    )


def _positions_at(tr: Track, times: np.ndarray, tol: float) -> np.ndarray:
    """Positions ``(T x 2)`` of ``tr`` at ``times`` (NaN where no sample within ``tol``)."""
    out = np.full((times.shape[0], 2), np.nan)
    idx = np.searchsorted(tr.t, times)
    lo = np.clip(idx - 1, 0, len(tr) - 1)
    hi = np.clip(idx, 0, len(tr) - 1)
    best = np.where(np.abs(tr.t[lo] - times) <= np.abs(tr.t[hi] - times), lo, hi)
    ok = np.abs(tr.t[best] - times) <= tol
    out[ok] = tr.xy[best[ok]]
    return out


def neighbours_at(
    recording: Recording,
    t: float,
    exclude_agent: str | None = None,
    tol: float = 1e-4,
    return_ids: bool = False,
    dtype: torch.dtype = torch.float64,
) -> torch.Tensor | tuple[torch.Tensor, list[str]]:
    """Positions of the other agents that have a sample at time ``t``.

    Args:
        recording: source tracks.
        t: time, seconds.
        exclude_agent: agent to leave out (usually the ego agent).
        tol: a sample matches when ``|t_sample - t| <= tol`` seconds. No interpolation.
        return_ids: also return the ids of the agents found.
        dtype: dtype of the result.

    Returns:
        ``(M x 2)`` positions in metres, agents in recording order (M may be 0); with
        ``return_ids=True``, the pair ``(positions, ids)`` with their agent ids (a list of str).
    """
    times = np.asarray([float(t)])
    pos: list[np.ndarray] = []
    ids: list[str] = []
    for a, tr in recording.tracks.items():
        if a == exclude_agent or tr.t[0] > t + tol or tr.t[-1] < t - tol:
            continue
        p = _positions_at(tr, times, tol)[0]
        if not np.isnan(p[0]):
            pos.append(p)
            ids.append(a)
    out = torch.as_tensor(np.stack(pos) if pos else np.zeros((0, 2)), dtype=dtype)
    return (out, ids) if return_ids else out
