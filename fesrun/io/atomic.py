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


def _link_exclusive(tmp: str, path: Path, raw: bytes) -> None:
    """Give the written ``tmp`` the name ``path`` unless that exists (:class:`FileExistsError`).

    A hard link does it in one step; where the file system has none (FAT, some network shares),
    the name is created exclusively and written -- not in one step, but never over another file.
    """
    try:
        os.link(tmp, path)
        return
    except FileExistsError:
        raise
    except OSError:
        pass
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        os.unlink(path)
        raise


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
            _link_exclusive(tmp, path, raw)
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
