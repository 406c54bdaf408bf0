"""An identification session end to end: validate, run the protocol on a rig, fit, write the subject.

Everything a user can get wrong is checked before the stimulator starts (exit code 2, nothing
stimulated, no results file). Once running, any error stops stimulation first; the session file
is then marked ``aborted`` and keeps every sample.
"""

from __future__ import annotations

import re
import secrets
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterator

from .. import __version__
from ..errors import FesrunError, InputError, RunAborted
from ..identify.procedure import Identification, StepSamples
from ..protocol.plans import ProtocolSummary, compile_step, summarize
from ..protocol.schema import Protocol, builtin_protocol, load_protocol
from ..rig import SimRigConfig, StimulationLimits, check_rig, load_rig_config, make_sim_rig
from ..engine.runner import ProgressFn, Runner, sigterm_as_interrupt
from ..io.store import SessionStore
from ..io.subjects import find_virtual_subject, load_subject, save_subject, subject_text
from ..models.subject import Stimulation, Subject

_SUBJECT_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


@dataclass
class IdentifyOutcome:
    """What an identification produced."""

    subject: Subject
    subject_path: Path
    results_path: Path
    fits: dict                     # group -> FitResult in force
    alternatives: dict             # group -> FitResult of a non-default method (the split fatigue fit)
    plant: Subject | None          # the simulated participant (None for a session on a person)
    protocol: Protocol
    stale_marked: list = field(default_factory=list)
    clamp_counts: dict = field(default_factory=dict)
    protocol_time_s: float = 0.0


@dataclass
class PreparedSession:
    """Validated inputs of an identification; nothing has run yet."""

    subject_id: str
    protocol: Protocol
    plant: Subject
    plant_path: Path
    existing: Subject | None
    rig_config: SimRigConfig
    limits: StimulationLimits
    seed: int
    subjects_dir: Path
    results_dir: Path
    person_max_mA: float           # the participant's own current limit, mA


def check_protocol(path: str | Path, subject_path: str | Path | None = None) -> tuple[Protocol, ProtocolSummary]:
    """Validate a protocol (for a participant, if their subject file is given) and return its dry run.

    With ``subject_path``, steps may use what the file already holds (``current_mA: saturation``
    without a ramp, say), exactly as ``identify`` allows.
    """
    known: set = set()
    if subject_path is not None:
        known = Identification(base=load_subject(subject_path, require_model=False)).known_for_protocol()
    protocol = load_protocol(path, known=known, purpose="auto")
    return protocol, summarize(protocol)


def _check_pulse_train(existing: Subject, subject_file: Path, protocol: Protocol) -> None:
    """Refuse to mix parameters of another pulse train (section 2.2.1: they hold only for theirs)."""
    have = existing.stimulation
    identified = (existing.knee is not None or existing.Ta is not None or existing.fatigue is not None
                  or have.threshold_mA is not None or have.saturation_mA is not None)
    frequency, width = protocol.stimulation["frequency_Hz"], protocol.stimulation["pulse_width_us"]
    if identified and (frequency, width) != (have.frequency_Hz, have.pulse_width_us):
        raise InputError(f"{subject_file} was identified with {have.pulse_width_us:g} us pulses at "
                         f"{have.frequency_Hz:g} Hz, but {protocol.path} uses {width:g} us at {frequency:g} Hz: "
                         f"the parameters hold only for their pulse train. Use another subject id for the new "
                         f"pulse train, or the file's settings in the protocol")


def check_subject_id(subject_id: str) -> str:
    """Return ``subject_id`` if it is usable as a file name, else raise :class:`InputError`."""
    if not _SUBJECT_ID.match(subject_id):
        raise InputError(f"subject id {subject_id!r} must start with a letter or digit and hold only letters, "
                         f"digits, '.', '_' and '-' (at most 64 characters)")
    return subject_id


def check_folders(folders: dict) -> None:
    """Raise :class:`InputError` if an option's folder (``{"--results": path}``) exists as a file."""
    for option, folder in folders.items():
        if folder.exists() and not folder.is_dir():
            raise InputError(f"{option} {folder} is a file, not a folder")


