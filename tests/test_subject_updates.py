"""A subject file belongs to the person: sessions write fitted physiology into it, never limits or gains.

The end-to-end tests lower ``max_mA`` and retune gains by hand, then refit and identify again: the
hand edits survive both, and the next trial is held to the lowered limit. The unit tests pin the
three-way merge of :mod:`fesrun.io.subject_updates` value by value.
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from fesrun.errors import InputError
from fesrun.experiments.identify import prepare_identify, refit_session, run_identify
from fesrun.experiments.trial import prepare_trial
from fesrun.io.history import keep_previous
from fesrun.io.subject_updates import SubjectConflict, update_subject_file
from fesrun.io.subjects import find_virtual_subject, load_subject, save_subject

# tests/data/protocols/tiny.yaml, its ramp ending at 76 mA: below a lowered limit of 78 mA
PROTOCOL = (Path(__file__).parent / "data" / "protocols" / "tiny.yaml").read_text().replace("last_mA: 80", "last_mA: 76")
assert "last_mA: 76" in PROTOCOL


def edit(path: Path, change) -> None:
    """Edit a subject file as a person would: load the YAML, change it, write it back."""
    data = yaml.safe_load(path.read_text())
    change(data)
    path.write_text(yaml.safe_dump(data, sort_keys=False))


def identify(tmp_path: Path, seed: int, on_fit=None):
    protocol = tmp_path / "protocol.yaml"
    protocol.write_text(PROTOCOL)
    prepared = prepare_identify("P1", protocol_path=protocol, plant_path=find_virtual_subject("P1"), seed=seed,
                                subjects_dir=tmp_path / "subjects", results_dir=tmp_path / "results")
    return run_identify(prepared, on_fit=on_fit)


def test_a_lowered_limit_and_hand_tuned_gains_survive_a_refit_and_an_identify(tmp_path):
    first = identify(tmp_path, seed=1)
    path = first.subject_path
    fitted_threshold = load_subject(path, require_model=False).stimulation.threshold_mA

    def by_hand(data):
        data["stimulation"]["max_mA"] = 78.0              # the participant tolerates less now
        data["stimulation"]["threshold_mA"] = 31.0        # a value a refit should put back
        data["control"]["pd"]["kp"] = 2.3                 # retuned after a trial
        data["description"] = "right leg; electrodes 2 cm lower since 3 Dec"
    edit(path, by_hand)

    refitted = refit_session(first.results_path, tmp_path / "subjects")
    after = load_subject(path, require_model=False)
    assert after.stimulation.max_mA == 78.0 and after.control["pd"]["kp"] == 2.3
    assert after.description == "right leg; electrodes 2 cm lower since 3 Dec"
    assert after.stimulation.threshold_mA == pytest.approx(fitted_threshold, rel=1e-6)
    assert [(c.where, c.before) for c in refitted.changes] == [("stimulation.threshold_mA", 31.0)]

    again = identify(tmp_path, seed=2)
    after = load_subject(path, require_model=False)
    assert after.stimulation.max_mA == 78.0 and after.control["pd"]["kp"] == 2.3
    assert after.description == "right leg; electrodes 2 cm lower since 3 Dec"
    changed = {c.where for c in again.changes}
    assert changed and all(w.split(".")[0] in ("knee", "stimulation") for w in changed), changed
    assert not changed & {"stimulation.max_mA", "stimulation.frequency_Hz"}
    # the versions the refit and the identify replaced (the first identify created the file)
    assert len(list((tmp_path / "subjects" / "history" / "P1").glob("*.yaml"))) == 2


def test_after_a_refit_the_next_trial_is_held_to_the_lowered_limit(tmp_path):
    first = identify(tmp_path, seed=1)
    edit(first.subject_path, lambda d: d["stimulation"].update(max_mA=70.0))
    refit_session(first.results_path, tmp_path / "subjects")
    assert load_subject(first.subject_path, require_model=False).stimulation.max_mA == 70.0
    # The person's file is the controller's model too, and complete only with a knee: give it P1's.
    model = load_subject(find_virtual_subject("P1"))
    current = load_subject(first.subject_path, require_model=False)
    save_subject(replace(model, stimulation=current.stimulation, control=current.control), first.subject_path)
    with pytest.raises(InputError, match=r"above this run's limit of 70 mA \(protocol 80, participant 70"):
        prepare_trial("pd", "P1", plant_path=find_virtual_subject("P1"), seed=1, subjects_dir=tmp_path / "subjects",
                      results_dir=tmp_path / "results")


def test_a_value_edited_by_hand_while_the_session_ran_is_kept_or_the_write_refused(tmp_path):
    identify(tmp_path, seed=1)
    path = tmp_path / "subjects" / "P1.yaml"

    def lower_limit(fit):                               # during the run: a safety edit, merged
        if fit.group == "recruitment":
            edit(path, lambda d: d["stimulation"].update(max_mA=77.0))
    identify(tmp_path, seed=2, on_fit=lower_limit)
    assert load_subject(path, require_model=False).stimulation.max_mA == 77.0

    edited = {}

    def retype_threshold(fit):                          # during the run: a value the session fits too
        if fit.group == "recruitment":
            edit(path, lambda d: d["stimulation"].update(threshold_mA=33.0))
            edited["text"] = path.read_text()
    with pytest.raises(SubjectConflict, match=r"changed while the session ran \(stimulation\.threshold_mA differ") \
            as info:
        identify(tmp_path, seed=3, on_fit=retype_threshold)
    assert info.value.exit_code == 2
    assert "attribute identified_subject" in str(info.value)
    assert path.read_text() == edited["text"]           # the hand edit stands, nothing was written


# --- the merge, value by value -----------------------------------------------------------------

@pytest.fixture
def p1():
    return load_subject(find_virtual_subject("P1"))


def test_merge_writes_what_the_session_changed_and_keeps_the_rest_as_on_disk(tmp_path, p1):
    path = save_subject(p1, tmp_path / "P1.yaml")
    theirs = replace(p1, stimulation=replace(p1.stimulation, max_mA=60.0), control={"pd": {"kp": 9.0}},
                     Ta=0.2)                            # edited on disk since the session began
    save_subject(theirs, path)
    ours = replace(p1, knee=replace(p1.knee, alpha=1.5), stimulation=replace(p1.stimulation, max_mA=95.0),
                   control={}, identification={"results": "s.h5", "fits": {"pendulum": {"params": ["alpha"]}}})
    update = update_subject_file(path, ours, p1, "s.h5", refuse_conflicts=True)
    merged = load_subject(path)
    assert merged.knee.alpha == 1.5                     # the session's fit
    assert merged.Ta == 0.2                             # the disk's edit of a value the session didn't change
    assert merged.stimulation.max_mA == 60.0            # never the session's limit
    assert merged.control == {"pd": {"kp": 9.0}}        # never the session's gains
    assert merged.identification["fits"]["pendulum"]["results"] == "s.h5"
    assert [(c.where, c.before, c.after) for c in update.changes] == [("knee.alpha", p1.knee.alpha, 1.5)]


def test_merge_conflicts_refused_for_identify_and_won_by_refit(tmp_path, p1):
    path = save_subject(replace(p1, Ta=0.25), tmp_path / "P1.yaml")
    ours = replace(p1, Ta=0.21)
    with pytest.raises(SubjectConflict, match=r"activation\.Ta differ"):
        update_subject_file(path, ours, p1, "s.h5", refuse_conflicts=True)
    assert load_subject(path).Ta == 0.25
    update_subject_file(path, ours, p1, "s.h5", refuse_conflicts=False)
    assert load_subject(path).Ta == 0.21
    save_subject(replace(p1, Ta=0.3), path)             # both changed it to the same value: no conflict
    update_subject_file(path, replace(p1, Ta=0.3), p1, "s.h5", refuse_conflicts=True)


def test_merge_refuses_a_removed_file_a_missing_one_and_another_pulse_train(tmp_path, p1):
    path = tmp_path / "P1.yaml"
    with pytest.raises(SubjectConflict, match="was removed while the session ran"):
        update_subject_file(path, p1, p1, "s.h5", refuse_conflicts=True)
    with pytest.raises(SubjectConflict, match="no subject file to write into"):
        update_subject_file(path, p1, None, "s.h5", refuse_conflicts=False)
    update_subject_file(path, p1, None, "s.h5", refuse_conflicts=True, new_file_max_mA=70.0)
    assert load_subject(path).stimulation.max_mA == 70.0
    # a session of another pulse train that fits only the recruitment: the file's knee is of the old one
    other_train = replace(p1, knee=None, Ta=None, fatigue=None,
                          stimulation=replace(p1.stimulation, pulse_width_us=250.0, threshold_mA=30.0))
    with pytest.raises(SubjectConflict, match="another pulse train"):
        update_subject_file(path, other_train, None, "s.h5", refuse_conflicts=False)
    with pytest.raises(SubjectConflict, match="its id is 'P1', not 'P2'"):
        update_subject_file(path, replace(p1, id="P2"), None, "s.h5", refuse_conflicts=False)


def test_four_saves_in_one_second_keep_every_earlier_version(tmp_path, p1):
    path = tmp_path / "P1.yaml"
    for max_mA in (60.0, 61.0, 62.0, 63.0):
        if path.exists():
            os.utime(path, ns=(1_765_000_000_000_000_000,) * 2)      # every version written at the same instant
        save_subject(replace(p1, stimulation=replace(p1.stimulation, max_mA=max_mA)), path)
    kept = sorted((tmp_path / "history" / "P1").glob("*.yaml"))
    assert len(kept) == 3
    assert sorted(load_subject(k).stimulation.max_mA for k in kept) == [60.0, 61.0, 62.0]
    assert keep_previous(tmp_path / "none.yaml", "P1") is None
    with pytest.raises(InputError):
        keep_previous(path, "../P2")


def test_refit_prints_what_it_changed_in_the_subject_file(tmp_path):
    from typer.testing import CliRunner
    from fesrun.cli import app
    first = identify(tmp_path, seed=1)
    edit(first.subject_path, lambda d: d["stimulation"].update(threshold_mA=31.0, max_mA=78.0))
    result = CliRunner().invoke(app, ["refit", str(first.results_path), "--subjects", str(tmp_path / "subjects")])
    assert result.exit_code == 0, result.output
    assert f"Changedin{first.subject_path}" in "".join(result.output.split())      # (rich wraps long paths)
    (row,) = [line for line in result.output.splitlines() if "stimulation.threshold_mA" in line]
    assert "31" in row
    assert "max_mA" not in result.output.split("Changed in")[1].split("subject file:")[0]


def test_a_value_no_fit_makes_is_kept_and_a_limit_is_written_as_given(tmp_path, p1):
    """knee.c4 (optional, never fitted) survives a session's knee; max_mA is not rounded (it could go up)."""
    path = save_subject(replace(p1, knee=replace(p1.knee, c4=1.5),
                                stimulation=replace(p1.stimulation, max_mA=69.999999999)), tmp_path / "P1.yaml")
    ours = replace(p1, knee=replace(p1.knee, alpha=1.5, c4=None))
    update = update_subject_file(path, ours, load_subject(path), "s.h5", refuse_conflicts=True)
    merged = load_subject(path)
    assert merged.knee.c4 == 1.5 and merged.knee.alpha == 1.5
    assert merged.stimulation.max_mA == 69.999999999
    assert [c.where for c in update.changes] == ["knee.alpha"]


