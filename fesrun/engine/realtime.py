"""What the process does to keep a wall-clock loop's samples on time (the session's, around its steps).

What can make a 100 Hz loop miss a deadline from inside its own process (measured, but for the
last: likely, not proven), and what is done about each:

* another thread holding Python's interpreter: the switch interval is 1 ms while a session runs
  (:func:`short_switch_interval`), and the store's writer works in the loop's idle time (see
  :mod:`fesrun.io.store`, "the loop first");
* Python's full garbage collections (~35 ms): collected and frozen before each step
  (:func:`settle_collector`, :func:`no_collector_pauses`);
* the OS paging out the process's code or data mid-run (a page read back from disk in the middle
  of a sample): memory locked while the loop is paced by the wall clock (:func:`locked_memory`).

What no process can help: its CPU not running at all (a virtual machine's host not scheduling it,
the kernel keeping it): ``benchmarks/serial_rig.py`` measures those beside the loop.
"""

from __future__ import annotations

import ctypes
import gc
import os
import sys
from contextlib import contextmanager
from typing import Iterator

SWITCH_INTERVAL_S = 0.001
MCL_CURRENT, MCL_FUTURE, MCL_ONFAULT = 1, 2, 4          # <sys/mman.h> (Linux)


@contextmanager
def short_switch_interval() -> Iterator[None]:
    """Let the loop take the interpreter back within 1 ms (Python's default: 5 ms) while it runs.

    The store's writer thread shares the interpreter with the sampled loop; between bytecodes
    Python hands it over at most every switch interval, so this bounds how long the writer (or
    any other thread) can keep a sample of the loop waiting.
    """
    previous = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    try:
        yield
    finally:
        sys.setswitchinterval(previous)


@contextmanager
def no_collector_pauses() -> Iterator[None]:
    """Keep Python's full garbage collections out of the sampled loop.

    A full collection walks every object the process holds (about 35 ms with fesrun's imports and
    an identification's fits, measured): more than three samples at 100 Hz. :func:`settle_collector`
    runs a collection and freezes what survives (``gc.freeze``: later collections skip it) before
    each step, where time doesn't count; within a step only what the step itself allocates is ever
    walked. Unfrozen at the end.
    """
    try:
        yield
    finally:
        gc.unfreeze()


def settle_collector() -> None:
    """Collect, then freeze the survivors (see :func:`no_collector_pauses`); called between steps."""
    gc.collect()
    gc.freeze()


@contextmanager
def locked_memory(wanted: bool) -> Iterator[str]:
    """Lock the process's memory in RAM for the block (``mlockall``), if ``wanted`` and allowed.

    A page the OS took back (a library's code, on a machine that reclaims memory it sees idle) is
    read from disk when next touched: milliseconds in the middle of a sample. Pages are locked as
    they are used (``MCL_ONFAULT``: nothing is read in for the purpose), now and for later
    allocations, and unlocked at the end. Locking needs root, ``CAP_IPC_LOCK`` or a large enough
    ``ulimit -l``; without it the run goes on unlocked.

    Yields what happened, for the session file: ``"locked"``, ``"not asked"`` or why not.
    """
    if not wanted:
        yield "not asked"
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        failed = libc.mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT) != 0
    except (OSError, AttributeError) as exc:            # (no libc with mlockall: not Linux)
        yield f"not locked ({exc})"
        return
    if failed:
        yield f"not locked ({os.strerror(ctypes.get_errno())}: needs root, CAP_IPC_LOCK or ulimit -l unlimited)"
        return
    try:
        yield "locked"
    finally:
        libc.munlockall()
