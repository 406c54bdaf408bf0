"""Steps that need the experimenter, run through the real drivers against the emulated lab in real time.

The lab's scripted experimenter (fesrun.rig.emulated_lab.ScriptedExperimenter) answers each
request a reaction time (0.25 s) after it was asked, by doing it to the plant behind the emulators:
locking its arm, holding and dropping the leg, hanging a weight, tapping. What is checked comes
from the session file's raw columns and the lab's own logs, not from what the host says it did.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from typer.testing import CliRunner

from fesrun.cli import app
from fesrun.experiments.identify import prepare_identify, run_identify
from fesrun.experiments.trial import prepare_trial, run_trial
from fesrun.identify.pendulum import fit_pendulum
from fesrun.io.store import open_session
from fesrun.io.subjects import find_virtual_subject, load_subject
from fesrun.rig.emulated_lab import EmulatedLab

HOLDS_AND_DROPS = """\
name: hands
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
steps:
  - threshold_ramp: {knee_deg: 60, first_mA: 20, last_mA: 80, count: 3, train_s: 0.5, rest_s: 0.5,
                     average_last_s: 0.25, lead_s: 2}
  - pendulum: {release_knee_deg: 5, drops: 2, hold_s: 0.5, record_s: 3}
"""

TAPS_AND_WEIGHT = """\
name: hands-trial
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
steps:
  - closed_loop: {name: taps, duration_s: 3, set_points: [[0, 20]], transient_s: [0, 1], ssrms_s: [1, 3],
                  disturbances: [{at_s: 1.5, duration_s: 0.3, torque_Nm: -8}]}
  - closed_loop: {name: weight, duration_s: 2, set_points: [[0, 20]], transient_s: [0, 1], ssrms_s: [1, 2],
                  added_mass_kg: 1.0}
"""


def person_file(subjects, plant):
    """A person's first subject file: the limit and the pulse train, nothing identified."""
    s = plant.stimulation
    (subjects / "P1.yaml").write_text(f"id: P1\nstimulation: {{max_mA: {s.max_mA:g}, frequency_Hz: "
                                      f"{s.frequency_Hz:g}, pulse_width_us: {s.pulse_width_us:g}}}\n")


def test_locks_holds_and_drops_are_asked_for_and_the_fit_starts_at_the_real_release(tmp_path, p1_subjects):
    """The ramp's lock and the pendulum's holds; the leg leaves the lab's hand 0.25 s after the cue.

    The subject file is the plant's (an earlier session's passive fit): the pendulum's inertia and
    damping are then fitted on the passive torque the plant has, so that what is tested is where
    each swing starts.
    """
    plant = load_subject(find_virtual_subject("P1"))
    subjects = p1_subjects
    (tmp_path / "hands.yaml").write_text(HOLDS_AND_DROPS)
    with EmulatedLab(plant) as lab:
        (tmp_path / "rig.yaml").write_text(lab.rig_file(stale_ms=250, late_samples_to_stop=50))   # (not a staleness test: see test_serial_rig)
        outcome = run_identify(prepare_identify("P1", tmp_path / "hands.yaml", subjects_dir=subjects,
                                                results_dir=tmp_path / "results", rig_path=tmp_path / "rig.yaml"))
        asked = [what for _, what in lab.experimenter.device.log]
    assert asked == ["lock", "hold", "let_go", "hold", "let_go"]
    session = open_session(outcome.results_path)
    assert session.attrs["status"] == "complete"
    ramp = session.steps["01_threshold_ramp"].columns
    knee = np.degrees(np.asarray(ramp["encoder_counts"], float) * 2 * math.pi / 4096)   # (the lab's zero: 0)
    assert np.all(np.abs(knee - 60.0) < 0.5)          # locked where asked, from the first sample on
    drop = session.steps["02_pendulum"].columns
    t, segment, phase = (np.asarray(drop[name]) for name in ("t_s", "segment", "phase"))
    knee_rad = np.asarray(drop["encoder_counts"], float) * 2 * math.pi / 4096
    swing = np.isnan(np.asarray(drop["lock_knee_deg"], float))
    first = np.flatnonzero(swing)[0]
    held = np.abs(np.degrees(knee_rad[first:first + 40]) - 5.0) < 0.5
    assert held[:20].all() and not held.all()          # still in the hand for the reaction time after the cue
    fitted, true = outcome.fits["pendulum"].params, plant.knee
    assert fitted["alpha"] == pytest.approx(true.alpha, rel=0.10)
    # each swing taken from the cue (the plan's release) instead misses inertia: the trimming is what fits
    names = session.steps["02_pendulum"].attrs["phase_names"]
    from_cue = [(t[(phase == names.index("swing")) & (segment == i)], knee_rad[(phase == names.index("swing"))
                 & (segment == i)]) for i in (0, 1)]
    passive = {"mgl": true.beta / true.alpha, **{name: getattr(true, name) for name in ("d1", "phi0", "d3", "d4", "d5",
                                                                                          "d6")}}
    untrimmed = fit_pendulum(from_cue, passive)
    assert abs(untrimmed.params["alpha"] - true.alpha) > 2 * abs(fitted["alpha"] - true.alpha)


