"""Protocol files: the declarative YAML of an experiment, its schema and its validation.

A protocol is a list of steps run in order, each one of the kinds in :data:`STEP_KINDS`::

    name: identify
    sample_rate_Hz: 100
    stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
    steps:
      - threshold_ramp: {knee_deg: 60, first_mA: 20, last_mA: 80, count: 20, train_s: 2, rest_s: 2}
      - push_pull: {knee_deg: [0, 5, 10, 20]}
      - rest: {duration_s: 60}

Angles are anatomical knee angles in degrees (0 = full extension, flexion positive), durations in
seconds, currents in mA. ``current_mA`` may name a level the session has identified already
(``saturation`` or ``threshold``). Every mistake is reported as ``file:line: message`` before
anything runs (:class:`fesrun.errors.ProtocolFileError`).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import ProtocolFileError
from ..io.subjects import PULSE_KEYS
from ..io.yamlio import Document, check_mapping, format_path, load_document
from ..settings import Key

LEVELS = ("saturation", "threshold")

_KNEE = dict(lo=-5.0, hi=120.0)


def _duration(name, default, help_, lo=0.0, lo_open=True, hi=3600.0, required=False):
    return Key(name, "number", required=required, default=default, lo=lo, lo_open=lo_open, hi=hi, help=help_)


# Each step kind: its keys, what it is for, and which source test it implements.
STEP_KINDS: dict[str, dict] = {
    "threshold_ramp": {
        "test": "Test 1, 2.2.2",
        "summary": "isometric current ramp: trains of rising amplitude find threshold and saturation",
        "keys": [
            Key("knee_deg", "number", default=60.0, help="locked knee angle, deg", **_KNEE),
            Key("first_mA", "number", default=20.0, lo=0.0, hi=130.0, help="first train's current, mA"),
            Key("last_mA", "number", default=80.0, lo=0.0, hi=130.0, help="last train's current, mA"),
            Key("count", "int", default=20, lo=3, hi=200, help="number of trains, evenly spaced"),
            _duration("train_s", 2.0, "length of each train, s"),
            _duration("rest_s", 2.0, "rest after each train, s"),
            _duration("average_last_s", 1.0, "torque is averaged over the train's last seconds, s"),
            _duration("lead_s", 3.0, "rest before the first train (arm moves, noise is measured), s", lo=2.0,
                      lo_open=False),
        ],
    },
    "push_pull": {
        "test": "Test 2, 2.2.3",
        "summary": "passive holds: the relaxed leg held at each angle gives passive and gravity torque",
        "keys": [
            Key("knee_deg", "numbers", default=[0.0, 2.5, 5.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0,
                                                85.0, 90.0, 95.0],
                help="hold angles, deg (at least 5: the fit has 7 parameters)", min_items=5, **_KNEE),
            _duration("settle_s", 1.5, "time to move to each angle and settle, s"),
            _duration("hold_s", 3.0, "averaged hold at each angle, s"),
        ],
    },
    "isometric": {
        "test": "Test 3, 2.2.4",
        "summary": "isometric contractions at several angles: torque-length curve and activation time",
        "keys": [
            Key("knee_deg", "numbers", default=[10.0, 22.0, 35.0, 47.0, 60.0, 72.0, 85.0],
                help="contraction angles, deg", min_items=3, **_KNEE),
            Key("current_mA", "number_or_name", default="saturation", lo=0.0, hi=130.0, choices=LEVELS,
                help="train current, mA, or 'saturation'"),
            _duration("settle_s", 1.5, "time to move to each angle and settle, s"),
            _duration("baseline_s", 1.0, "relaxed torque measured before each train, s"),
            _duration("train_s", 2.0, "length of each train, s"),
            _duration("rest_s", 20.0, "rest after each train, s"),
            _duration("average_last_s", 1.0, "plateau torque is averaged over the train's last seconds, s"),
        ],
    },
    "pendulum": {
        "test": "Test 4, 2.2.5",
        "summary": "pendulum drops: the leg is held near extension and let go",
        "keys": [
            Key("release_knee_deg", "number", default=5.0, help="angle the leg is let go from, deg", **_KNEE),
            Key("drops", "int", default=3, lo=1, hi=50, help="number of drops"),
            _duration("hold_s", 2.0, "time to move to the release angle and hold, s"),
            _duration("record_s", 10.0, "free swing recorded after each release, s"),
        ],
    },
    "sinusoid": {
        "test": "Test 5, 2.2.6",
        "summary": "sinusoidal stimulation of the free leg; the response fits the torque-velocity slope",
        "keys": [
            _duration("period_s", 8.0, "period of the stimulation, s"),
            Key("periods", "int", default=5, lo=1, hi=100, help="number of periods"),
            Key("range_deg", "numbers", default=[10.0, 70.0], min_items=2,
                help="knee range the stimulation aims for, deg (from the model identified so far)", **_KNEE),
            Key("current_mA", "numbers", default=None, lo=0.0, hi=130.0, min_items=2,
                help="explicit [low, high] current in mA instead of range_deg"),
            _duration("settle_s", 5.0, "free leg settles before the stimulation starts, s"),
        ],
    },
    "fatigue": {
        "test": "3.4.1",
        "summary": "potentiation, 3 min fatigue and recovery trains at a locked angle",
        "keys": [
            Key("knee_deg", "number", default=60.0, help="locked knee angle, deg", **_KNEE),
            Key("current_mA", "number_or_name", default="saturation", lo=0.0, hi=130.0, choices=LEVELS,
                help="current of every train, mA, or 'saturation'"),
            _duration("settle_s", 3.0, "move, settle and measure the relaxed torque, s"),
            Key("potentiation_trains", "int", default=10, lo=0, hi=100, help="potentiation trains"),
            _duration("potentiation_train_s", 1.0, "length of each potentiation train, s"),
            _duration("potentiation_rest_s", 10.0, "rest after each potentiation train, s"),
            _duration("fatigue_s", 180.0, "continuous fatiguing train, s"),
            Key("recovery_trains", "int", default=30, lo=1, hi=1000, help="recovery trains"),
            _duration("recovery_train_s", 1.0, "length of each recovery train, s"),
            _duration("recovery_every_s", 10.0, "start-to-start interval of recovery trains, s"),
        ],
    },
    "closed_loop": {
        "test": "3.5, 4.3",
        "summary": "trial: the controller stimulates to follow a reference (set points or a sinusoid); the leg is free",
        "trial": True,
        "keys": [
            _duration("duration_s", None, "length of the trial, s", required=True, hi=7200.0),
            Key("set_points", "list", default=None,
                help="[[t_s, target_deg], ...]: from each time on, hold target_deg (extension from rest, deg)"),
            Key("sinusoid", "mapping", default=None,
                help="{low_deg, high_deg, period_s}: track low + (high - low)(1 - cos(2 pi t / period))/2"),
            Key("disturbances", "list", default=None,
                help="[{at_s, torque_Nm, duration_s}, ...]: torque pulses on the shank (simulated rig)"),
            Key("added_mass_kg", "number", default=0.0, lo=0.0, hi=50.0,
                help="weight hung on the arm at the load-cell lever for this step, kg (15 lb = 6.80 kg)"),
            Key("model_knows_mass", "bool", default=True,
                help="the controller's model includes the added weight (section 4.3 adjusted it)"),
            Key("ssrms_s", "numbers", default=None, min_items=2,
                help="[from, to] window of the steady-state RMS error, s; default: set points 5 s after "
                     "the last change to the end, a sinusoid after its first two periods"),
            Key("transient_s", "numbers", default=None, min_items=2,
                help="[from, to] window of the transient RMS error, s; default: the 5 s after the first "
                     "set-point change, or the first two periods"),
        ],
    },
    "contraction": {
        "test": "4.3",
        "summary": "one isometric contraction at a locked angle (fatigue before/after a trial)",
        "trial": True,
        "keys": [
            Key("knee_deg", "number", default=60.0, help="locked knee angle, deg", **_KNEE),
            Key("current_mA", "number_or_name", default="saturation", lo=0.0, hi=130.0, choices=LEVELS,
                help="train current, mA, or 'saturation'"),
            _duration("settle_s", 2.0, "move, settle and measure the relaxed torque, s"),
            _duration("duration_s", None, "length of the train, s", required=True),
            Key("normalize_by", "str", default=None,
                help="name of an earlier contraction step: this one's torque-time integral is divided by "
                     "that one's peak torque (normalised torque-time integral, s)"),
        ],
    },
    "rest": {
        "test": "-",
        "summary": "no stimulation; the leg hangs free (or stays locked)",
        "keys": [
            _duration("duration_s", None, "length of the rest, s", required=True, hi=7200.0),
            Key("knee_deg", "number", default=None, help="hold the arm at this angle instead of freeing it, deg",
                **_KNEE),
        ],
    },
}

# What a step needs identified before it can run, and which earlier step kinds provide it.
NEEDS_RECRUITMENT = "recruitment"
NEEDS_MODEL = "model"
PROVIDES = {"threshold_ramp": {NEEDS_RECRUITMENT},
            "isometric": {"torque_length"}, "push_pull": {"passive"}, "pendulum": {"inertia"}}

STIMULATION_KEYS = [
    Key("channel", "int", default=1, lo=1, hi=8, help="stimulator channel of the quadriceps"),
    *PULSE_KEYS,
    Key("max_mA", "number", default=80.0, lo=0.0, lo_open=True, hi=130.0,
        help="highest current of this protocol, mA"),
]
TOP_KEYS = [
    Key("name", "str", required=True, help="protocol name"),
    Key("description", "str", default=""),
    Key("sample_rate_Hz", "number", default=100.0, lo=10.0, hi=1000.0, help="control-loop rate, Hz"),
    Key("stimulation", "mapping", default=None),
    Key("steps", "list", required=True, help="the steps, in order"),
    Key("controller", "mapping", default=None,
        help="trial protocols: settings per controller, e.g. {nmpc: {horizon_s: 0.5}, pd: {kp: 1.9}}"),
]
TRIAL_ONLY = {kind for kind, spec in STEP_KINDS.items() if spec.get("trial")}
TRIAL_KINDS = TRIAL_ONLY | {"rest"}


@dataclass(frozen=True)
class Step:
    """One validated protocol step."""

    index: int
    kind: str
    name: str
    params: dict
    line: int

    @property
    def group(self) -> str:
        """HDF5 group name of this step, e.g. ``01_threshold_ramp``."""
        return f"{self.index + 1:02d}_{self.name}"


@dataclass(frozen=True)
class Protocol:
    """A validated protocol."""

    path: str
    name: str
    description: str
    sample_rate_Hz: float
    stimulation: dict
    steps: tuple[Step, ...]
    text: str = field(repr=False)
    controller: dict = field(default_factory=dict)   # raw settings per controller (checked by the trial)

    @property
    def dt_s(self) -> float:
        """Sample interval in s."""
        return 1.0 / self.sample_rate_Hz

    @property
    def sha256(self) -> str:
        """SHA-256 of the protocol text, recorded with every session."""
        return hashlib.sha256(self.text.encode("utf-8")).hexdigest()


def _check_samples(doc: Document, where, value: float, rate: float) -> None:
    samples = value * rate
    if abs(samples - round(samples)) > 1e-6:
        doc.fail(where, f"{format_path(where)} = {value:g} s is not a whole number of samples at {rate:g} Hz")


def _check_step(doc: Document, index: int, item, rate: float, max_mA: float) -> Step:
    where = ("steps", index)
    if not isinstance(item, dict) or len(item) != 1:
        doc.fail(where, f"{format_path(where)} must be one step kind with its settings, e.g. "
                        f"'- rest: {{duration_s: 60}}'; kinds: {', '.join(STEP_KINDS)}")
    (kind, settings), = item.items()
    if kind not in STEP_KINDS:
        doc.fail(where, f"{format_path(where)}: unknown step kind {kind!r}; expected one of: {', '.join(STEP_KINDS)}")
    where = where + (kind,)
    spec = STEP_KINDS[kind]
    name_key = Key("name", "str", default=kind, help="name of the step in the results file")
    params = check_mapping(doc, where, settings if settings is not None else {}, [name_key] + spec["keys"])
    name = params.pop("name")
    if not name.replace("_", "").replace("-", "").isalnum():
        doc.fail(where + ("name",), f"{format_path(where + ('name',))} = {name!r} may hold only letters, digits, _ and -")
    for key in spec["keys"]:
        value = params[key.name]
        if key.name.endswith("_s") and isinstance(value, (int, float)):
            _check_samples(doc, where + (key.name,), value, rate)
        if key.name.endswith("_mA") and isinstance(value, (int, float)) and value > max_mA:
            doc.fail(where + (key.name,), f"{format_path(where + (key.name,))} = {value:g} mA is above the "
                                          f"protocol's stimulation.max_mA = {max_mA:g}")
        if key.name == "current_mA" and isinstance(value, list) and max(value) > max_mA:
            doc.fail(where + (key.name,), f"{format_path(where + (key.name,))} = {value} reaches above the "
                                          f"protocol's stimulation.max_mA = {max_mA:g}")
    _check_step_consistency(doc, where, kind, params)
    return Step(index=index, kind=kind, name=name, params=params, line=doc.line(where))


def _check_step_consistency(doc: Document, where, kind: str, p: dict) -> None:
    def fail(key, message):
        doc.fail(where + (key,), f"{format_path(where + (key,))}: {message}")

    if kind == "threshold_ramp":
        if p["last_mA"] <= p["first_mA"]:
            fail("last_mA", f"last_mA = {p['last_mA']:g} must be above first_mA = {p['first_mA']:g}")
    if kind in ("threshold_ramp", "isometric") and p["average_last_s"] > p["train_s"]:
        fail("average_last_s", f"average_last_s = {p['average_last_s']:g} is longer than train_s = {p['train_s']:g}")
    if kind == "sinusoid":
        if len(p["range_deg"]) != 2 or p["range_deg"][0] >= p["range_deg"][1]:
            fail("range_deg", f"range_deg = {p['range_deg']} must be [low, high] with low < high")
        if p["current_mA"] is not None and (len(p["current_mA"]) != 2 or p["current_mA"][0] > p["current_mA"][1]):
            fail("current_mA", f"current_mA = {p['current_mA']} must be [low, high] with low <= high")
    if kind == "closed_loop":
        _check_closed_loop(doc, where, p)
    if kind == "fatigue" and p["recovery_train_s"] >= p["recovery_every_s"]:
        fail("recovery_train_s", f"recovery_train_s = {p['recovery_train_s']:g} must be shorter than "
                                 f"recovery_every_s = {p['recovery_every_s']:g}")


SINUSOID_KEYS = [
    Key("low_deg", "number", default=0.0, lo=-30.0, hi=120.0, help="lowest target, deg of extension from rest"),
    Key("high_deg", "number", required=True, lo=-30.0, hi=120.0, help="highest target, deg"),
    Key("period_s", "number", required=True, lo=0.1, hi=600.0, help="period, s"),
]
DISTURBANCE_KEYS = [
    Key("at_s", "number", required=True, lo=0.0, help="start of the pulse, s from the step's start"),
    Key("torque_Nm", "number", required=True, lo=-100.0, hi=100.0, help="torque on the shank, N m, extension +"),
    Key("duration_s", "number", default=0.1, lo=0.0, lo_open=True, hi=10.0, help="length of the pulse, s"),
]
TARGET_RANGE_DEG = (-30.0, 120.0)


def _check_closed_loop(doc: Document, where, p: dict) -> None:
    """Check a closed_loop step's reference, disturbances and windows; normalise them in ``p``."""
    duration = p["duration_s"]

    def fail(key, message, sub=()):
        doc.fail(where + (key,) + tuple(sub), f"{format_path(where + (key,) + tuple(sub))}: {message}")

    if (p["set_points"] is None) == (p["sinusoid"] is None):
        doc.fail(where, f"{format_path(where)} needs exactly one reference: set_points: [[t_s, target_deg], ...] "
                        f"or sinusoid: {{low_deg, high_deg, period_s}}")
    if p["set_points"] is not None:
        points = []
        for i, item in enumerate(p["set_points"]):
            ok = (isinstance(item, list) and len(item) == 2
                  and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in item))
            if not ok:
                fail("set_points", f"item {i} = {item!r} must be [t_s, target_deg]", (i,))
            t, deg = float(item[0]), float(item[1])
            if not 0.0 <= t < duration:
                fail("set_points", f"time {t:g} s is outside the step (0 to {duration:g} s)", (i,))
            if points and t <= points[-1][0]:
                fail("set_points", f"times must increase ({t:g} s after {points[-1][0]:g} s)", (i,))
            if not TARGET_RANGE_DEG[0] <= deg <= TARGET_RANGE_DEG[1]:
                fail("set_points", f"target {deg:g} deg is outside {list(TARGET_RANGE_DEG)}", (i,))
            points.append((t, deg))
        p["set_points"] = points
    if p["sinusoid"] is not None:
        sine = check_mapping(doc, where + ("sinusoid",), p["sinusoid"], SINUSOID_KEYS)
        if sine["high_deg"] <= sine["low_deg"]:
            fail("sinusoid", f"high_deg = {sine['high_deg']:g} must be above low_deg = {sine['low_deg']:g}")
        p["sinusoid"] = sine
    pulses = []
    for i, item in enumerate(p["disturbances"] or []):
        pulse = check_mapping(doc, where + ("disturbances", i), item, DISTURBANCE_KEYS)
        if pulse["at_s"] + pulse["duration_s"] > duration:
            fail("disturbances", f"the pulse at {pulse['at_s']:g} s ends after the step ({duration:g} s)", (i,))
        pulses.append(pulse)
    p["disturbances"] = pulses
    for key in ("ssrms_s", "transient_s"):
        window = p[key]
        if window is not None and (len(window) != 2 or not 0.0 <= window[0] < window[1] <= duration):
            fail(key, f"{window} must be [from, to] with 0 <= from < to <= {duration:g} s")


