"""A closed-loop trial end to end: validate, run the protocol with a controller on a rig, compute metrics.

The controller only ever sees the subject file's *fitted* parameters and the rig's measurements;
the simulated plant is the virtual participant's true parameters, so every simulated trial has the
model mismatch a person gives. Everything a user can get wrong is checked before the stimulator
starts (exit code 2, nothing stimulated, no results file).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ..control.registry import CONTROLLERS
from ..errors import DeviceError, InputError, ProtocolFileError, SubjectFileError
from ..analysis.metrics import (contraction_torque, normalized_torque_time_integral, peak_torque, solve_time_stats,
                      tracking_metrics)
from ..models.knee import with_added_mass
from ..protocol.plans import PlanContext, compile_step
from ..protocol.schema import Protocol, builtin_protocol, load_protocol
from ..io.records import StepRecord
from ..rig import SimRigConfig, StimulationLimits, check_rig, load_rig_config, make_sim_rig
from ..engine.runner import ControlLink, ProgressFn, Runner
from .identify import check_folders, check_seed, check_subject_id, guarded_run, run_attrs, run_limits
from ..io.store import SessionStore
from ..io.subjects import find_virtual_subject, load_subject, subject_text
from ..models.subject import Subject
from ..io.yamlio import Document, check_mapping, check_value, load_document

DEFAULT_PROTOCOL = "regulation-40"


@dataclass
class PreparedTrial:
    """Validated inputs of a trial; nothing has run yet."""

    controller: str
    settings: dict                 # the controller's settings after every layer
    settings_source: dict          # setting -> where its value came from (default, subject, protocol, --set)
    subject: Subject               # the fitted model the controller uses
    subject_path: Path
    protocol: Protocol
    plant: Subject
    plant_path: Path
    rig_config: SimRigConfig
    limits: StimulationLimits
    seed: int
    results_dir: Path
    leg: str = ""                  # which leg (RL, LL...), for reports that pair by subject and leg


@dataclass
class TrialOutcome:
    """What a trial produced."""

    prepared: PreparedTrial
    results_path: Path
    metrics: dict                  # the trial's headline figures (see :func:`summary_metrics`)
    step_metrics: dict             # per step group
    clamp_counts: dict = field(default_factory=dict)
    stale_marked: list = field(default_factory=list)
    warnings: list = field(default_factory=list)


def controller_settings(name: str, subject: Subject, subject_path: Path, protocol: Protocol,
                        overrides: dict | None = None) -> tuple[dict, dict]:
    """Return a controller's settings and where each came from: defaults < subject file < protocol < ``--set``.

    Every layer is checked against the controller's keys (a misspelt gain is an error with its
    file and line), and every section of the protocol's ``controller`` mapping must name a known
    controller.

    Raises
    ------
    InputError
        An unknown controller or setting, or a value out of range.
    """
    if name not in CONTROLLERS:
        raise InputError(f"unknown controller {name!r}; the controllers are: {', '.join(CONTROLLERS)}")
    keys = CONTROLLERS[name].keys
    settings = {k.name: k.default for k in keys}
    source = {k.name: "default" for k in keys}
    proto_doc = load_document(protocol.path, ProtocolFileError, protocol.text)
    for section in protocol.controller:
        if section not in CONTROLLERS:
            proto_doc.fail(("controller", section), f"controller.{section}: unknown controller; expected one of: "
                                                    f"{', '.join(CONTROLLERS)}")
        check_mapping(proto_doc, ("controller", section), protocol.controller[section], CONTROLLERS[section].keys)
    layers = []
    if subject.control.get(name) is not None:
        subject_doc = load_document(subject_path, SubjectFileError)
        layers.append(("subject file", subject_doc, ("control", name), subject.control[name]))
    if protocol.controller.get(name) is not None:
        layers.append(("protocol", proto_doc, ("controller", name), protocol.controller[name]))
    for label, doc, where, given in layers:
        checked = check_mapping(doc, where, given, keys)
        for key in given:
            settings[key], source[key] = checked[key], label
    known = {k.name: k for k in keys}
    for key, value in (overrides or {}).items():
        if key not in known:
            raise InputError(f"--set {key}: {name} has no setting {key!r}; its settings are: {', '.join(known)}")
        doc = Document(path="--set", data={key: value}, lines={}, error_type=ProtocolFileError)
        try:
            settings[key] = check_value(doc, (key,), value, known[key])
        except ProtocolFileError as exc:
            raise InputError(str(exc).replace("--set:1: ", "--set ")) from None
        source[key] = "--set"
    return settings, source


def prepare_trial(controller: str, subject_id: str, protocol_path: str | Path | None = None,
                  plant_path: str | Path | None = None, seed: int | None = None, subjects_dir: str | Path = "subjects",
                  results_dir: str | Path = "results", rig_path: str | Path | None = None,
                  overrides: dict | None = None, leg: str = "") -> PreparedTrial:
    """Validate everything a trial needs; raise :class:`InputError` (exit 2) on any problem."""
    if controller not in CONTROLLERS:
        raise InputError(f"unknown controller {controller!r}; the controllers are: {', '.join(CONTROLLERS)}")
    check_subject_id(subject_id)
    subjects_dir, results_dir = Path(subjects_dir), Path(results_dir)
    check_folders({"--results": results_dir})
    seed = check_seed(seed)
    subject_path = subjects_dir / f"{subject_id}.yaml"
    if not subject_path.is_file():
        raise InputError(f"{subject_path}: no subject file; identify the participant first "
                         f"(`fesrun identify {subject_id}`)")
    subject = load_subject(subject_path, require_model=True)
    if subject.id != subject_id:
        raise InputError(f"{subject_path}: its id is {subject.id!r}, not {subject_id!r}")
    plant_path = Path(plant_path) if plant_path else find_virtual_subject(subject_id, [subjects_dir])
    plant = load_subject(plant_path, require_model=True)
    rig_config = load_rig_config(rig_path)
    protocol = load_protocol(protocol_path or builtin_protocol(DEFAULT_PROTOCOL), known={"recruitment", "model"},
                             purpose="trial")
    settings, source = controller_settings(controller, subject, subject_path, protocol, overrides)
    if controller == "nmpc" and settings["formulation"] == "fatigue" and subject.fatigue is None:
        raise InputError(f"{subject_path} has no fatigue model, which the NMPC's default formulation predicts "
                         f"with; identify it (the fatigue step of the identification protocol) or use "
                         f"--set formulation=chapter4")
    stim = protocol.stimulation
    have = subject.stimulation
    if (stim["frequency_Hz"], stim["pulse_width_us"]) != (have.frequency_Hz, have.pulse_width_us):
        raise InputError(f"{protocol.path} stimulates with {stim['pulse_width_us']:g} us pulses at "
                         f"{stim['frequency_Hz']:g} Hz but {subject_path} was identified with "
                         f"{have.pulse_width_us:g} us at {have.frequency_Hz:g} Hz: its parameters hold only for "
                         f"that pulse train")
    limits = run_limits(protocol, have.max_mA, rig_config)
    if have.saturation_mA > limits.max_mA + 1e-9:
        raise InputError(f"{subject_path}: saturation_mA = {have.saturation_mA:g} is above this run's limit of "
                         f"{limits.max_mA:g} mA (protocol {stim['max_mA']:g}, participant {have.max_mA:g}, rig "
                         f"{rig_config.ceiling_mA:g}); a controller at full stimulation would be clamped")
    if leg and not leg.replace("_", "").replace("-", "").isalnum():
        raise InputError(f"--leg {leg!r} may hold only letters, digits, '_' and '-' (e.g. RL, LL)")
    return PreparedTrial(controller, settings, source, subject, subject_path, protocol, plant, plant_path, rig_config,
                         limits, seed, results_dir, leg)


def model_for_step(subject: Subject, added_mass_kg: float, model_knows_mass: bool, lever_m: float) -> Subject:
    """Return the controller's model for a step: the subject file, with an added weight if it is told about it."""
    if added_mass_kg == 0.0 or not model_knows_mass:
        return subject
    return replace(subject, knee=with_added_mass(subject.knee, added_mass_kg, lever_m))


