"""A study run: the missing trials of one participant's leg, in the declared order, with the declared rests.

Every trial is an ordinary trial session (:mod:`fesrun.experiments.trial`) tagged with the study:
``study`` (its name), ``study_sha256`` (the study file and its protocol: another version never mixes
in), ``study_condition``, ``study_repetition``, ``study_position`` (its place in the declared order),
``study_participant`` (the participant's index, for counterbalancing) and ``study_seed``. What is done
is read back from those tags, so a stopped study resumes with the next missing trial and a finished
trial is never repeated. The order actually run is the sessions' start times.

Rests: on a simulated rig the rest is simulated time -- the virtual muscle's fatigue at the end of a
trial recovers by the plant's own model (:func:`fesrun.rig.sim.rested_fitness`) and the next trial
starts from it, as a person's would. On a real rig the caller's ``wait`` spends the rest and asks
the experimenter to confirm the next trial (stimulation is off between trials).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import h5py

from ..errors import InputError
from ..io.names import check_id
from ..io.store import decode_attr
from ..protocol.study import Study, load_study, trial_order
from ..rig.sim import rested_fitness
from .trial import TrialOutcome, prepare_trial, run_trial

STUDY_ATTRS = ("subject_id", "status", "leg", "study", "study_sha256", "study_condition", "study_repetition",
               "study_position", "study_participant", "start_time", "metrics")


@dataclass(frozen=True)
class StudySession:
    """One trial session of a study, as its file's tags say."""

    path: Path
    subject: str
    leg: str
    condition: str
    repetition: int
    participant: int
    status: str
    start_time: str
    metrics: dict


def study_sessions(results_dir: str | Path, study: Study) -> list[StudySession]:
    """Return every trial session under ``results_dir`` of this study *version* (its sha256), any status."""
    out = []
    for path in sorted(Path(results_dir).glob("*/*_trial-*.h5")):
        try:
            with h5py.File(path, "r") as f:
                attrs = {name: decode_attr(f.attrs[name]) for name in STUDY_ATTRS if name in f.attrs}
        except (OSError, ValueError, TypeError, KeyError):
            continue                              # (a damaged or foreign file is not this study's)
        if attrs.get("study_sha256") != study.sha256:
            continue
        out.append(StudySession(path, str(attrs["subject_id"]), str(attrs.get("leg", "")),
                                str(attrs["study_condition"]), int(attrs["study_repetition"]),
                                int(attrs.get("study_participant", 0)), str(attrs.get("status", "")),
                                str(attrs.get("start_time", "")), (attrs.get("metrics") or {}).get("summary", {})))
    return out


def participant_index(sessions: list[StudySession], subject_id: str) -> int:
    """The participant's index in the study: recorded with their first trial, else the next free one."""
    mine = [s.participant for s in sessions if s.subject == subject_id]
    if mine:
        return mine[0]
    return len({s.subject for s in sessions})


