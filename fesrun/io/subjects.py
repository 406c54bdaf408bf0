"""Subject files: a participant's model parameters, for a plant or an identified person alike.

A virtual participant (``subjects/virtual/P1.yaml``) and an identified subject
(``subjects/P1.yaml``) share one format, so any identified subject can be simulated and any
virtual participant can stand in for a person::

    id: P1
    knee: {alpha, beta, theta_eq, phi0, d1, d2, d3, d4, d5, d6, c0, c1, c2, c3}
    activation: {Ta}
    stimulation: {threshold_mA, saturation_mA, frequency_Hz, pulse_width_us, max_mA}
    fatigue: {T_f, T_r, mu_min}
    identification: {...}      # identified subjects: where each parameter group came from

Units (names as in the source's Table 2.1 / 3.1): alpha 1/(kg m^2), beta 1/s^2, angles rad,
d1 d3 d5 c0 c1 c2 N m (per rad, rad^2 for c1, c2), d2 N m s/rad, d4 d6 1/rad, c3 s/rad,
Ta T_f T_r s, mu_min dimensionless.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import asdict
from pathlib import Path

import yaml

from ..errors import InputError, SubjectFileError
from ..models import FatigueParams, KneeParams
from ..models.subject import PARAM_UNITS, Stimulation, Subject
from ..settings import Key
from .yamlio import Document, check_mapping, load_document

_KNEE_MEANING = {"alpha": "1/J", "beta": "m g l_c / J", "c4": "eccentric plateau of eq. 2.5"}


def _knee_help(name: str) -> str:
    """The help of a knee parameter: what it is, where the name doesn't say, and its unit (PARAM_UNITS)."""
    unit = PARAM_UNITS[name]
    meaning = _KNEE_MEANING.get(name)
    if meaning is None:
        return unit
    return f"{meaning} in {unit}" if unit else f"{meaning}, dimensionless"


_POSITIVE = {"alpha", "beta", "d2"}
KNEE_KEYS = [Key(name, "number", required=name != "c4", lo=0.0 if name in _POSITIVE else None,
                 lo_open=name in _POSITIVE, help=_knee_help(name))
             for name in KneeParams.names()]
ACTIVATION_KEYS = [Key("Ta", "number", required=True, lo=0.0, lo_open=True, hi=10.0,
                       help="activation time constant in s")]
FATIGUE_KEYS = [
    Key("T_f", "number", required=True, lo=0.0, lo_open=True, help="fatigue time constant in s"),
    Key("T_r", "number", required=True, lo=0.0, lo_open=True, help="recovery time constant in s"),
    Key("mu_min", "number", required=True, lo=0.0, hi=1.0, help="fitness when fully fatigued, 0..1"),
]
# The pulse train: parameters identified with one hold only for it (section 2.2.1).
PULSE_KEYS = [
    Key("frequency_Hz", "number", default=35.0, lo=1.0, hi=100.0, help="pulse frequency, Hz"),
    Key("pulse_width_us", "number", default=400.0, lo=20.0, hi=500.0, help="pulse width, us"),
]
STIMULATION_KEYS = [
    Key("threshold_mA", "number", lo=0.0, hi=130.0, help="current of the first significant contraction, mA"),
    Key("saturation_mA", "number", lo=0.0, hi=130.0, help="current of the largest contraction, mA"),
    Key("threshold_rule_mA", "number", lo=0.0, hi=130.0, help="threshold by the source's 3-sigma rule, mA"),
    Key("saturation_rule_mA", "number", lo=0.0, hi=130.0, help="saturation by the source's 1 % rule, mA"),
    *PULSE_KEYS,
    Key("max_mA", "number", default=80.0, lo=0.0, lo_open=True, hi=130.0,
        help="highest current this participant may receive, mA"),
]
TOP_KEYS = [
    Key("id", "str", required=True, help="subject identifier"),
    Key("description", "str", default=""),
    Key("source", "str", default="", help="where the values come from"),
    Key("knee", "mapping"), Key("activation", "mapping"), Key("stimulation", "mapping"),
    Key("fatigue", "mapping"), Key("identification", "mapping"),
    Key("control", "mapping", help="controller settings tuned for this participant, per controller "
                                   "(e.g. {pd: {kp: 1.9, kd: 0.5}}); checked by fesrun trial"),
]


