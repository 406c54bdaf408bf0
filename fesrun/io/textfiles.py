"""Reading a text file named by the user, without trusting what the name points to.

A file name on the command line or in a settings file can point to anything: a FIFO that nobody
writes to (an ordinary ``read`` waits forever), ``/dev/zero`` or ``/dev/urandom`` (endless data), a
directory, a multi-gigabyte log given by mistake. :func:`read_user_text` reads regular files only,
never waits on one that is not, and never reads more than a limit the caller sets, so that every
file kind (protocols, subjects, rigs, tables) is refused with a message instead of a hang, a
``MemoryError`` or a traceback.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable
from typing import Any, TypeVar

MIB = 1024 * 1024
"""One mebibyte, the unit the callers' limits are written in."""

_CHUNK = 64 * 1024  # bytes asked of each os.read

# Open without waiting: opening a FIFO for reading blocks until a writer appears, unless O_NONBLOCK.
# O_NOCTTY: a terminal device named by mistake must not become our controlling terminal.
_NONBLOCK = getattr(os, "O_NONBLOCK", 0)  # 0 where the system has none (Windows, which has no FIFOs to open)
_OPEN_FLAGS = os.O_RDONLY | _NONBLOCK | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_BINARY", 0)

T = TypeVar("T")

Fail = Callable[[int | None, str], Exception]
"""Makes the caller's error from a line (1-based, or None for the whole file) and a message."""


def read_user_text(path: str | os.PathLike, fail: Fail, *, limit_bytes: int, what: str,
                   encoding: str = "utf-8") -> str:
    """Return the text of the regular file ``path``, at most ``limit_bytes`` long.

    ``what`` names the kind of file expected, e.g. ``"a YAML file"``; it ends the messages
    (``give a YAML file``, ``the limit for a YAML file``). Every refusal is ``raise fail(line,
    message)``:

    - a missing file: ``file not found``;
    - anything but a regular file (a directory, FIFO, device, socket): ``can't read the file: not a
      regular file (a FIFO); give ...``. The name is checked with ``os.stat`` (which does not open,
      so never blocks) and then, after a non-blocking open, the open descriptor itself with
      ``os.fstat``, so a file swapped in between is caught too;
    - more than ``limit_bytes``: ``the file is larger than 1 MiB (the limit for ...)``. At most
      ``limit_bytes + 1`` bytes are ever read, so a file that grows while being read is refused
      too, and memory stays bounded;
    - bytes that are not ``encoding``: ``can't read the file: not UTF-8 text ...``, at their line;
    - any other ``OSError`` (no permission, ...): ``can't read the file: <the system's reason>``.
    """
    _check_regular(_system(fail, os.stat, path), fail, what)
    fd = _system(fail, os.open, path, _OPEN_FLAGS)
    try:
        _check_regular(_system(fail, os.fstat, fd), fail, what)
        if _NONBLOCK:
            _system(fail, os.set_blocking, fd, True)  # a regular file: ordinary reads from here on
        data = _system(fail, _read_at_most, fd, limit_bytes + 1)
    finally:
        os.close(fd)
    if len(data) > limit_bytes:
        raise fail(None, _too_large(limit_bytes, what))
    return _decode(data, encoding, fail)


def _system(fail: Fail, call: Callable[..., T], *args: Any) -> T:
    """Return ``call(*args)``; a system error becomes the caller's (``file not found`` or ``can't read the file``)."""
    try:
        return call(*args)
    except FileNotFoundError:
        raise fail(None, "file not found") from None
    except (OSError, ValueError) as exc:  # ValueError: a name with a NUL byte in it
        raise fail(None, f"can't read the file: {exc}") from None


def _check_regular(status: os.stat_result, fail: Fail, what: str) -> None:
    """Refuse anything but a regular file; the message says what it is instead."""
    if not stat.S_ISREG(status.st_mode):
        raise fail(None, f"can't read the file: not a regular file ({_kind(status.st_mode)}); give {what}")


def _kind(mode: int) -> str:
    """Name the kind of a file that is not a regular one."""
    kinds = [(stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
             (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")]
    return next((name for test, name in kinds if test(mode)), "a special file")


def _read_at_most(fd: int, size: int) -> bytes:
    """Read from ``fd`` until its end or until ``size`` bytes, whichever comes first."""
    chunks, left = [], size
    while left > 0:
        chunk = os.read(fd, min(left, _CHUNK))
        if not chunk:
            break
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def _too_large(limit_bytes: int, what: str) -> str:
    """The message for a file over ``limit_bytes``."""
    size = f"{limit_bytes // MIB} MiB" if limit_bytes % MIB == 0 else f"{limit_bytes} bytes"
    return f"the file is larger than {size} (the limit for {what})"


def _decode(data: bytes, encoding: str, fail: Fail) -> str:
    """Decode ``data``; bytes that are not ``encoding`` are refused at their line."""
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        byte = data[exc.start:exc.start + 1].hex()
        name = "UTF-8" if encoding.lower().replace("_", "-").startswith("utf-8") else encoding
        raise fail(line, f"can't read the file: not {name} text (byte 0x{byte}); save it as {name}") from None
