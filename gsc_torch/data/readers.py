"""Readers for pedestrian / robot trajectory logs. Every reader returns a :class:`Recording`.

Formats:

* :func:`read_eth_ucy` -- the processed ETH/UCY benchmark files, ``frame ped_id x y``.
* :func:`read_obsmat` -- the original ETH annotations ``obsmat.txt``, ``frame id x z y vx vz vy``.
* :func:`read_csv` -- CSV / TSV with a header row naming time, agent and position columns.
* :func:`read_trajnetpp` -- TrajNet++ ndjson (``{"track": ...}`` and ``{"scene": ...}`` lines).
* :func:`read_rosbag` -- ROS 1 / ROS 2 bags through the optional pure-Python ``rosbags`` package.
* :func:`read_log` -- picks one of the above from the file name and contents.

Rules shared by all readers:

* No data row is ever dropped. A row with the wrong number of fields, a non-numeric field, a NaN
  or infinite value, or a second sample of the same agent at the same time stamp raises
  :class:`LogFormatError` naming the file, the 1-based line and the problem (a duplicate names
  both lines). A file without data rows is an error too.
* Blank lines, and lines starting with ``#`` in the whitespace formats, are not rows; they are
  skipped and counted in ``Recording.meta["skipped_lines"]``.
* Rows of one agent may appear in any order; each track is sorted by time.
* Numeric agent ids are written in canonical integer form when they are whole numbers
  (``"1.0"`` and ``"1.0000000e+00"`` both become ``"1"``); other ids are kept as written.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .tracks import LogFormatError, Recording, Track

__all__ = [
    "read_eth_ucy",
    "read_obsmat",
    "read_csv",
    "read_trajnetpp",
    "read_rosbag",
    "read_log",
    "LOG_FORMATS",
    "ANNOTATION_DT",
]

PathLike = str | os.PathLike[str]

#: Seconds between annotated frames in ETH/UCY and TrajNet++ (2.5 annotations per second).
ANNOTATION_DT = 0.4

#: Format names accepted by :func:`read_log`.
LOG_FORMATS = ("eth_ucy", "obsmat", "csv", "trajnetpp", "rosbag")

_DEFAULT_CSV_COLUMNS = {"t": "t", "agent": "agent", "x": "x", "y": "y"}


# ----------------------------------------------------------------------------------------------
# shared helpers
# ----------------------------------------------------------------------------------------------


class _Rows:
    """Accumulates parsed samples, then groups them into tracks."""

    def __init__(self, path: PathLike) -> None:
        self.path = path
        self.agent: list[str] = []
        self.t: list[float] = []
        self.x: list[float] = []
        self.y: list[float] = []
        self.line: list[int] = []

    def add(self, agent: str, t: float, x: float, y: float, line: int) -> None:
        self.agent.append(agent)
        self.t.append(t)
        self.x.append(x)
        self.y.append(y)
        self.line.append(line)

    def __len__(self) -> int:
        return len(self.t)

    def tracks(self) -> dict[str, Track]:
        if not self.t:
            raise LogFormatError(self.path, None, "empty file: no data rows")
        groups: dict[str, list[int]] = {}
        for i, a in enumerate(self.agent):
            groups.setdefault(a, []).append(i)
        t_all = np.asarray(self.t, dtype=np.float64)
        xy_all = np.stack([np.asarray(self.x), np.asarray(self.y)], axis=1).astype(np.float64)
        line_all = np.asarray(self.line, dtype=np.int64)
        out: dict[str, Track] = {}
        for a, idx_list in groups.items():
            idx = np.asarray(idx_list, dtype=np.int64)
            order = np.argsort(t_all[idx], kind="stable")
            idx = idx[order]
            t = t_all[idx]
            if t.shape[0] > 1:
                dup = np.flatnonzero(np.diff(t) == 0)
                if dup.size:
                    j = int(dup[0])
                    l1, l2 = sorted((int(line_all[idx[j]]), int(line_all[idx[j + 1]])))
                    raise LogFormatError(
                        self.path,
                        l2,
                        f"duplicate timestamp t={t[j]:.6g} s for agent {a!r} (lines {l1} and {l2})",
                    )
            out[a] = Track(agent_id=a, t=t, xy=xy_all[idx])
        return out


def _iter_lines(path: PathLike) -> Iterator[tuple[int, str]]:
    """Yield ``(line_number, text)`` for every line, 1-based, decoding UTF-8 line by line."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except IsADirectoryError:
        raise LogFormatError(path, None, "is a directory, not a log file") from None
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    chunks = data.split(b"\n")
    if chunks and chunks[-1] == b"":
        chunks.pop()  # the newline ending the last line does not start another line
    for lineno, raw in enumerate(chunks, start=1):
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise LogFormatError(path, lineno, "not UTF-8 text (binary file?)") from None
        yield lineno, text.rstrip("\r")


