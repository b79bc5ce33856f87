"""Per-episode records on disk: crash-safe, resumable, shardable.

Protocol (one file per chunk, renamed atomically):

* The episodes of a scenario are cut into fixed chunks by their position in the scenario's
  deterministic episode list (chunk ``i`` = episodes ``[i C, (i+1) C)``, ``C = chunk_size``).
  Chunk ``i`` of scenario ``s`` is written to ``records/<s>.<i:06d>.jsonl``: every record of
  every arbiter for those episodes, one JSON object per line, keyed by its ``id``
  (``<episode key>|<arbiter>``).
* A chunk is written to a temporary file in the same folder, flushed and fsync'ed, then
  ``os.replace``-d onto its final name and the folder fsync'ed (:func:`gsc_torch.io.atomic_write`,
  used for every file of the run folder). A chunk file therefore either
  exists complete or not at all; a kill leaves at most a ``*.tmp`` file, which is ignored and
  removed on the next start.
* Resume: a chunk whose file exists is skipped. Nothing is lost (an unfinished chunk is redone)
  and nothing is counted twice (each chunk has one file; :meth:`RecordStore.read` also rejects
  duplicate ids). Since chunks are cut by position, not by what is left, a resumed run computes
  exactly the batches an uninterrupted run computes.
* Several processes: process ``r`` of ``W`` takes the chunks with ``i % W == r`` (they share the
  folder; no two write the same file). The merged records are those of one process, because the
  batches are the same.
* The run folder remembers a fingerprint of everything that decides the records (``run.json``:
  the resolved configuration, the content hash of every file it references, size and mtime of
  every data file read, the package version); resuming with any part different is refused, and
  the refusal says which part differs. Records without a ``run.json`` are refused too.
* One run at a time: :class:`RunLock` holds an exclusive lock on the folder (``filelock``,
  released by the OS if the holder dies); a second run on it stops at once, naming the holder.
* At the end the chunks are merged, sorted by id, into ``episodes.jsonl`` (atomically too).

Records hold plain JSON values; a NaN is written as ``null``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path
from typing import Any, Iterable

from ..io import atomic_write

__all__ = ["RecordStore", "RunLock", "RunFolderError", "config_fingerprint", "file_digest", "jsonable"]


class RunFolderError(RuntimeError):
    """The run folder cannot be used as asked (in use, another experiment, corrupt); the message
    says why and what to do."""


def jsonable(v: Any) -> Any:
    """Plain JSON value: floats NaN/inf -> None, tuples -> lists, numpy/torch scalars -> Python."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, (bool, int, str)) or v is None:
        return v
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if hasattr(v, "item"):
        return jsonable(v.item())
    return str(v)


def config_fingerprint(config: dict[str, Any]) -> str:
    """SHA-256 of a configuration (canonical JSON)."""
    blob = json.dumps(jsonable(config), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file's content."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """What differs between two fingerprints, in words."""
    out = []
    for part in sorted(set(old) | set(new)):
        a, b = old.get(part), new.get(part)
        if a == b:
            continue
        if isinstance(a, dict) and isinstance(b, dict):
            for k in sorted(set(a) | set(b)):
                if a.get(k) != b.get(k):
                    what = "added" if k not in a else ("removed" if k not in b else "changed")
                    out.append(f"{part} {k!r} {what}")
        else:
            out.append(f"{part} changed ({str(a)[:16]} -> {str(b)[:16]})")
    return out


class RunLock:
    """Exclusive lock on a run folder for the life of a run (a context manager).

    Raises:
        RunFolderError: another process holds the folder (its pid, host and start time named).
    """

    def __init__(self, run_dir: str | Path) -> None:
        self.run_dir = Path(run_dir)
        self.owner = self.run_dir / ".gsc-eval.owner.json"
        self._lock: Any = None

    def __enter__(self) -> "RunLock":
        import socket
        import time

        from filelock import FileLock, Timeout

        self.run_dir.mkdir(parents=True, exist_ok=True)
        lock = FileLock(str(self.run_dir / ".gsc-eval.lock"), timeout=0)
        try:
            lock.acquire()
        except Timeout:
            try:
                who = json.loads(self.owner.read_text())
                holder = f"gsc-eval pid {who.get('pid')} on {who.get('host')} since {who.get('started')}"
            except (OSError, ValueError):
                holder = "another gsc-eval process"
            raise RunFolderError(
                f"run folder {self.run_dir} is in use by {holder}; wait for it to finish or pass --run_dir <another folder>"
            ) from None
        self._lock = lock
        atomic_write(
            self.owner, json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "started": time.strftime("%Y-%m-%d %H:%M:%S")}) + "\n"
        )
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._lock is not None:
            self.owner.unlink(missing_ok=True)
            self._lock.release()
            self._lock = None


