"""Chapters 5-6 end to end on the simulator: the issue's must-show figures, recomputed from the recorded columns.

The exact-model trials copy the virtual participant's plant file as its subject file (the source's
simulations are exact-model ones); the identified ones use a real identification of SCI1.
"""

from __future__ import annotations

import math
import shutil
from dataclasses import replace

import h5py
import numpy as np
import pytest

from fesrun.experiments.trial import prepare_trial, run_trial
from fesrun.io.subjects import find_virtual_subject, load_subject, save_subject

SWITCHING = "switching-sinusoid"


def exact(tmp_path, name: str):
    subjects = tmp_path / "subjects"
    subjects.mkdir(exist_ok=True)
    shutil.copy(find_virtual_subject(name), subjects / f"{name}.yaml")
    return subjects


def trial(subjects, tmp_path, controller, name, protocol=None, rig=None, seed=3, **overrides):
    from fesrun.protocol.schema import builtin_protocol
    prepared = prepare_trial(controller, name, builtin_protocol(protocol) if protocol else None, seed=seed,
                             subjects_dir=subjects, results_dir=tmp_path / "results", rig_path=rig,
                             overrides=overrides or None)
    return run_trial(prepared)


def columns(outcome) -> dict:
    with h5py.File(outcome.results_path) as f:
        group = next(iter(f["steps"].values()))
        return {name: group[name][:] for name in group}


def switches(t, mode) -> list[tuple[int, float]]:
    """(sample index of the first sample in the new mode, new mode) from the raw est_mode column."""
    return [(int(k) + 1, float(mode[k + 1])) for k in np.flatnonzero(np.diff(mode) != 0)]