def test_taps_and_a_weight_are_asked_for_and_a_tap_by_hand_is_recorded_as_unmeasured(tmp_path, p1_subjects):
    subjects = p1_subjects
    (tmp_path / "hands.yaml").write_text(TAPS_AND_WEIGHT)
    with EmulatedLab(load_subject(find_virtual_subject("P1"))) as lab:
        (tmp_path / "rig.yaml").write_text(lab.rig_file(stale_ms=250, late_samples_to_stop=50))
        outcome = run_trial(prepare_trial("pd", "P1", tmp_path / "hands.yaml", subjects_dir=subjects,
                                          results_dir=tmp_path / "results", rig_path=tmp_path / "rig.yaml"))
        asked = [what for _, what in lab.experimenter.device.log]
    assert asked == ["taps", "tap", "tap_end", "mass", "mass"]     # the weight hung, then taken off
    session = open_session(outcome.results_path)
    taps = session.steps["01_taps"].columns
    t, push = np.asarray(taps["t_s"]), np.asarray(taps["disturbance_Nm"], float)
    planned = (t >= 1.5 - 1e-9) & (t < 1.8 - 1e-9)
    assert np.isnan(push[planned]).all() and (push[~planned] == 0).all()   # a tap by hand: torque unknown
    theta = np.asarray(taps["theta_deg"])
    before = theta[np.searchsorted(t, 1.7)]          # (the lab's hand taps 0.25 s after the cue)
    assert theta[(t > 1.7) & (t < 2.4)].min() < before - 1.0    # it pushed the shank towards flexion


def test_a_protocol_needing_hands_is_refused_before_anything_runs_when_nobody_can_answer(tmp_path):
    """No terminal (a pipe, a script) and no scripted experimenter: exit 2, no stimulation command sent."""
    subjects = tmp_path / "subjects"
    subjects.mkdir()
    person_file(subjects, load_subject(find_virtual_subject("P1")))
    (tmp_path / "hands.yaml").write_text(HOLDS_AND_DROPS)
    with EmulatedLab(load_subject(find_virtual_subject("P1"))) as lab:
        text = "\n".join(line for line in lab.rig_file().splitlines() if not line.startswith("experimenter"))
        (tmp_path / "rig.yaml").write_text(text + "\n")
        result = CliRunner().invoke(app, ["identify", "P1", "--protocol", str(tmp_path / "hands.yaml"),
                                          "--rig", str(tmp_path / "rig.yaml"), "--subjects", str(subjects),
                                          "--results", str(tmp_path / "results")])
        with lab.stimulator.lock:
            log = list(lab.stimulator.device.log)
    assert result.exit_code == 2, result.output
    assert "need the experimenter" in result.output and "threshold_ramp: locking the arm" in result.output
    assert "pendulum: holding the leg for drops" in result.output
    assert not any(what.startswith(("InitChannelListMode", "stimulating")) for _, what in log), log
    assert not (tmp_path / "results").exists()
