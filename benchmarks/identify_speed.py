"""How much faster than real time the simulator runs the full built-in identification.

Prints, per virtual participant: protocol time (what the session would take on a rig), wall time
of the whole `identify` (simulation, recording to HDF5, both fit passes, subject file), the part
spent fitting, and protocol time / wall time. Goal: >= 100x on 2 cores.

    .venv/bin/python benchmarks/identify_speed.py            # P1
    .venv/bin/python benchmarks/identify_speed.py P1 SCI1    # several
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import fesrun.identify.procedure as procedure
from fesrun.protocol.schema import builtin_protocol
from fesrun.experiments.identify import prepare_identify, run_identify


def main(names: list[str]) -> None:
    fit_time = {"s": 0.0}
    add_step, refine = procedure.Identification.add_step, procedure.Identification.refine

    def timed(fn):
        def wrapper(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                fit_time["s"] += time.perf_counter() - t0
        return wrapper

    procedure.Identification.add_step = timed(add_step)
    procedure.Identification.refine = timed(refine)
    print(f"{'participant':<12}{'protocol s':>12}{'wall s':>10}{'fits s':>9}{'ratio':>9}")
    ratios = []
    for name in names:
        with tempfile.TemporaryDirectory() as tmp:
            fit_time["s"] = 0.0
            t0 = time.perf_counter()
            prepared = prepare_identify(name, builtin_protocol("identify"), seed=1, subjects_dir=Path(tmp) / "s",
                                        results_dir=Path(tmp) / "r")
            outcome = run_identify(prepared)
            wall = time.perf_counter() - t0
        ratio = outcome.protocol_time_s / wall
        ratios.append(ratio)
        print(f"{name:<12}{outcome.protocol_time_s:>12.1f}{wall:>10.2f}{fit_time['s']:>9.2f}{ratio:>8.0f}x")
    print(f"slowest: {min(ratios):.0f}x faster than real time (goal >= 100x)")


if __name__ == "__main__":
    main(sys.argv[1:] or ["P1"])