def _check_purpose(doc: Document, steps: list[Step], purpose: str) -> None:
    """Identification protocols hold identification steps; trial protocols closed-loop ones."""
    if purpose == "identify":
        for step in steps:
            if step.kind in TRIAL_ONLY:
                doc.fail(("steps", step.index), f"steps[{step.index}]: {step.kind} is a trial step; run this "
                                                f"protocol with `fesrun trial CONTROLLER SUBJECT --protocol FILE`")
        return
    for step in steps:
        if step.kind not in TRIAL_KINDS:
            doc.fail(("steps", step.index), f"steps[{step.index}]: {step.kind} is an identification step; a trial "
                                            f"protocol holds {', '.join(sorted(TRIAL_KINDS))}")
    if not any(step.kind == "closed_loop" for step in steps):
        doc.fail(("steps",), "a trial protocol needs at least one closed_loop step")
    names = set()
    for step in steps:
        ref = step.params.get("normalize_by")
        if step.kind == "contraction" and ref is not None and ref not in names:
            doc.fail(("steps", step.index, step.kind, "normalize_by"),
                     f"steps[{step.index}].contraction.normalize_by = {ref!r} is not an earlier contraction step")
        if step.kind == "contraction":
            names.add(step.name)


def _check_dependencies(doc: Document, steps: list[Step], known: set[str]) -> None:
    """Fail where a step needs a level or a model that neither an earlier step nor ``known`` gives."""
    have = set(known)
    for step in steps:
        where = ("steps", step.index, step.kind)
        level = step.params.get("current_mA")
        if isinstance(level, str) and NEEDS_RECRUITMENT not in have:
            doc.fail(where + ("current_mA",),
                     f"{format_path(where + ('current_mA',))} = {level}, but no earlier threshold_ramp step "
                     f"identifies it and the subject file has no {level}_mA")
        if step.kind == "sinusoid" and step.params["current_mA"] is None:
            missing = {NEEDS_RECRUITMENT, "torque_length", "passive"} - have
            if missing and NEEDS_MODEL not in have:
                doc.fail(where, f"{format_path(where)} aims for range_deg from the identified model, but no earlier "
                                f"step identifies {', '.join(sorted(missing))} and the subject file has no model; "
                                f"give current_mA: [low, high] instead")
        have |= PROVIDES.get(step.kind, set())