def _closed_loop_metrics(record: StepRecord, windows: dict, estimate_names: tuple) -> dict:
    cols = record.view()
    t = cols["t_s"] - cols["t_s"][0]
    out = tracking_metrics(t, cols["theta_deg"], cols["theta_ref_deg"], cols["applied_mA"], windows)
    if "fitness" in estimate_names:
        out["final_fitness"] = float(cols["est_fitness"][-1])
    if "solve_ms" in estimate_names:
        iterations = cols["est_iterations"] if "iterations" in estimate_names else None
        out["solve_ms"] = solve_time_stats(cols["est_solve_ms"][1:], None if iterations is None else iterations[1:])
    out["clamped_samples"] = int(np.count_nonzero(cols["clamp"]))
    return out


def _contraction_metrics(record: StepRecord, calibration, peaks: dict, normalize_by: str | None) -> dict:
    cols = record.view()
    t = cols["t_s"] - cols["t_s"][0]
    torque = calibration.torque_Nm(cols["force_N"])
    train_phase = list(record.attrs["phase_names"]).index("train")
    tt, active = contraction_torque(t, torque, cols["phase"], train_phase)
    out = {"peak_torque_Nm": peak_torque(active), "torque_time_integral_Nms": float(np.trapezoid(active, tt))}
    if normalize_by is not None:
        ref = peaks.get(normalize_by, math.nan)
        out["normalized_by"] = normalize_by
        out["ntti_s"] = normalized_torque_time_integral(tt, active, ref)
    return out


