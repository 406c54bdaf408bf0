"""The file layer's guarantees one by one: ids, paths inside their folder, atomic writes, the subject lock."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

import fesrun.io.atomic as atomic
from fesrun.errors import InputError
from fesrun.io.locks import SubjectBusy, lock_subject
from fesrun.io.names import check_id, inside


@pytest.mark.parametrize("name", ["P1", "S07", "sci-2.left_leg", "A" * 64, "0"])
def test_usable_ids_pass(name):
    assert check_id(name) == name


@pytest.mark.parametrize("name", ["", "P1\n", "\nP1", "P1 ", "../P1", "P1/x", "/P1", ".P1", "-P1", "..", "A" * 65,
                                  "P\u00fc1", "P1\x00", 7, None])
def test_unusable_ids_are_refused(name):
    with pytest.raises(InputError, match="must start with a letter or digit"):
        check_id(name)


def test_a_path_that_would_leave_its_folder_is_refused(tmp_path):
    assert inside(tmp_path, "a", "b.yaml") == tmp_path / "a" / "b.yaml"
    for parts in (("..", "x"), ("/etc/passwd",), ("a/../../x",)):
        with pytest.raises(InputError, match="would be outside"):
            inside(tmp_path, *parts)
    (tmp_path / "link").symlink_to("/tmp")
    with pytest.raises(InputError, match="would be outside"):
        inside(tmp_path, "link", "x.yaml")


def test_an_atomic_write_replaces_whole_or_leaves_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "s.yaml"
    atomic.write_atomic(path, "old")
    atomic.write_atomic(path, "new")
    assert path.read_text() == "new"

    def fails(src, dst):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(atomic.os, "replace", fails)
    with pytest.raises(OSError, match="No space left"):
        atomic.write_atomic(path, "newer")
    assert path.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.yaml"]      # no temporary file left


def test_an_exclusive_write_never_replaces_a_file_even_without_hard_links(tmp_path, monkeypatch):
    atomic.write_atomic(tmp_path / "a", "one", exclusive=True)
    with pytest.raises(FileExistsError):
        atomic.write_atomic(tmp_path / "a", "two", exclusive=True)

    def no_links(src, dst):
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(atomic.os, "link", no_links)
    atomic.write_atomic(tmp_path / "b", "three", exclusive=True)
    with pytest.raises(FileExistsError):
        atomic.write_atomic(tmp_path / "b", "four", exclusive=True)
    assert (tmp_path / "a").read_text() == "one" and (tmp_path / "b").read_text() == "three"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b"]


def test_an_atomic_write_keeps_the_files_permissions_and_replaces_only_regular_files(tmp_path):
    path = tmp_path / "s.yaml"
    atomic.write_atomic(path, "one")
    umask = os.umask(0)
    os.umask(umask)
    assert (path.stat().st_mode & 0o777) == 0o666 & ~umask          # as open() would have made it
    path.chmod(0o640)
    atomic.write_atomic(path, "two")
    assert (path.stat().st_mode & 0o777) == 0o640                    # the lab's group keeps reading it
    (tmp_path / "link").symlink_to(path)
    os.mkfifo(tmp_path / "fifo")
    for special in ("link", "fifo"):
        with pytest.raises(OSError, match="exists and is not a regular file") as info:
            atomic.write_atomic(tmp_path / special, "three")
        assert info.value.filename == str(tmp_path / special)
    assert path.read_text() == "two" and (tmp_path / "link").is_symlink()


HOLD = textwrap.dedent("""
    import sys, time
    from fesrun.io.locks import lock_subject
    lock_subject(sys.argv[1], "P1")
    print("held", flush=True)
    time.sleep(60)
""")


def test_the_lock_keeps_other_processes_out_is_reentrant_here_and_goes_with_its_holder(tmp_path):
    with lock_subject(tmp_path, "P1"):
        with lock_subject(tmp_path, "P1"):              # the same process: re-entrant
            pass
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(tmp_path)], stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(SubjectBusy, match=rf"subject P1 is in use by `.*` \(pid {holder.pid} on .*, since "):
            lock_subject(tmp_path, "P1")
        lock_subject(tmp_path, "P2").release()          # another subject is free
    finally:
        holder.kill()
        holder.wait()
    lock_subject(tmp_path, "P1").release()              # the kernel released it with the process


TRY = textwrap.dedent("""
    import sys
    from fesrun.io.locks import SubjectBusy, lock_subject
    try:
        lock_subject(sys.argv[1], "P1").release()
        print("free")
    except SubjectBusy:
        print("busy")
""")


def try_from_another_process(folder) -> str:
    return subprocess.run([sys.executable, "-c", TRY, str(folder)], capture_output=True, text=True, check=True,
                          env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}).stdout.strip()


def test_the_lock_goes_only_with_its_last_hold_in_this_process(tmp_path):
    outer = lock_subject(tmp_path, "P1")
    inner = lock_subject(tmp_path, "P1")
    inner.release()
    assert try_from_another_process(tmp_path) == "busy"      # the outer hold keeps it
    inner.release()                                           # (a second release of one hold does nothing)
    assert try_from_another_process(tmp_path) == "busy"
    outer.release()
    assert try_from_another_process(tmp_path) == "free"


def test_a_command_refused_just_as_the_holder_locks_still_names_it(tmp_path):
    """Two commands started together: the loser may look before the winner has written who it is; it waits for
    the note (tests/redteam: two identifications at once) instead of saying "another fesrun process"."""
    import fcntl
    import json
    import threading
    folder = tmp_path / ".locks"
    folder.mkdir()
    fd = os.open(folder / "P9.lock", os.O_RDWR | os.O_CREAT, 0o644)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)              # the winner has locked, and not yet written

    def write_note():
        os.pwrite(fd, json.dumps({"command": "fesrun identify P9", "pid": 1, "host": "h", "since": "now"}).encode(), 0)
    timer = threading.Timer(0.1, write_note)
    timer.start()
    try:
        with pytest.raises(SubjectBusy, match=r"in use by `fesrun identify P9` \(pid 1 on h"):
            lock_subject(tmp_path, "P9")
    finally:
        timer.join()
        os.close(fd)
