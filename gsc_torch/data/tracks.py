"""In-memory form of recorded trajectories: :class:`Track`, :class:`Recording`, :class:`ReadSummary`.

A :class:`Track` is one agent's time-stamped 2-D positions; a :class:`Recording` is every track read
from one log file. Sampling may be irregular and may have gaps; only strictly increasing, finite
time stamps are required. Readers raise :class:`LogFormatError` for anything they cannot read.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Track", "Recording", "ReadSummary", "LogFormatError"]


def _display_path(path: str) -> str:
    """``path`` relative to the data root, else to the working directory, else as given."""
    p = Path(path)
    try:
        absolute = p.resolve()
    except OSError:
        return path
    bases = []
    env = os.environ.get("GSC_DATA_ROOT", "").strip()
    if env:
        bases.append(Path(env).expanduser())
    bases.append(Path.cwd())
    for base in bases:
        try:
            return str(absolute.relative_to(base.resolve()))
        except (ValueError, OSError):
            continue
    return path


class LogFormatError(ValueError):
    """A log file cannot be read: a malformed line, a bad value, a duplicate time stamp, no data.

    Args:
        path: the file at fault, shown relative to the data root (``GSC_DATA_ROOT``) when it lies
            under it, else relative to the working directory when under it, else as given: two files
            of the same name (``eth/obsmat.txt``, ``hotel/obsmat.txt``) are told apart.
        line: 1-based line number of the offending row, or ``None`` when the problem concerns the
            whole file (for example a file with no data rows).
        message: what is wrong, for example ``"non-numeric field 'abc' in column 'x'"``.
        column: name of the offending column, where one is known.

    Example:
        >>> str(LogFormatError("data/biwi_eth.txt", 17, "non-numeric field 'abc' in column 'x'", "x"))
        "data/biwi_eth.txt:17: non-numeric field 'abc' in column 'x'"
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        line: int | None,
        message: str,
        column: str | None = None,
    ) -> None:
        self.path = str(path)
        self.line = line
        self.column = column
        self.message = message
        where = _display_path(self.path)
        if line is not None:
            where = f"{where}:{line}"
        super().__init__(f"{where}: {message}")

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.path, self.line, self.message, self.column))


def _readonly_f64(a: Any) -> np.ndarray:
    out = np.array(a, dtype=np.float64, copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class Track:
    """One agent's trajectory.

    Both arrays are stored as read-only float64 copies.

    Attributes:
        agent_id: identifier of the agent, unique within its :class:`Recording`.
        t: ``(N)`` time stamps in seconds, float64, finite and strictly increasing (N >= 1).
            Spacing may be irregular; gaps are allowed.
        xy: ``(N x 2)`` positions in metres, float64, finite.

    Raises:
        ValueError: the shapes disagree, a value is NaN or infinite, or time does not strictly increase.
    """

    agent_id: str
    t: np.ndarray
    xy: np.ndarray

    def __post_init__(self) -> None:
        if not isinstance(self.agent_id, str) or not self.agent_id:
            raise ValueError(f"Track.agent_id must be a non-empty str, got {self.agent_id!r}")
        t = _readonly_f64(self.t)
        xy = _readonly_f64(self.xy)
        who = f"Track {self.agent_id!r}"
        if t.ndim != 1 or t.shape[0] == 0:
            raise ValueError(f"{who}: t must have shape [N] with N >= 1, got {tuple(t.shape)}")
        if xy.shape != (t.shape[0], 2):
            raise ValueError(f"{who}: xy must have shape [N, 2] = [{t.shape[0]}, 2] to match t, got {tuple(xy.shape)}")
        if not np.all(np.isfinite(t)):
            i = int(np.flatnonzero(~np.isfinite(t))[0])
            raise ValueError(f"{who}: t[{i}] = {t[i]} is not finite")
        if not np.all(np.isfinite(xy)):
            i = int(np.flatnonzero(~np.isfinite(xy).all(axis=1))[0])
            raise ValueError(f"{who}: xy[{i}] = {xy[i].tolist()} is not finite")
        if t.shape[0] > 1:
            d = np.diff(t)
            if np.any(d <= 0):
                i = int(np.flatnonzero(d <= 0)[0])
                raise ValueError(f"{who}: t must strictly increase, but t[{i}] = {t[i]} and t[{i + 1}] = {t[i + 1]}")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "xy", xy)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        """Time between the first and the last sample, in seconds."""
        return float(self.t[-1] - self.t[0])

    def __repr__(self) -> str:
        return f"Track(agent_id={self.agent_id!r}, n={len(self)}, t=[{self.t[0]:.3f}, {self.t[-1]:.3f}] s)"


