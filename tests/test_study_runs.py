"""Study runs end to end on the simulator (the comparison-studies issue's must-show), recomputed from the files.

Three virtual participants, both legs, FC vs PD, with a short tracking protocol; the comparison is
recomputed here from each session file's raw columns with scipy's Wilcoxon test and a Holm
correction written out, never from fesrun's own figures.
"""

from __future__ import annotations

import json
import shutil

import h5py
import numpy as np
import pytest
from scipy import stats as st
from typer.testing import CliRunner

from fesrun.cli import app
from fesrun.errors import RunAborted
from fesrun.experiments.study import run_study, study_sessions
from fesrun.io.subjects import find_virtual_subject
from fesrun.protocol.study import load_study, trial_order

PROTOCOL = """\
name: short-tracking
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
steps:
  - closed_loop:
      name: tracking
      duration_s: 5
      sinusoid: {low_deg: 0, high_deg: 45, period_s: 2}
      ssrms_s: [1, 5]
"""
STUDY = """\
study: short-fc-pd
protocol: short.yaml
conditions:
  fc: {controller: fc}
  pd: {controller: pd}
legs: [RL, LL]
repetitions: 2
order: randomised
seed: 11
rest_between_s: 30
metrics: [ssrms_deg, rms_deg]
comparisons: [[fc, pd]]
test: wilcoxon
correction: holm
"""
PARTICIPANTS = ("P1", "P2", "P3")


def lab(tmp_path):
    (tmp_path / "studies").mkdir()
    (tmp_path / "studies" / "short.yaml").write_text(PROTOCOL)
    (tmp_path / "studies" / "s.yaml").write_text(STUDY)
    (tmp_path / "subjects").mkdir()
    for name in PARTICIPANTS:
        shutil.copy(find_virtual_subject(name), tmp_path / "subjects" / f"{name}.yaml")
    return tmp_path / "studies" / "s.yaml"


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def stop_before(k: int):
    """A before_trial hook that presses Ctrl-C before the k-th trial (0-based) of a run starts."""
    def before(i, *rest):
        if i == k:
            raise KeyboardInterrupt
    return before


def ssrms_from_file(path) -> float:
    """The steady-state RMS error (1-5 s) from the session file's raw columns."""
    with h5py.File(path) as f:
        step = next(iter(f["steps"].values()))
        t = step["t_s"][:] - step["t_s"][0]
        error = (step["theta_deg"][:] - step["theta_ref_deg"][:])[(t >= 1.0 - 1e-9) & (t < 5.0 - 1e-9)]
    return float(np.sqrt(np.mean(error ** 2)))


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    study_path = lab(root)
    for name in PARTICIPANTS:
        for leg in ("RL", "LL"):
            result = invoke("study", "run", study_path, name, "--leg", leg, "--subjects", root / "subjects",
                            "--results", root / "results")
            assert result.exit_code == 0, result.output
    return root, study_path


def test_report_stats_of_the_study_is_the_comparison_recomputed_from_the_files(finished):
    root, study_path = finished
    result = invoke("report", "stats", study_path, "--results", root / "results", "--json")
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert [(c["metric"], c["conditions"]) for c in out["comparisons"]] == [("ssrms_deg", ["fc", "pd"]),
                                                                           ("rms_deg", ["fc", "pd"])]
    study = load_study(study_path)
    per_leg: dict = {}
    for s in study_sessions(root / "results", study):
        per_leg.setdefault((s.subject, s.leg), {}).setdefault(s.condition, []).append(ssrms_from_file(s.path))
    assert len(per_leg) == 6 and all(len(v["fc"]) == len(v["pd"]) == 2 for v in per_leg.values())
    units = sorted(per_leg)
    fc = np.array([np.mean(per_leg[u]["fc"]) for u in units])
    pd_ = np.array([np.mean(per_leg[u]["pd"]) for u in units])
    ss = out["comparisons"][0]
    assert ss["n"] == 6 and ss["test"] == "wilcoxon"
    assert [(u["subject"], u["leg"]) for u in ss["units"]] == units
    np.testing.assert_allclose([u["fc"] for u in ss["units"]], fc, rtol=1e-9)
    np.testing.assert_allclose([u["pd"] for u in ss["units"]], pd_, rtol=1e-9)
    ref = st.wilcoxon(fc, pd_, method="exact")
    assert ss["W"] == pytest.approx(ref.statistic) and ss["p"] == pytest.approx(ref.pvalue, rel=1e-9)
    p = [c["p"] for c in out["comparisons"]]                  # Holm over the study's two comparisons
    low, high = sorted(range(2), key=lambda i: p[i])
    expected = [0.0, 0.0]
    expected[low] = min(1.0, 2 * p[low])
    expected[high] = max(expected[low], min(1.0, p[high]))
    assert [c["p_corrected"] for c in out["comparisons"]] == pytest.approx(expected)
    assert all(c["significant"] == (c["p_corrected"] <= 0.05) for c in out["comparisons"])
    assert len(out["figures"]) == 2 and all((root / "results" / "studies" / "short-fc-pd").joinpath(
        f.split("/")[-1]).is_file() for f in out["figures"])