def _hang_weight(rig, mass_kg: float) -> None:
    """Hang (or take off) the step's weight; a rig that can't must not run a weighted step."""
    add_mass = getattr(rig.fixture, "add_mass", None)
    if add_mass is None:
        if mass_kg:
            raise DeviceError("this rig can't hang a weight on the arm (added_mass_kg); add it by hand and set "
                              "added_mass_kg: 0 with a model that includes it")
        return
    add_mass(mass_kg)


def summary_metrics(step_metrics: dict) -> dict:
    """Return the trial's headline figures: the first closed-loop step's, plus the NT-T integral if any."""
    out: dict = {}
    for metrics in step_metrics.values():
        if "rms_deg" in metrics and "rms_deg" not in out:
            out.update(metrics)
        if "ntti_s" in metrics:
            out["ntti_s"] = metrics["ntti_s"]
    return out


def run_trial(prepared: PreparedTrial, realtime: bool = False, progress: ProgressFn | None = None) -> TrialOutcome:
    """Run a prepared trial on the simulated rig and return its metrics.

    Raises
    ------
    RunAborted
        The run stopped (Ctrl-C, a device fault, a controller error); stimulation is off and the
        session file, marked ``aborted``, keeps its samples.
    """
    p = prepared
    protocol = p.protocol
    spec = CONTROLLERS[p.controller]
    attrs = {**run_attrs(protocol, p.rig_config, p.plant_path, p.plant, p.seed, realtime, p.limits),
             "controller": p.controller, "leg": p.leg, "controller_settings": p.settings,
             "controller_settings_source": p.settings_source,
             "subject_path": str(p.subject_path), "subject": subject_text(p.subject)}
    stim = protocol.stimulation
    have = p.subject.stimulation
    # Controllers are built (and the NMPC's solver compiled) before the rig is even opened.
    controllers = {}
    for step in protocol.steps:
        if step.kind == "closed_loop":
            model = model_for_step(p.subject, step.params["added_mass_kg"], step.params["model_knows_mass"],
                                   p.rig_config.lever_m)
            try:
                controllers[step.index] = (spec.build(model, protocol.dt_s, p.settings), model.knee.theta_eq)
            except (ValueError, ArithmeticError) as exc:
                raise InputError(f"the {p.controller} controller can't be built for {p.subject_path}: {exc}") from None
    rig = make_sim_rig(p.plant, p.rig_config, p.limits, p.seed, realtime)
    check_rig(rig)
    attrs["calibration"] = asdict(rig.calibration)
    links = {index: ControlLink(controller, rig.calibration, theta_eq, have.threshold_mA, have.saturation_mA)
             for index, (controller, theta_eq) in controllers.items()}
    store = SessionStore.create(p.results_dir, p.subject.id, f"trial-{p.controller}", attrs)
    runner = Runner(rig, store, stim["channel"], stim["pulse_width_us"], protocol.sample_rate_Hz, progress=progress)
    ctx = PlanContext(protocol.sample_rate_Hz, threshold_mA=have.threshold_mA, saturation_mA=have.saturation_mA)
    step_metrics: dict = {}
    peaks: dict = {}
    warnings: list = []
    with guarded_run(rig, store):
        rig.stimulator.start(stim["frequency_Hz"], stim["pulse_width_us"])
        for step in protocol.steps:
            plan = compile_step(step, ctx)
            link = links.get(step.index)
            if plan.closed_loop:
                _hang_weight(rig, plan.reference.added_mass_kg)
            record = runner.run_step(step, plan, link)
            if plan.closed_loop:
                _hang_weight(rig, 0.0)
                metrics = _closed_loop_metrics(record, plan.reference.windows_s, link.controller.estimate_names)
                infeasible = getattr(link.controller, "infeasible_set_points", [])
                for theta in infeasible:
                    warnings.append(f"{step.name}: the model can't hold {math.degrees(theta):.1f} deg "
                                    f"(more than full activation needed)")
            elif step.kind == "contraction":
                metrics = _contraction_metrics(record, rig.calibration, peaks, step.params["normalize_by"])
                peaks[step.name] = metrics["peak_torque_Nm"]
            else:
                continue
            step_metrics[record.group] = metrics
        rig.stimulator.stop()
        summary = summary_metrics(step_metrics)
        store.set_attrs(metrics={"summary": summary, "steps": step_metrics})
    store.set_attrs(clamp_counts=rig.stimulator.clamp_counts)
    store.finish("complete")
    return TrialOutcome(p, store.path, summary, step_metrics, dict(rig.stimulator.clamp_counts), store.stale_marked,
                        warnings)