@pytest.fixture(scope="module")
def sci2_switching(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sci2")
    outcome = trial(exact(tmp, "SCI2"), tmp, "switching", "SCI2")
    return outcome, columns(outcome)


def test_switching_on_sci2_recovers_for_tr_ln5_in_every_motor_phase(sci2_switching):
    outcome, c = sci2_switching
    t = c["t_s"] - c["t_s"][0]
    events = switches(t, c["est_mode"])
    to_motor = [t[k] for k, mode in events if mode == 1.0]
    to_fes = [t[k] for k, mode in events if mode == 0.0]
    phases = [back - start for start, back in zip(to_motor, to_fes)]
    T_r = load_subject(find_virtual_subject("SCI2")).fatigue.T_r
    assert len(phases) >= 2, events
    for phase in phases:
        assert phase == pytest.approx(T_r * math.log(5.0), abs=1.0)          # recovery from 0.5 to 0.9, no stimulation
    # the --json figures say the same as the raw columns
    assert [round(p, 6) for p in outcome.metrics["motor_phases_s"]] == [round(p, 6) for p in phases]
    assert [s[0] for s in outcome.metrics["switch_times_s"]] == pytest.approx([t[k] for k, _ in events])
    # while the motor drives, nothing is stimulated; while FES drives, the motor gives nothing after one sample
    motor_mode = c["est_mode"] == 1.0
    assert np.all(c["applied_mA"][motor_mode] == 0.0)
    fes_after = (c["est_mode"] == 0.0) & (np.roll(c["est_mode"], 1) == 0.0) & (np.roll(c["est_mode"], 2) == 0.0)
    assert np.all(np.abs(c["knee_motor_applied_Nm"][fes_after]) < 1e-9)


def test_switching_on_sci2_tracks_within_a_tenth_of_a_degree_after_2_s(sci2_switching):
    outcome, c = sci2_switching
    t = c["t_s"] - c["t_s"][0]
    error = (c["theta_deg"] - c["theta_ref_deg"])[t >= 2.0]
    ssrms = float(np.sqrt(np.mean(error ** 2)))
    assert ssrms <= 0.1
    assert outcome.metrics["ssrms_deg"] == pytest.approx(ssrms, rel=1e-9)
    assert outcome.metrics["fitness_min"] == pytest.approx(float(np.min(c["est_fitness"])))
    assert 0.45 < outcome.metrics["fitness_min"] < 0.5                     # it switched as the fitness passed 0.5


def test_the_commanded_torque_is_continuous_across_each_switch(sci2_switching):
    """The law (eq. 5.14 + 5.19) gives the same torque whichever actuator is active: at each switch the
    commanded torque changes by no more than it does from sample to sample while tracking."""
    _, c = sci2_switching
    t = c["t_s"] - c["t_s"][0]
    torque = c["est_torque_Nm"]
    steps = np.abs(np.diff(torque))
    events = switches(t, c["est_mode"])
    at_switch = {k for k, _ in events}
    ordinary = np.array([steps[k - 1] for k in range(int(np.searchsorted(t, 2.0)), len(torque))
                         if all(abs(k - s) > 5 for s in at_switch)])
    bound = np.percentile(ordinary, 99)
    for k, _ in events:
        assert steps[k - 1] <= bound, (t[k], steps[k - 1], bound)


def test_with_a_stimulator_fast_enough_to_reach_threshold_in_one_sample_no_switch_disturbs_the_loop(tmp_path):
    """At 2000 mA/s (the default rig) the stimulator needs two samples from 0 to above SCI2's 30 mA threshold
    when FES takes over, and the loop answers the lost sample's torque (README); at 5000 mA/s the torque
    stays as smooth over each switch's following samples as anywhere else."""
    rig = tmp_path / "fast.yaml"
    rig.write_text("kind: sim\nslew_mA_per_s: 5000\n")
    outcome = trial(exact(tmp_path, "SCI2"), tmp_path, "switching", "SCI2", rig=rig)
    c = columns(outcome)
    t = c["t_s"] - c["t_s"][0]
    steps = np.abs(np.diff(c["est_torque_Nm"]))
    events = switches(t, c["est_mode"])
    window = {k + j for k, _ in events for j in range(-1, 5)}
    ordinary = [steps[k - 1] for k in range(int(np.searchsorted(t, 2.0)), len(steps) + 1) if k not in window]
    bound = 2.0 * np.percentile(ordinary, 99)
    assert max(steps[k - 1] for k in window if k - 1 < len(steps)) <= bound


@pytest.fixture(scope="module")
def sci1_regulation(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sci1")
    subjects = exact(tmp, "SCI1")
    dca = trial(subjects, tmp, "dca", "SCI1")
    fes_only = trial(subjects, tmp, "nmpc", "SCI1", protocol="dca-regulation")
    return (dca, columns(dca)), (fes_only, columns(fes_only))


def ssrms_5_60(c) -> float:
    t = c["t_s"] - c["t_s"][0]
    e = (c["theta_deg"] - c["theta_ref_deg"])[(t >= 5.0) & (t < 60.0)]
    return float(np.sqrt(np.mean(e ** 2)))


def test_dca_holds_40_deg_far_better_than_fes_alone_and_spares_the_muscle(sci1_regulation):
    (dca, c_dca), (fes, c_fes) = sci1_regulation
    assert dca.prepared.protocol.name == "dca-regulation" and fes.prepared.protocol.name == "dca-regulation"
    assert fes.prepared.settings["q_theta"] == 200 and fes.prepared.settings["r"] == 20     # section 6.3's weights
    assert ssrms_5_60(c_fes) >= 2.5 * ssrms_5_60(c_dca)
    assert dca.metrics["ssrms_deg"] == pytest.approx(ssrms_5_60(c_dca), rel=1e-9)
    assert float(np.min(c_dca["est_fitness"])) >= 0.35 and dca.metrics["fitness_min"] >= 0.35
    assert float(np.min(c_fes["est_fitness"])) < 0.15
    assert np.max(np.abs(c_dca["knee_motor_applied_Nm"])) > 5.0              # the motor took its share


def test_dca_metrics_per_actuator_are_the_raw_columns(sci1_regulation):
    (dca, c), _ = sci1_regulation
    m = dca.metrics
    dt = 0.01
    kt, R = 6.0, 0.5                                     # the simulated rig's motor (rig.config.SimMotorConfig)
    current = c["knee_motor_applied_Nm"] / kt
    assert m["rms_motor_current_A"] == pytest.approx(float(np.sqrt(np.mean(current ** 2))), rel=1e-9)
    assert m["rms_motor_torque_Nm"] == pytest.approx(float(np.sqrt(np.mean(c["knee_motor_applied_Nm"] ** 2))))
    assert m["stimulation_charge_mC"] == pytest.approx(float(np.sum(c["applied_mA"])) * 35 * 400e-6 * dt, rel=1e-9)
    assert m["rms_stimulation"] == pytest.approx(float(np.sqrt(np.mean(c["u_command"] ** 2))), rel=1e-9)
    # the winding's loss alone is a lower bound of the electrical energy, and the mechanical work adds little at rest
    loss = float(np.sum(R * current ** 2) * dt)
    assert loss <= m["motor_energy_J"] <= 1.3 * loss + 1.0
    assert m["switch_times_s"] == [] and m["motor_phases_s"] == []


@pytest.mark.parametrize("name", ["SCI1", "SCI2"])
@pytest.mark.parametrize("controller", ["dca", "switching"])
def test_both_hybrid_controllers_work_on_identified_parameters(identified, tmp_path, controller, name):
    """A real identification (not the plant's numbers) with the motor section added, as a researcher does. SCI2's
    muscle is not chapter 2's: its fit is a parabola and a lag (Ta at the fit's 3 ms floor) for curves of another
    shape and no lag, and the DCA predicts with that Ta at the Heun step's floor (knee_ocp.HEUN_STEPS_PER_TA)."""
    fitted = identified(name).subject
    plant = load_subject(find_virtual_subject(name))
    subjects = tmp_path / "subjects"
    save_subject(replace(fitted, motor=plant.motor, warnings=()), subjects / f"{name}.yaml")
    outcome = trial(subjects, tmp_path, controller, name, protocol="dca-regulation")
    c = columns(outcome)
    assert np.all(np.isfinite(c["theta_deg"])) and np.all(np.isfinite(c["knee_motor_applied_Nm"]))
    assert 0.0 < np.max(c["applied_mA"]) <= plant.stimulation.max_mA       # it stimulates, within the limit
    assert np.max(np.abs(c["knee_motor_applied_Nm"])) <= plant.motor.max_torque_Nm + 1e-9
    assert outcome.metrics["ssrms_deg"] < 8.0       # held near 40 deg (the DCA sags 5.7 deg with the exact model)


def test_the_json_of_a_switching_trial_has_the_hybrid_figures(tmp_path):
    import json
    from typer.testing import CliRunner
    from fesrun.cli import app
    subjects = exact(tmp_path, "SCI2")
    result = CliRunner().invoke(app, ["trial", "switching", "SCI2", "--json", "--subjects", str(subjects),
                                      "--results", str(tmp_path / "results")])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout.strip().splitlines()[-1])
    assert out["protocol"] == SWITCHING and out["simulated"] is True
    assert [to for _, to in out["switch_times_s"]][:3] == ["motor", "fes", "motor"]
    assert len(out["motor_phases_s"]) >= 2 and 0.45 < out["fitness_min"] < 0.5
    assert out["motor_energy_J"] > 0.0 and out["rms_motor_current_A"] > 0.0
    export = CliRunner().invoke(app, ["report", "export", "SCI2", "--format", "csv", "--results",
                                      str(tmp_path / "results")])
    assert export.exit_code == 0, export.output
    (csv,) = (tmp_path / "results" / "SCI2" / "export").glob("*_01_tracking.csv")
    header = csv.read_text().splitlines()[0]
    assert all(name in header for name in ("knee_motor_applied_Nm", "est_mode", "est_torque_Nm"))


@pytest.mark.parametrize("protocol", ["dca-regulation", SWITCHING])
@pytest.mark.parametrize("controller", ["nmpc", "switching", "dca"])
def test_each_hybrid_protocol_runs_with_fes_only_nmpc_switching_and_dca(tmp_path, controller, protocol):
    outcome = trial(exact(tmp_path, "SCI1"), tmp_path, controller, "SCI1", protocol=protocol)
    c = columns(outcome)
    assert outcome.prepared.protocol.name == protocol
    assert np.isfinite(outcome.metrics["ssrms_deg"]) and np.all(np.isfinite(c["theta_deg"]))
    motor = c.get("knee_motor_applied_Nm")
    assert (motor is None) == (controller == "nmpc")          # the FES-only NMPC leaves the motor alone


def test_identifying_a_chapter_5_subject_replaces_its_muscle_model_and_keeps_its_motor(tmp_path):
    """SCI2's file (section 5.1's curves, no activation section) identified with chapter 2's protocol: the fitted
    torque-length parabola and activation replace the muscle section; the motor section (not physiology) stays."""
    from fesrun.experiments.identify import prepare_identify, run_identify
    from fesrun.protocol.schema import builtin_protocol
    subjects = exact(tmp_path, "SCI2")
    outcome = run_identify(prepare_identify("SCI2", protocol_path=builtin_protocol("identify"),
                                            plant_path=find_virtual_subject("SCI2"), seed=11, subjects_dir=subjects,
                                            results_dir=tmp_path / "results"))
    written = load_subject(subjects / "SCI2.yaml")
    assert written.knee.exp_tanh is None and math.isfinite(written.knee.c0) and written.Ta > 0.0
    assert written.motor == load_subject(find_virtual_subject("SCI2")).motor
    assert "muscle:" not in (subjects / "SCI2.yaml").read_text()
    assert any(change.where == "muscle" for change in outcome.changes)


def test_dca_leaves_the_resting_leg_alone_before_the_set_point(sci1_regulation):
    """The solver's warm start is no torque and no stimulation (its box's corner would be the motor's full
    flexion torque): while the set point is the rest, neither actuator does anything to speak of."""
    (_, c), _ = sci1_regulation
    t = c["t_s"] - c["t_s"][0]
    rest = t < 2.0
    assert np.max(np.abs(c["knee_motor_applied_Nm"][rest])) < 1.0
    assert np.max(c["u_command"][rest]) < 0.05
