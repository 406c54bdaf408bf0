"""The stop-first guard around every run: signals become Ctrl-C, any error stops stimulation before anything else."""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Iterator

from ..errors import FesrunError, RunAborted
from ..io.store import SessionStore
from ..rig.interfaces import Rig


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Make SIGTERM and SIGINT raise KeyboardInterrupt in the block, so either stops stimulation first.

    SIGINT gets Python's own handler even where the process started with it ignored (a shell does
    that to background jobs): a run that stimulates must always answer Ctrl-C.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_sigterm(signum, frame):
        raise KeyboardInterrupt("SIGTERM")

    previous_term = signal.signal(signal.SIGTERM, on_sigterm)
    previous_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous_term)
        signal.signal(signal.SIGINT, previous_int)


@contextmanager
def held_signals() -> Iterator[None]:
    """Let no Ctrl-C or SIGTERM interrupt the block (stopping the actuators, closing the file).

    A second Ctrl-C pressed while stimulation is being stopped must not cut the stop short (on a
    serial device, half a command); signals that arrive in the block are dropped -- the run is
    already stopping.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, lambda signum, frame: None) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def stop_reason(exc: BaseException) -> str:
    """Return why a run stopped, for the session file and the message."""
    if isinstance(exc, KeyboardInterrupt):
        return "stopped by SIGTERM" if exc.args == ("SIGTERM",) else "stopped by Ctrl-C"
    if isinstance(exc, FesrunError):
        return str(exc)                         # fesrun's own errors say what happened
    return f"{type(exc).__name__}: {exc}"


def _close_aborted(rig: Rig, store: SessionStore, reason: str) -> str:
    """Close the session file as ``aborted`` (stimulation is already off); return what became of its samples."""
    try:
        store.set_attrs(clamp_counts=rig.clamp_counts())
    except Exception:
        pass                                            # (a full disk: the status and reason matter more)
    try:
        store.finish("aborted", reason)
    except FesrunError as exc:
        return str(exc)
    return f"the samples are kept in {store.path}"


@contextmanager
def guarded_run(rig: Rig, store: SessionStore) -> Iterator[None]:
    """Run a session's block with SIGTERM as Ctrl-C; on any error stop every actuator *first*, then close the file.

    The session file is then marked ``aborted`` with the reason and keeps its samples; Ctrl-C, SIGTERM,
    fesrun's own errors and the file system's (a full disk, a folder that went away) leave as
    :class:`RunAborted` (exit code 1: something may have been stimulated). The rig is closed in every case.
    """
    try:
        with sigterm_as_interrupt():
            yield
    except BaseException as exc:
        with held_signals():
            rig.stop()                                  # first, whatever happened (stimulation before the rest)
            reason = stop_reason(exc)
            kept = _close_aborted(rig, store, reason)
        if isinstance(exc, (KeyboardInterrupt, FesrunError, OSError)):
            raise RunAborted(f"{reason}; stimulation is off and {kept}", str(store.path)) from exc
        raise
    finally:
        with held_signals():
            rig.close()                                 # (stimulation is already off; a real rig frees its port)