@dataclass(frozen=True)
class ReadSummary:
    """What a reader found in one file (see :meth:`Recording.summary`).

    Attributes:
        name, source: recording name and source file name.
        rows: data rows read (every row becomes one sample; none is dropped).
        agents: number of tracks.
        t_start, t_end: first and last time stamp over all tracks, seconds.
        median_dt: median spacing between consecutive samples of the same agent, seconds (NaN if no
            agent has two samples).
        gaps: number of consecutive-sample spacings larger than ``1.5 * median_dt``.
        ignored_columns: columns present in the file but not read (CSV only).
        extra: reader-specific counts, for example ``{"scene_lines": 12}`` for TrajNet++ or the
            ``seconds_per_frame`` used.
    """

    name: str
    source: str
    rows: int
    agents: int
    t_start: float
    t_end: float
    median_dt: float
    gaps: int
    ignored_columns: tuple[str, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)

    def __str__(self) -> str:
        span = self.t_end - self.t_start
        lines = [
            f"{self.name} ({self.source}): {self.rows} rows, {self.agents} agents, "
            f"t = {self.t_start:.3f} .. {self.t_end:.3f} s (span {span:.1f} s), "
            f"median dt {self.median_dt:.4g} s, {self.gaps} gaps > 1.5 median dt"
        ]
        if self.ignored_columns:
            lines.append(f"  ignored columns: {', '.join(self.ignored_columns)}")
        for k, v in self.extra.items():
            lines.append(f"  {k}: {v}")
        return "\n".join(lines)


@dataclass
class Recording:
    """Every track read from one log file.

    Attributes:
        name: short name, for example ``"students001"`` or ``"univ/students001"``.
        source: file name the data came from (not necessarily a full path).
        tracks: tracks keyed by agent id, in order of each agent's first appearance in the file.
        rows: data rows read; ``None`` means the sum of the track lengths.
        ignored_columns: columns present in the source but not read.
        meta: reader-specific information, reported in :meth:`summary` (for example
            ``seconds_per_frame``).
    """

    name: str
    source: str
    tracks: dict[str, Track]
    rows: int | None = None
    ignored_columns: tuple[str, ...] = ()
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.tracks)

    def __iter__(self):  # type: ignore[no-untyped-def]
        return iter(self.tracks.values())

    def __getitem__(self, agent_id: str) -> Track:
        return self.tracks[agent_id]

    def time_span(self) -> tuple[float, float]:
        """First and last time stamp over all tracks, seconds (NaN, NaN if there are none)."""
        if not self.tracks:
            return (float("nan"), float("nan"))
        return (
            min(float(tr.t[0]) for tr in self.tracks.values()),
            max(float(tr.t[-1]) for tr in self.tracks.values()),
        )

    def summary(self) -> ReadSummary:
        """Counts and timing of this recording.

        Returns:
            rows, agents, time span, median sample spacing and the number of gaps (spacings larger
            than 1.5 times the median spacing).
        """
        diffs = [np.diff(tr.t) for tr in self.tracks.values() if len(tr) > 1]
        d = np.concatenate(diffs) if diffs else np.zeros(0)
        median_dt = float(np.median(d)) if d.size else float("nan")
        gaps = int(np.sum(d > 1.5 * median_dt)) if d.size else 0
        t0, t1 = self.time_span()
        rows = self.rows if self.rows is not None else sum(len(tr) for tr in self.tracks.values())
        return ReadSummary(
            name=self.name,
            source=self.source,
            rows=int(rows),
            agents=len(self.tracks),
            t_start=t0,
            t_end=t1,
            median_dt=median_dt,
            gaps=gaps,
            ignored_columns=tuple(self.ignored_columns),
            extra=dict(self.meta),
        )

    def __repr__(self) -> str:
        return f"Recording(name={self.name!r}, source={self.source!r}, agents={len(self.tracks)})"