def _subject_from_document(doc: Document, require_model: bool) -> Subject:
    top = check_mapping(doc, (), doc.data, TOP_KEYS)
    knee = act = fat = None
    if top["knee"] is not None:
        knee = KneeParams(**check_mapping(doc, ("knee",), top["knee"], KNEE_KEYS))
    if top["activation"] is not None:
        act = check_mapping(doc, ("activation",), top["activation"], ACTIVATION_KEYS)["Ta"]
    if top["fatigue"] is not None:
        f = check_mapping(doc, ("fatigue",), top["fatigue"], FATIGUE_KEYS)
        fat = FatigueParams(**f)
    stim = Stimulation(**check_mapping(doc, ("stimulation",), top["stimulation"] or {}, STIMULATION_KEYS))
    if stim.threshold_mA is not None and stim.saturation_mA is not None and stim.saturation_mA <= stim.threshold_mA:
        doc.fail(("stimulation", "saturation_mA"),
                 f"stimulation.saturation_mA = {stim.saturation_mA:g} must be above threshold_mA = {stim.threshold_mA:g}")
    if stim.saturation_mA is not None and stim.saturation_mA > stim.max_mA:
        doc.fail(("stimulation", "saturation_mA"),
                 f"stimulation.saturation_mA = {stim.saturation_mA:g} is above max_mA = {stim.max_mA:g}")
    subject = Subject(id=top["id"], knee=knee, Ta=act, stimulation=stim, fatigue=fat,
                      description=top["description"], source=top["source"],
                      identification=top["identification"] or {}, control=top["control"] or {})
    if require_model and not subject.is_complete:
        missing = [name for name, ok in (("knee", knee is not None), ("activation", act is not None),
                                         ("stimulation.threshold_mA", stim.threshold_mA is not None),
                                         ("stimulation.saturation_mA", stim.saturation_mA is not None)) if not ok]
        doc.fail((), f"a plant needs a complete model; missing: {', '.join(missing)}")
    return subject


def load_subject(path: str | Path, require_model: bool = True, text: str | None = None) -> Subject:
    """Read and validate a subject (or plant) file.

    Parameters
    ----------
    path : str or Path
        The YAML file.
    require_model : bool
        Demand the knee, activation and recruitment sections (a plant, or a controller's model).
    text : str, optional
        File contents to use instead of reading ``path``.

    Raises
    ------
    SubjectFileError
        ``file:line: what is wrong``.
    """
    return _subject_from_document(load_document(path, SubjectFileError, text), require_model)


def _sig(value: float, digits: int = 7) -> float:
    """Round to ``digits`` significant digits: fits are not better than that, and files stay readable."""
    return float(f"{float(value):.{digits}g}")


def subject_to_dict(subject: Subject) -> dict:
    """Return the subject as the plain mapping its file holds (values to 7 significant digits)."""
    out: dict = {"id": subject.id}
    if subject.description:
        out["description"] = subject.description
    if subject.source:
        out["source"] = subject.source
    if subject.knee is not None:
        out["knee"] = {k: _sig(v) for k, v in asdict(subject.knee).items() if v is not None}
    if subject.Ta is not None:
        out["activation"] = {"Ta": _sig(subject.Ta)}
    out["stimulation"] = {k: _sig(v) for k, v in asdict(subject.stimulation).items() if v is not None}
    if subject.fatigue is not None:
        out["fatigue"] = {k: _sig(v) for k, v in asdict(subject.fatigue).items()}
    if subject.control:
        out["control"] = subject.control
    if subject.identification:
        out["identification"] = subject.identification
    return out


_HEADER = """\
# fesrun subject file (format: fesrun.io.subjects). Units: alpha 1/(kg m^2), beta 1/s^2, theta_eq and
# phi0 rad, d1 d3 d5 c0 N m, c1 N m/rad, c2 N m/rad^2, d2 N m s/rad, d4 d6 1/rad, c3 s/rad,
# Ta T_f T_r s, currents mA. Angles: phi = pi/2 - theta - theta_eq (anatomical, 0 = full extension).
"""


def subject_text(subject: Subject) -> str:
    """Return the YAML text of a subject file."""
    return _HEADER + yaml.safe_dump(subject_to_dict(subject), sort_keys=False, default_flow_style=False,
                                    width=100)


def save_subject(subject: Subject, path: str | Path, history_dir: str | Path | None = None) -> Path:
    """Write ``subject`` to ``path`` atomically, keeping any previous version.

    The previous file, if any, is copied to ``history_dir/<id>/<mtime>.yaml`` (default
    ``<path's folder>/history``) before the new one replaces it in one step, so nothing is lost.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = subject_text(subject)
    if path.exists():
        from datetime import datetime
        history = Path(history_dir) if history_dir else path.parent / "history"
        stamp = datetime.fromtimestamp(path.stat().st_mtime).strftime("%Y-%m-%dT%H-%M-%S")
        keep = history / subject.id / f"{stamp}.yaml"
        keep.parent.mkdir(parents=True, exist_ok=True)
        keep.write_text(path.read_text(encoding="utf-8"), encoding="utf-8")
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    os.replace(tmp, path)
    return path


def virtual_subject_dir() -> Path:
    """Return the folder of the built-in virtual participants (``subjects/virtual``)."""
    return Path(__file__).resolve().parents[2] / "subjects" / "virtual"


def find_virtual_subject(name: str, extra_dirs: list[Path] | None = None) -> Path:
    """Return the plant file of the virtual participant ``name``.

    Looks in each of ``extra_dirs`` (their ``virtual/`` subfolder) and then in the built-in folder.

    Raises
    ------
    InputError
        No such participant; the message lists the ones there are.
    """
    dirs = [Path(d) / "virtual" for d in (extra_dirs or [])] + [virtual_subject_dir()]
    for d in dirs:
        candidate = d / f"{name}.yaml"
        if candidate.is_file():
            return candidate
    names = sorted({p.stem for d in dirs if d.is_dir() for p in d.glob("*.yaml")})
    raise InputError(f"there is no virtual participant {name!r} to simulate (there are: {', '.join(names)}); "
                     f"give a plant file with --plant FILE")