def trial_seed(study: Study, subject_id: str, leg: str, condition: str, repetition: int) -> int:
    """A trial's seed (the simulator's sensor noise) from the study's and the trial's identity: the same
    whatever order or how many runs it took."""
    digest = hashlib.sha256(f"{study.seed}/{subject_id}/{leg}/{condition}/{repetition}".encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFFFFFF


@dataclass
class StudyPlan:
    """What a study run of one participant's leg will do."""

    study: Study
    subject: str
    leg: str
    participant: int
    order: list                                  # [(condition, repetition)], all of the leg's trials
    done: set                                    # {(condition, repetition)} complete already
    missing: list = field(default_factory=list)  # [(position, condition, repetition)] to run, in order


def plan_study_run(study: Study, subject_id: str, leg: str, results_dir: str | Path) -> StudyPlan:
    """Return the leg's trials, which are complete, and the missing ones in the declared order."""
    check_id(subject_id)
    if leg not in study.legs:
        raise InputError(f"--leg {leg}: {study.path} runs the legs {', '.join(study.legs)}")
    sessions = study_sessions(results_dir, study)
    index = participant_index(sessions, subject_id)
    order = trial_order(study, index, leg)
    done = {(s.condition, s.repetition) for s in sessions
            if s.subject == subject_id and s.leg == leg and s.status == "complete"}
    missing = [(k, c, r) for k, (c, r) in enumerate(order) if (c, r) not in done]
    return StudyPlan(study, subject_id, leg, index, order, done, missing)


@dataclass
class StudyOutcome:
    plan: StudyPlan
    trials: list = field(default_factory=list)   # TrialOutcome of each trial run now


def run_study(study_path: str | Path, subject_id: str, leg: str, *, subjects_dir: str | Path = "subjects",
              results_dir: str | Path = "results", rig_path: str | Path | None = None,
              plant_path: str | Path | None = None, realtime: bool = False,
              before_trial: Callable[[int, int, str, int, float, bool], None] | None = None,
              after_trial: Callable[[TrialOutcome], None] | None = None, progress=None) -> StudyOutcome:
    """Run the missing trials of ``subject_id``'s ``leg`` (see the module docstring).

    ``before_trial(k, of, condition, repetition, rest_s, simulated)`` is called before each trial, once it
    is prepared (the CLI prints it; on a real rig, ``simulated`` False, it spends the rest and asks the
    experimenter to confirm the trial); ``after_trial(outcome)`` after each. Every trial is prepared (checked, its controller built) before it runs: a bad
    condition stops the study before that trial stimulates anything (exit 2).

    Raises
    ------
    RunAborted
        A trial stopped (Ctrl-C, a fault): stimulation is off, that trial's file is kept as aborted,
        and the next run of the study starts with it again.
    """
    study = load_study(study_path)
    plan = plan_study_run(study, subject_id, leg, results_dir)
    outcome = StudyOutcome(plan)
    fitness, activation, last = 1.0, 0.0, None          # a fresh invocation starts with a rested muscle
    for i, (position, condition_name, repetition) in enumerate(plan.missing):
        condition = study.condition(condition_name)
        rest_s = study.rest_between_s if last is not None else 0.0
        tags = {"study": study.name, "study_sha256": study.sha256, "study_path": str(study.path),
                "study_condition": condition.name, "study_repetition": repetition, "study_position": position,
                "study_participant": plan.participant, "study_seed": study.seed}
        prepared = prepare_trial(condition.controller, subject_id, study.protocol.path, plant_path,
                                 trial_seed(study, subject_id, leg, condition.name, repetition), subjects_dir,
                                 results_dir, rig_path, dict(condition.settings), leg)
        prepared.tags = tags
        if prepared.rig.simulated and last is not None and last.plant_state is not None:
            fitness = rested_fitness(prepared.plant, activation, fitness, rest_s)
            prepared.plant_fitness = fitness
        if before_trial is not None:
            before_trial(i, len(plan.missing), condition.name, repetition, rest_s, prepared.rig.simulated)
        last = run_trial(prepared, realtime=realtime, progress=progress)
        if last.plant_state is not None:
            activation, fitness = last.plant_state[2], last.plant_state[3]
        outcome.trials.append(last)
        if after_trial is not None:
            after_trial(last)
    return outcome


def study_status(study_path: str | Path, results_dir: str | Path = "results") -> dict:
    """Return ``{subject: {leg: {condition: [repetitions complete]}}}`` and the study, for ``fesrun study status``."""
    study = load_study(study_path)
    sessions = study_sessions(results_dir, study)
    table: dict = {}
    for subject in sorted({s.subject for s in sessions}):
        table[subject] = {leg: {c.name: sorted(s.repetition for s in sessions if s.subject == subject and s.leg == leg
                                               and s.condition == c.name and s.status == "complete")
                                for c in study.conditions} for leg in study.legs}
    return {"study": study, "table": table,
            "aborted": [str(s.path) for s in sessions if s.status != "complete"]}
