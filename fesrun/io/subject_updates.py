"""Writing an identified model into a subject file: fitted physiology only, merged with the file as it is now.

A session (``identify``, or ``refit`` of a recorded one) starts from a version of the subject
file (its *base*) and ends with fitted values (*ours*); meanwhile the file on disk (*theirs*) may
have been edited by hand -- a lowered ``max_mA``, retuned gains. The write is a three-way merge,
value by value, over the physiology only (:data:`PHYSIOLOGY`, :data:`RECRUITMENT`):

* a value the session changed (ours differs from base) is written;
* every other value, and everything that is not physiology -- the person's current limit
  ``stimulation.max_mA``, the tuned ``control`` gains, ``description``, ``source`` -- is kept as
  it is on disk now: nothing a session recorded earlier ever comes back;
* a value changed both by the session and on disk since the base is a conflict: ``identify``
  refuses to write (:class:`SubjectConflict`, exit 2) and says where the fitted values are;
  ``refit`` is the user asking for the recorded session's fit, so its values win.

The previous file is kept in the history first (:mod:`fesrun.io.history`), and the new one
replaces it atomically (:mod:`fesrun.io.atomic`).
"""

from __future__ import annotations

from copy import deepcopy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ..errors import InputError, SubjectFileError
from ..models.subject import Stimulation, Subject
from .names import check_id
from .subjects import PULSE_KEYS, load_subject, save_subject, subject_text, subject_to_dict

# What a fit writes: whole sections, and the recruitment and pulse-train values of `stimulation`.
PHYSIOLOGY = ("knee", "activation", "fatigue")
PULSE_TRAIN_KEYS = tuple(key.name for key in PULSE_KEYS)        # frequency_Hz, pulse_width_us
RECRUITMENT = ("threshold_mA", "saturation_mA", "threshold_rule_mA", "saturation_rule_mA", *PULSE_TRAIN_KEYS)
PULSE_TRAIN = tuple(("stimulation", name) for name in PULSE_TRAIN_KEYS)


class SubjectConflict(InputError):
    """The subject file can't take the session's values as they are (exit code 2; the file is unchanged)."""


@dataclass(frozen=True)
class Change:
    """One value a write changed: ``where`` (``knee.alpha``), the value on disk before, the value now."""

    where: str
    before: Any
    after: Any


@dataclass
class SubjectUpdate:
    """What writing the subject file did."""

    path: Path
    subject: Subject                # as written (its warnings at the file's lines)
    changes: list[Change] = field(default_factory=list)


def _leaves(subject: Subject | None) -> dict[tuple, Any]:
    """The physiology values of ``subject``, by (section, name), as its file holds them (7 digits).

    Flat, so that the three versions of a merge compare value by value.
    """
    if subject is None:
        return {}
    d = subject_to_dict(subject)
    out = {(section, name): value for section in PHYSIOLOGY for name, value in d.get(section, {}).items()}
    out.update({("stimulation", name): d["stimulation"][name] for name in RECRUITMENT if name in d["stimulation"]})
    return out


def _merged_identification(theirs: dict, ours: dict) -> dict:
    """Provenance: the file's, with this session's top-level record and its groups' fits over the file's."""
    out = dict(theirs) if isinstance(theirs, dict) else {}
    fits = dict(out.get("fits") or {}) if isinstance(out.get("fits"), dict) else {}
    for group, fit in (ours.get("fits") or {}).items():
        fits[group] = {**fit, "results": ours.get("results"), "date": ours.get("date")}
    out.update({k: v for k, v in ours.items() if k != "fits"})
    out["fits"] = fits
    return out


def _where(path: tuple) -> str:
    return ".".join(path)


