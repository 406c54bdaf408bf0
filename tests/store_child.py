"""Child process for the SIGKILL test of ``fesrun.io.store``: streams rows until it is killed.

Usage: ``python tests/store_child.py RESULTS_DIR [FLUSH_INTERVAL_S]``. Prints ``path <file>`` once,
then ``flushed <n>`` each time the writer has flushed more rows. Row ``i`` holds known values
(:func:`row`), so the parent can check what reached the disk.
"""

import sys
import time

from fesrun.io.records import StepRecord
from fesrun.rig.interfaces import Calibration
from fesrun.io.store import SessionStore

RATE_HZ = 2000
BATCH = 20   # rows per 10 ms


def row(i: int) -> tuple:
    """Return the sample the child writes as row ``i`` (the parent checks these)."""
    return (0.001 * i, 0.25 * i, 0.25 * i, i % 4, i, 0.5 * i, float("nan"), i % 7, i % 3)


def main(results_dir: str, flush_interval_s: float) -> None:
    store = SessionStore.create(results_dir, "K1", "killtest", {"plan": {"rate_Hz": RATE_HZ}},
                                flush_interval_s=flush_interval_s)
    print("path", store.path, flush=True)
    record = StepRecord("01_stream", {"kind": "stream"}, capacity=1024)   # small: it grows while streaming
    store.begin_step(record, Calibration())
    reported, i = 0, 0
    while True:
        for _ in range(BATCH):
            record.append(*row(i))
            i += 1
        if store.error is not None:
            raise SystemExit(f"writer failed: {store.error!r}")
        flushed = store.rows_flushed(record)
        if flushed > reported:
            print("flushed", flushed, flush=True)
            reported = flushed
        time.sleep(BATCH / RATE_HZ)


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]) if len(sys.argv) > 2 else 0.1)
