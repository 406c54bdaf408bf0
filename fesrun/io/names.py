"""Names that become parts of paths: one validator for every id, and a join that can't leave its folder.

Ids arrive from the command line, from session-file attributes and from subject files; each goes
through :func:`check_id` (a full match: a trailing newline or a ``/`` never passes), and every
path fesrun writes is made with :func:`inside`, which refuses one that would resolve outside its
folder (``..``, an absolute part, a symbolic link pointing elsewhere).
"""

from __future__ import annotations

import re
from pathlib import Path

from ..errors import InputError

ID_MAX_CHARS = 64
_ID = re.compile(rf"[A-Za-z0-9][A-Za-z0-9_.-]{{0,{ID_MAX_CHARS - 1}}}")


def check_id(name: object, what: str = "subject id") -> str:
    """Return ``name`` if it is a usable id (a file-name part), else raise :class:`InputError`.

    An id starts with a letter or digit and holds only letters, digits, ``.``, ``_`` and ``-``
    (at most :data:`ID_MAX_CHARS` characters), so that ``subjects/<id>.yaml`` is always a file
    of that folder.
    """
    if not isinstance(name, str) or _ID.fullmatch(name) is None:
        raise InputError(f"{what} {name!r} must start with a letter or digit and hold only letters, digits, "
                         f"'.', '_' and '-' (at most {ID_MAX_CHARS} characters)")
    return name


def inside(folder: str | Path, *parts: str) -> Path:
    """Return ``folder/part/...``, refusing (:class:`InputError`) a path that resolves outside ``folder``."""
    folder = Path(folder)
    path = folder.joinpath(*parts)
    root = folder.resolve()
    target = path.resolve()
    if target != root and root not in target.parents:
        raise InputError(f"{path} would be outside {folder} (resolves to {target})")
    return path
