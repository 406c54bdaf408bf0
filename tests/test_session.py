"""A whole identification session: provenance, repeatability, nothing lost."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from fesrun.experiments.identify import prepare_identify, run_identify
from fesrun.io.store import open_session
from fesrun.io.subjects import find_virtual_subject, load_subject

TINY = """\
name: tiny
sample_rate_Hz: 100
steps:
  - threshold_ramp: {knee_deg: 60, first_mA: 20, last_mA: 80, count: 8, train_s: 1.5, rest_s: 1}
  - push_pull: {knee_deg: [0, 5, 20, 40, 60, 80, 95], settle_s: 1.5, hold_s: 1}
"""


@pytest.fixture
def tiny_protocol(tmp_path):
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY)
    return path


def run(tmp_path, protocol, seed, subject="P1"):
    prepared = prepare_identify(subject, protocol_path=protocol, seed=seed, subjects_dir=tmp_path / "subjects",
                                results_dir=tmp_path / "results")
    return run_identify(prepared)


def forces(path):
    return np.concatenate([s.columns["force_N"] for s in open_session(path).steps.values()])


def test_the_same_seed_gives_the_same_session_and_another_seed_does_not(tmp_path, tiny_protocol):
    a = run(tmp_path / "a", tiny_protocol, seed=7)
    b = run(tmp_path / "b", tiny_protocol, seed=7)
    c = run(tmp_path / "c", tiny_protocol, seed=8)
    assert np.array_equal(forces(a.results_path), forces(b.results_path))
    assert not np.array_equal(forces(a.results_path), forces(c.results_path))
    assert a.subject.stimulation == b.subject.stimulation


def test_session_file_and_subject_file_say_where_everything_came_from(tmp_path, tiny_protocol):
    outcome = run(tmp_path, tiny_protocol, seed=3)
    session = open_session(outcome.results_path)
    attrs = session.attrs
    assert attrs["status"] == "complete" and attrs["end_time"]
    assert attrs["protocol_text"] == TINY
    assert attrs["protocol_sha256"] == hashlib.sha256(TINY.encode()).hexdigest()
    assert attrs["seed"] == 3 and "P1" in attrs["plant"]
    assert list(session.steps) == ["01_threshold_ramp", "02_push_pull"]
    ramp = session.steps["01_threshold_ramp"]
    assert ramp.attrs["status"] == "complete" and ramp.columns["t_s"].size == 300 + 8 * 250
    assert {"recruitment", "passive"} <= set(session.fits)
    written = load_subject(outcome.subject_path, require_model=False)
    fits = written.identification["fits"]
    assert fits["recruitment"]["steps"] == ["01_threshold_ramp"] and fits["recruitment"]["rms_unit"] == "N m"
    assert written.identification["results"] == str(outcome.results_path)
    assert written.stimulation.threshold_rule_mA is not None


def test_a_new_identification_keeps_the_previous_subject_file(tmp_path, tiny_protocol):
    first = run(tmp_path, tiny_protocol, seed=1)
    before = first.subject_path.read_text()
    run(tmp_path, tiny_protocol, seed=2)
    kept = list((tmp_path / "subjects" / "history" / "P1").glob("*.yaml"))
    assert len(kept) == 1 and kept[0].read_text() == before


def test_an_existing_subject_file_supplies_what_the_protocol_does_not_identify(tmp_path):
    """A fatigue-only session on a participant identified before: saturation comes from the file."""
    protocol = tmp_path / "fatigue.yaml"
    protocol.write_text("name: fatigue only\nsteps:\n  - fatigue: {potentiation_trains: 2, fatigue_s: 30, "
                        "recovery_trains: 3}\n")
    subjects = tmp_path / "subjects"
    subjects.mkdir()
    (subjects / "P1.yaml").write_text(find_virtual_subject("P1").read_text())
    outcome = run(tmp_path, protocol, seed=4)
    session = open_session(outcome.results_path)
    applied = session.steps["01_fatigue"].columns["applied_mA"]
    assert applied.max() == pytest.approx(77.0)          # 76.8 mA on a 1 mA grid
    assert "fatigue" in session.fits


def person_file(folder, subject_id: str = "P1", max_mA: float = 80.0):
    """A new participant's subject file: only the id and the person's current limit (refit writes into it)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{subject_id}.yaml").write_text(f"id: {subject_id}\nstimulation: {{max_mA: {max_mA}}}\n")
    return folder


def test_refit_of_a_recorded_session_gives_the_same_subject(tmp_path, tiny_protocol):
    from fesrun.experiments.identify import refit_session
    outcome = run(tmp_path, tiny_protocol, seed=9)
    again = refit_session(outcome.results_path, person_file(tmp_path / "refit"))
    assert again.subject.stimulation == outcome.subject.stimulation
    assert again.fits["passive"].params == outcome.fits["passive"].params
    assert again.plant is not None and again.plant.id == "P1"


