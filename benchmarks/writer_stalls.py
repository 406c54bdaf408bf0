"""How long the session file's writer thread keeps a 100 Hz loop waiting.

h5py holds Python's interpreter lock through each call, so while the store's writer appends and
flushes (every 0.5 s), a loop in the same process waits for it at each of its own I/O calls. The
store keeps its writer in the loop's idle time when the loop tells it when its next sample is due
(``SessionStore.loop_due_s``: what the runner does on a wall-clock rig). Three runs of the same
loop, in the same process, one after the other:

* no store at all (the baseline);
* a store whose writer isn't told when samples are due (as before the fix);
* a store whose writer is told (as the runner does now).

Each sample does what the serial rig's does, roughly: a few writes and reads on a pipe (the
interpreter lock is let go at each, as at each serial call) and a little arithmetic, then sleeps to
the next due time. Printed per run: the work's duration per sample (p50, p99, max) and the samples
whose work ran past the next due time (a missed deadline).

    .venv/bin/python benchmarks/writer_stalls.py            # 60 s per run
    .venv/bin/python benchmarks/writer_stalls.py --seconds 20
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fesrun.engine.realtime import SWITCH_INTERVAL_S
from fesrun.io.records import StepRecord
from fesrun.io.store import SessionStore
from fesrun.rig.interfaces import Calibration

DT_s = 0.01


def one_sample(pipe_r: int, pipe_w: int) -> None:
    """A serial rig's sample, roughly: 4 exchanges on a pipe (the GIL let go at each) and some arithmetic."""
    for _ in range(4):
        os.write(pipe_w, b"x" * 24)
        os.read(pipe_r, 64)
        sum(i * 0.5 for i in range(200))


def run(seconds: float, store: SessionStore | None, tell: bool) -> dict:
    n = int(seconds / DT_s)
    record = StepRecord(group="01_loop", attrs={}, capacity=n + 1)
    if store is not None:
        store.begin_step(record, Calibration(4096, 0, 0.3))
    pipe_r, pipe_w = os.pipe()
    work, missed = np.zeros(n), 0
    t0 = time.monotonic()
    for k in range(n):
        start = time.monotonic()
        one_sample(pipe_r, pipe_w)
        record.append(k * DT_s, 10.0, 10.0, 0, 100, 2.0, math.nan, 0, 0, 0.0, 10.0, start)
        end = time.monotonic()
        work[k] = end - start
        due = t0 + (k + 1) * DT_s
        if end > due:
            missed += 1
        if store is not None and tell:
            store.loop_due_s = due
        if due > end:
            time.sleep(due - end)
    os.close(pipe_r)
    os.close(pipe_w)
    if store is not None:
        store.end_step(record, "complete")
    ms = work * 1e3
    return {"samples": n, "work_p50_ms": round(float(np.percentile(ms, 50)), 3),
            "work_p99_ms": round(float(np.percentile(ms, 99)), 3), "work_max_ms": round(float(ms.max()), 2),
            "work_over_3_ms": int(np.count_nonzero(ms > 3.0)), "missed": missed}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    args = parser.parse_args()
    sys.setswitchinterval(SWITCH_INTERVAL_S)            # as run_session does
    results = {}
    with tempfile.TemporaryDirectory(dir=".") as tmp:   # (on the disk the results go to, not a tmpfs)
        results["no store (baseline)"] = run(args.seconds, None, False)
        for name, tell in (("store, writer not told", False), ("store, writer told (fesrun)", True)):
            store = SessionStore.create(Path(tmp), "P1", "bench", {})
            results[name] = run(args.seconds, store, tell)
            store.finish("complete")
    base = results["no store (baseline)"]["work_p99_ms"]
    for name, r in results.items():
        print(f"{name:>28}: {r}  (work p99 x{r['work_p99_ms'] / base:.2f} the baseline's)")


if __name__ == "__main__":
    main()