def json_summary(outcome: TrialOutcome) -> dict:
    """Return the ``--json`` object of a trial (``rms_deg``, ``ssrms_deg``, ``rms_current_mA``, ``results_file``...)."""
    p = outcome.prepared
    out = {"subject": p.subject.id, "controller": p.controller, "protocol": p.protocol.name,
           "results_file": str(outcome.results_path), "seed": p.seed, "plant": p.plant.id,
           **outcome.metrics, "settings": p.settings, "steps": outcome.step_metrics,
           "clamp_counts": outcome.clamp_counts, "warnings": outcome.warnings}
    return out


def describe_controller(controller: str, subject_id: str, at_deg: float = 40.0, protocol_path: str | Path | None = None,
                        subjects_dir: str | Path = "subjects", overrides: dict | None = None) -> dict:
    """Return what a controller will use for a subject (``fesrun controller show``), JSON-ready.

    Always the settings and their sources; for the NMPC also the equilibrium at ``at_deg``, the
    linearisation A, B (eq. 4.13), Q, R, the terminal weight P (eq. 4.12) and the closed-loop poles.
    """
    check_subject_id(subject_id)
    subject_path = Path(subjects_dir) / f"{subject_id}.yaml"
    if not subject_path.is_file():
        raise InputError(f"{subject_path}: no subject file; identify the participant first "
                         f"(`fesrun identify {subject_id}`)")
    subject = load_subject(subject_path, require_model=True)
    protocol = load_protocol(protocol_path or builtin_protocol(DEFAULT_PROTOCOL), known={"recruitment", "model"},
                             purpose="trial")
    settings, source = controller_settings(controller, subject, subject_path, protocol, overrides)
    out: dict = {"controller": controller, "subject": subject.id, "subject_file": str(subject_path),
                 "settings": settings, "settings_source": source}
    if controller == "nmpc":
        from ..control.nmpc import FATIGUE, linearize
        if settings["formulation"] == FATIGUE and subject.fatigue is None:
            raise InputError(f"{subject_path} has no fatigue model; use --set formulation=chapter4")
        lin = linearize(subject, settings, math.radians(at_deg))
        eq = lin.equilibrium
        from ..models import current_for_stimulation
        s = subject.stimulation
        warnings = []
        if not eq.feasible:
            warnings.append(f"the model needs activation {eq.required:.3g} to hold {at_deg:g} deg: "
                            + ("more than full stimulation" if eq.required > 1 else "the passive leg rests beyond it"))
        out["linearization"] = {
            "at_deg": at_deg, "state_names": list(lin.state_names),
            "equilibrium": {"activation": eq.activation, "u": eq.u, "required": eq.required,
                            "current_mA": float(current_for_stimulation(eq.u, s.threshold_mA, s.saturation_mA))},
            "x_des": lin.x_des.tolist(), "u_des": lin.u_des, "A": lin.A.tolist(), "B": lin.B.tolist(),
            "Q": lin.Q.tolist(), "R": lin.R.tolist(), "P": lin.P.tolist(),
            "poles": [[float(z.real), float(z.imag)] for z in lin.poles], "warnings": warnings,
        }
    return out