class RecordStore:
    """The ``records/`` folder of a run (see the module docstring for the protocol)."""

    def __init__(self, run_dir: str | Path) -> None:
        self.run_dir = Path(run_dir)
        self.dir = self.run_dir / "records"

    def prepare(self, fingerprint: dict[str, Any], *, clean: bool = True) -> bool:
        """Create the folders, check the fingerprint; returns True when resuming a run.

        Raises:
            RunFolderError: the folder holds records of another run (what differs is named),
                records without ``run.json``, or a corrupt ``run.json``.
        """
        self.dir.mkdir(parents=True, exist_ok=True)
        meta = self.run_dir / "run.json"
        has_records = any(self.dir.glob("*.jsonl"))
        resuming = False
        if meta.exists():
            try:
                old = json.loads(meta.read_text()).get("fingerprint")
            except (ValueError, AttributeError):
                raise RunFolderError(
                    f"{meta} is corrupt (not the JSON gsc-eval writes); delete the run folder or pass --run_dir <another folder>"
                ) from None
            if old != fingerprint and has_records:
                diff = _differences(old, fingerprint) if isinstance(old, dict) else ["the fingerprint format (an older gsc-eval)"]
                raise RunFolderError(
                    f"run folder {self.run_dir} holds records of another run: {'; '.join(diff[:6])}"
                    f"{' ...' if len(diff) > 6 else ''}; resume with the same command and files, or pass --run_dir <another folder>"
                )
            resuming = has_records
        elif has_records:
            raise RunFolderError(
                f"run folder {self.run_dir} holds records but no run.json, so they cannot be matched to this run; "
                "pass --run_dir <another folder> or delete the folder"
            )
        if clean:
            for tmp in self.dir.glob(".*.tmp"):
                tmp.unlink(missing_ok=True)
        atomic_write(meta, json.dumps({"fingerprint": fingerprint}, indent=2, sort_keys=True) + "\n")
        return resuming

    def chunk_path(self, scenario: str, index: int) -> Path:
        return self.dir / f"{scenario}.{index:06d}.jsonl"

    def done(self, scenario: str, index: int) -> bool:
        return self.chunk_path(scenario, index).exists()

    def write_chunk(self, scenario: str, index: int, records: Iterable[dict[str, Any]]) -> Path:
        """Atomically write one chunk's records."""
        path = self.chunk_path(scenario, index)
        text = "".join(json.dumps(jsonable(r), sort_keys=True, allow_nan=False) + "\n" for r in records)
        atomic_write(path, text)
        return path

    def read(self) -> list[dict[str, Any]]:
        """Every record of every chunk, sorted by id.

        Raises:
            ValueError: a line is not JSON, or an id appears twice.
        """
        out: dict[str, dict[str, Any]] = {}
        for path in sorted(self.dir.glob("*.jsonl")):
            with open(path, encoding="utf-8") as f:
                for n, line in enumerate(f, 1):
                    try:
                        rec = json.loads(line)
                    except json.JSONDecodeError as e:
                        raise ValueError(f"{path.name}:{n}: not a JSON record ({e})") from None
                    rid = rec["id"]
                    if rid in out:
                        raise ValueError(f"{path.name}:{n}: duplicate record id {rid!r}")
                    out[rid] = rec
        return [out[k] for k in sorted(out)]

    def merge(self, name: str = "episodes.jsonl") -> tuple[Path, list[dict[str, Any]]]:
        """Write all records, sorted by id, to ``<run_dir>/<name>`` (atomically)."""
        recs = self.read()
        path = self.run_dir / name
        atomic_write(path, "".join(json.dumps(r, sort_keys=True) + "\n" for r in recs))
        return path, recs