def test_every_trial_ran_once_in_the_declared_order_tagged_with_the_study(finished):
    root, study_path = finished
    study = load_study(study_path)
    sessions = study_sessions(root / "results", study)
    assert len(sessions) == 3 * 2 * 4 and all(s.status == "complete" for s in sessions)
    indices = {name: {s.participant for s in sessions if s.subject == name} for name in PARTICIPANTS}
    assert sorted(i for (i,) in indices.values()) == [0, 1, 2]          # one recorded index each, in turn
    for name in PARTICIPANTS:
        (index,) = indices[name]
        for leg in ("RL", "LL"):
            mine = sorted((s for s in sessions if s.subject == name and s.leg == leg), key=lambda s: s.start_time)
            assert [(s.condition, s.repetition) for s in mine] == trial_order(study, index, leg)   # the order run
    status = invoke("study", "status", study_path, "--results", root / "results", "--json")
    table = json.loads(status.stdout)["table"]
    assert table["P2"]["LL"] == {"fc": [1, 2], "pd": [1, 2]}
    again = invoke("study", "run", study_path, "P1", "--leg", "RL", "--subjects", root / "subjects", "--results",
                   root / "results")
    assert again.exit_code == 0 and "4 of 4 trials complete, 0 to run" in again.output


def test_a_study_stopped_mid_trial_resumes_without_repeating_a_finished_trial(tmp_path):
    study_path = lab(tmp_path)
    calls = {"n": 0}

    def progress(step, done_s, total_s):        # Ctrl-C in the middle of the third trial
        calls["n"] += 1
        if trials_started[0] == 3 and done_s > 2.0:
            raise KeyboardInterrupt

    trials_started = [0]

    def before(i, of, condition, repetition, rest_s, simulated):
        trials_started[0] += 1

    kwargs = dict(subjects_dir=tmp_path / "subjects", results_dir=tmp_path / "results")
    with pytest.raises(RunAborted):
        run_study(study_path, "P1", "RL", before_trial=before, progress=progress, **kwargs)
    study = load_study(study_path)
    first = study_sessions(tmp_path / "results", study)
    assert sorted(s.status for s in first) == ["aborted", "complete", "complete"]
    done_before = {(s.condition, s.repetition): s.path for s in first if s.status == "complete"}
    outcome = run_study(study_path, "P1", "RL", **kwargs)
    ran = [(t.prepared.tags["study_condition"], t.prepared.tags["study_repetition"]) for t in outcome.trials]
    assert len(ran) == 2 and not set(ran) & set(done_before)          # only the missing ones
    final = study_sessions(tmp_path / "results", study)
    complete = sorted((s.condition, s.repetition) for s in final if s.status == "complete")
    assert complete == sorted(trial_order(study, 0, "RL"))              # all four, each once
    assert sum(s.status == "aborted" for s in final) == 1              # the stopped one's samples are kept


def test_on_the_simulator_the_rest_carries_the_muscles_fatigue_over(tmp_path):
    study_path = lab(tmp_path)
    outcome = run_study(study_path, "P1", "RL", subjects_dir=tmp_path / "subjects", results_dir=tmp_path / "results")
    from scipy.integrate import solve_ivp
    fitness = [t.prepared.plant_fitness for t in outcome.trials]
    ends = [t.plant_state for t in outcome.trials]
    assert fitness[0] == 1.0 and all(f < 1.0 for f in fitness[1:])
    plant = outcome.trials[0].prepared.plant
    f, Ta = plant.fatigue, plant.Ta

    def rest(t, y):                                   # eq. 2.6 and 3.6 with no stimulation
        a, mu = y
        return [-a / Ta, (f.mu_min - mu) * a / f.T_f + (1.0 - mu) * (1.0 - a) / f.T_r]
    for state, after in zip(ends, fitness[1:]):      # 30 s of rest from where the last trial left the muscle
        expected = solve_ivp(rest, (0.0, 30.0), [state[2], state[3]], rtol=1e-10, atol=1e-12).y[1, -1]
        assert after == pytest.approx(expected, abs=1e-6)
        assert after > state[3]                       # it recovered