def update_subject_file(path: str | Path, fitted: Subject, base: Subject | None, results_path: str | Path, *,
                        refuse_conflicts: bool, new_file_max_mA: float | None = None,
                        new_file_control: dict | None = None, history_dir: str | Path | None = None) -> SubjectUpdate:
    """Merge the session's fitted physiology into the subject file at ``path`` (see the module docstring).

    Parameters
    ----------
    fitted : Subject
        The session's result (its non-physiology fields are not used).
    base : Subject or None
        The subject file the session started from (None: there was none).
    results_path : path-like
        The session file, named in messages as where the fitted values are kept.
    refuse_conflicts : bool
        True for ``identify``: refuse a value changed both by the session and on disk.
    new_file_max_mA, new_file_control
        For a subject without a file: the person's current limit (mA) and gains to start it with.
        None refuses to create one.

    Raises
    ------
    SubjectConflict
        The file changed in a way that can't be merged, or is not a valid subject file now;
        nothing was written.
    """
    path = Path(path)
    subject_id = check_id(fitted.id)
    kept = (f"the fitted values are in {results_path} (attribute identified_subject: take only its fitted values, "
            f"not its recorded limit and gains)")
    if path.is_file():
        try:
            theirs = load_subject(path, require_model=False)
        except SubjectFileError as exc:
            raise SubjectConflict(f"{exc} -- the subject file is not valid now, so it was not written; {kept}") from None
        if theirs.id != subject_id:
            raise SubjectConflict(f"{path}: its id is {theirs.id!r}, not {subject_id!r}; nothing was written; {kept}")
    elif base is not None:
        raise SubjectConflict(f"{path} was removed while the session ran; nothing was written; {kept}")
    elif new_file_max_mA is None:
        raise SubjectConflict(f"{path}: no subject file to write into; create it with the person's current limit "
                              f"(id: {subject_id}, stimulation: {{max_mA: ...}}) and run the command again")
    else:
        theirs = Subject(id=subject_id, stimulation=Stimulation(max_mA=new_file_max_mA),
                         control=new_file_control or {}, description=fitted.description)

    b, o, t = _leaves(base), _leaves(fitted), _leaves(theirs)
    # What the session gives and its base didn't have so; a value the session has none of (an optional
    # one no fit makes, such as knee.c4) is never removed.
    changed = sorted(p for p in o if o[p] != b.get(p))
    if refuse_conflicts:
        clashes = [p for p in changed if t.get(p) != b.get(p) and t.get(p) != o.get(p)]
        # a pulse train edited on disk meanwhile: the session's values are of the other one
        clashes += [p for p in PULSE_TRAIN if t.get(p) != b.get(p) and t.get(p) != o.get(p) and p not in clashes]
        if clashes:
            raise SubjectConflict(f"{path} changed while the session ran ({', '.join(map(_where, clashes))} differ "
                                  f"from the version it started from); nothing was written; {kept}")
    if any(o.get(p) != t.get(p) for p in PULSE_TRAIN):
        # The parameters hold only for the pulse train they were measured with (section 2.2.1): the
        # file may take the session's train only if none of its values of the other one would remain.
        stale = [p for p in t if p not in changed and p not in PULSE_TRAIN]
        if stale:
            train = ", ".join(f"{_where(p)} = {o.get(p):g}" for p in PULSE_TRAIN)
            raise SubjectConflict(f"{path} holds parameters of another pulse train than the session's ({train}): "
                                  f"{', '.join(map(_where, stale[:3]))}...; they hold only for theirs (section "
                                  f"2.2.1); nothing was written; {kept}; use another subject id for that pulse train")
        changed = sorted(set(changed) | set(PULSE_TRAIN))

    merged = deepcopy(subject_to_dict(theirs))
    for section, name in changed:
        merged.setdefault(section, {})[name] = o[(section, name)]
    replaced_muscle = "muscle" in merged and any(p in changed for p in (("knee", "c0"), ("knee", "c1"), ("knee", "c2")))
    if replaced_muscle:
        # the session fitted chapter 2's torque-length curve: it replaces section 5.1's muscle (one muscle model)
        del merged["muscle"]
    merged["identification"] = _merged_identification(theirs.identification, fitted.identification)
    try:        # the merged file must be valid as a whole; read as it will be written (its warnings' lines)
        subject = load_subject(path, require_model=False,
                               text=yaml.safe_dump(merged, sort_keys=False, default_flow_style=False, width=100))
        subject = load_subject(path, require_model=False, text=subject_text(subject))
    except SubjectFileError as exc:
        raise SubjectConflict(f"the merged subject file would not be valid ({exc}); nothing was written; "
                              f"{kept}") from None
    save_subject(subject, path, history_dir)
    changes = [Change(_where(p), t.get(p), o.get(p)) for p in changed if t.get(p) != o.get(p)]
    if replaced_muscle:
        changes.append(Change("muscle", "section 5.1's exp_tanh curves", "chapter 2's (knee.c0..c3, fitted)"))
    return SubjectUpdate(path, subject, changes)