def load_protocol(path: str | Path, known: set[str] | None = None, text: str | None = None,
                  purpose: str = "identify") -> Protocol:
    """Read and validate a protocol file.

    Parameters
    ----------
    path : str or Path
    known : set of str, optional
        What the subject file already provides (``"recruitment"``, ``"model"``), so that steps may
        use it without an earlier identifying step.
    text : str, optional
        File contents to use instead of reading ``path``.
    purpose : str
        ``"identify"`` or ``"trial"``: which step kinds the protocol may hold; ``"auto"``: a trial
        protocol if it holds a trial step.

    Raises
    ------
    ProtocolFileError
        ``file:line: message`` for the first problem found.
    """
    doc = load_document(path, ProtocolFileError, text)
    top = check_mapping(doc, (), doc.data, TOP_KEYS)
    rate = top["sample_rate_Hz"]
    stim = check_mapping(doc, ("stimulation",), top["stimulation"] or {}, STIMULATION_KEYS)
    raw_steps = top["steps"]
    steps = [_check_step(doc, i, item, rate, stim["max_mA"]) for i, item in enumerate(raw_steps)]
    seen: dict[str, int] = {}
    for s in steps:
        if s.name in seen:
            doc.fail(("steps", s.index), f"steps[{s.index}]: the name {s.name!r} is already used by "
                                         f"steps[{seen[s.name]}]; give each step a distinct name")
        seen[s.name] = s.index
    if purpose == "auto":           # `protocol check`: whichever the steps say
        purpose = "trial" if any(step.kind in TRIAL_ONLY for step in steps) else "identify"
    _check_purpose(doc, steps, purpose)
    known = set(known or ())
    if purpose == "trial":          # a trial always runs with an identified subject file
        known |= {NEEDS_RECRUITMENT, NEEDS_MODEL}
    _check_dependencies(doc, steps, known)
    return Protocol(path=str(path), name=top["name"], description=top["description"], sample_rate_Hz=rate,
                    stimulation=stim, steps=tuple(steps), text=doc.text, controller=top["controller"] or {})


def builtin_protocol_dir() -> Path:
    """Return the folder of the built-in protocols (``protocols/``)."""
    return Path(__file__).resolve().parents[2] / "protocols"


def builtin_protocol(name: str) -> Path:
    """Return the path of the built-in protocol ``name`` (e.g. ``identify``)."""
    return builtin_protocol_dir() / f"{name}.yaml"