def test_refit_of_a_stopped_session_uses_its_completed_steps(tmp_path, tiny_protocol, monkeypatch):
    from fesrun.errors import RunAborted
    from fesrun.rig.sim import SimSensors
    from fesrun.experiments.identify import refit_session
    read, calls = SimSensors.read, {"n": 0}

    def failing_read(self):
        calls["n"] += 1
        if calls["n"] == 2400:                   # inside the push/pull step
            raise KeyboardInterrupt
        return read(self)

    monkeypatch.setattr(SimSensors, "read", failing_read)
    with pytest.raises(RunAborted) as info:
        run(tmp_path, tiny_protocol, seed=9)
    monkeypatch.setattr(SimSensors, "read", read)
    refitted = refit_session(info.value.results_path, person_file(tmp_path / "refit"))
    assert set(refitted.fits) == {"recruitment"}
    assert 20 < refitted.subject.stimulation.threshold_mA < refitted.subject.stimulation.saturation_mA < 80


def test_refit_refuses_what_is_not_an_identification_session(tmp_path):
    from fesrun.errors import InputError
    from fesrun.experiments.identify import refit_session
    bogus = tmp_path / "x.h5"
    bogus.write_bytes(b"not hdf5")
    with pytest.raises(InputError, match="not a readable fesrun session file"):
        refit_session(bogus, tmp_path)
    with pytest.raises(InputError, match="no such session file"):
        refit_session(tmp_path / "missing.h5", tmp_path)


def test_realtime_session_is_not_late_after_slow_fits_between_steps(tmp_path, monkeypatch):
    """On a rig, time passes while fits run; the simulated participant's clock must too."""
    import time

    from fesrun.identify.procedure import Identification
    protocol = tmp_path / "quick.yaml"
    protocol.write_text("name: quick\nsteps:\n"
                        "  - threshold_ramp: {count: 3, first_mA: 30, last_mA: 70, train_s: 0.5, rest_s: 0.5, average_last_s: 0.3, "
                        "lead_s: 2}\n"
                        "  - rest: {duration_s: 0.5, knee_deg: 60}\n")
    add_step = Identification.add_step

    def slow_add_step(self, step, fit=None):
        time.sleep(0.4)                         # 40 samples at 100 Hz: far beyond the deadline streak
        return add_step(self, step, fit)

    monkeypatch.setattr(Identification, "add_step", slow_add_step)
    prepared = prepare_identify("P1", protocol_path=protocol, seed=1, subjects_dir=tmp_path / "s",
                                results_dir=tmp_path / "r")
    outcome = run_identify(prepared, realtime=True)
    steps = list(open_session(outcome.results_path).steps.values())
    gap = steps[1].columns["t_s"][0] - steps[0].columns["t_s"][-1]
    assert gap >= 0.4                           # the pause is in the session's timeline, as on a rig


def test_parameters_of_another_pulse_train_are_refused_before_anything_runs(tmp_path):
    from fesrun.errors import InputError
    subjects = tmp_path / "subjects"
    subjects.mkdir()
    text = find_virtual_subject("P1").read_text().replace("pulse_width_us: 400", "pulse_width_us: 250")
    (subjects / "P1.yaml").write_text(text)
    protocol = tmp_path / "fatigue.yaml"
    protocol.write_text("name: fatigue only\nsteps:\n  - fatigue: {potentiation_trains: 2, fatigue_s: 30, "
                        "recovery_trains: 3}\n")
    with pytest.raises(InputError, match="identified with 250 us pulses at 35 Hz, but .* uses 400 us"):
        prepare_identify("P1", protocol_path=protocol, seed=1, subjects_dir=subjects, results_dir=tmp_path / "r")
    assert not (tmp_path / "r").exists()


def test_protocol_check_knows_what_the_subject_file_holds(tmp_path):
    from fesrun.errors import ProtocolFileError
    from fesrun.experiments.identify import check_protocol
    protocol = tmp_path / "fatigue.yaml"
    protocol.write_text("name: fatigue only\nsteps:\n  - fatigue: {potentiation_trains: 2, fatigue_s: 30, "
                        "recovery_trains: 3}\n")
    with pytest.raises(ProtocolFileError, match="no earlier threshold_ramp step"):
        check_protocol(protocol)
    checked, summary = check_protocol(protocol, find_virtual_subject("P1"))
    assert checked.steps[0].kind == "fatigue" and summary.duration_s == pytest.approx(3 + 2 * 11 + 30 + 3 * 10)
