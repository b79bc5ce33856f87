"""Bring any recording onto the model's time grid: resample, split long gaps, sanity-check units.

A log from a tracker at 10 Hz (or with jittery time stamps) has no windows at ``dt = 0.4 s``:
:func:`~gsc_torch.data.windows.extract_windows` needs samples exactly ``dt`` apart.
:func:`resample_recording` puts every track on one global grid ``k · dt`` (so agents share time
stamps), interpolating linearly between samples no more than ``max_gap`` seconds apart; a longer
gap splits the track (the later pieces are named ``<id>#2``, ``<id>#3``, ...), and what cannot
be put on the grid is counted, never dropped silently (:class:`ResampleSummary`).

:func:`check_walking_speeds` catches the unit mistakes that make a dataset silently useless
(millimetres read as metres: walking at 1,000 m/s).

Shapes: a track has ``N`` samples ``t (N)``, ``xy (N x 2)`` (seconds, metres).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from .tracks import Recording, Track

__all__ = ["ResampleSummary", "resample_recording", "resample_track", "check_walking_speeds", "RecordingWarning"]


class RecordingWarning(UserWarning):
    """Something about a recording the user should know (tracks too short, pieces split off)."""


@dataclass(frozen=True)
class ResampleSummary:
    """What :func:`resample_recording` did.

    Attributes:
        tracks_in: tracks read; tracks_out: tracks on the grid (pieces count separately).
        gaps_split: gaps longer than ``max_gap`` that split a track.
        samples_in: samples read; points_out: grid points written.
        tracks_without_grid_point: tracks (or pieces) too short to hold one grid point.
    """

    tracks_in: int
    tracks_out: int
    gaps_split: int
    samples_in: int
    points_out: int
    tracks_without_grid_point: int


def resample_recording(recording: Recording, dt: float, *, max_gap: float | None = None) -> tuple[Recording, ResampleSummary]:
    """Every track of ``recording`` on the global grid ``k · dt``.

    Args:
        recording: the tracks as read (any rate, irregular stamps allowed).
        dt: the grid step (s), the model's ``dt``.
        max_gap: the longest gap (s) between two samples that is bridged by interpolation
            (default ``2 dt``); a longer one splits the track.

    Returns:
        ``(recording on the grid, summary)``; the recording's ``meta`` holds the settings.

    Raises:
        ValueError: ``dt`` or ``max_gap`` not positive and finite.
    """
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
    gap = 2.0 * dt if max_gap is None else float(max_gap)
    if not (math.isfinite(gap) and gap > 0):
        raise ValueError(f"max_gap must be a positive finite number of seconds, got {max_gap!r}")
    out: dict[str, Track] = {}
    split = points = empty = 0
    samples = 0
    for aid, tr in recording.tracks.items():
        samples += len(tr)
        pieces, breaks = _track_pieces(tr, dt, gap, origin=0.0)
        split += breaks
        empty += sum(p is None for p in pieces)
        for piece, got in enumerate(pieces, start=1):
            if got is None:
                continue
            name = aid if piece == 1 else f"{aid}#{piece}"
            out[name] = Track(name, got[0], got[1])
            points += len(got[0])
    summary = ResampleSummary(len(recording.tracks), len(out), split, samples, points, empty)
    meta = dict(recording.meta, resampled_dt=dt, max_gap=gap, gaps_split=split, tracks_without_grid_point=empty)
    return Recording(
        recording.name, recording.source, out, rows=recording.rows, ignored_columns=recording.ignored_columns, meta=meta
    ), summary


def _track_pieces(track: Track, dt: float, max_gap: float, origin: float | None) -> tuple[list[tuple[np.ndarray, np.ndarray] | None], int]:
    """``track`` split at gaps longer than ``max_gap`` and each piece interpolated linearly onto
    the grid ``origin + k · dt`` it spans (``origin=None``: the piece's own first sample):
    ``([(t (n), xy (n x 2)) or None per piece], gaps split)`` (``None``: no grid point)."""
    t, xy = np.asarray(track.t, dtype=np.float64), np.asarray(track.xy, dtype=np.float64)
    eps = 1e-9 * max(1.0, dt)
    breaks = np.flatnonzero(np.diff(t) > max_gap + eps) + 1 if len(t) > 1 else np.zeros(0, dtype=np.int64)
    pieces: list[tuple[np.ndarray, np.ndarray] | None] = []
    for a, b in zip(np.r_[0, breaks], np.r_[breaks, len(t)]):
        ts, ps = t[a:b], xy[a:b]
        if origin is None:
            grid = np.arange(ts[0], ts[-1] + 1e-9, dt)
        else:
            k0, k1 = math.ceil((ts[0] - origin) / dt - 1e-9), math.floor((ts[-1] - origin) / dt + 1e-9)
            if k1 < k0:
                pieces.append(None)
                continue
            grid = np.arange(k0, k1 + 1, dtype=np.float64) * dt + origin
        if len(ts) == 1:
            g_xy = np.repeat(ps, len(grid), axis=0)
        else:
            g_xy = np.stack([np.interp(grid, ts, ps[:, 0]), np.interp(grid, ts, ps[:, 1])], -1)
        pieces.append((grid, g_xy))
    return pieces, len(breaks)


def resample_track(track: Track, dt: float) -> np.ndarray:
    """``track``'s positions ``(n x 2)`` on its own grid ``t_0 + k · dt`` (linear interpolation,
    every gap bridged): a whole walk at the model's rate, for statistics of where and how people
    walk (destinations, headings). :func:`resample_recording` puts tracks on one shared grid."""
    pieces, _ = _track_pieces(track, dt, math.inf, origin=None)
    assert pieces[0] is not None  # the grid starts at the first sample
    return pieces[0][1]


def check_walking_speeds(recording: Recording, *, max_speed: float = 5.0, where: str | None = None) -> float:
    """The median speed (m/s) of the recording's moving samples; an error when it is not human.

    A median above ``max_speed`` m/s is a unit mistake (millimetres or centimetres read as metres,
    frames read as seconds): :class:`ValueError` naming the file and what to set.

    Returns:
        the median speed over all consecutive sample pairs (0 if there are none).
    """
    speeds = []
    for tr in recording.tracks.values():
        if len(tr.t) > 1:
            speeds.append(np.linalg.norm(np.diff(tr.xy, axis=0), axis=1) / np.diff(tr.t))
    if not speeds:
        return 0.0
    v = float(np.median(np.concatenate(speeds)))
    if v > max_speed:
        name = where or recording.source or recording.name
        raise ValueError(
            f"{name}: the median walking speed is {v:,.1f} m/s; positions are probably not in metres "
            "(or time not in seconds): set the reader's units (e.g. unit_scale=0.001 for millimetres) or frame rate"
        )
    return v


def warn_short(recording: Recording, window: float, where: str | None = None) -> None:
    """Warn (:class:`RecordingWarning`) when no track is as long as one window (``window`` s)."""
    longest = max((float(tr.t[-1] - tr.t[0]) for tr in recording.tracks.values()), default=0.0)
    if longest + 1e-9 < window:
        warnings.warn(
            f"{where or recording.source}: no track lasts one window ({window:g} s; the longest lasts {longest:g} s): "
            "it yields no episodes or training windows",
            RecordingWarning,
            stacklevel=2,
        )
