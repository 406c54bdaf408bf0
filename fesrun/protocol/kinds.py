"""What a protocol step kind is: everything fesrun knows of one kind, declared in one module.

Each kind is a module under :mod:`fesrun.protocol.steps` that builds one :class:`StepKind`: its
settings, the checks of those settings, what it identifies for later steps, how it compiles to a
sampled plan, and, where it has them, its fit (identification), its metrics (trials) and its
figures (reports). :data:`fesrun.protocol.registry.STEP_KINDS` lists them; registering a kind is
one entry there. Two places still name particular kinds, for what spans several steps: the
identification's joint second pass (:meth:`fesrun.identify.procedure.Identification.refine`, over
the ramp, isometric, fatigue and sinusoid steps) and the comparison figures across trials
(:mod:`fesrun.analysis.figures`, with the contraction kind's functions).

The figure hooks import matplotlib when they run, so that checking a protocol doesn't load it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable

from ..settings import Key

if TYPE_CHECKING:       # only for the hooks' signatures
    from ..io.records import StepRecord
    from ..io.yamlio import Document
    from .plans import PlanBuilder, PlanContext, StepPlan
    from .schema import Step

IDENTIFY, TRIAL = "identify", "trial"    # the experiments a step may belong to


@dataclass(frozen=True)
class StepFigure:
    """One figure a step kind draws of a recorded step (``fesrun report figures``).

    Attributes
    ----------
    name : str
        The figure's file-name part, e.g. ``push-pull``.
    height_in : float
        Height in inches (every figure is :data:`fesrun.analysis.plotting.WIDTH_IN` wide).
    draw : callable
        ``draw(fig, session, step) -> bool``: draws into the empty matplotlib ``fig`` from a
        :class:`fesrun.io.store.SessionData` and one of its :class:`~fesrun.io.store.StepData`;
        False when the step holds nothing to draw.
    applies : callable, optional
        ``applies(step) -> bool``: draw only the steps it is true for (a closed-loop step is a
        "tracking" or a "regulation" figure by its reference).
    """

    name: str
    height_in: float
    draw: Callable[[Any, Any, Any], bool]
    applies: Callable[[Any], bool] | None = None


@dataclass(frozen=True)
class StepKind:
    """A protocol step kind.

    Attributes
    ----------
    name : str
        The YAML key, e.g. ``push_pull``.
    source : str
        Where in the source it comes from (``"Test 2, 2.2.3"``).
    summary : str
        One line for ``fesrun protocol kinds``.
    keys : tuple of Key
        Its settings (a ``name`` setting is added to every kind).
    phases : tuple of str
        Names of the phases its plan's samples belong to (recorded with every sample).
    compile : callable
        ``compile(params, builder, ctx, dry) -> notes``: add the step's samples to a
        :class:`~fesrun.protocol.plans.PlanBuilder` (a closed-loop kind also sets
        ``builder.reference``) and return the values it resolved (recorded with the step). With
        ``dry``, values only a run can know become NaN instead of raising.
    experiments : frozenset of str
        The experiments whose protocols may hold it (:data:`IDENTIFY`, :data:`TRIAL`).
    check : callable, optional
        ``check(doc, where, params)``: consistency of its settings; may normalise ``params``.
        Raises the document's error (``file:line``).
    check_in_protocol : callable, optional
        ``check_in_protocol(doc, step, earlier_steps)``: against the steps before it.
    provides : frozenset of str
        What it identifies for later steps (``"recruitment"``, ``"passive"``...).
    needs : callable, optional
        ``needs(params) -> set``: what its plan needs identified first, by an earlier step or
        the subject file's model (a setting naming a level, ``current_mA: saturation``, needs
        ``"recruitment"`` whatever the kind).
    needs_reason, needs_hint : str
        The error when something it needs is missing says "<step> <needs_reason>, but no earlier
        step identifies <what>...", then ``needs_hint`` (what to do instead).
    fit : callable, optional
        ``fit(identification, samples) -> list of FitResult``, right after the step ran
        (:class:`fesrun.identify.procedure.Identification`, its
        :class:`~fesrun.identify.procedure.StepSamples`).
    metrics : callable, optional
        ``metrics(record, plan, calibration, earlier) -> dict``: a trial's figures of the step
        (``earlier``: the metrics of the steps before it, by step name).
    figures : tuple of StepFigure
    metric_names : tuple of str
        The figures its ``metrics`` always give, by name (what a study file may compare).
    closed_loop : bool
        A controller decides its current (the plan's ``reference`` says what to follow).
    by_hand : bool
        Its holds hold the relaxed leg for a drop and its releases drop it (the pendulum): the
        rig's :meth:`~fesrun.rig.interfaces.Fixture.hold` and ``let_go``, not ``lock`` and ``release``.
    """

    name: str
    source: str
    summary: str
    keys: tuple[Key, ...]
    phases: tuple[str, ...]
    compile: Callable[[dict, "PlanBuilder", "PlanContext", bool], dict]
    experiments: frozenset = frozenset({IDENTIFY})
    check: Callable[["Document", tuple, dict], None] | None = None
    check_in_protocol: Callable[["Document", "Step", list], None] | None = None
    provides: frozenset = frozenset()
    needs: Callable[[dict], set] | None = None
    needs_reason: str = "needs what earlier steps identify"
    needs_hint: str = ""
    fit: Callable[[Any, Any], list] | None = None
    metrics: Callable[["StepRecord", "StepPlan", Any, dict], dict] | None = None
    figures: tuple[StepFigure, ...] = ()
    metric_names: tuple[str, ...] = ()
    closed_loop: bool = False
    by_hand: bool = False


def fail(doc: "Document", where: tuple, key: str, message: str, sub: tuple = ()) -> None:
    """Raise the protocol file's error (``file:line``) for setting ``key`` of the step at ``where``."""
    from ..io.yamlio import format_path
    at = where + (key,) + tuple(sub)
    doc.fail(at, f"{format_path(at)}: {message}")


def check_not_longer(doc: "Document", where: tuple, p: dict, part: str, whole: str) -> None:
    """Fail (``file:line``) where duration setting ``part`` is longer than setting ``whole`` of the same step."""
    if p[part] > p[whole]:
        fail(doc, where, part, f"{part} = {p[part]:g} is longer than {whole} = {p[whole]:g}")


def duration_key(name: str, default, help_: str, lo: float = 0.0, lo_open: bool = True, hi: float = 3600.0,
                 required: bool = False) -> Key:
    """Return a duration setting in s (``*_s``: the schema checks it is a whole number of samples)."""
    return Key(name, "number", required=required, default=default, lo=lo, lo_open=lo_open, hi=hi, help=help_)


KNEE_RANGE = dict(lo=-5.0, hi=120.0)     # anatomical knee angles a protocol may name, deg
LEVELS = ("saturation", "threshold")     # currents a step may name instead of a number


def named_level(kind: StepKind, params: dict) -> tuple[str, str] | None:
    """Return ``(setting, level)`` where a step's current setting names a level (``saturation``), else None."""
    for key in kind.keys:
        value = params.get(key.name)
        if key.choices == LEVELS and isinstance(value, str):
            return key.name, value
    return None
