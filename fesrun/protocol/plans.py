"""Compile protocol steps into sampled plans: what to command at every sample of a step.

A :class:`StepPlan` is data, not calls (the bluesky idea): per sample, the current to command, the
angle the arm is locked at (``NaN`` = free), and labels (``segment``, ``phase``) that tell the fits
which samples belong to which train, hold or drop. Plans are compiled when their step starts, so a
step can use what earlier steps identified (``current_mA: saturation``, the sinusoid's amplitude).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..errors import InputError
from ..models import current_for_stimulation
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


class _Builder:
    def __init__(self, rate: float, phase_names: tuple):
        self.rate = rate
        self.phase_names = phase_names
        self.parts: list[tuple] = []

    def samples(self, duration_s: float) -> int:
        return int(round(duration_s * self.rate))

    def add(self, duration_s: float, phase: str, current_mA=0.0, lock_rad: float = FREE, segment: int = -1):
        n = self.samples(duration_s)
        current = np.broadcast_to(np.asarray(current_mA, dtype=float), (n,)) if np.ndim(current_mA) == 0 \
            else np.asarray(current_mA, dtype=float)
        self.parts.append((current, np.full(n, lock_rad), np.full(n, segment, dtype=np.int16),
                           np.full(n, self.phase_names.index(phase), dtype=np.int8)))

    def build(self, notes: dict, reference: ReferencePlan | None = None) -> StepPlan:
        cols = [np.concatenate([p[i] for p in self.parts]) for i in range(4)]
        return StepPlan(cols[0], cols[1], cols[2], cols[3], self.phase_names, notes, reference)


def _level(value, ctx: PlanContext, dry: bool) -> float:
    """Resolve ``current_mA`` (a number or a level name) to mA."""
    if not isinstance(value, str):
        return float(value)
    known = ctx.saturation_mA if value == "saturation" else ctx.threshold_mA
    if known is None:
        if dry:
            return math.nan
        raise InputError(f"current_mA = {value}: the {value} current is not known yet")
    return float(known)


def _threshold_ramp(p: dict, b: _Builder, ctx, dry) -> dict:
    lock = math.radians(p["knee_deg"])
    currents = np.linspace(p["first_mA"], p["last_mA"], p["count"])
    b.add(p["lead_s"], "lead", 0.0, lock)
    for i, current in enumerate(currents):
        b.add(p["train_s"], "train", current, lock, i)
        b.add(p["rest_s"], "rest", 0.0, lock, i)
    return {"currents_mA": currents.tolist()}


def _push_pull(p: dict, b: _Builder, ctx, dry) -> dict:
    for i, angle in enumerate(p["knee_deg"]):
        lock = math.radians(angle)
        b.add(p["settle_s"], "settle", 0.0, lock, i)
        b.add(p["hold_s"], "hold", 0.0, lock, i)
    return {}


def _isometric(p: dict, b: _Builder, ctx, dry) -> dict:
    current = _level(p["current_mA"], ctx, dry)
    for i, angle in enumerate(p["knee_deg"]):
        lock = math.radians(angle)
        b.add(p["settle_s"], "settle", 0.0, lock, i)
        b.add(p["baseline_s"], "baseline", 0.0, lock, i)
        b.add(p["train_s"], "train", current, lock, i)
        b.add(p["rest_s"], "rest", 0.0, lock, i)
    return {"current_mA": current}


def _pendulum(p: dict, b: _Builder, ctx, dry) -> dict:
    lock = math.radians(p["release_knee_deg"])
    for i in range(p["drops"]):
        b.add(p["hold_s"], "hold", 0.0, lock, i)
        b.add(p["record_s"], "swing", 0.0, FREE, i)
    return {}


def _sinusoid(p: dict, b: _Builder, ctx, dry) -> dict:
    b.add(p["settle_s"], "settle", 0.0, FREE)
    n = b.samples(p["period_s"] * p["periods"])
    t = np.arange(n) / b.rate
    shape = sinusoid_shape(t, p["period_s"])
    notes: dict = {}
    if p["current_mA"] is not None:
        low, high = p["current_mA"]
        current = low + (high - low) * shape
        notes.update(low_mA=low, high_mA=high)
    elif dry or ctx.hold_stimulation is None or ctx.threshold_mA is None or ctx.saturation_mA is None:
        if not dry:
            raise InputError("the sinusoid needs the model identified so far, or current_mA: [low, high]")
        current = np.full(n, math.nan)
    else:
        extended, flexed = (math.radians(v) for v in p["range_deg"])
        u_low = ctx.hold_stimulation(flexed)       # least stimulation: the flexed end of the range
        u_high = ctx.hold_stimulation(extended)
        notes.update(u_low_planned=float(u_low), u_high_planned=float(u_high))
        u_low, u_high = float(np.clip(u_low, 0.0, 1.0)), float(np.clip(u_high, 0.0, 1.0))
        u = u_low + (u_high - u_low) * shape
        current = current_for_stimulation(u, ctx.threshold_mA, ctx.saturation_mA)
        notes.update(u_low=u_low, u_high=u_high, low_mA=float(current.min()), high_mA=float(current.max()))
    b.add(p["period_s"] * p["periods"], "stimulate", current, FREE, 0)
    return notes


def sinusoid_shape(t_s: np.ndarray, period_s: float) -> np.ndarray:
    """Return Test 5's stimulation shape, 0 -> 1 -> 0 once per period (a raised cosine), at times ``t_s``."""
    return 0.5 * (1.0 - np.cos(2.0 * math.pi * np.asarray(t_s) / period_s))