def test_a_leg_the_study_does_not_name_is_refused(tmp_path):
    study_path = lab(tmp_path)
    result = invoke("study", "run", study_path, "P1", "--leg", "XL", "--subjects", tmp_path / "subjects",
                    "--results", tmp_path / "results")
    assert result.exit_code == 2 and "--leg XL" in result.output and not (tmp_path / "results").exists()


def test_trials_of_another_version_of_the_study_never_mix_in(finished, tmp_path):
    root, study_path = finished
    edited = tmp_path / "s.yaml"
    shutil.copy(study_path.parent / "short.yaml", tmp_path / "short.yaml")
    edited.write_text(study_path.read_text().replace("rest_between_s: 30", "rest_between_s: 31"))
    result = invoke("report", "stats", edited, "--results", root / "results")
    assert result.exit_code == 2 and "no complete trial of this study (this version" in result.output


def test_a_bad_study_file_exits_2_at_its_line_before_anything_runs(tmp_path):
    study_path = lab(tmp_path)
    study_path.write_text(STUDY.replace("repetitions: 2", "repetitions: 0"))
    for args in (("study", "run", study_path, "P1", "--leg", "RL", "--subjects", tmp_path / "subjects", "--results",
                  tmp_path / "results"), ("protocol", "check", study_path)):
        result = invoke(*args)
        assert result.exit_code == 2, result.output
        assert f"{study_path}:7:" in result.output.replace("\n", "") and "repetitions" in result.output
    assert not (tmp_path / "results").exists()


def test_a_condition_that_cant_run_is_refused_before_the_first_trial_stimulates(tmp_path):
    study_path = lab(tmp_path)
    study_path.write_text(STUDY.replace("order: randomised", "order: fixed").replace(
        "  fc: {controller: fc}\n  pd: {controller: pd}\n", "  pd: {controller: pd}\n  fc: {controller: fc}\n"))
    subject = tmp_path / "subjects" / "P1.yaml"            # no fatigue model: pd runs, fc can't be built
    text = subject.read_text()
    subject.write_text(text[:text.index("fatigue:")])
    result = invoke("study", "run", study_path, "P1", "--leg", "RL", "--subjects", tmp_path / "subjects",
                    "--results", tmp_path / "results")
    assert result.exit_code == 2 and "fc controller" in result.output
    assert not list((tmp_path / "results").rglob("*.h5"))      # nothing ran, pd's first trial neither


def test_participant_indices_are_never_given_twice(tmp_path):
    study_path = lab(tmp_path)
    kwargs = dict(subjects_dir=tmp_path / "subjects", results_dir=tmp_path / "results")
    study = load_study(study_path)
    one = dict(before_trial=stop_before(1))             # one trial each
    for name in ("P1", "P2"):
        with pytest.raises(KeyboardInterrupt):
            run_study(study_path, name, "RL", **one, **kwargs)
    shutil.rmtree(tmp_path / "results" / "P1")                # a participant's files removed
    with pytest.raises(KeyboardInterrupt):
        run_study(study_path, "P3", "RL", **one, **kwargs)
    registry = json.loads((tmp_path / "results" / "studies" / study.name / "participants.json").read_text())
    assert registry == {"P1": 0, "P2": 1, "P3": 2}
    assert {s.subject: s.participant for s in study_sessions(tmp_path / "results", study)} == {"P2": 1, "P3": 2}


def test_a_run_stopped_between_trials_resumes_as_if_never_stopped(tmp_path):
    """On the simulator the next run starts from the last trial's recorded end state after the declared rest:
    stopped before its third trial and run again, the study's figures are those of an uninterrupted run."""
    def metrics_of(root):
        study = load_study(root / "studies" / "s.yaml")
        return sorted((s.condition, s.repetition, round(s.metrics["ssrms_deg"], 12))
                      for s in study_sessions(root / "results", study) if s.status == "complete")
    straight, stopped = tmp_path / "a", tmp_path / "b"
    for root in (straight, stopped):
        root.mkdir()
        lab(root)
    run_study(straight / "studies" / "s.yaml", "P1", "RL", subjects_dir=straight / "subjects",
              results_dir=straight / "results")
    kwargs = dict(subjects_dir=stopped / "subjects", results_dir=stopped / "results")
    with pytest.raises(KeyboardInterrupt):                     # Ctrl-C while waiting for the third trial
        run_study(stopped / "studies" / "s.yaml", "P1", "RL", **kwargs,
                  before_trial=stop_before(2))
    run_study(stopped / "studies" / "s.yaml", "P1", "RL", **kwargs)
    assert metrics_of(stopped) == metrics_of(straight)