def _number(path: PathLike, line: int, text: str, column: str) -> float:
    try:
        v = float(text)
    except (ValueError, TypeError):
        raise LogFormatError(path, line, f"non-numeric field {text!r} in column {column!r}", column) from None
    if not math.isfinite(v):
        raise LogFormatError(path, line, f"non-finite value {text!r} in column {column!r}", column)
    return v


def _json_number(path: PathLike, line: int, value: Any, column: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise LogFormatError(path, line, f"non-numeric field {value!r} in column {column!r}", column)
    return _number(path, line, str(value) if isinstance(value, str) else repr(value), column)


def _agent_id(text: str) -> str:
    s = text.strip()
    try:
        v = float(s)
    except ValueError:
        return s
    if math.isfinite(v) and v == int(v):
        return str(int(v))
    return s


def _check_spf(seconds_per_frame: float) -> float:
    spf = float(seconds_per_frame)
    if not (math.isfinite(spf) and spf > 0):
        raise ValueError(f"seconds_per_frame must be a positive finite number, got {seconds_per_frame!r}")
    return spf


def _most_common_step(frames: Sequence[float]) -> float | None:
    """Most common positive difference between consecutive distinct frame numbers."""
    u = np.unique(np.asarray(frames, dtype=np.float64))
    if u.shape[0] < 2:
        return None
    steps, counts = np.unique(np.round(np.diff(u), 9), return_counts=True)
    return float(steps[int(np.argmax(counts))])  # ties: the smallest step


def _read_whitespace_table(path: PathLike, columns: Sequence[str], agent_col: int) -> tuple[list[tuple[int, list[float], str]], int]:
    """Parse a whitespace-separated numeric table: ``[(line, values, agent_text)], skipped``."""
    rows: list[tuple[int, list[float], str]] = []
    skipped = 0
    n = len(columns)
    for lineno, text in _iter_lines(path):
        s = text.strip()
        if not s or s.startswith("#"):
            skipped += 1
            continue
        fields = s.split()
        if len(fields) != n:
            raise LogFormatError(path, lineno, f"expected {n} fields ({' '.join(columns)}), got {len(fields)}")
        values = [_number(path, lineno, f, c) for f, c in zip(fields, columns)]
        rows.append((lineno, values, fields[agent_col]))
    return rows, skipped


def _finish(rows: _Rows, path: PathLike, name: str | None, skipped: int, **meta: Any) -> Recording:
    tracks = rows.tracks()
    if skipped:
        meta["skipped_lines"] = skipped
    return Recording(
        name=name if name is not None else Path(path).stem,
        source=Path(path).name,
        tracks=tracks,
        rows=len(rows),
        meta=meta,
    )


# ----------------------------------------------------------------------------------------------
# ETH / UCY
# ----------------------------------------------------------------------------------------------


def read_eth_ucy(path: PathLike, seconds_per_frame: float = 0.04, name: str | None = None) -> Recording:
    """Read a processed ETH/UCY benchmark file (``frame ped_id x y``, tab or space separated).

    Caveat for ``biwi_eth.txt``: it was resampled onto frame numbers that step by 10, while the
    original ETH annotation steps by 6 frames per 0.4 s. Read with the default 0.04 s per frame it
    therefore plays about 1.67x too fast (speeds are inflated by 10/6). Prefer
    :func:`read_obsmat` on ``eth/obsmat.txt`` for the eth scene, or pass
    ``seconds_per_frame=0.4 / 6`` here to get physical time.

    Args:
        path: the file, for example ``eth_ucy/processed/students001.txt``.
        seconds_per_frame: seconds per frame number (default 0.04). The benchmark files step frame
            numbers by 10 per annotation (0.4 s), hence 0.04 s per frame: time
            ``t = frame * seconds_per_frame``.
        name: recording name; defaults to the file stem.

    Returns:
        one :class:`Track` per pedestrian, positions in metres.

    Raises:
        LogFormatError: a row without exactly 4 fields, a non-numeric or non-finite field, a duplicate
            (frame, pedestrian) pair, or an empty file.
    """
    spf = _check_spf(seconds_per_frame)
    table, skipped = _read_whitespace_table(path, ("frame", "ped_id", "x", "y"), agent_col=1)
    rows = _Rows(path)
    for lineno, v, agent_text in table:
        rows.add(_agent_id(agent_text), v[0] * spf, v[2], v[3], lineno)
    return _finish(rows, path, name, skipped, seconds_per_frame=spf)


def read_obsmat(path: PathLike, seconds_per_frame: float | None = None, name: str | None = None) -> Recording:
    """Read an original ETH annotation file ``obsmat.txt`` (``frame id x z y vx vz vy``).

    Args:
        path: the 8-column, whitespace-separated file (floats such as ``7.8000000e+02``). Positions
            are taken from columns 3 and 5 (1-based): ``x`` and ``y``; ``z``, ``vz`` are unused and the
            velocities are checked for being numeric but not kept.
        seconds_per_frame: seconds per frame number, ``t = frame * seconds_per_frame``. By default it
            is inferred so that the most common step between consecutive distinct frame numbers
            equals the annotation interval of 0.4 s. That gives the per-scene values

            * ``eth/obsmat.txt``: frames step by 6 -> ``0.4 / 6`` s per frame (15 frames per second);
            * ``hotel/obsmat.txt``: frames step by 10 -> ``0.04`` s per frame (25 fps, as its
              ``info.txt`` states).
        name: recording name; defaults to the file stem.

    Returns:
        the recording; its ``meta`` holds ``seconds_per_frame``, ``frame_step`` and whether it was
        inferred.

    Raises:
        LogFormatError: a row without exactly 8 fields, a non-numeric or non-finite field, a duplicate
            (frame, id) pair, an empty file, or a file with a single frame and no
            ``seconds_per_frame``.
    """
    columns = ("frame", "id", "x", "z", "y", "vx", "vz", "vy")
    table, skipped = _read_whitespace_table(path, columns, agent_col=1)
    if not table:
        raise LogFormatError(path, None, "empty file: no data rows")
    step = _most_common_step([v[0] for _, v, _ in table])
    if seconds_per_frame is None:
        if step is None:
            raise LogFormatError(path, None, "cannot infer seconds_per_frame from a single frame; pass it explicitly")
        spf = ANNOTATION_DT / step
        inferred = True
    else:
        spf = _check_spf(seconds_per_frame)
        inferred = False
    rows = _Rows(path)
    for lineno, v, agent_text in table:
        rows.add(_agent_id(agent_text), v[0] * spf, v[2], v[4], lineno)
    return _finish(
        rows,
        path,
        name,
        skipped,
        seconds_per_frame=spf,
        frame_step=step,
        seconds_per_frame_inferred=inferred,
    )


# ----------------------------------------------------------------------------------------------
# CSV / TSV
# ----------------------------------------------------------------------------------------------


def _sniff_delimiter(path: PathLike, header: str) -> str:
    counts = {d: header.count(d) for d in (",", "\t", ";")}
    best = max(counts, key=lambda d: counts[d])
    if counts[best] == 0:
        raise LogFormatError(path, 1, f"cannot detect the delimiter from header {header!r}: no comma, tab or semicolon")
    return best


def read_csv(
    path: PathLike,
    columns: Mapping[str, str] | None = None,
    delimiter: str | None = None,
    strict: bool = False,
    name: str | None = None,
) -> Recording:
    """Read a CSV / TSV log with a header row.

    Args:
        path: the file. The first non-blank line is the header.
        columns: header names of the required fields, keyed by ``"t"`` (time in seconds), ``"agent"``,
            ``"x"`` and ``"y"`` (metres). Missing keys take the defaults
            ``{"t": "t", "agent": "agent", "x": "x", "y": "y"}``.
        delimiter: field separator. If ``None`` it is sniffed from the header: whichever of comma, tab
            and semicolon occurs most often.
        strict: if True, header columns other than the four required ones are an error (default
            False). Otherwise they are ignored and listed in ``Recording.ignored_columns`` (and in the
            summary).
        name: recording name; defaults to the file stem.

    Returns:
        :class:`Recording`.

    Raises:
        LogFormatError: a required column is missing (the message names it and lists the header), an
            extra column is present with ``strict=True``, a row has the wrong number of fields, a value
            is non-numeric or non-finite, an agent id is empty, an agent has two rows at one time, or
            there is no data row.
        ValueError: ``columns`` has a key other than ``t``, ``agent``, ``x``, ``y``.
    """
    mapping = dict(_DEFAULT_CSV_COLUMNS)
    if columns is not None:
        unknown = sorted(set(columns) - set(_DEFAULT_CSV_COLUMNS))
        if unknown:
            raise ValueError(f"columns has unknown key(s) {unknown}; allowed keys are {sorted(_DEFAULT_CSV_COLUMNS)}")
        mapping.update(columns)

    lines = list(_iter_lines(path))
    first = next(((i, s) for i, s in lines if s.strip()), None)
    if first is None:
        raise LogFormatError(path, None, "empty file: no header and no data rows")
    header_line, header_text = first
    delim = delimiter if delimiter is not None else _sniff_delimiter(path, header_text)

    body = "\n".join(s for _, s in lines[header_line - 1 :])
    reader = csv.reader(io.StringIO(body), delimiter=delim)
    offset = header_line - 1
    header = [h.strip() for h in next(reader)]
    seen: set[str] = set()
    for h in header:
        if h in seen:
            raise LogFormatError(path, header_line, f"duplicate column {h!r} in header {header}", h)
        seen.add(h)
    index: dict[str, int] = {}
    for key in ("t", "agent", "x", "y"):
        col = mapping[key]
        if col not in header:
            raise LogFormatError(
                path,
                header_line,
                f"required column {col!r} (for {key}) not found; header has {header}",
                col,
            )
        index[key] = header.index(col)
    ignored = tuple(h for h in header if h not in set(mapping.values()))
    if strict and ignored:
        raise LogFormatError(
            path,
            header_line,
            f"unexpected column(s) {list(ignored)} with strict=True; header has {header}",
            ignored[0],
        )

    rows = _Rows(path)
    skipped = 0
    n = len(header)
    for fields in reader:
        lineno = reader.line_num + offset
        if not fields or (len(fields) == 1 and not fields[0].strip()):
            skipped += 1
            continue
        if len(fields) != n:
            raise LogFormatError(path, lineno, f"expected {n} fields, got {len(fields)}")
        agent_text = fields[index["agent"]].strip()
        if not agent_text:
            raise LogFormatError(path, lineno, f"empty agent id in column {mapping['agent']!r}", mapping["agent"])
        t = _number(path, lineno, fields[index["t"]].strip(), mapping["t"])
        x = _number(path, lineno, fields[index["x"]].strip(), mapping["x"])
        y = _number(path, lineno, fields[index["y"]].strip(), mapping["y"])
        rows.add(_agent_id(agent_text), t, x, y, lineno)
    rec = _finish(rows, path, name, skipped, delimiter=delim)
    rec.ignored_columns = ignored
    return rec


# ----------------------------------------------------------------------------------------------
# TrajNet++
# ----------------------------------------------------------------------------------------------


def read_trajnetpp(path: PathLike, seconds_per_frame: float | None = None, name: str | None = None) -> Recording:
    """Read a TrajNet++ ndjson file.

    Each non-blank line is one JSON object: ``{"track": {"f": frame, "p": ped, "x": .., "y": ..}}``
    (extra keys such as ``prediction_number`` are allowed and ignored) or ``{"scene": {...}}``.
    Scene lines are not used, only counted (``Recording.meta["scene_lines"]``).

    Args:
        path: the ``.ndjson`` file.
        seconds_per_frame: seconds per frame id, ``t = f * seconds_per_frame``. By default the
            annotation interval (``1 / fps`` if every scene line states the same ``fps``, else 0.4 s,
            TrajNet++'s 2.5 fps) is divided by the most common step between distinct frame ids: 0.4 s
            per frame when the ids step by 1, 0.04 s when they step by 10 (as in the ETH/UCY-derived
            files).
        name: recording name; defaults to the file stem.

    Returns:
        :class:`Recording`.

    Raises:
        LogFormatError: invalid JSON, a line that is neither a track nor a scene, a missing or
            non-numeric ``f``/``p``/``x``/``y``, a non-finite value, a duplicate (frame, ped) pair, or
            no track rows.
    """
    tracks_raw: list[tuple[int, float, str, float, float]] = []
    scenes = 0
    fps_seen: set[float] = set()
    skipped = 0
    for lineno, text in _iter_lines(path):
        s = text.strip()
        if not s:
            skipped += 1
            continue
        try:
            obj = json.loads(s)
        except json.JSONDecodeError as e:
            raise LogFormatError(path, lineno, f"invalid JSON: {e.msg} (column {e.colno})") from None
        if not isinstance(obj, dict) or len(obj) != 1 or not ({"track", "scene"} & set(obj)):
            keys = list(obj) if isinstance(obj, dict) else type(obj).__name__
            raise LogFormatError(path, lineno, f"expected a {{'track': ...}} or {{'scene': ...}} object, got {keys}")
        if "scene" in obj:
            scenes += 1
            sc = obj["scene"]
            if isinstance(sc, dict) and isinstance(sc.get("fps"), (int, float)) and not isinstance(sc.get("fps"), bool):
                fps = float(sc["fps"])
                if not (math.isfinite(fps) and fps > 0 and math.isfinite(1.0 / fps) and 1.0 / fps < 3600.0):
                    raise LogFormatError(
                        path, lineno, f"scene 'fps' must be a positive frame rate (at least one frame an hour), got {sc['fps']!r}", "fps"
                    )
                fps_seen.add(fps)
            continue
        tr = obj["track"]
        if not isinstance(tr, dict):
            raise LogFormatError(path, lineno, f"'track' must be an object, got {tr!r}")
        for key in ("f", "p", "x", "y"):
            if key not in tr:
                raise LogFormatError(path, lineno, f"track is missing key {key!r}", key)
        f = _json_number(path, lineno, tr["f"], "f")
        p = tr["p"]
        if isinstance(p, bool) or not isinstance(p, (int, float, str)) or str(p).strip() == "":
            raise LogFormatError(path, lineno, f"invalid agent id {p!r} in column 'p'", "p")
        x = _json_number(path, lineno, tr["x"], "x")
        y = _json_number(path, lineno, tr["y"], "y")
        tracks_raw.append((lineno, f, _agent_id(str(p)), x, y))
    if not tracks_raw:
        raise LogFormatError(path, None, f"empty file: no track rows ({scenes} scene lines)")
    if seconds_per_frame is None:
        fps = next(iter(fps_seen)) if len(fps_seen) == 1 else 0.0
        interval = 1.0 / fps if math.isfinite(fps) and fps > 0 else ANNOTATION_DT
        step = _most_common_step([r[1] for r in tracks_raw])
        spf = interval / step if step else interval
        inferred = True
    else:
        spf = _check_spf(seconds_per_frame)
        inferred = False
    rows = _Rows(path)
    for lineno, f, p, x, y in tracks_raw:
        rows.add(p, f * spf, x, y, lineno)
    return _finish(
        rows,
        path,
        name,
        skipped,
        scene_lines=scenes,
        seconds_per_frame=spf,
        seconds_per_frame_inferred=inferred,
    )


# ----------------------------------------------------------------------------------------------
# ROS bags (optional)
# ----------------------------------------------------------------------------------------------


def _position_of(msg: Any) -> Any:
    """Return the geometry_msgs/Point-like object of a pose-carrying message, or None."""
    for chain in (("pose", "pose", "position"), ("pose", "position"), ("point",), ("position",)):
        obj = msg
        for attr in chain:
            obj = getattr(obj, attr, None)
            if obj is None:
                break
        if obj is not None and hasattr(obj, "x") and hasattr(obj, "y"):
            return obj
    return None


def read_rosbag(
    path: PathLike,
    topic: str | Sequence[str],
    name: str | None = None,
    use_header_stamp: bool = True,
) -> Recording:
    """Read positions from a ROS 1 (``.bag``) or ROS 2 (folder / ``.db3`` / ``.mcap``) bag.

    Needs the optional pure-Python ``rosbags`` package (``pip install gsc_torch[rosbag]``).

    Args:
        path: the bag file (ROS 1) or bag folder (ROS 2).
        topic: topic(s) to read; each becomes one track whose agent id is the topic name. Supported
            messages carry a position: ``geometry_msgs/PoseStamped`` (``pose.position``),
            ``nav_msgs/Odometry`` and ``PoseWithCovarianceStamped`` (``pose.pose.position``),
            ``geometry_msgs/PointStamped`` (``point``).
        name: recording name; defaults to the bag's stem.
        use_header_stamp: time from ``header.stamp`` (seconds) (default True); if False, or a message
            has no header, the bag's receive time stamp is used.

    Returns:
        times in seconds as recorded (not shifted to start at zero); x, y of the position.

    Raises:
        ImportError: ``rosbags`` is not installed.
        LogFormatError: a topic is not in the bag, a message has no position, a value is non-finite, a
            topic has two messages with the same stamp, or no message was read. ``line`` is the
            1-based index of the message on its topic.
    """
    try:
        from rosbags.highlevel import AnyReader  # type: ignore[import-not-found]
    except ImportError as e:
        raise ImportError("read_rosbag needs the optional 'rosbags' package: pip install gsc_torch[rosbag]") from e
    topics = [topic] if isinstance(topic, str) else list(topic)
    rows = _Rows(path)
    counts: dict[str, int] = {tp: 0 for tp in topics}
    with AnyReader([Path(path)]) as reader:
        available = sorted({c.topic for c in reader.connections})
        missing = [tp for tp in topics if tp not in available]
        if missing:
            raise LogFormatError(path, None, f"topic(s) {missing} not in bag; topics: {available}")
        conns = [c for c in reader.connections if c.topic in topics]
        for conn, timestamp, raw in reader.messages(connections=conns):
            counts[conn.topic] += 1
            idx = counts[conn.topic]
            msg = reader.deserialize(raw, conn.msgtype)
            pos = _position_of(msg)
            if pos is None:
                raise LogFormatError(path, idx, f"message type {conn.msgtype} on {conn.topic} has no position", conn.topic)
            stamp = getattr(getattr(msg, "header", None), "stamp", None)
            if use_header_stamp and stamp is not None:
                t = float(stamp.sec) + 1e-9 * float(stamp.nanosec)
            else:
                t = 1e-9 * float(timestamp)
            x, y = float(pos.x), float(pos.y)
            for v, c in ((t, "t"), (x, "x"), (y, "y")):
                if not math.isfinite(v):
                    raise LogFormatError(path, idx, f"non-finite value {v!r} in column {c!r}", c)
            rows.add(conn.topic, t, x, y, idx)
    p = Path(path)
    return _finish(rows, path, name if name is not None else p.stem, 0, messages=counts)


# ----------------------------------------------------------------------------------------------
# dispatch
# ----------------------------------------------------------------------------------------------


def _guess_format(path: PathLike) -> str:
    p = Path(path)
    suffix = p.suffix.lower()
    if p.is_dir() or suffix in (".bag", ".db3", ".mcap"):
        return "rosbag"
    if suffix in (".ndjson", ".jsonl", ".json"):
        return "trajnetpp"
    if suffix in (".csv", ".tsv"):
        return "csv"
    if p.stem.lower().startswith("obsmat"):
        return "obsmat"
    for _, text in _iter_lines(path):
        s = text.strip()
        if not s or s.startswith("#"):
            continue
        if s.startswith("{"):
            return "trajnetpp"
        fields = s.split()
        try:
            [float(f) for f in fields]
        except ValueError:
            return "csv"  # a header row
        if len(fields) == 8:
            return "obsmat"
        if len(fields) == 4:
            return "eth_ucy"
        raise LogFormatError(
            path, None, f"cannot tell the format from a first row of {len(fields)} numeric fields; pass format= one of {LOG_FORMATS}"
        )
    raise LogFormatError(path, None, "empty file: no data rows")


def read_log(path: PathLike, format: str = "auto", **kw: Any) -> Recording:
    """Read any supported log, choosing the reader from ``format`` or from the file.

    Args:
        path: the log.
        format: one of ``"auto"``, ``"eth_ucy"``, ``"obsmat"``, ``"csv"``, ``"trajnetpp"``, ``"rosbag"``.
            ``"auto"`` picks by extension (``.bag/.db3/.mcap`` or a folder: rosbag;
            ``.ndjson/.jsonl/.json``: trajnetpp; ``.csv/.tsv``: csv), then by name (``obsmat*``), then
            by the first non-blank line (``{``: trajnetpp; a non-numeric field, i.e. a header: csv;
            8 numbers: obsmat; 4 numbers: eth_ucy).
        **kw: passed to the chosen reader (for example ``seconds_per_frame`` or ``topic``).

    Returns:
        :class:`Recording`.
    """
    readers = {
        "eth_ucy": read_eth_ucy,
        "obsmat": read_obsmat,
        "csv": read_csv,
        "trajnetpp": read_trajnetpp,
        "rosbag": read_rosbag,
    }
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"log {str(path)!r} not found")
    if p.is_dir() and not (p / "metadata.yaml").is_file() and format in ("auto", "rosbag"):
        raise LogFormatError(path, None, "is a directory, not a log file (a ROS 2 bag folder holds metadata.yaml)")
    fmt = _guess_format(path) if format == "auto" else format
    if fmt not in readers:
        raise ValueError(f"unknown format {format!r}; expected 'auto' or one of {LOG_FORMATS}")
    return readers[fmt](path, **kw)  # type: ignore[operator]
