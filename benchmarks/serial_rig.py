"""The serial rig against its emulators, in real time: the built-in identification, then a 30 s NMPC trial.

What the hardware issue asks to show: the real drivers (RehaStim2 over ScienceMode2, fesrun's
sensor board) on pseudo-terminals, a virtual participant behind the emulators in wall-clock time
(``fesrun rig emulate`` in a process of its own, as a rig's devices are outside fesrun's process),
and the emulated lab's scripted experimenter answering the steps that need hands (locks, holds
and drops, weights). Printed, for the emulated rig and, in the same run, for the simulated rig on
the same virtual participant and seed:

* the loop: samples, missed deadlines, late p99, jitter p99 (|period - 10 ms|), control_ms p99;
* the machine's own pauses in the same run (benchmarks/machine_pauses.py: a bare watcher process
  pinned to each CPU), and which missed deadlines they explain. This process (the host) is pinned
  to the last CPU and the emulator to the others, so a stall of the last CPU's watcher is a time
  the host's CPU ran nothing: a late sample is the machine's when such stalls since the loop was
  last on schedule cover its lateness, else the loop's own;
* the identification: the time it took (the protocol's own time plus the experimenter's waits),
  how many requests were answered, every fitted value against the plant's, and the tolerances of
  tests/identify/test_recovery.py (fesrun.analysis.plant_comparison.recovery_failures);
* the trial: RMS and SSRMS error of the NMPC on the subject file each identification wrote.

    .venv/bin/python benchmarks/serial_rig.py                          # P1, protocols/identify.yaml: ~23 min
    .venv/bin/python benchmarks/serial_rig.py --protocol protocols/demo.yaml   # shorter
    .venv/bin/python benchmarks/serial_rig.py --figure docs/figures/serial-loop.png

Everything here is SIMULATED: an emulated rig with a virtual participant, not a person.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np

from machine_pauses import machine_pauses, overlap_s, whole_machine

from fesrun.analysis.plant_comparison import compare, recovery_failures
from fesrun.experiments.identify import prepare_identify, run_identify
from fesrun.experiments.trial import prepare_trial, run_trial
from fesrun.io.store import open_session
from fesrun.io.subjects import find_virtual_subject, load_subject
from fesrun.protocol.schema import builtin_protocol

SEED = 11


def periods_ms(path: Path) -> np.ndarray:
    """Every sample's wall-clock period in a session file (NaN-free), ms."""
    session = open_session(path)
    parts = [np.asarray(step.columns["period_ms"], float) for step in session.steps.values()]
    values = np.concatenate(parts) if parts else np.zeros(0)
    return values[np.isfinite(values)]


def late_samples(path: Path) -> dict:
    """Where samples started late: ``{step: [(sample index, late ms), ...]}``."""
    out = {}
    for name, step in open_session(path).steps.items():
        late = np.asarray(step.columns["late_ms"], float)
        where = np.flatnonzero(late > 0)
        if where.size:
            out[name] = [(int(k), round(float(late[k]), 2)) for k in where]
    return out


def late_causes(path: Path, pauses: list[tuple[float, float]]) -> dict:
    """Split the missed deadlines: ``{"machine": n, "own": [(step, sample, late ms), ...]}``.

    A sample's ``late_ms`` is how far the work before it ran past its due time. It is the machine's
    doing when the machine's pauses since the loop was last on schedule cover it (to the watchers'
    0.1 ms grain): with them taken out, the work would have ended in time. "On schedule": a sample
    that started at most 0.5 ms after its due time; due times on the wall clock come from ``t_s``
    (session time: the wall clock less the experimenter's waits, which end a stretch: NaN period).
    """
    machine, own = 0, []
    for name, step in open_session(path).steps.items():
        late = np.asarray(step.columns["late_ms"], float)
        wall = np.asarray(step.columns["wall_s"], float)
        t = np.asarray(step.columns["t_s"], float)
        stretch = np.cumsum(np.isnan(np.asarray(step.columns["period_ms"], float)))
        for s_id in np.unique(stretch):
            idx = np.flatnonzero(stretch == s_id)
            offset = np.min(wall[idx] - t[idx])          # due time on the wall clock = t_s + offset
            on_schedule = None
            for k in idx:
                if late[k] > 0:
                    start = t[on_schedule] + offset if on_schedule is not None else wall[idx[0]]
                    if late[k] - 1e3 * overlap_s(pauses, start, wall[k]) <= 0.1:
                        machine += 1
                    else:
                        own.append((name, int(k), round(float(late[k]), 2)))
                if wall[k] - (t[k] + offset) <= 5e-4:
                    on_schedule = k
    return {"machine": machine, "own": own}


