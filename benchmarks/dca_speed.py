"""How long the DCA takes per sample (chapter 6): its solve and its whole update, beside the FES-only NMPC.

The 4-state, 2-input problem of eq. 6.7-6.9 (0.5 s horizon on 51 points, 100 Hz, section 6.3's Q
and R, the Riccati terminal weight), in closed loop on virtual participant SCI1 with its exact
model, on the chapter 6 regulation (rest, then 40 deg from 2 s, 60 s): the trial engine's own run
(`fesrun trial dca SCI1`), its per-sample ``est_solve_ms`` (the solver's solve and shift) and
``control_ms`` (the whole ``update``: estimators, observer, shared equilibrium, terminal weight,
solve) read back from the session file. The FES-only NMPC on the same protocol is the baseline
of the same run (ratios printed). Then the DCA's iteration budget against its tracking, and with
``--realtime`` the DCA on the wall clock (missed deadlines). Goal (issue): solve median <= 0.1 ms,
update p99 <= 1 ms. Figures, no asserts: the machine's load moves them (the load is printed).

    .venv/bin/python benchmarks/dca_speed.py [--rounds 3] [--realtime]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
from pathlib import Path

import h5py
import numpy as np

from fesrun.experiments.trial import prepare_trial, run_trial
from fesrun.io.subjects import find_virtual_subject
from fesrun.protocol.schema import builtin_protocol


def run(folder: Path, controller: str, realtime: bool = False, **overrides) -> dict:
    prepared = prepare_trial(controller, "SCI1", builtin_protocol("dca-regulation"), seed=1, subjects_dir=folder,
                             results_dir=folder / "results", overrides=overrides or None)
    outcome = run_trial(prepared, realtime=realtime)
    with h5py.File(outcome.results_path) as f:
        step = next(iter(f["steps"].values()))
        solve, update = step["est_solve_ms"][1:], step["control_ms"][1:]
    return {"solve": solve, "update": update, "ssrms": outcome.metrics["ssrms_deg"],
            "fitness_min": outcome.metrics.get("fitness_min", float(np.nan)), "deadlines": outcome.deadlines}


def stats(ms: np.ndarray) -> str:
    return f"{np.median(ms):7.4f} / {np.percentile(ms, 99):7.4f} / {np.max(ms):7.3f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3, help="runs of each, interleaved; the lowest median is kept")
    parser.add_argument("--realtime", action="store_true", help="also run the DCA on the wall clock")
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="dca_speed_"))
    shutil.copy(find_virtual_subject("SCI1"), folder / "SCI1.yaml")       # the exact model (section 6.3)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs; SCI1 exact model, dca-regulation, 100 Hz")
    best: dict = {}
    for _ in range(args.rounds):
        for name in ("dca", "nmpc"):
            figures = run(folder, name)
            if name not in best or np.median(figures["solve"]) < np.median(best[name]["solve"]):
                best[name] = figures
    print(f"{'controller':<22} {'solve ms med / p99 / max':>28} {'update ms med / p99 / max':>28}  ssrms deg  "
          f"fitness min")
    for name, label in (("dca", "dca (4 states, 2 inputs)"), ("nmpc", "nmpc FES only (1 input)")):
        f = best[name]
        print(f"{label:<22} {stats(f['solve']):>28} {stats(f['update']):>28}  {f['ssrms']:9.2f}  "
              f"{f['fitness_min']:.3f}")
    ratio = np.median(best["dca"]["solve"]) / np.median(best["nmpc"]["solve"])
    print(f"dca / nmpc solve median: {ratio:.2f}x; update p99: "
          f"{np.percentile(best['dca']['update'], 99) / np.percentile(best['nmpc']['update'], 99):.2f}x")
    print("\niterations per sample (dca): solve median ms, ssrms deg, fitness min")
    for iterations in (1, 2, 3, 5, 10, 20):
        f = run(folder, "dca", iterations=iterations)
        print(f"  {iterations:3d}: {np.median(f['solve']):.4f} ms  {f['ssrms']:.3f} deg  {f['fitness_min']:.3f}")
    if args.realtime:
        f = run(folder, "dca", realtime=True)
        d = f["deadlines"]
        print(f"\nrealtime: update {stats(f['update'])} ms; deadlines {d}")
    shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
