"""The stop-first guard around every run: signals become Ctrl-C, any error stops stimulation before anything else."""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Iterator

from ..errors import FesrunError, RunAborted
from ..io.store import SessionStore
from ..rig.interfaces import Rig


# Signals that end a process by default and that a person or the system sends to stop one: SIGTERM
# (kill, a scheduler), SIGHUP (the terminal closed, an SSH link dropped), SIGQUIT (Ctrl-\\). Each is
# Ctrl-C for a run, so each stops stimulation first; SIGKILL can't be caught (the session file is then
# marked aborted by the next run).
STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP", "SIGQUIT") if hasattr(signal, name))
# How many guarded runs this process has started (a Ctrl-C that ends the command says whether one ran).
runs_started = 0


def _interrupt(signum, frame):
    raise KeyboardInterrupt(signal.Signals(signum).name)


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Make SIGINT and :data:`STOP_SIGNALS` raise KeyboardInterrupt in the block, so any of them stops stimulation first.

    SIGINT gets Python's own handler even where the process started with it ignored (a shell does
    that to background jobs): a run that stimulates must always answer Ctrl-C.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, _interrupt) for sig in STOP_SIGNALS}
    previous[signal.SIGINT] = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


_deferred: list[str] = []       # stop signals that arrived while held, oldest first


@contextmanager
def held_signals() -> Iterator[None]:
    """Let no Ctrl-C or stop signal interrupt the block (stopping the actuators, closing a file, a write).

    A second Ctrl-C pressed while stimulation is being stopped must not cut the stop short (on a
    serial device, half a command). A signal that arrives in the block is kept: :func:`take_deferred`
    tells the caller, which acts on it once the block is done (or drops it when already stopping).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def defer(signum, frame):
        _deferred.append("Ctrl-C" if signum == signal.SIGINT else signal.Signals(signum).name)

    previous = {sig: signal.signal(sig, defer) for sig in (signal.SIGINT, *STOP_SIGNALS)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def take_deferred() -> str | None:
    """Return the first stop signal held back since the last call (``Ctrl-C``, ``SIGTERM``...), or None; forget them."""
    first = _deferred[0] if _deferred else None
    _deferred.clear()
    return first


def interrupt_name(exc: KeyboardInterrupt) -> str:
    """``Ctrl-C``, or the stop signal's name (``SIGTERM``...) that raised ``exc``."""
    name = exc.args[0] if exc.args and isinstance(exc.args[0], str) else ""
    return name if name.startswith("SIG") else "Ctrl-C"


def stop_reason(exc: BaseException) -> str:
    """Return why a run stopped, for the session file and the message."""
    if isinstance(exc, KeyboardInterrupt):
        return f"stopped by {interrupt_name(exc)}"
    if isinstance(exc, FesrunError):
        return str(exc)                         # fesrun's own errors say what happened
    return f"{type(exc).__name__}: {exc}"


def _close_aborted(rig: Rig, store: SessionStore, reason: str) -> str:
    """Close the session file as ``aborted`` (stimulation is already off); return what became of its samples."""
    try:
        store.set_attrs(clamp_counts=rig.clamp_counts(), link_counts=rig.link_counts())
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
    global runs_started
    runs_started += 1
    aborted = False
    with sigterm_as_interrupt():                        # (outermost: no moment with SIGTERM's default, "die")
        try:
            yield
        except BaseException as exc:
            aborted = True
            with held_signals():
                try:
                    rig.stop()                          # first, whatever happened (stimulation before the rest)
                    state = "stimulation is off"
                except Exception as failure:            # a device that can't confirm its stop (a lost link)
                    state = (f"stimulation could NOT be confirmed off ({failure}): check the participant and the "
                             f"stimulator")
                reason = stop_reason(exc)
                kept = _close_aborted(rig, store, f"{reason}; {state}" if state != "stimulation is off" else reason)
                if isinstance(exc, (KeyboardInterrupt, FesrunError, OSError)):
                    raise RunAborted(f"{reason}; {state} and {kept}", str(store.path)) from exc
                raise
        finally:
            with held_signals():
                failures = []
                for action in (rig.stop, rig.close):    # (stop again: a second Ctrl-C may have cut the first off)
                    try:
                        action()
                    except Exception as failure:
                        failures.append(failure)
            if aborted:
                take_deferred()                         # (already stopping: a second Ctrl-C adds nothing)
            elif failures:
                raise failures[0]                       # (a clean run whose devices fail to stop or close)