def check_seed(seed: int | None) -> int:
    """Return ``seed``, or a fresh random one (recorded in the session file); reject one out of range."""
    if seed is None:
        return secrets.randbelow(2**31)
    if not 0 <= seed < 2**63:
        raise InputError(f"--seed {seed} must be between 0 and 2**63 - 1")
    return int(seed)


def run_limits(protocol: Protocol, person_max_mA: float, rig_config: SimRigConfig) -> StimulationLimits:
    """Return the run's stimulation clamp: the lowest of the protocol's, the participant's and the rig's ceiling.

    Raises :class:`InputError` if the protocol's channel isn't the rig's quadriceps channel, if a
    step asks for more than the limit, or if the slew limit can't raise the current by one step
    within a sample.
    """
    stim = protocol.stimulation
    if stim["channel"] != rig_config.quadriceps_channel:
        raise InputError(f"{protocol.path}: stimulation.channel = {stim['channel']} but the rig's "
                         f"quadriceps electrodes are on channel {rig_config.quadriceps_channel}")
    max_mA = min(stim["max_mA"], person_max_mA, rig_config.ceiling_mA)
    peak = summarize(protocol).peak_mA
    if peak > max_mA + 1e-9:
        raise InputError(f"{protocol.path}: the protocol asks for {peak:g} mA but this run is limited to "
                         f"{max_mA:g} mA (protocol {stim['max_mA']:g}, participant {person_max_mA:g}, "
                         f"rig ceiling {rig_config.ceiling_mA:g})")
    if rig_config.slew_mA_per_s * protocol.dt_s < rig_config.current_resolution_mA:
        raise InputError(f"the rig's slew limit ({rig_config.slew_mA_per_s:g} mA/s) can't raise the current by one "
                         f"step ({rig_config.current_resolution_mA:g} mA) within a sample ({protocol.dt_s:g} s)")
    return StimulationLimits(max_mA=max_mA, slew_mA_per_s=rig_config.slew_mA_per_s)


def prepare_identify(subject_id: str, protocol_path: str | Path | None = None, plant_path: str | Path | None = None,
                     seed: int | None = None, subjects_dir: str | Path = "subjects",
                     results_dir: str | Path = "results", rig_path: str | Path | None = None) -> PreparedSession:
    """Validate everything an identification needs; raise :class:`InputError` (exit 2) on any problem."""
    check_subject_id(subject_id)
    subjects_dir, results_dir = Path(subjects_dir), Path(results_dir)
    check_folders({"--subjects": subjects_dir, "--results": results_dir})
    seed = check_seed(seed)
    subject_file = subjects_dir / f"{subject_id}.yaml"
    existing = load_subject(subject_file, require_model=False) if subject_file.is_file() else None
    if existing is not None and existing.id != subject_id:
        raise InputError(f"{subject_file}: its id is {existing.id!r}, not {subject_id!r}")
    plant_path = Path(plant_path) if plant_path else find_virtual_subject(subject_id, [subjects_dir])
    plant = load_subject(plant_path, require_model=True)
    rig_config = load_rig_config(rig_path)
    known = Identification(base=existing).known_for_protocol()
    protocol = load_protocol(protocol_path or builtin_protocol("identify"), known=known)
    if existing is not None:
        _check_pulse_train(existing, subject_file, protocol)
    # The participant's own limit: their subject file if there is one, else the plant's (for a
    # virtual participant the plant file stands for the person).
    person_max = existing.stimulation.max_mA if existing is not None else plant.stimulation.max_mA
    limits = run_limits(protocol, person_max, rig_config)
    return PreparedSession(subject_id, protocol, plant, plant_path, existing, rig_config, limits, seed,
                           subjects_dir, results_dir, person_max)


def _provenance(results_path: Path, protocol: Protocol, fits: dict) -> dict:
    return {
        "results": str(results_path), "protocol": protocol.path, "protocol_sha256": protocol.sha256,
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"), "fesrun_version": __version__,
        "fits": {group: {"steps": list(f.steps), "rms": float(f"{f.rms:.4g}"), "rms_unit": f.rms_unit,
                         "method": f.method,
                         "params": sorted(f.params)}
                 for group, f in fits.items()},
    }


