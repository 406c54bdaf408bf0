"""Closed-loop trials end to end on the simulator, after a real identification (the issue's must-show).

The controllers use the identified subject file; the plant is the virtual participant's true
model, so every trial has the model mismatch of a fitted model.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fesrun.protocol.schema import builtin_protocol
from fesrun.io.store import open_session
from fesrun.experiments.trial import prepare_trial, run_trial

VIRTUAL = ["P1", "P2", "P3", "SCI1"]


def trial(identified, name, controller, protocol, tmp_path, seed=2, **overrides):
    subjects = identified(name).subject_path.parent
    prepared = prepare_trial(controller, name, builtin_protocol(protocol), seed=seed, subjects_dir=subjects,
                             results_dir=tmp_path / "results", overrides=overrides)
    return run_trial(prepared)


@pytest.mark.parametrize("name", ["P1", "P2", "P3"])
def test_nmpc_regulates_40_deg_within_1_deg_after_identification(name, identified, tmp_path):
    outcome = trial(identified, name, "nmpc", "regulation-40", tmp_path)
    m = outcome.metrics
    assert m["ssrms_deg"] <= 1.0, m
    # it did reach the set point, with stimulation
    assert m["rms_current_mA"] > 10.0
    session = open_session(outcome.results_path)
    step = session.steps["01_regulation"]
    # the solver kept to its budget (2 iterations) and used it, sample by sample, as the file records
    iterations = step.columns["est_iterations"][1:]
    assert iterations.max() == 2 and iterations.min() >= 1
    assert m["solve_ms"]["iterations_mean"] == pytest.approx(float(np.mean(iterations)))
    # the steady-state RMS error recomputed from the raw encoder counts, the rig's calibration and the
    # subject file's theta_eq, against the protocol's set point (40 deg from 5 s), over Table 4.1's 10-30 s
    counts = step.columns["encoder_counts"].astype(float)
    cal = session.attrs["calibration"]
    knee_rad = (counts - cal["zero_counts"]) * 2 * math.pi / cal["counts_per_rev"]
    theta_deg = np.degrees(math.pi / 2 - knee_rad - outcome.prepared.subject.knee.theta_eq)
    t = step.columns["t_s"] - step.columns["t_s"][0]
    window = (t >= 10.0) & (t < 30.0)
    assert math.sqrt(np.mean((theta_deg[window] - 40.0) ** 2)) == pytest.approx(m["ssrms_deg"], rel=1e-6)
    assert session.attrs["status"] == "complete"
    assert session.attrs["metrics"]["summary"]["ssrms_deg"] == pytest.approx(m["ssrms_deg"])


@pytest.mark.parametrize("name", ["P1", "P2", "P3"])
def test_nmpc_chapter4_formulation_is_available_and_reported(name, identified, tmp_path):
    """The published formulation runs too; without the offset-free correction a fitted model leaves an offset
    (the README: 1.5-6.4 deg on P1-P3, where the default formulation stays within 0.2 deg)."""
    default = trial(identified, name, "nmpc", "regulation-40", tmp_path).metrics
    plain = trial(identified, name, "nmpc", "regulation-40", tmp_path, formulation="chapter4",
                  offset_free=False).metrics
    assert plain["ssrms_deg"] > 5 * default["ssrms_deg"]
    assert 1.0 < plain["ssrms_deg"] < 6.5       # still regulating (the source's 0.84-1.71 deg on people)


def test_nmpc_holds_sci1_within_1_deg_for_as_long_as_fes_alone_can(identified, tmp_path):
    """SCI1 (Table 6.1: T_f = 2.9 s, mu_min = 0) can't hold 40 deg for 20 s by FES alone: the muscle
    fatigues until full stimulation no longer suffices (why chapters 5-6 add a motor). Until the
    controller's own equilibrium demand reaches full stimulation it holds within 1 deg; after that it
    stimulates fully (the error is physics, not control), and the trial warns about it."""
    outcome = trial(identified, "SCI1", "nmpc", "regulation-40", tmp_path)
    step = open_session(outcome.results_path).steps["01_regulation"].columns
    t = step["t_s"] - step["t_s"][0]
    error = step["theta_deg"] - step["theta_ref_deg"]
    exhausted = np.flatnonzero((t >= 5.0) & (step["est_u_des"] >= 1.0))
    assert exhausted.size, "SCI1 was expected to fatigue beyond what FES can hold"
    t_exhausted = t[exhausted[0]]
    assert t_exhausted > 14.0                      # ~ (1 - a_eq) T_f / a_eq: it lasts, then it can't
    feasible = (t >= 10.0) & (t < t_exhausted)
    assert math.sqrt(np.mean(error[feasible] ** 2)) <= 1.0
    later = t >= t_exhausted + 1.0
    assert np.all(step["u_command"][later] > 0.75)  # near full stimulation: doing what it can
    assert any("can't hold" in w for w in outcome.warnings)


def test_nmpc_regulates_sci1_at_a_set_point_it_can_sustain(identified, tmp_path):
    """15 deg needs a * mu = 0.04, which SCI1's fatigue dynamics sustain (mu settles near 0.55).

    (Below ~12 deg the activation SCI1 needs lies within one 1 mA step above threshold -- the
    RehaStim2 sets whole mA -- so no controller can hold such a set point smoothly.)"""
    protocol = tmp_path / "regulation-15.yaml"
    protocol.write_text(builtin_protocol("regulation-40").read_text().replace("[5, 40]", "[5, 15]"))
    subjects = identified("SCI1").subject_path.parent
    prepared = prepare_trial("nmpc", "SCI1", protocol, seed=3, subjects_dir=subjects, results_dir=tmp_path)
    assert run_trial(prepared).metrics["ssrms_deg"] <= 1.0


def test_fatigue_comparison_nmpc_leaves_less_fatigue_than_pid(identified, tmp_path):
    """Section 4.3: after 60 s at 40 deg with 15 lb added, the NMPC (as the source ran it) leaves a
    higher normalised torque-time integral than PID, which holds the angle better by stimulating more."""
    nmpc = trial(identified, "P1", "nmpc", "fatigue-comparison", tmp_path, seed=4).metrics
    pid = trial(identified, "P1", "pid", "fatigue-comparison", tmp_path, seed=4).metrics
    assert nmpc["ntti_s"] > pid["ntti_s"]
    assert nmpc["rms_current_mA"] < pid["rms_current_mA"]
    assert pid["ssrms_deg"] < nmpc["ssrms_deg"]            # the price: 3.70 vs 6.17 deg in the source
    for m in (nmpc, pid):                                 # the weight made it a fatiguing task
        assert 5.0 < m["ntti_s"] < 30.0 and m["final_fitness"] < 0.9


@pytest.mark.parametrize("name", ["P1", "P2", "P3"])
def test_fc_tracks_the_30s_sinusoid_better_than_pd(name, identified, tmp_path):
    """Section 3.5 with each participant's Table 3.1 gains (copied from the plant file by identify)."""
    assert identified(name).subject.control["fc"]            # the source's tuned gains came along
    fc = trial(identified, name, "fc", "tracking-30s", tmp_path, seed=6).metrics
    pd = trial(identified, name, "pd", "tracking-30s", tmp_path, seed=6).metrics
    assert fc["ssrms_deg"] < pd["ssrms_deg"], (fc["ssrms_deg"], pd["ssrms_deg"])
    assert fc["rms_current_mA"] > 10.0 and pd["rms_current_mA"] > 10.0


