"""The machine's own pauses: on each CPU, a bare process that sleeps 1 ms at a time and logs every longer gap.

A baseline for a real-time figure in the same run. A watcher runs no fesrun code, needs the CPU for
microseconds and, where it may (root), runs at a real-time priority, so it takes its CPU from any
ordinary process the moment it wakes (without that, a busy process can keep it waiting ~4 ms,
measured); so when the watcher pinned to a CPU stalls, that CPU ran none of the processes for
that long (on a virtual machine: the hypervisor didn't run it, or the kernel
kept it). A sample of a loop pinned to that CPU that was late then was late for the machine's
reason, not the loop's. When every CPU's watcher stalls at once, the whole machine paused.

    python benchmarks/machine_pauses.py OUT.txt CPU  # until killed; one "start end" line per gap (monotonic s)
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

TICK_s = 0.001
GAP_s = 0.003                   # a 1 ms sleep that took this long: the process didn't run meanwhile


def watch(out: Path) -> None:
    """Log ``start end`` (CLOCK_MONOTONIC, s) of each gap longer than GAP_s, until killed."""
    with open(out, "w", buffering=1) as f:
        last = time.monotonic()
        while True:
            time.sleep(TICK_s)
            now = time.monotonic()
            if now - last > GAP_s:
                f.write(f"{last + TICK_s:.6f} {now:.6f}\n")     # (its own sleep was not a pause)
            last = now


def read_gaps(path: Path) -> list[tuple[float, float]]:
    return [(float(a), float(b)) for a, b in (line.split() for line in path.read_text().splitlines() if line)]


def common(a: list[tuple[float, float]], b: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The intervals where both lists have a gap (both sorted by start)."""
    out, i, j = [], 0, 0
    while i < len(a) and j < len(b):
        lo, hi = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        if lo < hi:
            out.append((lo, hi))
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return out


@contextmanager
def machine_pauses(folder: Path, cpus: list[int]) -> Iterator[dict[int, list[tuple[float, float]]]]:
    """A watcher on each of ``cpus`` for the block's duration; the yielded ``{cpu: gaps}`` is filled once
    they stop (see :func:`whole_machine` for the pauses of every CPU at once)."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = {cpu: folder / f"gaps-cpu{cpu}.txt" for cpu in cpus}
    watchers = [subprocess.Popen([sys.executable, __file__, str(path), str(cpu)]) for cpu, path in paths.items()]
    gaps: dict[int, list[tuple[float, float]]] = {}
    try:
        yield gaps
    finally:
        for w in watchers:
            w.kill()
            w.wait()
        gaps.update({cpu: read_gaps(path) for cpu, path in paths.items()})


def whole_machine(gaps: dict[int, list[tuple[float, float]]]) -> list[tuple[float, float]]:
    """The intervals where every CPU's watcher stalled at once."""
    lists = list(gaps.values())
    out = lists[0] if lists else []
    for other in lists[1:]:
        out = common(out, other)
    return out


def overlap_s(pauses: list[tuple[float, float]], lo: float, hi: float) -> float:
    """How much of ``(lo, hi)`` the pauses cover, s."""
    return sum(max(0.0, min(b, hi) - max(a, lo)) for a, b in pauses)


if __name__ == "__main__":
    os.sched_setaffinity(0, {int(sys.argv[2])})
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    except PermissionError:
        pass
    watch(Path(sys.argv[1]))
