"""The machine's own pauses: a bare process that sleeps 1 ms at a time and logs every longer gap.

A baseline for a real-time figure in the same run. It runs no fesrun code, so when it and a second
copy of it stall at the same moment, the machine itself stopped running processes (on a virtual
machine: the hypervisor didn't schedule its CPUs), and a sample of fesrun's loop that started late
then was late for the machine's reason, not the loop's.

    python benchmarks/machine_pauses.py OUT.txt      # until killed; one "start end" line per gap (monotonic s)
"""

from __future__ import annotations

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
def machine_pauses(folder: Path) -> Iterator[list[tuple[float, float]]]:
    """Two watchers for the block's duration; the yielded list is filled, once they stop, with the
    intervals where both stalled at once (the machine's pauses)."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / f"gaps-{n}.txt" for n in (1, 2)]
    watchers = [subprocess.Popen([sys.executable, __file__, str(p)]) for p in paths]
    pauses: list[tuple[float, float]] = []
    try:
        yield pauses
    finally:
        for w in watchers:
            w.kill()
            w.wait()
        pauses.extend(common(*(read_gaps(p) for p in paths)))


def overlap_s(pauses: list[tuple[float, float]], lo: float, hi: float) -> float:
    """How much of ``(lo, hi)`` the pauses cover, s."""
    return sum(max(0.0, min(b, hi) - max(a, lo)) for a, b in pauses)


if __name__ == "__main__":
    watch(Path(sys.argv[1]))