def _fatigue(p: dict, b: _Builder, ctx, dry) -> dict:
    current = _level(p["current_mA"], ctx, dry)
    lock = math.radians(p["knee_deg"])
    b.add(p["settle_s"], "settle", 0.0, lock)
    train = 0
    for _ in range(p["potentiation_trains"]):
        b.add(p["potentiation_train_s"], "potentiation_train", current, lock, train)
        b.add(p["potentiation_rest_s"], "potentiation_rest", 0.0, lock, train)
        train += 1
    b.add(p["fatigue_s"], "fatigue_train", current, lock, train)
    train += 1
    for _ in range(p["recovery_trains"]):
        b.add(p["recovery_train_s"], "recovery_train", current, lock, train)
        b.add(p["recovery_every_s"] - p["recovery_train_s"], "recovery_rest", 0.0, lock, train)
        train += 1
    return {"current_mA": current}


def _contraction(p: dict, b: _Builder, ctx, dry) -> dict:
    current = _level(p["current_mA"], ctx, dry)
    lock = math.radians(p["knee_deg"])
    b.add(p["settle_s"], "settle", 0.0, lock)
    b.add(p["duration_s"], "train", current, lock, 0)
    return {"current_mA": current}


def _closed_loop(p: dict, b: _Builder, ctx, dry) -> dict:
    """The controller decides the current (NaN in the plan); the plan carries its reference."""
    n = b.samples(p["duration_s"])
    t = np.arange(n) / b.rate
    segment = np.zeros(n, dtype=np.int16)
    if p["sinusoid"] is not None:
        sine = p["sinusoid"]
        low, high = math.radians(sine["low_deg"]), math.radians(sine["high_deg"])
        w = 2.0 * math.pi / sine["period_s"]
        half = 0.5 * (high - low)
        theta = low + half * (1.0 - np.cos(w * t))
        theta_dot = half * w * np.sin(w * t)
        theta_ddot = half * w * w * np.cos(w * t)
        segment = (t // sine["period_s"]).astype(np.int16)
        first_two = min(2.0 * sine["period_s"], p["duration_s"])
        windows = {"transient": (0.0, first_two), "ssrms": (first_two, p["duration_s"])}
    else:
        points = p["set_points"]
        theta = np.zeros(n)
        for i, (start, deg) in enumerate(points):
            at = t >= start - 1e-9
            theta[at] = math.radians(deg)
            segment[at] = i
        theta_dot = theta_ddot = np.zeros(n)
        windows = _set_point_windows(points, p["duration_s"])
    if p["ssrms_s"] is not None:
        windows["ssrms"] = tuple(p["ssrms_s"])
    if p["transient_s"] is not None:
        windows["transient"] = tuple(p["transient_s"])
    disturbance = np.zeros(n)
    for pulse in p["disturbances"]:
        disturbance[(t >= pulse["at_s"] - 1e-9) & (t < pulse["at_s"] + pulse["duration_s"] - 1e-9)] += pulse["torque_Nm"]
    b.parts.append((np.full(n, np.nan), np.full(n, FREE), segment, np.zeros(n, dtype=np.int8)))
    reference = ReferencePlan(theta, theta_dot, theta_ddot, disturbance, p["added_mass_kg"], p["model_knows_mass"],
                              windows)
    return {"windows_s": {k: list(v) for k, v in windows.items()}}, reference


SETTLE_S = 5.0   # Tables 4.1-4.3: the transient lasts about 5 s after a set-point change


def _set_point_windows(points: list, duration_s: float) -> dict:
    """Metric windows of a set-point trial (Tables 4.1 and 4.2).

    ``transient``: the 5 s after the first change; ``ssrms``: 5 s after the last change to the end;
    and per set point held long enough, ``ssrms_<i>`` from 5 s after it starts to its end and
    ``transient_<i>`` over its first 5 s.
    """
    windows: dict = {}
    changes = [(t, deg) for i, (t, deg) in enumerate(points) if i > 0 or deg != 0.0]
    ends = [t for t, _ in points[1:]] + [duration_s]
    for i, ((start, deg), end) in enumerate(zip(points, ends)):
        if (deg == 0.0 and i == 0) or len(changes) < 2:     # one change: the overall windows say it all
            continue
        windows[f"transient_{i}"] = (start, min(start + SETTLE_S, end))
        if end - start > SETTLE_S:
            windows[f"ssrms_{i}"] = (start + SETTLE_S, end)
    first = changes[0][0] if changes else 0.0
    last = changes[-1][0] if changes else 0.0
    windows["transient"] = (first, min(first + SETTLE_S, duration_s))
    windows["ssrms"] = (last + SETTLE_S, duration_s) if last + SETTLE_S < duration_s else (last, duration_s)
    return windows


def _rest(p: dict, b: _Builder, ctx, dry) -> dict:
    lock = FREE if p["knee_deg"] is None else math.radians(p["knee_deg"])
    b.add(p["duration_s"], "rest", 0.0, lock)
    return {}


_COMPILERS = {
    "threshold_ramp": (_threshold_ramp, ("lead", "train", "rest")),
    "push_pull": (_push_pull, ("settle", "hold")),
    "isometric": (_isometric, ("settle", "baseline", "train", "rest")),
    "pendulum": (_pendulum, ("hold", "swing")),
    "sinusoid": (_sinusoid, ("settle", "stimulate")),
    "fatigue": (_fatigue, ("settle", "potentiation_train", "potentiation_rest", "fatigue_train",
                           "recovery_train", "recovery_rest")),
    "rest": (_rest, ("rest",)),
    "contraction": (_contraction, ("settle", "train")),
    "closed_loop": (_closed_loop, ("control",)),
}


def compile_step(step: Step, ctx: PlanContext, dry: bool = False) -> StepPlan:
    """Return the sampled plan of ``step``.

    With ``dry`` (``fesrun protocol check``), values that only a run can know (an identified
    level, the sinusoid's amplitude) become ``NaN`` instead of raising.
    """
    compiler, phases = _COMPILERS[step.kind]
    b = _Builder(ctx.sample_rate_Hz, phases)
    out = compiler(step.params, b, ctx, dry)
    notes, reference = out if isinstance(out, tuple) else (out, None)
    return b.build(notes, reference)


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
    from .schema import STEP_KINDS
    ctx = PlanContext(protocol.sample_rate_Hz)
    lines, total, peaks, symbolic = [], 0.0, [0.0], set()
    for step in protocol.steps:
        plan = compile_step(step, ctx, dry=True)
        duration = plan.duration_s(protocol.sample_rate_Hz)
        numeric = plan.current_mA[np.isfinite(plan.current_mA)]
        peak = float(numeric.max()) if numeric.size else 0.0
        level = step.params.get("current_mA")
        if plan.closed_loop:
            text = "controller (<= saturation)"
        elif isinstance(level, str):
            text = f"{level} (<= {protocol.stimulation['max_mA']:g} mA)"
            symbolic.add(level)
        elif np.isnan(plan.current_mA).any():
            text = "from the model (<= saturation)"
            symbolic.add("saturation")
        else:
            text = f"{peak:g} mA" if peak > 0 else "-"
        peaks.append(peak)
        total += duration
        lines.append(StepSummary(step.index, step.name, step.kind, STEP_KINDS[step.kind]["test"], duration, text))
    overall = max(peaks)
    peak_text = f"{overall:g} mA"
    if symbolic:
        peak_text += f"; identified levels ({', '.join(sorted(symbolic))}) capped at " \
                     f"{protocol.stimulation['max_mA']:g} mA"
    return ProtocolSummary(lines, total, overall, peak_text)
