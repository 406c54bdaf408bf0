"""One lock per subject, so that two commands never stimulate or write one subject at once.

The lock is an OS file lock (``flock``) on ``<subjects>/.locks/<id>.lock``: the kernel releases
it when the holding process ends in any way (SIGKILL, a crash), so a stale lock never blocks.
The file holds who took it (command, pid, host, start time), for the refusal's message; fesrun
never removes it, and a lock is taken only on the file that still bears the name once it is locked.
Removing ``.locks`` by hand while a command runs defeats it (a second command then locks a new
file); there is no reason to, since a stale lock never blocks.

Within one process the lock is re-entrant (a count per lock file): it keeps other processes
out, and a library user who prepares a session twice is not refused by itself.
"""

from __future__ import annotations

import json
import os
import shlex
import socket
import sys
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from ..errors import InputError
from .names import check_id, inside

try:
    import fcntl
except ImportError:                             # pragma: no cover - Windows: no flock, so no lock (README)
    fcntl = None

LOCK_FOLDER = ".locks"


class SubjectBusy(InputError):
    """Another process holds the subject's lock (exit code 2: nothing was stimulated)."""


@dataclass
class _Held:
    """A lock this process holds: its descriptor (closing it releases the flock) and how many holds share it."""

    fd: int
    count: int


_HELD: dict[Path, _Held] = {}


def command_line() -> str:
    """Return this process's command line as a user typed it (``fesrun identify P1 ...``)."""
    name = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else "fesrun"
    if name in ("__main__.py", "-c", "-m"):
        name = "fesrun"
    return shlex.join([name, *sys.argv[1:]])


HOLDER_NOTE_WAIT_s = 0.5      # how long a refused command waits for a holder that has just locked to write its note


def _holder_text(fd: int) -> str:
    """Who holds the lock, from its note. A holder writes the note just after it locks: a command refused in
    between (two started together) reads again for up to :data:`HOLDER_NOTE_WAIT_s` before it says less."""
    deadline = time.monotonic() + HOLDER_NOTE_WAIT_s
    while True:
        try:
            raw = os.pread(fd, 4096, 0).decode("utf-8", "replace")
            info = json.loads(raw)
            return (f"`{info['command']}` (pid {info['pid']} on {info['host']}, since {info['since']})")
        except (OSError, ValueError, KeyError, TypeError):
            if time.monotonic() >= deadline:
                return "another fesrun process"
            time.sleep(0.01)


def _open_lock_file(folder: Path, path: Path, subject_id: str) -> int:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        return os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
    except OSError as exc:
        raise InputError(f"can't create the lock of subject {subject_id} in {folder} "
                         f"({exc.strerror or exc}); the subjects folder must be writable") from None


def _still_named(fd: int, path: Path) -> bool:
    """True if the locked descriptor is still the file at ``path`` (not one removed or replaced since it was opened)."""
    try:
        named, held = os.stat(path), os.fstat(fd)
    except OSError:
        return False
    return (named.st_dev, named.st_ino) == (held.st_dev, held.st_ino)


class SubjectLock:
    """The subject's lock, held by this process until :meth:`release` (or the process ends)."""

    def __init__(self, path: Path, subject_id: str):
        self.path, self.subject_id = path, subject_id
        self._released = False

    def release(self) -> None:
        """Release this hold (once); the lock goes when the process's last hold does."""
        if self._released:
            return
        self._released = True
        held = _HELD.get(self.path)
        if held is None:
            return
        held.count -= 1
        if held.count == 0:
            del _HELD[self.path]
            os.close(held.fd)                   # closing the descriptor releases the flock

    def __enter__(self) -> SubjectLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def lock_subject(subjects_dir: str | Path, subject_id: str) -> SubjectLock:
    """Take the subject's lock, or raise :class:`SubjectBusy` naming who holds it.

    Raises
    ------
    SubjectBusy
        Another process holds it (exit code 2).
    InputError
        The lock file can't be created (the subjects folder isn't writable).
    """
    check_id(subject_id)
    folder = inside(subjects_dir, LOCK_FOLDER)
    path = inside(folder, f"{subject_id}.lock").resolve()
    held = _HELD.get(path)
    if held is not None:
        held.count += 1
        return SubjectLock(path, subject_id)
    for _ in range(100):
        fd = _open_lock_file(folder, path, subject_id)
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:             # EWOULDBLOCK: another process holds it
                holder = _holder_text(fd)
                os.close(fd)
                raise SubjectBusy(f"subject {subject_id} is in use by {holder}; one command at a time may "
                                  f"stimulate or write a subject") from None
            except OSError as exc:              # ENOLCK (some network shares)...: not a holder, a file system
                os.close(fd)
                raise InputError(f"can't lock {path} ({exc.strerror or exc}): this file system does not take "
                                 f"file locks; keep the subjects folder on a local disk") from None
        if _still_named(fd, path):
            break
        os.close(fd)                                # removed or replaced meanwhile: lock the file now named so
    else:
        raise InputError(f"the lock file {path} keeps being replaced; is something removing {folder}?")
    info = {"command": command_line(), "pid": os.getpid(), "host": socket.gethostname(),
            "since": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")}
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(info).encode("utf-8"), 0)
    except OSError:
        pass                                    # the lock holds without its note (a full disk, say)
    _HELD[path] = _Held(fd, 1)
    return SubjectLock(path, subject_id)
