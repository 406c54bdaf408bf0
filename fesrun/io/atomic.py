"""Files written whole or not at all: a temporary file in the same folder, fsync, rename, fsync the folder.

A reader (or a crash, a full disk, a signal at any moment) sees either the old file or the new
one, never a part of either; a temporary file left by a kill is named ``.<name>.*.tmp``.
"""

from __future__ import annotations

import errno
import os
import stat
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


def _mode_for(path: Path) -> int:
    """The permission bits the new file gets: the old file's, else what the umask allows (as ``open`` would)."""
    try:
        return stat.S_IMODE(path.stat().st_mode)
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


def write_atomic(path: str | Path, data: str | bytes, exclusive: bool = False) -> Path:
    """Write ``data`` (text as UTF-8) to ``path`` in one step.

    Only a regular file is ever replaced: a symbolic link, a device (``/dev/null``), a FIFO or a
    folder at ``path`` is refused, so a mistyped output name can't destroy one. The new file keeps
    the old one's permissions (a lab's shared files stay readable to the group).

    Parameters
    ----------
    exclusive : bool
        Refuse (:class:`FileExistsError`) when ``path`` exists, instead of replacing it.

    Raises
    ------
    OSError
        The folder can't be written, the disk is full, ``path`` is not a regular file...: ``path``
        is then as it was. The error names ``path``.
    """
    path = Path(path)
    raw = data.encode("utf-8") if isinstance(data, str) else data
    try:
        existing = path.lstat()
    except FileNotFoundError:
        existing = None
    if existing is not None and not stat.S_ISREG(existing.st_mode):
        raise OSError(errno.EEXIST, "exists and is not a regular file (fesrun replaces only regular files)",
                      str(path))
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(path)) from exc
    try:
        os.fchmod(fd, _mode_for(path))
        with os.fdopen(fd, "wb") as f:
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())
        if exclusive:
            _link_exclusive(tmp, path, raw)
            os.unlink(tmp)
        else:
            os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError) and not isinstance(exc, FileExistsError) and exc.filename is None:
            raise OSError(exc.errno, exc.strerror, str(path)) from exc     # (a full disk's error names no file)
        raise
    _fsync_folder(path.parent)
    return path