def test_a_pulse_train_edited_during_the_session_is_a_conflict(tmp_path, p1):
    path = save_subject(p1, tmp_path / "P1.yaml")
    save_subject(replace(p1, stimulation=replace(p1.stimulation, frequency_Hz=50.0)), path)   # by hand, meanwhile
    ours = replace(p1, knee=replace(p1.knee, alpha=1.5), Ta=0.2, fatigue=replace(p1.fatigue, T_f=40.0),
                   stimulation=replace(p1.stimulation, threshold_mA=25.0, saturation_mA=70.0))
    with pytest.raises(SubjectConflict, match=r"stimulation\.frequency_Hz differ"):
        update_subject_file(path, ours, p1, "s.h5", refuse_conflicts=True)
    assert load_subject(path).stimulation.frequency_Hz == 50.0


def test_warnings_of_a_written_file_point_at_its_lines(tmp_path, p1):
    path = save_subject(p1, tmp_path / "P1.yaml")
    update = update_subject_file(path, replace(p1, Ta=0.005), p1, "s.h5", refuse_conflicts=True)
    (warning,) = update.subject.warnings
    line = next(i for i, text in enumerate(path.read_text().splitlines(), 1) if text.strip().startswith("Ta:"))
    assert warning.startswith(f"{path}:{line}: activation.Ta = 0.005 s is outside the plausible range")


def test_refit_of_a_session_that_started_from_a_subject_file(tmp_path):
    """The second identification began from the first one's file: its refit writes what it fitted anew."""
    identify(tmp_path, seed=1)
    second = identify(tmp_path, seed=2)
    path = second.subject_path
    edit(path, lambda d: (d["stimulation"].update(max_mA=77.0, saturation_mA=60.0), d["control"]["pd"].update(kd=0.7)))
    refitted = refit_session(second.results_path, tmp_path / "subjects")
    after = load_subject(path, require_model=False)
    assert after.stimulation.max_mA == 77.0 and after.control["pd"]["kd"] == 0.7
    assert after.stimulation.saturation_mA == pytest.approx(second.subject.stimulation.saturation_mA, rel=1e-6)
    assert "stimulation.saturation_mA" in {c.where for c in refitted.changes}