def pause_figures(gaps: dict[int, list[tuple[float, float]]], wall_s: float) -> dict:
    """The host CPU's stalls and the whole machine's (every CPU's watcher at once): count, longest, > 10 ms."""
    def figures(pauses):
        lengths = [1e3 * (b - a) for a, b in pauses]
        return {"count": len(lengths), "longest_ms": round(max(lengths), 1) if lengths else 0.0,
                "over_10_ms": sum(1 for x in lengths if x > 10.0)}
    return {"host_cpu": figures(gaps.get(HOST_CPU, [])), "whole_machine": figures(whole_machine(gaps)),
            "wall_s": round(wall_s, 1)}


CPUS = sorted(os.sched_getaffinity(0))
HOST_CPU = CPUS[-1]                     # this process; the emulator gets the others (one CPU: shared)
DEVICE_CPUS = set(CPUS[:-1]) or {HOST_CPU}


def loop_figures(path: Path, deadlines: dict, pauses: list | None = None, rate_Hz: float = 100.0) -> dict:
    period = periods_ms(path)
    jitter = np.abs(period - 1e3 / rate_Hz)
    out = {"samples": int(period.size), "missed": deadlines.get("missed"), "late_p99_ms": deadlines.get("late_p99_ms"),
           "late_max_ms": deadlines.get("late_max_ms"),
           "jitter_p99_ms": round(float(np.percentile(jitter, 99)), 3) if period.size else None,
           "jitter_max_ms": round(float(jitter.max()), 3) if period.size else None}
    if pauses is not None:
        causes = late_causes(path, pauses)
        out["missed_in_machine_pauses"], out["missed_own"] = causes["machine"], len(causes["own"])
        out["own_late"] = causes["own"]
    return out


@contextmanager
def emulated_rig(plant_path: Path, rig_file: Path, seed: int) -> Iterator[dict]:
    """``fesrun rig emulate`` in a process of its own (as a rig's devices are): yields ``{"output": ...}``, filled
    with what it printed once it has stopped."""
    emulator = subprocess.Popen([sys.executable, "-m", "fesrun", "rig", "emulate", "--plant", str(plant_path),
                                 "--rig-file", str(rig_file), "--seed", str(seed)],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                env={**os.environ, "COLUMNS": "200"},
                                preexec_fn=lambda: os.sched_setaffinity(0, DEVICE_CPUS))
    result = {"output": ""}
    try:
        deadline = time.monotonic() + 60
        while not rig_file.exists():
            if emulator.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"fesrun rig emulate did not start: {emulator.stdout.read()}")
            time.sleep(0.05)
        yield result
    finally:
        emulator.send_signal(signal.SIGINT)
        result["output"] = emulator.communicate(timeout=30)[0]


def identification(plant_path: Path, protocol: Path, tmp: Path, emulated: bool) -> dict:
    """Identify the plant on the emulated rig (through the drivers) or on the simulated rig."""
    plant = load_subject(plant_path)
    subjects, results = tmp / "subjects", tmp / "results"
    subjects.mkdir(parents=True)
    out: dict = {}
    t0 = time.monotonic()
    if emulated:
        # a person's first session: a subject file with their limit and pulse train only
        s = plant.stimulation
        (subjects / "P1.yaml").write_text(f"id: P1\nstimulation: {{max_mA: {s.max_mA:g}, frequency_Hz: "
                                          f"{s.frequency_Hz:g}, pulse_width_us: {s.pulse_width_us:g}}}\n")
        with machine_pauses(tmp / "pauses", CPUS) as gaps, emulated_rig(plant_path, tmp / "rig.yaml", SEED) as emulator:
            outcome = run_identify(prepare_identify("P1", protocol, subjects_dir=subjects, results_dir=results,
                                                    rig_path=tmp / "rig.yaml", seed=SEED))
        out["requests"] = emulator["output"].count("experimenter: ")
        out["pauses"] = pause_figures(gaps, time.monotonic() - t0)
        pauses = gaps[HOST_CPU]
    else:
        pauses = None
        outcome = run_identify(prepare_identify("P1", protocol, plant_path=plant_path, subjects_dir=subjects,
                                                results_dir=results, seed=SEED))
    out["wall_s"] = round(time.monotonic() - t0, 1)
    out["protocol_s"] = round(outcome.protocol_time_s, 1)
    out["loop"] = loop_figures(outcome.results_path, outcome.deadlines, pauses)
    out["failures"] = recovery_failures(outcome.subject, plant)
    out["params"] = {name: (ident, true) for _, name, _, ident, true in compare(outcome.subject, plant).rows}
    out["subject_path"] = outcome.subject_path
    out["results_path"] = outcome.results_path
    return out


