"""Crash-safe file writing: the one atomic-write helper of the package (standard library only).

:func:`atomic_write` guarantees that a reader of ``path`` sees either the old file or the whole
new one, never a torn write, and that the new content survives a power loss once it returns:

1. the data go to a fresh temporary file in the same folder (``.<name>.<random>.tmp``, so the
   rename below stays on one file system, and two writers never share a temporary file);
2. the file is flushed and ``fsync``-ed;
3. its permissions become those of a newly created file (``0o666`` less the umask);
4. it is ``os.replace``-d onto ``path`` (atomic on POSIX and Windows) and the folder is
   ``fsync``-ed, so the rename itself is durable;
5. on any error the temporary file is removed and the error re-raised; ``path`` is untouched.

A process killed between 1 and 4 leaves a ``.*.tmp`` file; callers that resume clean those up
(``gsc_torch.evaluation.records.RecordStore.prepare``).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import BinaryIO, Callable, Union

__all__ = ["atomic_write"]

Content = Union[str, bytes, Callable[[BinaryIO], object]]


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory file descriptors
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def atomic_write(path: str | os.PathLike[str], content: Content, *, encoding: str = "utf-8") -> Path:
    """Replace ``path`` with ``content`` atomically and durably (see the module docstring).

    Args:
        path: the file to write; its folder must exist.
        content: text (encoded with ``encoding``, newlines written as given), bytes, or a function
            that writes to the open binary file (``lambda f: torch.save(obj, f)``).
        encoding: the encoding of text content.

    Returns:
        The path written.

    Example:
        >>> import tempfile, pathlib
        >>> p = atomic_write(pathlib.Path(tempfile.mkdtemp()) / "a.txt", "hello\\n")
        >>> p.read_text()
        'hello\\n'
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            if isinstance(content, str):
                f.write(content.encode(encoding))
            elif isinstance(content, (bytes, bytearray, memoryview)):
                f.write(content)
            else:
                content(f)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)
    return path
