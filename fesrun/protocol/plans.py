"""Compile protocol steps into sampled plans: what to command at every sample of a step.

A :class:`StepPlan` is data, not calls (the bluesky idea): per sample, the current to command, the
angle the arm is locked at (``NaN`` = free), and labels (``segment``, ``phase``) that tell the fits
which samples belong to which train, hold or drop. Plans are compiled when their step starts, so a
step can use what earlier steps identified (``current_mA: saturation``, the sinusoid's amplitude).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

import numpy as np

from ..errors import InputError
from .kinds import named_level

if TYPE_CHECKING:
    from .schema import Protocol, Step

FREE = math.nan


@dataclass
class PlanContext:
    """What a step may use when it is compiled.

    Attributes
    ----------
    sample_rate_Hz : float
    threshold_mA, saturation_mA : float or None
        Recruitment limits known so far (from an earlier step or the subject file).
    hold_stimulation : callable or None
        ``u = hold_stimulation(phi_rad)``: normalised stimulation that holds the free leg at the
        anatomical angle ``phi_rad`` by the model identified so far (for the sinusoid's amplitude).
    """

    sample_rate_Hz: float
    threshold_mA: float | None = None
    saturation_mA: float | None = None
    hold_stimulation: Callable[[float], float] | None = None


@dataclass
class ReferencePlan:
    """What a closed-loop step asks of its controller, per sample.

    Attributes
    ----------
    theta_rad, theta_dot_rad_s, theta_ddot_rad_s2 : ndarray (n,)
        Desired shank angle (controller frame: extension from the subject's rest, eq. 4.6) and its
        derivatives.
    disturbance_Nm : ndarray (n,)
        External torque the rig applies to the shank (a simulated tap), N m, extension positive.
    added_mass_kg : float
        Weight hung on the arm during the step.
    model_knows_mass : bool
        The controller's model includes that weight.
    windows_s : dict
        Named metric windows ``name: (from_s, to_s)`` relative to the step's start.
    """

    theta_rad: np.ndarray
    theta_dot_rad_s: np.ndarray
    theta_ddot_rad_s2: np.ndarray
    disturbance_Nm: np.ndarray
    added_mass_kg: float = 0.0
    model_knows_mass: bool = True
    windows_s: dict = field(default_factory=dict)


@dataclass
class StepPlan:
    """The sampled commands of one step.

    Attributes
    ----------
    current_mA : ndarray (n,)
        Current to command at each sample, held until the next one.
    lock_knee_rad : ndarray (n,)
        Anatomical angle the arm is locked at, ``NaN`` where it is free.
    segment : ndarray (n,) of int16
        Index of the train, hold or drop a sample belongs to; -1 for none.
    phase : ndarray (n,) of int8
        Index into ``phase_names``.
    phase_names : tuple of str
    notes : dict
        Values resolved at compile time (currents used, the sinusoid's amplitude...).
    """

    current_mA: np.ndarray
    lock_knee_rad: np.ndarray
    segment: np.ndarray
    phase: np.ndarray
    phase_names: tuple
    notes: dict = field(default_factory=dict)
    reference: ReferencePlan | None = None     # closed-loop steps: what the controller follows

    @property
    def closed_loop(self) -> bool:
        """True when a controller, not the plan, decides the current (``current_mA`` is NaN)."""
        return self.reference is not None

    @property
    def n(self) -> int:
        return int(self.current_mA.size)

    def duration_s(self, sample_rate_Hz: float) -> float:
        return self.n / sample_rate_Hz


class PlanBuilder:
    """Collects a step's samples, part by part, as its kind's ``compile`` adds them.

    Parameters
    ----------
    rate : float
        Sample rate in Hz.
    phase_names : tuple of str
        The kind's phases; :meth:`add` names one of them.

    Attributes
    ----------
    reference : ReferencePlan or None
        A closed-loop kind sets what its controller follows.
    """

    def __init__(self, rate: float, phase_names: tuple):
        self.rate = rate
        self.phase_names = phase_names
        self.parts: list[tuple] = []
        self.reference: ReferencePlan | None = None

    def samples(self, duration_s: float) -> int:
        """Return how many samples ``duration_s`` takes."""
        return int(round(duration_s * self.rate))

    def add(self, duration_s: float, phase: str, current_mA=0.0, lock_rad: float = FREE, segment: int = -1) -> None:
        """Add ``duration_s`` of samples: a current (mA, a value or one per sample), the arm's lock angle, labels."""
        n = self.samples(duration_s)
        current = np.broadcast_to(np.asarray(current_mA, dtype=float), (n,)) if np.ndim(current_mA) == 0 \
            else np.asarray(current_mA, dtype=float)
        self.parts.append((current, np.full(n, lock_rad), np.full(n, segment, dtype=np.int16),
                           np.full(n, self.phase_names.index(phase), dtype=np.int8)))

    def add_controlled(self, n: int, segment: np.ndarray, phase: str) -> None:
        """Add ``n`` samples whose current a controller decides (NaN in the plan), the leg free."""
        self.parts.append((np.full(n, np.nan), np.full(n, FREE), np.asarray(segment, dtype=np.int16),
                           np.full(n, self.phase_names.index(phase), dtype=np.int8)))

    def build(self, notes: dict) -> StepPlan:
        """Return the plan of everything added."""
        if not self.parts:
            empty = (np.zeros(0), np.zeros(0), np.zeros(0, np.int16), np.zeros(0, np.int8))
            return StepPlan(*empty, self.phase_names, notes, self.reference)
        cols = [np.concatenate([p[i] for p in self.parts]) for i in range(4)]
        return StepPlan(cols[0], cols[1], cols[2], cols[3], self.phase_names, notes, self.reference)


def resolve_level(value, ctx: PlanContext, dry: bool) -> float:
    """Resolve a ``current_mA`` setting (a number or a level name, ``saturation``/``threshold``) to mA.

    With ``dry`` an unknown level is NaN; otherwise it raises :class:`InputError`.
    """
    if not isinstance(value, str):
        return float(value)
    known = ctx.saturation_mA if value == "saturation" else ctx.threshold_mA
    if known is None:
        if dry:
            return math.nan
        raise InputError(f"current_mA = {value}: the {value} current is not known yet")
    return float(known)


def compile_step(step: Step, ctx: PlanContext, dry: bool = False) -> StepPlan:
    """Return the sampled plan of ``step``, by its kind's ``compile``.

    With ``dry`` (``fesrun protocol check``), values that only a run can know (an identified
    level, the sinusoid's amplitude) become ``NaN`` instead of raising.
    """
    b = PlanBuilder(ctx.sample_rate_Hz, step.spec.phases)
    notes = step.spec.compile(step.params, b, ctx, dry)
    return b.build(notes)


@dataclass(frozen=True)
class StepSummary:
    """One line of a protocol's dry-run summary."""

    index: int
    name: str
    kind: str
    test: str
    duration_s: float
    peak: str


@dataclass(frozen=True)
class ProtocolSummary:
    """A protocol's dry run: per-step lines, total duration (s), the highest fixed current (mA)."""

    steps: list
    duration_s: float
    peak_mA: float
    peak_text: str


def summarize(protocol: Protocol) -> ProtocolSummary:
    """Return the dry-run summary of ``protocol`` (nothing runs)."""
    ctx = PlanContext(protocol.sample_rate_Hz)
    lines, total, peaks, symbolic = [], 0.0, [0.0], set()
    for step in protocol.steps:
        plan = compile_step(step, ctx, dry=True)
        duration = plan.duration_s(protocol.sample_rate_Hz)
        numeric = plan.current_mA[np.isfinite(plan.current_mA)]
        peak = float(numeric.max()) if numeric.size else 0.0
        named = named_level(step.spec, step.params)
        if plan.closed_loop:
            text = "controller (<= saturation)"
        elif named is not None:
            level = named[1]
            text = f"{level} (<= {protocol.stimulation['max_mA']:g} mA)"
            symbolic.add(level)
        elif np.isnan(plan.current_mA).any():
            text = "from the model (<= saturation)"
            symbolic.add("saturation")
        else:
            text = f"{peak:g} mA" if peak > 0 else "-"
        peaks.append(peak)
        total += duration
        lines.append(StepSummary(step.index, step.name, step.kind, step.spec.source, duration, text))
    overall = max(peaks)
    peak_text = f"{overall:g} mA"
    if symbolic:
        peak_text += f"; identified levels ({', '.join(sorted(symbolic))}) capped at " \
                     f"{protocol.stimulation['max_mA']:g} mA"
    return ProtocolSummary(lines, total, overall, peak_text)
