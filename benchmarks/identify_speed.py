"""How much faster than real time the simulator runs the full built-in identification.

Prints, per virtual participant: protocol time (what the session would take on a rig), wall time
of the whole ``identify`` (simulation, recording to HDF5, both fit passes, subject file), the part
spent fitting, and protocol time / wall time, the best of two runs. Goal: >= 100x on 2 cores for
the slowest participant. ``--against DIR`` runs the same in another checkout of fesrun (this
script, DIR first on the import path) and prints its figures beside.

    .venv/bin/python benchmarks/identify_speed.py              # every virtual participant
    .venv/bin/python benchmarks/identify_speed.py P1 SCI1      # some
    .venv/bin/python benchmarks/identify_speed.py --against ../fesrun-0.1
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import fesrun.identify.procedure as procedure
from checkouts import run_in

try:                                   # fesrun 0.2 (this checkout)
    from fesrun.experiments.identify import prepare_identify, run_identify
    from fesrun.protocol.schema import builtin_protocol
except ImportError:                    # fesrun 0.1, for --against
    from fesrun.protocols import builtin_protocol
    from fesrun.session import prepare_identify, run_identify

VIRTUAL = ["P1", "P2", "P3", "SCI1"]
GOAL = 100.0


def measure(names: list[str]) -> dict:
    """Return ``{name: {protocol_s, wall_s, fits_s, ratio}}``, each the faster of two runs."""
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
    out = {}
    for name in names:
        runs = []
        for _ in range(2):
            with tempfile.TemporaryDirectory() as tmp:
                fit_time["s"] = 0.0
                t0 = time.perf_counter()
                prepared = prepare_identify(name, builtin_protocol("identify"), seed=1, subjects_dir=Path(tmp) / "s",
                                            results_dir=Path(tmp) / "r")
                outcome = run_identify(prepared)
                wall = time.perf_counter() - t0
            runs.append({"protocol_s": outcome.protocol_time_s, "wall_s": wall, "fits_s": fit_time["s"],
                         "ratio": outcome.protocol_time_s / wall})
        out[name] = max(runs, key=lambda r: r["ratio"])
    return out


def table(label: str, figures: dict) -> None:
    print(f"\n{label}")
    print(f"{'participant':<12}{'protocol s':>12}{'wall s':>10}{'fits s':>9}{'ratio':>9}")
    for name, f in figures.items():
        print(f"{name:<12}{f['protocol_s']:>12.1f}{f['wall_s']:>10.2f}{f['fits_s']:>9.2f}{f['ratio']:>8.0f}x")
    print(f"slowest: {min(f['ratio'] for f in figures.values()):.0f}x faster than real time (goal >= {GOAL:.0f}x)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="*", default=VIRTUAL, help="virtual participants (default: all)")
    parser.add_argument("--against", type=Path, help="another checkout of fesrun to time too")
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON line (for --against)")
    args = parser.parse_args()
    if args.json:
        print(json.dumps(measure(args.names)))
        return
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; python {sys.version.split()[0]}")
    table("this checkout", measure(args.names))
    if args.against is not None:
        table(str(args.against), run_in(args.against, __file__, *args.names))


if __name__ == "__main__":
    main()
