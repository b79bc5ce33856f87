"""A recording on one dense time grid, and the crowd around any time as a view of it.

:func:`scene_grid` puts every track of a :class:`~gsc_torch.data.Recording` on a grid of step
``dt / sub``, the coarsest step on which every sample lies (``sub > 1`` when pedestrians are
annotated at different phases of the ``dt`` grid, as in the original ETH annotation: frames step
by 6 but tracks start on any frame). :meth:`SceneGrid.window` then reads the other agents'
positions at ``t0 + (offset + k) dt`` without touching the tracks again, either

* ``samples_only=True``: the recorded samples within ``tol`` seconds of each time and nothing
  else (an agent annotated off the ``dt`` phase is absent) — :func:`crowd_window`, used to build
  training problems; or
* ``samples_only=False``: also linear interpolation between two consecutive samples of a track no
  more than ``max_gap`` apart (default ``1.5 dt``; longer gaps stay NaN) — the crowd replay
  scenarios, where a walker annotated off phase is still in the crowd.

On a recording annotated in phase (every sample on the ``dt`` grid, no gaps) both views agree.

Shapes: ``F`` grid points, ``A`` agents; positions ``(F x A x 2)`` in metres, NaN = absent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .tracks import Recording

__all__ = ["SceneGrid", "scene_grid", "crowd_window"]


@dataclass
class SceneGrid:
    """One recording on a time grid of step ``dt / sub`` (:func:`scene_grid`).

    Attributes:
        name: the recording's name.
        agents: agent ids, one per column, in recording order.
        t_first: time of grid point 0 (the recording's first sample), seconds.
        dt: the step of the windows read from the grid, seconds.
        sub: grid points per ``dt``.
        pos: ``(F x A x 2)`` positions: samples, and linear interpolation across gaps of at most
            ``max_gap``; NaN elsewhere.
        sample_t: ``(F x A)`` the time stamp of the sample that lies on each grid point (NaN where
            the point holds no sample).
        track_end: ``(A x 2)`` each agent's last recorded position.
        max_gap: the longest gap between two samples (s) bridged in ``pos``.
    """

    name: str
    agents: list[str]
    t_first: float
    dt: float
    sub: int
    pos: np.ndarray
    sample_t: np.ndarray
    track_end: np.ndarray
    max_gap: float

    @property
    def step(self) -> float:
        """The grid step ``dt / sub``, seconds."""
        return self.dt / self.sub

    def index(self, t: float | np.ndarray) -> np.ndarray:
        """Grid index nearest to each time ``t`` (may lie outside ``[0, F)``)."""
        return np.rint((np.asarray(t, dtype=np.float64) - self.t_first) / self.step).astype(np.int64)

    def window(
        self,
        t0: float,
        steps: int,
        *,
        offset: int = 1,
        exclude: str | int | None = None,
        samples_only: bool = False,
        tol: float = 1e-4,
        drop_absent: bool = True,
    ) -> tuple[np.ndarray, list[str]]:
        """The agents' positions at ``t0 + (offset + k) dt``, ``k = 0 .. steps - 1``.

        Args:
            t0: reference time, seconds.
            steps: number of time points (>= 0).
            offset: index of the first time point relative to ``t0``, in steps of ``dt``.
            exclude: an agent (id, or column index) to leave out, usually the ego agent.
            samples_only: recorded samples within ``tol`` of each time only (no interpolation).
            tol: sample-matching tolerance in seconds (``samples_only``); with interpolation the
                times are read at the nearest grid point.
            drop_absent: keep only the agents present at one or more of the time points.

        Returns:
            ``(positions (steps x M x 2), ids)``: NaN where an agent has no position; the M agents
            in recording order.
        """
        if steps < 0:
            raise ValueError(f"steps must be >= 0, got {steps}")
        times = float(t0) + (offset + np.arange(steps, dtype=np.float64)) * self.dt
        idx = self.index(times)
        inside = (idx >= 0) & (idx < self.pos.shape[0])
        win = np.full((steps, len(self.agents), 2), np.nan)
        win[inside] = self.pos[idx[inside]]
        if samples_only:
            st = np.full((steps, len(self.agents)), np.nan)
            st[inside] = self.sample_t[idx[inside]]
            with np.errstate(invalid="ignore"):
                win[~(np.abs(st - times[:, None]) <= tol)] = np.nan
        cols = np.ones(len(self.agents), dtype=bool)
        if exclude is not None:
            a = exclude if isinstance(exclude, int) else (self.agents.index(exclude) if exclude in self.agents else None)
            if a is not None:
                cols[a] = False
        if drop_absent:
            cols &= np.isfinite(win[..., 0]).any(0)
        keep = np.flatnonzero(cols)
        return win[:, keep], [self.agents[j] for j in keep.tolist()]


def _phase_divisor(recording: Recording, dt: float, t_first: float, max_sub: int) -> int:
    ph = np.concatenate([((tr.t - t_first) / dt) % 1.0 for tr in recording.tracks.values()])
    for m in range(1, max_sub + 1):
        x = ph * m
        if np.all(np.abs(x - np.rint(x)) <= 1e-3 * m):
            return m
    raise ValueError(
        f"recording {recording.name!r}: its time stamps do not lie on a grid of dt / k for any k <= {max_sub} "
        f"(dt = {dt} s); put it on the grid first (gsc_torch.data.resample_recording, or LogSpec resample: true)"
    )


def scene_grid(recording: Recording, dt: float, *, max_gap: float | None = None, max_sub: int = 12) -> SceneGrid:
    """``recording`` on the coarsest grid of step ``dt / sub`` that holds every sample.

    Args:
        recording: the tracks (at least one).
        dt: the step of the windows to be read, seconds.
        max_gap: the longest gap (s) between consecutive samples of a track that ``pos``
            bridges by linear interpolation (default ``1.5 dt``).
        max_sub: the finest grid tried, ``dt / max_sub``.

    Returns:
        The :class:`SceneGrid`.

    Raises:
        ValueError: ``dt`` not positive, an empty recording, or time stamps on no grid
            ``dt / k``, ``k <= max_sub`` (the recording named).
    """
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
    if not recording.tracks:
        raise ValueError(f"recording {recording.name!r} holds no track")
    gap = 1.5 * dt if max_gap is None else float(max_gap)
    agents = list(recording.tracks)
    t_first = min(float(tr.t[0]) for tr in recording.tracks.values())
    t_last = max(float(tr.t[-1]) for tr in recording.tracks.values())
    sub = _phase_divisor(recording, dt, t_first, max_sub)
    q = dt / sub
    F = int(round((t_last - t_first) / q)) + 1
    pos = np.full((F, len(agents), 2), np.nan, dtype=np.float64)
    sample_t = np.full((F, len(agents)), np.nan, dtype=np.float64)
    for a, tr in enumerate(recording.tracks.values()):
        fi = np.rint((tr.t - t_first) / q).astype(np.int64)
        sample_t[fi, a] = tr.t
        if len(fi) == 1:
            pos[fi[0], a] = tr.xy[0]
            continue
        g = np.arange(fi[0], fi[-1] + 1)
        seg = np.searchsorted(fi, g, side="right") - 1  # the sample at or before each grid point
        seg = np.clip(seg, 0, len(fi) - 2)
        ok = (fi[seg + 1] - fi[seg]) * q <= gap + 1e-9
        ok |= np.isin(g, fi)
        xs = np.interp(g, fi, tr.xy[:, 0])
        ys = np.interp(g, fi, tr.xy[:, 1])
        pos[g[ok], a, 0] = xs[ok]
        pos[g[ok], a, 1] = ys[ok]
    ends = np.stack([np.asarray(tr.xy[-1], dtype=np.float64) for tr in recording.tracks.values()])
    return SceneGrid(recording.name, agents, t_first, float(dt), sub, pos, sample_t, ends, gap)


def crowd_window(
    recording: Recording | SceneGrid,
    agent_id: str | None,
    t0: float,
    steps: int,
    dt: float = 0.4,
    tol: float = 1e-4,
    offset: int = 1,
    return_ids: bool = False,
    dtype: torch.dtype = torch.float64,
) -> torch.Tensor | tuple[torch.Tensor, list[str]]:
    """Other agents' recorded positions at the times ``t0 + (offset + k) * dt``, k = 0..steps-1.

    A view of :func:`scene_grid` (``SceneGrid.window(..., samples_only=True)``). With the default
    ``offset=1`` and ``steps=horizon`` this is the crowd over the prediction horizon of a window
    whose last observed point is at ``t0``; ``offset=-(obs_len - 1)`` with
    ``steps=obs_len + horizon`` covers the whole window. For many look-ups in one recording, pass
    its :class:`SceneGrid` (built once) instead of the recording.

    Args:
        recording: source tracks, or their grid (built for this ``dt``).
        agent_id: ego agent to leave out.
        t0: reference time, seconds (for example ``TrajectoryWindows.t0[i]``).
        steps: number of time points.
        dt: step between time points, seconds.
        tol: sample-matching tolerance in seconds; there is no interpolation.
        offset: index of the first time point relative to ``t0`` in steps.
        return_ids: also return the agent ids, one per column.
        dtype: dtype of the result.

    Returns:
        ``(steps x M x 2)`` positions in metres, NaN where an agent has no sample at that time.
        The M agents are those with a sample at one or more of the time points, in recording order.
        With ``return_ids=True``, the pair ``(positions, ids)`` with their ids (a list of str).
    """
    if isinstance(recording, SceneGrid):
        grid = recording
        if not math.isclose(float(dt), grid.dt, rel_tol=1e-9):
            raise ValueError(f"dt = {dt} s, but the grid of {grid.name!r} was built for dt = {grid.dt} s; pass dt={grid.dt}")
    else:
        grid = scene_grid(recording, dt)
    win, ids = grid.window(t0, steps, offset=offset, exclude=agent_id, samples_only=True, tol=tol)
    out = torch.as_tensor(win, dtype=dtype)
    return (out, ids) if return_ids else out