def test_nmpc_rejects_the_taps_of_table_4_3(identified, tmp_path):
    quiet = trial(identified, "P1", "nmpc", "regulation-40", tmp_path, seed=4)
    tapped = trial(identified, "P1", "nmpc", "disturbance", tmp_path, seed=4)
    step = open_session(tapped.results_path).steps["01_regulation"].columns
    t = step["t_s"] - step["t_s"][0]
    error = step["theta_deg"] - step["theta_ref_deg"]
    after_tap = (t >= 15.0) & (t < 16.5)
    # the tap (towards flexion) moved the leg, visibly more than the quiet trial's noise ...
    assert error[after_tap].min() < -0.5 and error[after_tap].min() < 5 * -quiet.metrics["ssrms_deg"]
    # ... and the leg was back within half a degree 2 s later; the steady state stays within Table 4.3's range
    assert np.abs(error[(t >= 17.0) & (t < 25.0)]).max() < 0.5
    assert tapped.metrics["ssrms_deg"] <= 1.0


def test_nmpc_regulates_each_set_point_of_table_4_2(identified, tmp_path):
    m = trial(identified, "P1", "nmpc", "regulation-multi", tmp_path, seed=4).metrics
    for i in (1, 2, 3):                       # 40, 20, 60 deg: last 5 s of each
        assert m[f"rms_ssrms_{i}_deg"] <= 1.0, m
