"""Full-length trials on every virtual participant, printed beside the source's tables.

Identifies each virtual participant with the built-in protocol, then runs, with the fitted subject
files only:

* NMPC regulation at 40 deg, default and chapter 4 formulations (Table 4.1: 0.841, 1.45, 1.71 deg);
* NMPC on the multi-set-point and disturbance protocols (Tables 4.2, 4.3);
* FC and PD on the 30 s and 120 s sinusoid (Tables 3.2-3.5);
* the fatigue comparison of section 4.3 (NT-T integral: NMPC 19.1 s, PID 14.2 s).

Run: .venv/bin/python benchmarks/trial_tables.py [P1 P2 ...]   (a few minutes)
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from fesrun.protocol.schema import builtin_protocol
from fesrun.experiments.identify import prepare_identify, run_identify
from fesrun.io.subjects import find_virtual_subject
from fesrun.experiments.trial import prepare_trial, run_trial

CHAPTER4 = {"formulation": "chapter4", "offset_free": False}


def identify(name: str, root: Path) -> Path:
    prepared = prepare_identify(name, protocol_path=builtin_protocol("identify"), plant_path=find_virtual_subject(name),
                                seed=11, subjects_dir=root / "subjects", results_dir=root / "results")
    run_identify(prepared)
    return root / "subjects"


def trial(controller: str, name: str, protocol: str, subjects: Path, root: Path, **overrides) -> dict:
    prepared = prepare_trial(controller, name, builtin_protocol(protocol), seed=3, subjects_dir=subjects,
                             results_dir=root / "results", overrides=overrides)
    return run_trial(prepared).metrics


def main(names: list[str]) -> None:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for name in names:
            start = time.perf_counter()
            subjects = identify(name, root)
            r = {"name": name}
            r["nmpc"] = trial("nmpc", name, "regulation-40", subjects, root)
            r["nmpc4"] = trial("nmpc", name, "regulation-40", subjects, root, **CHAPTER4)
            r["multi"] = trial("nmpc", name, "regulation-multi", subjects, root)
            r["multi4"] = trial("nmpc", name, "regulation-multi", subjects, root, **CHAPTER4)
            r["dist"] = trial("nmpc", name, "disturbance", subjects, root)
            for c in ("fc", "pd"):
                r[f"{c}30"] = trial(c, name, "tracking-30s", subjects, root)
                r[f"{c}120"] = trial(c, name, "tracking-120s", subjects, root)
            r["fat_nmpc"] = trial("nmpc", name, "fatigue-comparison", subjects, root)
            r["fat_nmpc_default"] = trial("nmpc", name, "fatigue-comparison", subjects, root, formulation="fatigue",
                                          offset_free=True)
            r["fat_pid"] = trial("pid", name, "fatigue-comparison", subjects, root)
            rows.append(r)
            print(f"{name}: done in {time.perf_counter() - start:.0f} s", file=sys.stderr)

    print("\nNMPC regulation at 40 deg (Table 4.1: SSRMS 0.841 / 1.45 / 1.71 deg, transient 13.4-14.4 deg)")
    print(f"{'subject':8} {'default SSRMS':>14} {'chapter4 SSRMS':>15} {'default trans.':>15} {'solve median/p99 ms':>20}")
    for r in rows:
        s = r["nmpc"]["solve_ms"]
        print(f"{r['name']:8} {r['nmpc']['ssrms_deg']:14.3f} {r['nmpc4']['ssrms_deg']:15.3f} "
              f"{r['nmpc']['transient_rms_deg']:15.2f} {s['median']:9.3f}/{s['p99']:.3f}")
    print("\nMulti-set-point (Table 4.2: SSRMS at 40/20/60 deg 0.92-1.15 / 1.89-2.70 / 1.38-3.44 deg) and taps "
          "(Table 4.3: SSRMS 1.03-2.05 deg)")
    for r in rows:
        m, m4 = r["multi"], r["multi4"]
        print(f"{r['name']:8} default " + " / ".join(f"{m[f'rms_ssrms_{i}_deg']:.3f}" for i in (1, 2, 3))
              + "   chapter4 " + " / ".join(f"{m4[f'rms_ssrms_{i}_deg']:.3f}" for i in (1, 2, 3))
              + f"   taps {r['dist']['ssrms_deg']:.3f}")
    print("\nSinusoid 0-45 deg, 2 s (Table 3.2: SSRMS FC 2.85-4.96, PD 5.08-8.92 deg; Table 3.4: 120 s RMS FC "
          "3.24-4.11, PD 6.96-12.8 deg; Table 3.5: final fitness)")
    print(f"{'subject':8} {'FC 30s':>8} {'PD 30s':>8} {'FC 120s':>8} {'PD 120s':>8} {'FC mA':>6} {'PD mA':>6} "
          f"{'FC mu':>6} {'PD mu':>6}")
    for r in rows:
        print(f"{r['name']:8} {r['fc30']['ssrms_deg']:8.2f} {r['pd30']['ssrms_deg']:8.2f} {r['fc120']['rms_deg']:8.2f} "
              f"{r['pd120']['rms_deg']:8.2f} {r['fc30']['rms_current_mA']:6.1f} {r['pd30']['rms_current_mA']:6.1f} "
              f"{r['fc120']['final_fitness']:6.3f} {r['pd120']['final_fitness']:6.3f}")
    print("\nFatigue comparison, 15 lb added (section 4.3: NT-T NMPC 19.1 s vs PID 14.2 s; SSRMS 6.17 vs 3.70 deg; "
          "RMS current 51 vs 55 mA)")
    for r in rows:
        a, d, b = r["fat_nmpc"], r["fat_nmpc_default"], r["fat_pid"]
        print(f"{r['name']:8} NMPC (ch. 4) NT-T {a['ntti_s']:.2f} s, SSRMS {a['ssrms_deg']:.2f}, {a['rms_current_mA']:.1f} mA"
              f" | PID {b['ntti_s']:.2f} s, {b['ssrms_deg']:.2f}, {b['rms_current_mA']:.1f} mA"
              f" | NMPC default {d['ntti_s']:.2f} s, {d['ssrms_deg']:.2f}, {d['rms_current_mA']:.1f} mA")


if __name__ == "__main__":
    main(sys.argv[1:] or ["P1", "P2", "P3", "SCI1"])