def _identified_subject(ident: Identification, subject_id: str, existing: Subject | None, person_max_mA: float,
                        protocol: Protocol, results_path: Path, plant_control: dict | None = None) -> Subject:
    """Return the identified subject, with the pulse train its parameters belong to.

    The parameters hold only for the frequency and pulse width they were measured with (section
    2.2.1); the participant's own current limit carries over from their file.
    """
    previous = existing.stimulation if existing is not None else Stimulation(max_mA=person_max_mA)
    stimulation = replace(previous, frequency_Hz=protocol.stimulation["frequency_Hz"],
                          pulse_width_us=protocol.stimulation["pulse_width_us"])
    subject = ident.subject(subject_id, stimulation, _provenance(results_path, protocol, ident.fits))
    # Controller gains tuned for this participant stay theirs when the model is identified again; a
    # virtual participant's plant file stands for the person (its gains, like its max_mA).
    control = existing.control if existing is not None else (plant_control or {})
    return replace(subject, control=control)


def refit_session(results_path: str | Path, subjects_dir: str | Path = "subjects") -> IdentifyOutcome:
    """Fit a recorded identification session again, without stimulating; write the subject file.

    For a session whose fit failed, that was stopped (its completed steps are used), or that an
    improved fesrun should fit anew. The session file is only read.

    Raises
    ------
    InputError
        The file is not an identification session of fesrun.
    """
    from ..rig import Calibration
    from ..io.store import open_session
    path = Path(results_path)
    if not path.is_file():
        raise InputError(f"{path}: no such session file")
    try:
        session = open_session(path)
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(f"{path}: not a readable fesrun session file ({exc})") from None
    attrs = session.attrs
    if attrs.get("kind") != "identify" or "protocol_text" not in attrs:
        raise InputError(f"{path}: not an identification session (kind = {attrs.get('kind')!r})")
    subject_id = attrs["subject_id"]
    protocol = load_protocol(attrs.get("protocol_path", "protocol"), known={"recruitment", "model"},
                             text=attrs["protocol_text"])
    snapshot = attrs.get("subject_snapshot") or ""
    existing = load_subject(f"{path}:subject_snapshot", require_model=False, text=snapshot) if snapshot else None
    missing = [k for k in ("calibration", "person_max_mA") if k not in attrs]
    if missing:
        raise InputError(f"{path}: the session file does not record {', '.join(missing)} (an older fesrun wrote it)")
    calibration = Calibration(**attrs["calibration"])
    ident = Identification(base=existing)
    for group, step in session.steps.items():
        if step.attrs.get("status") != "complete":
            continue                        # a step cut short by the stop: its fit would mislead
        ident.add_step(StepSamples.from_columns(group, step.attrs, step.columns, calibration))
    ident.refine()
    subject = _identified_subject(ident, subject_id, existing, float(attrs["person_max_mA"]), protocol, path)
    subject_path = save_subject(subject, Path(subjects_dir) / f"{subject_id}.yaml")
    plant = load_subject(f"{path}:plant", text=attrs["plant"]) if attrs.get("plant") else None
    return IdentifyOutcome(subject=subject, subject_path=subject_path, results_path=path, fits=ident.fits,
                           alternatives=ident.alternatives, plant=plant, protocol=protocol)


def stop_reason(exc: BaseException) -> str:
    """Return why a run stopped, for the session file and the message."""
    if isinstance(exc, KeyboardInterrupt):
        return "stopped by SIGTERM" if exc.args == ("SIGTERM",) else "stopped by Ctrl-C"
    return f"{type(exc).__name__}: {exc}"


def run_attrs(protocol: Protocol, rig_config: SimRigConfig, plant_path: Path, plant: Subject, seed: int,
              realtime: bool, limits: StimulationLimits) -> dict:
    """Return the session attributes every run records: protocol (text and hash), rig, plant, seed, limits."""
    return {"protocol_path": protocol.path, "protocol_name": protocol.name, "protocol_text": protocol.text,
            "protocol_sha256": protocol.sha256, "rig": {"kind": "sim", **rig_config.as_dict()},
            "plant_path": str(plant_path), "plant": subject_text(plant), "seed": seed, "realtime": realtime,
            "limits": {"max_mA": limits.max_mA, "slew_mA_per_s": limits.slew_mA_per_s}}


