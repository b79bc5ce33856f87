"""A user's own recordings as data: a list of log specifications, read, scaled, checked, resampled.

:class:`LogSpec` names one log file (or a glob) with its format and conventions; :func:`load_logs`
reads every file through :func:`~gsc_torch.data.readers.read_log`, converts units
(``unit_scale`` metres per file unit, ``time_scale`` seconds per file time unit), checks that
people walk at human speeds (:func:`~gsc_torch.data.resample.check_walking_speeds`), and puts
every track on the model's grid (:func:`~gsc_torch.data.resample.resample_recording`). In a
config::

    logs:
      - {path: logs/lab_*.csv, unit_scale: 0.001, reader: {columns: {t: stamp, agent: id, x: px, y: py}}}
      - {path: bags/wheelchair.db3, reader: {topic: /people}}
"""

from __future__ import annotations

import glob
import os
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from .readers import read_log
from .resample import ResampleSummary, check_walking_speeds, resample_recording
from .tracks import Recording, Track

__all__ = ["LogSpec", "as_log_spec", "load_logs", "expand_paths", "recording_group"]


@dataclass
class LogSpec:
    """One log (or a glob of logs) and how to read it.

    Attributes:
        path: a file, a ROS bag folder, or a glob (``logs/*.csv``); relative to the working
            directory.
        format: ``auto`` or a reader name (``eth_ucy``, ``obsmat``, ``csv``, ``trajnetpp``, ``rosbag``).
        name: the recording's name in records (default: the file stem); with a glob, a prefix.
        unit_scale: metres per position unit of the file (0.001 for millimetres).
        time_scale: seconds per time unit of the file (after the reader's own frame rate).
        reader: keyword arguments of the reader (``columns``, ``seconds_per_frame``, ``topic``, ...).
        resample: put the tracks on the grid ``k · dt`` (default). ``False`` for files already
            annotated every ``dt`` (the ETH/UCY preset): the samples are kept as they are and
            windows break at any other spacing; a file at another rate then gives no windows,
            which the data module reports as an error naming the file.
    """

    path: str
    format: str = "auto"
    name: str | None = None
    unit_scale: float = 1.0
    time_scale: float = 1.0
    reader: dict[str, Any] = field(default_factory=dict)
    resample: bool = True

    def __post_init__(self) -> None:
        for k in ("unit_scale", "time_scale"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"logs: {k} of {self.path!r} must be a positive finite number, got {v!r}")


def expand_paths(spec: LogSpec) -> list[Path]:
    """The files a :class:`LogSpec` names (its glob expanded, sorted)."""
    if any(c in spec.path for c in "*?["):
        found = sorted(Path(p) for p in glob.glob(os.path.expanduser(spec.path)))
        if not found:
            raise FileNotFoundError(f"logs: no file matches {spec.path!r}")
        return found
    p = Path(spec.path).expanduser()
    if not p.exists():
        raise FileNotFoundError(f"logs: {spec.path!r} not found")
    return [p]


def _as_read(rec: Recording, name: str, unit: float, time: float) -> Recording:
    """``rec`` named ``name``, its positions times ``unit`` and its times times ``time``."""
    scaled = unit != 1.0 or time != 1.0
    tracks = {a: Track(a, tr.t * time, tr.xy * unit) for a, tr in rec.tracks.items()} if scaled else rec.tracks
    meta = dict(rec.meta, unit_scale=unit, time_scale=time) if scaled else rec.meta
    return Recording(name, rec.source, tracks, rows=rec.rows, ignored_columns=rec.ignored_columns, meta=meta)


def as_log_spec(spec: LogSpec | str | dict[str, Any], where: str = "logs") -> LogSpec:
    """A :class:`LogSpec` from a spec, a bare path / glob, or a config mapping (keys named on error)."""
    if isinstance(spec, LogSpec):
        return spec
    if isinstance(spec, (str, os.PathLike)):
        return LogSpec(path=os.fspath(spec))
    if isinstance(spec, dict):
        unknown = sorted(set(spec) - {f.name for f in fields(LogSpec)})
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {unknown} in {spec!r}; expected {[f.name for f in fields(LogSpec)]}")
        if "path" not in spec:
            raise ValueError(f"{where}: {spec!r} has no 'path'")
        return LogSpec(**spec)
    raise ValueError(f"{where}: expected a path or a mapping with 'path', got {spec!r}")


def recording_group(name: str) -> str:
    """The group a recording belongs to: its name up to the first ``/`` (the spec's ``name`` for a
    glob, the scene for the ETH/UCY preset), else the name itself."""
    return name.split("/", 1)[0]


def load_logs(specs: list[LogSpec], dt: float, *, max_gap: float | None = None) -> list[tuple[Recording, ResampleSummary]]:
    """Every log of ``specs`` on the grid ``k · dt``, with what resampling did to it (a spec with
    ``resample=False`` is kept as read; its summary then records no change).

    Raises:
        FileNotFoundError: a path or glob that matches nothing.
        LogFormatError: a broken line (file, line and column named).
        ValueError: speeds that are not human (a unit mistake), a bad setting.
    """
    out = []
    names: set[str] = set()
    for spec in specs:
        paths = expand_paths(spec)
        for path in paths:
            stem = path.stem if path.is_file() else path.name
            name = spec.name if spec.name and len(paths) == 1 else (f"{spec.name}/{stem}" if spec.name else stem)
            if name in names:
                raise ValueError(f"logs: two recordings are named {name!r}; give each spec a distinct name")
            names.add(name)
            rec = _as_read(read_log(path, spec.format, **spec.reader), name, float(spec.unit_scale), float(spec.time_scale))
            check_walking_speeds(rec, where=rec.source or str(path))
            if spec.resample:
                out.append(resample_recording(rec, dt, max_gap=max_gap))
            else:
                n = sum(len(tr.t) for tr in rec.tracks.values())
                out.append((rec, ResampleSummary(len(rec.tracks), len(rec.tracks), 0, n, n, 0)))
    return out
