"""What every figure of a session uses: the session's fits and samples, and the drawing conventions.

Read a recorded step (:class:`fesrun.io.store.StepData`: its columns and attributes) and the
session's fits the way the fits made them, and draw in one style: :data:`WIDTH_IN` wide figures
at :data:`DPI`, measured data in :data:`MEASURED`, the fitted model in :data:`MODEL`, references
in :data:`DESIRED`, currents in :data:`CURRENT`, the source's alternative methods in
:data:`ALTERNATIVE`. Each step kind draws its own figures with these (its module under
:mod:`fesrun.protocol.steps`); :mod:`fesrun.analysis.figures` saves them.

matplotlib is imported by :func:`new_figure`, so that reading this module costs nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..identify.response import knee_from_groups
from .metrics import rms as rms_of
from ..io.store import SessionData, StepData
from ..models import FatigueParams, LegParams, normalized_stimulation
from ..models.fatigue import activation_and_fitness

if TYPE_CHECKING:
    from matplotlib.figure import Figure

DPI = 150
WIDTH_IN = 8.0
CONTROLLER_LABELS = {"pd": "PD", "pid": "PID", "fc": "FC", "nmpc": "NMPC", "switching": "switching", "dca": "DCA"}
MEASURED, DESIRED, MODEL, CURRENT, ALTERNATIVE = "C0", "black", "C3", "C2", "0.45"


# --- what a session holds ---------------------------------------------------------------------

def session_fit(session: SessionData, group: str, step: StepData | None = None) -> dict | None:
    """Return the fit in force for ``group`` (else its pass-1 fit), if it used ``step`` (when given)."""
    for name in (group, f"pass1_{group}"):
        fit = session.fits.get(name)
        if fit is not None and (step is None or step.group in fit.get("steps", [step.group])):
            return fit
    return None


def fitted_params(session: SessionData, *groups: str) -> dict | None:
    """Return the parameters of every fit of ``groups`` merged, or None if one is missing."""
    out: dict = {}
    for group in groups:
        fit = session_fit(session, group)
        if fit is None:
            return None
        out.update(fit["params"])
    return out


def col(step: StepData, name: str) -> np.ndarray:
    return np.asarray(step.columns[name], dtype=float)


def step_time(step: StepData) -> np.ndarray:
    """Return the step's sample times from its first sample, s."""
    t = col(step, "t_s")
    return t - t[0] if t.size else t


def mask(step: StepData, *phases: str) -> np.ndarray:
    """Return the step's samples in any of ``phases`` (none for a phase the step does not have)."""
    names = list(step.attrs.get("phase_names", []))
    codes = [names.index(p) for p in phases if p in names]
    return np.isin(np.asarray(step.columns["phase"]), codes)


def segments(step: StepData, *phases: str) -> list[np.ndarray]:
    """Return the sample indices of each segment (train, hold, drop) within ``phases``, in order."""
    inside = mask(step, *phases)
    segment = np.asarray(step.columns["segment"])
    return [np.flatnonzero(inside & (segment == i)) for i in np.unique(segment[inside]) if i >= 0]


def last_s(t: np.ndarray, idx: np.ndarray, seconds: float) -> np.ndarray:
    """Return the indices of ``idx`` within its last ``seconds``."""
    return idx[t[idx] > t[idx[-1]] - seconds + 1e-9]


def complete(step: StepData, idx: np.ndarray, duration_s: float) -> bool:
    """True when a segment holds its whole planned duration (the last one of an aborted step may not)."""
    rate = float(step.attrs.get("sample_rate_Hz", 100.0))
    return idx.size >= max(2, round(duration_s * rate) - 1)


def steps_of_kind(session: SessionData, kind: str) -> list[StepData]:
    return [s for s in session.steps.values() if s.attrs.get("kind") == kind and s.columns["t_s"].size > 1]


@dataclass
class Muscle:
    """The fitted recruitment, activation and (if identified) fatigue of a session."""

    threshold_mA: float
    saturation_mA: float
    Ta: float | None
    fatigue: FatigueParams | None

    def u(self, current_mA) -> np.ndarray:
        return normalized_stimulation(np.asarray(current_mA, float), self.threshold_mA, self.saturation_mA)