def trial(plant_path: Path, subject_dir: Path, tmp: Path, emulated: bool, protocol: Path) -> dict:
    t0 = time.monotonic()
    if emulated:
        with machine_pauses(tmp / "trial-pauses", CPUS) as gaps, emulated_rig(plant_path, tmp / "trial-rig.yaml", SEED + 1):
            outcome = run_trial(prepare_trial("nmpc", "P1", protocol, subjects_dir=subject_dir,
                                              results_dir=tmp / "results", rig_path=tmp / "trial-rig.yaml",
                                              seed=SEED + 1))
        machine = {"pauses": pause_figures(gaps, time.monotonic() - t0)}
        pauses = gaps[HOST_CPU]
    else:
        pauses, machine = None, {}
        outcome = run_trial(prepare_trial("nmpc", "P1", protocol, plant_path=plant_path, subjects_dir=subject_dir,
                                          results_dir=tmp / "results", seed=SEED + 1))
    m = outcome.metrics
    return {"rms_deg": m.get("rms_deg"), "ssrms_deg": m.get("ssrms_deg"),
            "control_ms_p99": (m.get("control_ms") or {}).get("p99"),
            "loop": loop_figures(outcome.results_path, outcome.deadlines, pauses), "results_path": outcome.results_path,
            **machine}


def figure(path: Path, emulated_sessions: list[Path], loops: list[dict]) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2), constrained_layout=True)
    for ax, session, loop, what in zip(axes, emulated_sessions, loops, ("identification", "NMPC trial, 30 s")):
        period = periods_ms(session)
        ax.hist(period, bins=np.linspace(7.0, 13.0, 121), color="C0")
        ax.set_yscale("log")
        ax.set_xlabel("loop period (ms), 10 ms asked")
        ax.set_ylabel("samples")
        jitter = np.percentile(np.abs(period - 10.0), 99)
        ax.set_title(f"{what}: {period.size} samples, jitter p99 {jitter:.2f} ms\n"
                     f"missed deadlines: {loop['missed_own']} the loop's own, {loop['missed_in_machine_pauses']} "
                     f"while its CPU ran nothing", fontsize=8)
    fig.suptitle("SIMULATED: the serial rig's loop against its emulators (pseudo-terminals, real time)", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--protocol", type=Path, default=builtin_protocol("identify"))
    parser.add_argument("--trial", type=Path, default=Path("protocols/tracking-30s.yaml"))
    parser.add_argument("--figure", type=Path, default=None)
    parser.add_argument("--keep", type=Path, default=None, help="keep the session files in this folder")
    args = parser.parse_args()
    plant_path = find_virtual_subject("P1")
    os.sched_setaffinity(0, {HOST_CPU})
    report = {}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name) if args.keep is None else args.keep
        for emulated in (False, True):
            rig = "emulated" if emulated else "simulated"
            print(f"identifying P1 on the {rig} rig ({args.protocol})...", file=sys.stderr, flush=True)
            ident = identification(plant_path, args.protocol, tmp / rig, emulated)
            print(f"NMPC trial on the {rig} rig ({args.trial})...", file=sys.stderr, flush=True)
            report[rig] = {"identify": ident,
                           "trial": trial(plant_path, ident["subject_path"].parent, tmp / rig, emulated, args.trial)}
        if args.figure is not None:
            figure(args.figure, [report["emulated"]["identify"]["results_path"],
                                 report["emulated"]["trial"]["results_path"]],
                   [report["emulated"]["identify"]["loop"], report["emulated"]["trial"]["loop"]])
    print("SIMULATED (a virtual participant behind emulated devices; no person)")
    for rig, r in report.items():
        i, t = r["identify"], r["trial"]
        paced = rig == "emulated"           # (the simulated rig runs as fast as it can: no wall-clock loop)
        print(f"\n{rig} rig")
        print(f"  identification: {i['protocol_s']} s of protocol in {i['wall_s']} s wall"
              + (f", {i['requests']} experimenter requests/cues" if "requests" in i else ""))
        if paced:
            print(f"    loop: {json.dumps(i['loop'])}")
            print(f"    the machine's pauses meanwhile (benchmarks/machine_pauses.py): {json.dumps(i['pauses'])}")
            print(f"    late samples (step: [(sample, ms)]): {late_samples(i['results_path'])}")
        print(f"    recovery (tests' tolerances): {'all within' if not i['failures'] else '; '.join(i['failures'])}")
        print(f"  NMPC trial: RMS {t['rms_deg']:.2f} deg, SSRMS {t['ssrms_deg']:.2f} deg, control_ms p99 "
              f"{t['control_ms_p99']:.3f}")
        if paced:
            print(f"    loop: {json.dumps(t['loop'])}")
            print(f"    the machine's pauses meanwhile: {json.dumps(t['pauses'])}")
    print("\nfitted values, simulated rig / emulated rig / plant:")
    sim, emu = report["simulated"]["identify"]["params"], report["emulated"]["identify"]["params"]
    for name, (value, true) in sim.items():
        other = emu.get(name, (float("nan"), true))[0]
        print(f"  {name:>14} {value:12.5g} {other:12.5g} {true:12.5g}   "
              f"({100 * abs(value - true) / abs(true or 1):5.2f} % / {100 * abs(other - true) / abs(true or 1):5.2f} %)")


if __name__ == "__main__":
    main()
