"""Files written whole or not at all: a temporary file in the same folder, fsync, rename, fsync the folder.

A reader (or a crash, a full disk, a signal at any moment) sees either the old file or the new
one, never a part of either; a temporary file left by a kill is named ``.<name>.*.tmp``.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def _fsync_folder(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return                                  # (a folder can't be opened on some systems; the rename stands)
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_atomic(path: str | Path, data: str | bytes, exclusive: bool = False) -> Path:
    """Write ``data`` (text as UTF-8) to ``path`` in one step.

    Parameters
    ----------
    exclusive : bool
        Refuse (:class:`FileExistsError`) when ``path`` exists, instead of replacing it.

    Raises
    ------
    OSError
        The folder can't be written, the disk is full...: ``path`` is then as it was.
    """
    path = Path(path)
    raw = data.encode("utf-8") if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())
        if exclusive:
            os.link(tmp, path)                  # fails if path exists: never replaces another file
            os.unlink(tmp)
        else:
            os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    _fsync_folder(path.parent)
    return path