def muscle(session: SessionData) -> Muscle | None:
    rec = fitted_params(session, "recruitment")
    if rec is None:
        return None
    act, fat = fitted_params(session, "activation"), fitted_params(session, "fatigue")
    return Muscle(rec["threshold_mA"], rec["saturation_mA"], act["Ta"] if act else None,
                   FatigueParams(fat["T_f"], fat["T_r"], fat["mu_min"]) if fat else None)


def activation_fitness(session: SessionData) -> dict[str, tuple[np.ndarray, np.ndarray]] | None:
    """Return each step's activation and fitness by the fitted model, integrated from the session's start.

    The session's timeline as the fits build it (``Identification.timeline``): every step's samples
    in order, with a zero-current sample after each (stimulation is off between steps).
    """
    m = muscle(session)
    if m is None or m.Ta is None or m.fatigue is None:
        return None
    times, currents, spans, n = [], [], {}, 0
    for group, step in session.steps.items():
        t = col(step, "t_s")
        if t.size == 0:
            continue
        dt = t[1] - t[0] if t.size > 1 else 0.01
        times += [t, [t[-1] + dt]]
        currents += [col(step, "applied_mA"), [0.0]]
        spans[group] = (n, n + t.size)
        n += t.size + 1
    a, mu = activation_and_fitness(np.concatenate(times), np.concatenate(currents), m.threshold_mA,
                                   m.saturation_mA, m.Ta, m.fatigue)
    return {group: (a[lo:hi], mu[lo:hi]) for group, (lo, hi) in spans.items()}


def fitted_leg(session: SessionData) -> LegParams | None:
    """Return the fitted leg (Tests 1-5, with fatigue if identified), or None if a group is missing."""
    passive = fitted_params(session, "passive")
    rest = fitted_params(session, "pendulum", "torque_length", "torque_velocity", "activation")
    if passive is None or rest is None:
        return None
    knee = knee_from_groups(passive, rest["alpha"], rest["d2"], rest, rest["c3"])
    m = muscle(session)
    return LegParams(knee=knee, Ta=rest["Ta"], fatigue=m.fatigue if m else None)


# --- drawing helpers --------------------------------------------------------------------------

def new_figure(height_in: float) -> "Figure":
    """Return an empty figure, :data:`WIDTH_IN` wide and ``height_in`` high, on an Agg canvas (no pyplot)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(WIDTH_IN, height_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def context(session: SessionData) -> str:
    """Return who, which controller, which protocol and when, for a figure's title."""
    a = session.attrs
    parts = [f"subject {a.get('subject_id', '?')}"]
    if a.get("controller"):
        parts.append(f"{CONTROLLER_LABELS.get(a['controller'], a['controller'])} controller")
    parts.append(f"protocol {a.get('protocol_name', '?')}")
    start = str(a.get("start_time", ""))[:16].replace("T", " ")
    if start:
        parts.append(f"{start} UTC")
    if a.get("status") != "complete":
        parts.append(str(a.get("status", "?")).upper())
    return " \u00b7 ".join(parts)


def title(fig: "Figure", what: str, session: SessionData) -> None:
    fig.suptitle(f"{what}\n{context(session)}", fontsize=11)


def legend(ax, **kwargs) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, framealpha=0.9, **kwargs)


def legend_columns(labels: list[str], most: int) -> int:
    """Return the most columns (up to ``most``) whose widest row of 8 pt entries fits the figure's width."""
    width = [0.55 + 0.062 * len(label) for label in labels]          # inches: handle + gap, text
    for ncols in range(min(most, len(labels)), 1, -1):
        rows = [width[i:i + ncols] for i in range(0, len(width), ncols)]
        columns = [max(row[c] for row in rows if c < len(row)) for c in range(ncols)]
        if sum(columns) <= WIDTH_IN - 0.4:
            return ncols
    return 1


def figure_legend(fig: "Figure", ncols: int = 3) -> None:
    """One legend for every panel, below them (it can't cover a curve)."""
    seen: dict = {}
    for ax in fig.axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(label, handle)
    if seen:
        fig.legend(list(seen.values()), list(seen), loc="outside lower center",
                   ncols=legend_columns(list(seen), ncols), fontsize=8, frameon=False)


def rms(a, b) -> float:
    """Return the RMS difference of ``a`` and ``b``."""
    return rms_of(np.asarray(a, float) - np.asarray(b, float))


def step_metrics(session: SessionData, step: StepData) -> dict:
    metrics = session.attrs.get("metrics") or {}
    return (metrics.get("steps") or {}).get(step.group, {})