@contextmanager
def guarded_run(rig, store: SessionStore) -> Iterator[None]:
    """Run a session's block with SIGTERM as Ctrl-C; on any error stop stimulation *first*, then close the file.

    The session file is then marked ``aborted`` with the reason and keeps its samples; Ctrl-C, SIGTERM
    and fesrun's own errors leave as :class:`RunAborted`. The rig is closed in every case.
    """
    try:
        with sigterm_as_interrupt():
            yield
    except BaseException as exc:
        rig.stimulator.stop()                           # first, whatever happened
        reason = stop_reason(exc)
        try:
            store.set_attrs(clamp_counts=rig.stimulator.clamp_counts)
        finally:
            store.finish("aborted", reason)             # even if the file can't take more attributes
        if isinstance(exc, (KeyboardInterrupt, FesrunError)):
            raise RunAborted(f"{reason}; stimulation is off and the samples are kept in {store.path}",
                             str(store.path)) from exc
        raise
    finally:
        rig.close()                                     # (stimulation is already off; a real rig frees its port)


def run_identify(prepared: PreparedSession, realtime: bool = False, progress: ProgressFn | None = None,
                 on_fit=None) -> IdentifyOutcome:
    """Run a prepared identification on the simulated rig and write the subject file.

    Parameters
    ----------
    prepared : PreparedSession
    realtime : bool
        Pace the simulator at wall-clock speed.
    progress : callable, optional
        ``progress(step, done_s, total_s)``.
    on_fit : callable, optional
        ``on_fit(fit_result)`` after each pass-1 fit.

    Raises
    ------
    RunAborted
        The run stopped (Ctrl-C, a device fault, a failed fit); stimulation is off and the
        session file, marked ``aborted``, keeps its samples.
    """
    p = prepared
    protocol = p.protocol
    attrs = {**run_attrs(protocol, p.rig_config, p.plant_path, p.plant, p.seed, realtime, p.limits),
             "subject_snapshot": subject_text(p.existing) if p.existing is not None else "",
             "person_max_mA": p.person_max_mA}
    rig = make_sim_rig(p.plant, p.rig_config, p.limits, p.seed, realtime)
    check_rig(rig)
    attrs["calibration"] = asdict(rig.calibration)
    store = SessionStore.create(p.results_dir, p.subject_id, "identify", attrs)
    stim_settings = protocol.stimulation
    runner = Runner(rig, store, stim_settings["channel"], stim_settings["pulse_width_us"], protocol.sample_rate_Hz,
                    progress=progress)
    ident = Identification(base=p.existing)
    with guarded_run(rig, store):
        rig.stimulator.start(stim_settings["frequency_Hz"], stim_settings["pulse_width_us"])
        for step in protocol.steps:
            plan = compile_step(step, ident.plan_context(protocol.sample_rate_Hz))
            record = runner.run_step(step, plan)
            samples = StepSamples.from_columns(record.group, record.attrs, record.view(), rig.calibration)
            for fit in ident.add_step(samples):
                store.write_fit(f"pass1_{fit.group}", fit.as_record())
                if on_fit is not None:
                    on_fit(fit)
        rig.stimulator.stop()
        ident.refine()
        for group, fit in ident.fits.items():
            store.write_fit(group, fit.as_record())
        for group, fit in ident.alternatives.items():
            store.write_fit(f"alternative_{group}", fit.as_record())
        subject = _identified_subject(ident, p.subject_id, p.existing, p.person_max_mA, protocol, store.path,
                                      p.plant.control)
        store.set_attrs(identified_subject=subject_text(subject))
    store.set_attrs(clamp_counts=rig.stimulator.clamp_counts)
    protocol_time = rig.clock.now()
    store.finish("complete")
    try:
        subject_path = save_subject(subject, p.subjects_dir / f"{p.subject_id}.yaml")
    except OSError as exc:
        raise RunAborted(f"the session is complete but the subject file could not be written ({exc}); the "
                         f"identified values are in {store.path} (attribute identified_subject)",
                         str(store.path)) from exc
    return IdentifyOutcome(subject=subject, subject_path=subject_path, results_path=store.path, fits=ident.fits,
                           alternatives=ident.alternatives, plant=p.plant, protocol=protocol,
                           stale_marked=store.stale_marked, clamp_counts=dict(rig.stimulator.clamp_counts),
                           protocol_time_s=protocol_time)
