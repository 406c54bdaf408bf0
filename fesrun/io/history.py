"""Earlier versions of a subject file, kept before each write: ``<subjects>/history/<id>/<time>.yaml``.

A version is named by when it was written (its modification time, to the microsecond, UTC) and
created exclusively (``-2``, ``-3``... on a clash), so no save ever replaces a kept version, however
many happen in one second.
"""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

from .atomic import write_atomic
from .names import check_id, inside

HISTORY_FOLDER = "history"


def keep_previous(path: str | Path, subject_id: str, history_dir: str | Path | None = None) -> Path | None:
    """Copy the subject file at ``path`` (if any) into its history folder; return the copy's path.

    Parameters
    ----------
    history_dir : path-like, optional
        Default: ``<path's folder>/history``.

    Raises
    ------
    OSError
        The copy could not be written (the caller must then not replace ``path``).
    """
    path = Path(path)
    try:
        data, stat = path.read_bytes(), path.stat()
    except FileNotFoundError:
        return None
    folder = inside(Path(history_dir) if history_dir else path.parent / HISTORY_FOLDER, check_id(subject_id))
    folder.mkdir(parents=True, exist_ok=True)
    stamp = datetime.fromtimestamp(stat.st_mtime_ns / 1e9, timezone.utc).strftime("%Y-%m-%dT%H-%M-%S.%fZ")
    for n in range(1, 10_000):
        keep = inside(folder, f"{stamp}.yaml" if n == 1 else f"{stamp}-{n}.yaml")
        try:
            return write_atomic(keep, data, exclusive=True)
        except FileExistsError:
            continue
    raise FileExistsError(f"too many versions named {stamp} in {folder}")
