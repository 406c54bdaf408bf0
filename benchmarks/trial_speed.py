"""How much faster than real time a simulated trial runs, per controller, start-up left out.

Identifies virtual participant P1 (the built-in protocol), then times ``prepare_trial`` +
``run_trial`` of the 30 s and of the 120 s tracking protocol (section 3.5's 0-45 deg sinusoid) for
PD, FC and the NMPC, the best of three runs each. The speed is the extra protocol time over the
extra wall time of the long run, ``(120 s - 30 s) / (wall_120 - wall_30)``: everything both runs
share (imports, compiling, building the controller, opening the file) cancels. Goals on a 2-core
machine: NMPC >= 30x, PD >= 250x. Also printed: the per-sample ``control_ms`` of the long run.

``--against DIR`` runs the same in another checkout of fesrun (this script, DIR first on the import
path; it speaks both the current and the 0.1 API) and prints its figures beside.

    .venv/bin/python benchmarks/trial_speed.py
    .venv/bin/python benchmarks/trial_speed.py --against ../fesrun-0.1
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from checkouts import run_in

try:                                   # fesrun 0.2 (this checkout)
    from fesrun.experiments.identify import prepare_identify, run_identify
    from fesrun.experiments.trial import prepare_trial, run_trial
    from fesrun.protocol.schema import builtin_protocol
except ImportError:                    # fesrun 0.1, for --against
    from fesrun.protocols import builtin_protocol
    from fesrun.session import prepare_identify, run_identify
    from fesrun.trial import prepare_trial, run_trial

CONTROLLERS = ("pd", "fc", "nmpc")
GOALS = {"pd": 250.0, "nmpc": 30.0}
SHORT, LONG = ("tracking-30s", 30.0), ("tracking-120s", 120.0)
REPEATS = 3


def timed_trial(controller: str, protocol: str, root: Path) -> tuple[float, dict]:
    """Return the wall time of preparing and running one trial, s, and its metrics."""
    start = time.perf_counter()
    prepared = prepare_trial(controller, "P1", builtin_protocol(protocol), seed=2, subjects_dir=root / "subjects",
                             results_dir=root / "results")
    outcome = run_trial(prepared)
    return time.perf_counter() - start, outcome.metrics


def measure() -> dict:
    """Identify P1, then the best-of-three wall times of both protocols per controller."""
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        run_identify(prepare_identify("P1", builtin_protocol("identify"), seed=1, subjects_dir=root / "subjects",
                                      results_dir=root / "results"))
        for controller in CONTROLLERS:
            timed_trial(controller, SHORT[0], root)            # warm: compiling, caches
            walls = {}
            for protocol, _ in (SHORT, LONG):
                runs = [timed_trial(controller, protocol, root) for _ in range(REPEATS)]
                walls[protocol] = min(wall for wall, _ in runs)
                metrics = runs[0][1]
            speed = (LONG[1] - SHORT[1]) / (walls[LONG[0]] - walls[SHORT[0]])
            out[controller] = {"wall_short_s": walls[SHORT[0]], "wall_long_s": walls[LONG[0]], "speed": speed,
                               "control_ms": metrics.get("control_ms"), "ssrms_deg": metrics.get("ssrms_deg")}
    return out


def table(label: str, figures: dict) -> None:
    print(f"\n{label}")
    print(f"{'controller':<12}{'30 s run':>10}{'120 s run':>11}{'speed':>9}{'goal':>8}"
          f"{'control_ms median / p99 / max':>34}{'SSRMS':>8}")
    for controller, f in figures.items():
        c = f.get("control_ms")
        times = f"{c['median']:.4f} / {c['p99']:.4f} / {c['max']:.3f}" if c else "-"
        goal = f">= {GOALS[controller]:.0f}x" if controller in GOALS else ""
        print(f"{controller:<12}{f['wall_short_s']:>9.2f}s{f['wall_long_s']:>10.2f}s{f['speed']:>8.0f}x{goal:>8}"
              f"{times:>34}{f['ssrms_deg']:>8.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--against", type=Path, help="another checkout of fesrun to time too")
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON line (for --against)")
    args = parser.parse_args()
    if args.json:
        print(json.dumps(measure()))
        return
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; python {sys.version.split()[0]}")
    table("this checkout", measure())
    if args.against is not None:
        table(str(args.against), run_in(args.against, __file__))


if __name__ == "__main__":
    main()
