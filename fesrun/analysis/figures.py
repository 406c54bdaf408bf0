"""Figures of a subject's sessions, drawn as the source draws them (chapters 2-4).

Every figure is drawn from what a session file holds: its steps' samples, its ``/fits`` and its
attributes. Nothing is run again on a rig; the model curves are the fitted model evaluated or
simulated (:mod:`fesrun.identify.response`), as the fits did. A session with a step missing, or cut
short, simply has fewer figures.

Identification sessions (one figure per step of that kind)::

    threshold-ramp   Test 1: torque and current over time, train torques vs current, recruitment (Fig. 2.3)
    push-pull        Test 2: relaxed hold torques vs angle, passive + gravity fit (Fig. 2.4)
    torque-length    Test 3: plateau torques vs angle, torque-length parabola (Fig. 2.5)
    activation       Test 3: a contraction's normalised torque, first-order response (Fig. 2.6)
    pendulum         Test 4: free swings and the fitted model's swings (Fig. 2.7)
    sinusoid         Test 5: measured angle and the model's prediction (Fig. 2.8)
    fatigue-record   3.4.1: torque of the potentiation, fatigue and recovery phases (Fig. 3.3)
    fatigue-fit      3.4.1: normalised torque and the fitted fitness, fatigue and recovery (Fig. 3.4)

Trial sessions::

    tracking / regulation   desired and measured angle, applied current (Figs. 3.5, 3.6, 4.2-4.4)
    fitness                 the controller's fitness estimate (Fig. 3.7)
    contractions            contraction before / regulation / contraction after, normalised (Fig. 4.5)

A subject with several trials of one protocol also gets comparisons (the source's Figs. 3.7 and
4.5 put two controllers side by side): ``<subject>_<protocol>_fitness-comparison`` and
``<subject>_<protocol>_contractions-comparison``.

Figures are :class:`matplotlib.figure.Figure` objects on an Agg canvas (no pyplot, no global
state), saved as PNG (:data:`DPI`) and PDF, :data:`WIDTH_IN` wide and :data:`HEIGHTS_IN` high.
:func:`subject_figures` and :func:`session_figures` write files; :func:`draw_session_figures`
returns a session's figures by name without writing them.
"""

from __future__ import annotations

import math
import re
import warnings
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..identify.joint import activation_and_fitness
from ..identify.passive import static_torque
from ..identify.response import knee_angle_response, knee_from_groups
from .metrics import contraction_torque, normalized_torque_time_integral, peak_torque
from ..models import FatigueParams, LegParams, activation_response, normalized_stimulation
from ..io.store import SessionData, StepData, list_sessions, open_session

DPI = 150
WIDTH_IN = 8.0
# Height in inches of each figure (by the name's first part: "regulation-02_x" is a "regulation").
HEIGHTS_IN = {
    "threshold-ramp": 7.5, "push-pull": 4.8, "torque-length": 4.8, "activation": 4.8, "pendulum": 4.8,
    "sinusoid": 6.0, "fatigue-record": 4.2, "fatigue-fit": 4.5, "tracking": 6.0, "regulation": 6.0,
    "fitness": 4.2, "contractions": 6.5, "fitness-comparison": 4.5, "contractions-comparison": 4.5,
}
CONTROLLER_LABELS = {"pd": "PD", "pid": "PID", "fc": "FC", "nmpc": "NMPC"}
MEASURED, DESIRED, MODEL, CURRENT, ALTERNATIVE = "C0", "black", "C3", "C2", "0.45"


class FigureWarning(UserWarning):
    """A figure could not be drawn from a session (the others still are)."""


# --- what a session holds ---------------------------------------------------------------------

def _fit(session: SessionData, group: str, step: StepData | None = None) -> dict | None:
    """Return the fit in force for ``group`` (else its pass-1 fit), if it used ``step`` (when given)."""
    for name in (group, f"pass1_{group}"):
        fit = session.fits.get(name)
        if fit is not None and (step is None or step.group in fit.get("steps", [step.group])):
            return fit
    return None


def _params(session: SessionData, *groups: str) -> dict | None:
    """Return the parameters of every fit of ``groups`` merged, or None if one is missing."""
    out: dict = {}
    for group in groups:
        fit = _fit(session, group)
        if fit is None:
            return None
        out.update(fit["params"])
    return out


def _col(step: StepData, name: str) -> np.ndarray:
    return np.asarray(step.columns[name], dtype=float)


def _t(step: StepData) -> np.ndarray:
    """Return the step's sample times from its first sample, s."""
    t = _col(step, "t_s")
    return t - t[0] if t.size else t


def _mask(step: StepData, *phases: str) -> np.ndarray:
    """Return the step's samples in any of ``phases`` (none for a phase the step does not have)."""
    names = list(step.attrs.get("phase_names", []))
    codes = [names.index(p) for p in phases if p in names]
    return np.isin(np.asarray(step.columns["phase"]), codes)


def _segments(step: StepData, *phases: str) -> list[np.ndarray]:
    """Return the sample indices of each segment (train, hold, drop) within ``phases``, in order."""
    inside = _mask(step, *phases)
    segment = np.asarray(step.columns["segment"])
    return [np.flatnonzero(inside & (segment == i)) for i in np.unique(segment[inside]) if i >= 0]


def _last_s(t: np.ndarray, idx: np.ndarray, seconds: float) -> np.ndarray:
    """Return the indices of ``idx`` within its last ``seconds``."""
    return idx[t[idx] > t[idx[-1]] - seconds + 1e-9]


def _complete(step: StepData, idx: np.ndarray, duration_s: float) -> bool:
    """True when a segment holds its whole planned duration (the last one of an aborted step may not)."""
    rate = float(step.attrs.get("sample_rate_Hz", 100.0))
    return idx.size >= max(2, round(duration_s * rate) - 1)


def _steps(session: SessionData, kind: str) -> list[StepData]:
    return [s for s in session.steps.values() if s.attrs.get("kind") == kind and s.columns["t_s"].size > 1]


@dataclass
class _Muscle:
    """The fitted recruitment, activation and (if identified) fatigue of a session."""

    threshold_mA: float
    saturation_mA: float
    Ta: float | None
    fatigue: FatigueParams | None

    def u(self, current_mA) -> np.ndarray:
        return normalized_stimulation(np.asarray(current_mA, float), self.threshold_mA, self.saturation_mA)


def _muscle(session: SessionData) -> _Muscle | None:
    rec = _params(session, "recruitment")
    if rec is None:
        return None
    act, fat = _params(session, "activation"), _params(session, "fatigue")
    return _Muscle(rec["threshold_mA"], rec["saturation_mA"], act["Ta"] if act else None,
                   FatigueParams(fat["T_f"], fat["T_r"], fat["mu_min"]) if fat else None)


def _activation_fitness(session: SessionData) -> dict[str, tuple[np.ndarray, np.ndarray]] | None:
    """Return each step's activation and fitness by the fitted model, integrated from the session's start.

    The session's timeline as the fits build it (``Identification.timeline``): every step's samples
    in order, with a zero-current sample after each (stimulation is off between steps).
    """
    m = _muscle(session)
    if m is None or m.Ta is None or m.fatigue is None:
        return None
    times, currents, spans, n = [], [], {}, 0
    for group, step in session.steps.items():
        t = _col(step, "t_s")
        if t.size == 0:
            continue
        dt = t[1] - t[0] if t.size > 1 else 0.01
        times += [t, [t[-1] + dt]]
        currents += [_col(step, "applied_mA"), [0.0]]
        spans[group] = (n, n + t.size)
        n += t.size + 1
    a, mu = activation_and_fitness(np.concatenate(times), np.concatenate(currents), m.threshold_mA,
                                   m.saturation_mA, m.Ta, m.fatigue)
    return {group: (a[lo:hi], mu[lo:hi]) for group, (lo, hi) in spans.items()}


def _leg(session: SessionData) -> LegParams | None:
    """Return the fitted leg (Tests 1-5, with fatigue if identified), or None if a group is missing."""
    passive = _params(session, "passive")
    rest = _params(session, "pendulum", "torque_length", "torque_velocity", "activation")
    if passive is None or rest is None:
        return None
    knee = knee_from_groups(passive, rest["alpha"], rest["d2"], rest, rest["c3"])
    m = _muscle(session)
    return LegParams(knee=knee, Ta=rest["Ta"], fatigue=m.fatigue if m else None)


# --- drawing helpers --------------------------------------------------------------------------

def _figure(name: str) -> Figure:
    fig = Figure(figsize=(WIDTH_IN, HEIGHTS_IN[name]), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _context(session: SessionData) -> str:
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


def _title(fig: Figure, what: str, session: SessionData) -> None:
    fig.suptitle(f"{what}\n{_context(session)}", fontsize=11)


def _legend(ax, **kwargs) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, framealpha=0.9, **kwargs)


def _legend_columns(labels: list[str], most: int) -> int:
    """Return the most columns (up to ``most``) whose widest row of 8 pt entries fits the figure's width."""
    width = [0.55 + 0.062 * len(label) for label in labels]          # inches: handle + gap, text
    for ncols in range(min(most, len(labels)), 1, -1):
        rows = [width[i:i + ncols] for i in range(0, len(width), ncols)]
        columns = [max(row[c] for row in rows if c < len(row)) for c in range(ncols)]
        if sum(columns) <= WIDTH_IN - 0.4:
            return ncols
    return 1


def _figure_legend(fig: Figure, ncols: int = 3) -> None:
    """One legend for every panel, below them (it can't cover a curve)."""
    seen: dict = {}
    for ax in fig.axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(label, handle)
    if seen:
        fig.legend(list(seen.values()), list(seen), loc="outside lower center",
                   ncols=_legend_columns(list(seen), ncols), fontsize=8, frameon=False)


def _rms(a, b) -> float:
    d = np.asarray(a, float) - np.asarray(b, float)
    return float(np.sqrt(np.mean(d * d))) if d.size else math.nan


def _step_metrics(session: SessionData, step: StepData) -> dict:
    metrics = session.attrs.get("metrics") or {}
    return (metrics.get("steps") or {}).get(step.group, {})


# --- identification figures -------------------------------------------------------------------

def _train_torques(step: StepData) -> tuple[np.ndarray, np.ndarray, np.ndarray, list, float]:
    """Return each complete train's current (mA), torque above baseline (N m), time (s) and window; the baseline."""
    t, torque, current = _t(step), _col(step, "torque_Nm"), _col(step, "applied_mA")
    s = step.attrs["settings"]
    lead = np.flatnonzero(_mask(step, "lead"))
    lead = lead[t[lead] >= t[lead[0]] + 1.0] if lead.size else lead
    baseline = float(np.mean(torque[lead])) if lead.size else 0.0
    windows = [_last_s(t, idx, s["average_last_s"]) for idx in _segments(step, "train")
               if _complete(step, idx, s["train_s"])]
    currents = np.array([np.mean(current[w]) for w in windows])
    torques = np.array([np.mean(torque[w]) - baseline for w in windows])
    times = np.array([np.mean(t[w]) for w in windows])
    return currents, torques, times, windows, baseline


def threshold_ramp_figure(session: SessionData, step: StepData) -> Figure | None:
    r"""Test 1 (Fig. 2.3): the ramp's torque and current over time; train torque vs current with the fit.

    The fitted curve is :math:`F\,u(I)` (eq. 2.7) with the threshold and saturation marked, and the
    source's 3-sigma / 1 % rule values. After pass 2 the curve is the unfatigued muscle's, and the
    model's train torques with the session's fatigue (:math:`F a \mu`) are drawn as well.
    """
    t, torque = _t(step), _col(step, "torque_Nm")
    currents, torques, times, windows, baseline = _train_torques(step)
    fig = _figure("threshold-ramp")
    axes = fig.subplot_mosaic([["torque"], ["current"], ["curve"]], height_ratios=[1.0, 0.6, 1.6])
    ax = axes["torque"]
    ax.plot(t, torque - baseline, color=MEASURED, lw=0.8, label="torque above baseline")
    ax.plot(times, torques, "o", color="C1", ms=4,
            label=f"train torque (mean of its last {step.attrs['settings']['average_last_s']:g} s)")
    ax.set_ylabel("torque (N m)")
    ax.set_title("(a) torque and current over time", fontsize=9, loc="left")
    _legend(ax, loc="upper left")
    axes["current"].sharex(ax)
    axes["current"].plot(t, _col(step, "applied_mA"), color=CURRENT, lw=0.8)
    axes["current"].set_ylabel("current (mA)")
    axes["current"].set_xlabel("time in step (s)")
    ax.tick_params(labelbottom=False)

    ax = axes["curve"]
    ax.set_title("(b) train torque vs current", fontsize=9, loc="left")
    ax.plot(currents, torques, "o", color=MEASURED, ms=5, label="measured train torque")
    fit = _fit(session, "recruitment", step)
    if fit is not None and currents.size:
        th, sat = fit["params"]["threshold_mA"], fit["params"]["saturation_mA"]
        peak = fit["extra"].get("peak_torque_Nm", np.nan)
        grid = np.linspace(0.0, max(currents.max(), sat) * 1.03, 300)
        pass2 = str(fit.get("method", "")).startswith("pass 2")
        ax.plot(grid, peak * normalized_stimulation(grid, th, sat), color=MODEL,
                label=f"fitted F u(I), F = {peak:.1f} N m" + (" (unfatigued)" if pass2 else ""))
        model = _activation_fitness(session) if pass2 else None
        if model is not None and step.group in model:
            a, mu = model[step.group]
            ax.plot(currents, [peak * np.mean(a[w] * mu[w]) for w in windows], "x", color=MODEL, ms=6,
                    label="model with fatigue, F a \u03bc")
        ax.axvline(th, color=MODEL, ls="--", lw=1, label=f"threshold {th:.1f} mA")
        ax.axvline(sat, color=MODEL, ls="-.", lw=1, label=f"saturation {sat:.1f} mA")
        rule = [v for v in (fit["extra"].get("threshold_rule_mA"), fit["extra"].get("saturation_rule_mA"))
                if v is not None]
        for i, value in enumerate(rule):
            label = "3\u03c3 / 1 % rule: " + " / ".join(f"{v:g}" for v in rule) + " mA"
            ax.axvline(value, color=ALTERNATIVE, ls=":", lw=1, label=label if i == 0 else None)
    ax.set_xlabel("current (mA)")
    ax.set_ylabel("torque above baseline (N m)")
    _legend(ax, loc="upper left")
    _title(fig, "Threshold and saturation \u2014 Test 1 current ramp (cf. Fig. 2.3)", session)
    return fig


def push_pull_figure(session: SessionData, step: StepData) -> Figure | None:
    """Test 2 (Fig. 2.4): the relaxed leg's torque at each held angle and the fitted passive + gravity torque."""
    knee, torque = _col(step, "knee_deg"), _col(step, "torque_Nm")
    holds = _segments(step, "hold")
    if not holds:
        return None
    angles = np.array([np.mean(knee[i]) for i in holds])
    means = np.array([np.mean(torque[i]) for i in holds])
    spread = np.array([np.std(torque[i]) for i in holds])
    fig = _figure("push-pull")
    ax = fig.add_subplot()
    ax.errorbar(angles, means, yerr=spread, fmt="o", color=MEASURED, ms=5, capsize=3,
                label="measured hold (mean \u00b1 SD)")
    fit = _fit(session, "passive", step)
    if fit is not None:
        grid = np.radians(np.linspace(angles.min(), angles.max(), 400))   # beyond, the exponentials explode
        ax.plot(np.degrees(grid), static_torque(grid, **fit["params"]), color=MODEL,
                label=f"fitted passive + gravity (eq. 2.2), RMS {fit['rms']:.3g} N m")
    ax.axhline(0.0, color="0.7", lw=0.8)
    ax.set_xlabel("knee angle \u03c6 (deg, 0 = full extension)")
    ax.set_ylabel("relaxed torque (N m, extension +)")
    _legend(ax, loc="best")
    _title(fig, "Passive and gravity torque \u2014 Test 2 push/pull holds (cf. Fig. 2.4)", session)
    return fig


def _contractions(step: StepData) -> list[tuple[np.ndarray, np.ndarray, float, float]]:
    """Return each complete contraction's indices (baseline to rest), train mask, angle (deg) and baseline (N m)."""
    knee, torque = _col(step, "knee_deg"), _col(step, "torque_Nm")
    s = step.attrs["settings"]
    out = []
    for idx in _segments(step, "baseline", "train", "rest"):
        train = _mask(step, "train")[idx]
        base = idx[_mask(step, "baseline")[idx]]
        if base.size == 0 or not _complete(step, idx[train], s["train_s"]):
            continue
        out.append((idx, train, float(np.mean(knee[idx[train]])), float(np.mean(torque[base]))))
    return out


def torque_length_figure(session: SessionData, step: StepData) -> Figure | None:
    """Test 3 (Fig. 2.5): plateau torque of each contraction vs angle and the fitted parabola (eq. 2.4)."""
    t, torque = _t(step), _col(step, "torque_Nm")
    parts = _contractions(step)
    fit = _fit(session, "torque_length", step)
    if not parts and fit is None:
        return None
    fig = _figure("torque-length")
    ax = fig.add_subplot()
    last = step.attrs["settings"]["average_last_s"]
    if parts:
        angles = [angle for _, _, angle, _ in parts]
        plateaus = [np.mean(torque[_last_s(t, idx[train], last)]) - base for idx, train, _, base in parts]
        ax.plot(angles, plateaus, "o", mfc="none", color=MEASURED, ms=7, label="measured plateau torque")
    if fit is not None:
        phi = np.asarray(fit["extra"]["knee_rad"], float)
        pass2 = str(fit.get("method", "")).startswith("pass 2")
        ax.plot(np.degrees(phi), fit["extra"]["torque_Nm"], "o", color=MODEL, ms=5,
                label="full-activation torque fitted" + (" (fatigue removed)" if pass2 else ""))
        grid = np.linspace(max(phi.min() - 0.1, -0.09), phi.max() + 0.1, 300)
        c = fit["params"]
        ax.plot(np.degrees(grid), (c["c2"] * grid + c["c1"]) * grid + c["c0"], color=MODEL,
                label=f"fitted \u03c8_l (eq. 2.4), RMS {fit['rms']:.3g} N m")
    ax.set_xlabel("knee angle \u03c6 (deg, 0 = full extension)")
    ax.set_ylabel("active torque at saturation (N m)")
    _legend(ax, loc="best")
    _title(fig, "Torque-length relationship \u2014 Test 3 isometric contractions (cf. Fig. 2.5)", session)
    return fig


def activation_figure(session: SessionData, step: StepData) -> Figure | None:
    """Test 3 (Fig. 2.6): the strongest contraction's torque, normalised, and the first-order response (eq. 2.6).

    The response is eq. 2.6 driven by the applied current through the fitted recruitment, with the
    fitted :math:`T_a`; the torque is normalised by its least-squares amplitude, as the fit does.
    """
    t, torque, current = _t(step), _col(step, "torque_Nm"), _col(step, "applied_mA")
    parts = _contractions(step)
    m = _muscle(session)
    if not parts:
        return None
    idx, train, angle, base = max(parts, key=lambda p: np.mean(torque[p[0][p[1]]]) - p[3])
    y = torque[idx] - base
    tt = t[idx] - t[idx[0]]
    fig = _figure("activation")
    ax = fig.add_subplot()
    end = tt[train][-1] + min(2.0, tt[-1] - tt[train][-1])
    show = tt <= end
    act = _params(session, "activation")
    level = f"{np.max(current[idx]):.1f} mA" + (f", u = {np.max(m.u(current[idx])):.2f}" if m is not None else "")
    ax.axvspan(tt[train][0], tt[train][-1], color="0.92", label=f"stimulation ({level})")
    if m is not None and act is not None:
        dt = np.diff(t[idx], append=t[idx][-1] + (t[idx][-1] - t[idx][-2]))
        a, _ = activation_response(m.u(current[idx]), dt, act["Ta"])
        K = float(a @ y / (a @ a)) if a @ a > 0 else math.nan
        ax.plot(tt[show], y[show] / K, color=MEASURED, lw=1, label=f"measured torque / {K:.1f} N m")
        ax.plot(tt[show], a[show], color=MODEL, ls="--",
                label=f"first-order response, Ta = {act['Ta']:.3f} s (RMS {_rms(y / K, a):.3f})")
    else:
        plateau = float(np.mean(y[train][-max(2, int(train.sum() // 2)):]))
        ax.plot(tt[show], y[show] / plateau, color=MEASURED, lw=1, label=f"measured torque / {plateau:.1f} N m")
    ax.set_xlabel("time from the baseline's start (s)")
    ax.set_ylabel("normalised torque \u2248 activation")
    _figure_legend(fig)
    _title(fig, f"Muscle activation \u2014 Test 3 contraction at {angle:.0f} deg (cf. Fig. 2.6)", session)
    return fig


MAX_DROPS = 4


def pendulum_figure(session: SessionData, step: StepData) -> Figure | None:
    """Test 4 (Fig. 2.7): each free swing and the fitted model's swing from the same release.

    The model is the fit's: Test 2's passive and gravity torque with the fitted inertia and
    damping, simulated from the measured release angle at rest (:func:`fit_pendulum`).
    """
    t, knee = _col(step, "t_s"), _col(step, "knee_deg")
    drops = [i for i in _segments(step, "swing") if i.size > 1]
    if not drops:
        return None
    passive, pend = _params(session, "passive"), _fit(session, "pendulum", step)
    leg = None
    if passive is not None and pend is not None:
        leg = LegParams(knee=knee_from_groups(passive, pend["params"]["alpha"], pend["params"]["d2"]), Ta=1.0,
                        fatigue=None)
    fig = _figure("pendulum")
    ax = fig.add_subplot()
    for k, idx in enumerate(drops[:MAX_DROPS]):
        tt = t[idx] - t[idx[0]]
        ax.plot(tt, knee[idx], color=f"C{k}", lw=1.8, label=f"drop {k + 1}, measured")
        if leg is not None:
            model = np.degrees(knee_angle_response(leg, t[idx], np.zeros(idx.size), math.radians(knee[idx[0]])))
            ax.plot(tt, model, color="black", ls=(0, (3 + 2 * k, 2)), lw=0.9,
                    label=f"drop {k + 1}, model (RMS {_rms(model, knee[idx]):.2f} deg)")
    ax.set_xlabel("time from release (s)")
    ax.set_ylabel("knee angle \u03c6 (deg, 0 = full extension)")
    _figure_legend(fig, ncols=2)
    what = "Inertia and damping \u2014 Test 4 pendulum"
    if len(drops) > MAX_DROPS:
        what += f", drops 1-{MAX_DROPS} of {len(drops)}"
    if leg is not None:
        what += f": \u03b1 = {pend['params']['alpha']:.3g} 1/(kg m\u00b2), d2 = {pend['params']['d2']:.3g} N m s/rad"
    _title(fig, what + " (cf. Fig. 2.7)", session)
    return fig


def _sinusoid_prediction(session: SessionData, step: StepData, stim: np.ndarray) -> np.ndarray | None:
    """Return the fitted model's knee angle (deg) over the stimulated samples, as Test 5's fit simulates it."""
    leg, m = _leg(session), _muscle(session)
    if leg is None or m is None:
        return None
    t, phi = _col(step, "t_s"), np.radians(_col(step, "knee_deg"))
    settle = np.flatnonzero(_mask(step, "settle"))
    last = settle[t[settle] > t[settle[-1]] - 0.5] if settle.size else settle
    rate = float(np.polyfit(t[last], phi[last], 1)[0]) if last.size > 3 else 0.0
    mu0 = 1.0
    model = _activation_fitness(session) if leg.fatigue is not None else None
    if model is not None and step.group in model:
        mu0 = float(model[step.group][1][stim][0])
    idx = np.flatnonzero(stim)
    return np.degrees(knee_angle_response(leg, t[idx], m.u(_col(step, "applied_mA")[idx]), phi[idx[0]], rate,
                                          0.0, mu0))


def sinusoid_figure(session: SessionData, step: StepData) -> Figure | None:
    """Test 5 (Fig. 2.8): the free leg's angle under sinusoidal stimulation and the fitted model's prediction."""
    stim = _mask(step, "stimulate")
    if stim.sum() < 10:
        return None
    t, knee = _col(step, "t_s"), _col(step, "knee_deg")
    tt = t[stim] - t[stim][0]
    fig = _figure("sinusoid")
    axes = fig.subplot_mosaic([["angle"], ["current"]], height_ratios=[2.0, 1.0], sharex=True)
    ax = axes["angle"]
    ax.plot(tt, knee[stim], color=MEASURED, label="measured")
    predicted = _sinusoid_prediction(session, step, stim)
    if predicted is not None:
        ax.plot(tt, predicted, color=MODEL, ls="--",
                label=f"model prediction (RMS {_rms(predicted, knee[stim]):.2f} deg)")
    ax.set_ylabel("knee angle \u03c6 (deg, 0 = full extension)")
    axes["current"].plot(tt, _col(step, "applied_mA")[stim], color=CURRENT, label="applied current")
    axes["current"].set_ylabel("current (mA)")
    axes["current"].set_xlabel("time from the stimulation's start (s)")
    ax.tick_params(labelbottom=False)
    fit = _fit(session, "torque_velocity", step)
    extra = f", c3 = {fit['params']['c3']:.3g} s/rad" if fit is not None else ""
    _figure_legend(fig)
    _title(fig, f"Torque-velocity \u2014 Test 5 sinusoidal stimulation{extra} (cf. Fig. 2.8)", session)
    return fig


def _fatigue_baseline(step: StepData) -> float:
    t, torque = _t(step), _col(step, "torque_Nm")
    settle = np.flatnonzero(_mask(step, "settle"))
    return float(np.mean(torque[_last_s(t, settle, 1.0)])) if settle.size else 0.0


def fatigue_record_figure(session: SessionData, step: StepData) -> Figure | None:
    """3.4.1 (Fig. 3.3): the torque of the potentiation, fatigue and recovery phases, one panel each."""
    t, active = _t(step), _col(step, "torque_Nm") - _fatigue_baseline(step)
    phases = [("potentiation", ("potentiation_train", "potentiation_rest")), ("fatigue", ("fatigue_train",)),
              ("recovery", ("recovery_train", "recovery_rest"))]
    present = [(label, _mask(step, *names)) for label, names in phases if _mask(step, *names).any()]
    if not present:
        return None
    fig = _figure("fatigue-record")
    axes = fig.subplots(1, len(present), sharey=True, squeeze=False)[0]
    for ax, (label, mask) in zip(axes, present):
        idx = np.flatnonzero(mask)
        ax.plot(t[idx], active[idx], color=MEASURED, lw=0.8)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("time in step (s)")
    axes[0].set_ylabel("torque above baseline (N m)")
    _title(fig, "Fatigue protocol \u2014 isometric torque at saturation (cf. Fig. 3.3)", session)
    return fig


def _fatigue_panel(ax, t, y, fat, mu, p: dict, split: dict | None, scale: float) -> None:
    """Fig. 3.4(a): the fatigue train's normalised torque, the fitted fitness, the source's split fit."""
    tf = t[fat] - t[fat[0]]
    ax.plot(tf, y[fat], color=MEASURED, lw=0.8, label="measured torque / F u")
    ax.plot(tf, mu[fat], color=MODEL, ls="--",
            label=f"fitted \u03bc: T_f = {p['T_f']:.1f} s, \u03bc_min = {p['mu_min']:.3f}")
    if split is not None and np.isfinite(scale):
        sp, ts = split["params"], tf[tf >= 1.0] - 1.0          # the split fit starts 1 s in (its rise_s)
        ax.plot(ts + 1.0, scale * (sp["mu_min"] + (1.0 - sp["mu_min"]) * np.exp(-ts / sp["T_f"])),
                color=ALTERNATIVE, ls=":",
                label=f"split fit (\u00a73.4.1): T_f = {sp['T_f']:.1f} s, \u03bc_min = {sp['mu_min']:.3f}")
    ax.set_title("(a) fatigue", fontsize=9, loc="left")
    ax.set_xlabel("time from the fatigue train's start (s)")
    ax.set_ylabel("normalised torque, fitness \u03bc")


def _recovery_panel(ax, step: StepData, t, y, t_end: float, mu, p: dict, split: dict | None, scale: float) -> None:
    """Fig. 3.4(b): each recovery train's normalised torque (last 0.5 s), the fitted fitness, the split fit."""
    rec = np.flatnonzero(_mask(step, "recovery_train", "recovery_rest"))
    trains = [_last_s(t, idx, 0.5) for idx in _segments(step, "recovery_train")]
    if trains:
        ax.plot([t[w[0]] - t_end for w in trains], [np.mean(y[w]) for w in trains], "o", color=MEASURED, ms=4,
                label="measured train torque / F u")
    if rec.size:
        ax.plot(t[rec] - t_end, mu[rec], color=MODEL, ls="--", label=f"fitted \u03bc: T_r = {p['T_r']:.1f} s")
    if split is not None and trains and np.isfinite(scale):
        sp, t0 = split["params"], t[trains[0][0]] - t_end
        tr = np.linspace(t0, t[rec[-1]] - t_end, 200)
        mu_r0 = float(split["extra"].get("mu_r0", np.nan))
        ax.plot(tr, scale * (1.0 + (mu_r0 - 1.0) * np.exp(-(tr - t0) / sp["T_r"])), color=ALTERNATIVE, ls=":",
                label=f"split fit: T_r = {sp['T_r']:.1f} s")
    ax.set_title("(b) recovery", fontsize=9, loc="left")
    ax.set_xlabel("time from the fatigue train's end (s)")


def fatigue_fit_figure(session: SessionData, step: StepData) -> Figure | None:
    r"""3.4.1 (Fig. 3.4): torque normalised by the fitted full torque, with the fitted fitness.

    The fit models the torque above baseline as :math:`F a \mu`; at the trains' current the
    activation settles at :math:`u` (eq. 2.7), so the torque over :math:`F u` reads the fitness
    :math:`\mu` directly (the source's normalised load cell data). (a) the fatigue train, (b) each
    recovery train's last 0.5 s, against :math:`\mu` of eq. 3.6 integrated over the session with
    the fitted values. The source's split fits (``alternative_fatigue``, normalised by the fatigue
    train's first plateau) are drawn on the same scale for comparison.
    """
    fit, model, m = _fit(session, "fatigue", step), _activation_fitness(session), _muscle(session)
    fat = np.flatnonzero(_mask(step, "fatigue_train"))
    if fit is None or model is None or step.group not in model or fat.size < 2:
        return None
    t, y = _t(step), _col(step, "torque_Nm") - _fatigue_baseline(step)
    u = float(m.u(np.median(_col(step, "applied_mA")[fat])))
    if not u > 0:
        return None
    full = float(fit["extra"]["peak_torque_Nm"]) * u
    ref_idx = fat[(t[fat] >= t[fat[0]] + 1.0) & (t[fat] < t[fat[0]] + 1.5)]   # the split fit's reference plateau
    scale = float(np.mean(y[ref_idx])) / full if ref_idx.size else math.nan   # its unit, in F u
    mu, p, split = model[step.group][1], fit["params"], session.fits.get("alternative_fatigue")
    fig = _figure("fatigue-fit")
    ax_f, ax_r = fig.subplots(1, 2, sharey=True)
    _fatigue_panel(ax_f, t, y / full, fat, mu, p, split, scale)
    _recovery_panel(ax_r, step, t, y / full, t[fat[-1]], mu, p, split, scale)
    for ax, where in ((ax_f, "upper right"), (ax_r, "lower right")):
        ax.set_ylim(0.0, 1.1)
        _legend(ax, loc=where)
    _title(fig, f"Fatigue and recovery \u2014 F = {full / u:.1f} N m, u = {u:.2f} (cf. Fig. 3.4)", session)
    return fig


# --- trial figures ----------------------------------------------------------------------------

def _closed_loop_kind(step: StepData) -> str:
    return "tracking" if step.attrs["settings"].get("sinusoid") else "regulation"


def _source_figure(step: StepData) -> str:
    s = step.attrs["settings"]
    if s.get("sinusoid"):
        return "Figs. 3.5-3.6"
    if s.get("disturbances"):
        return "Fig. 4.4"
    if s.get("added_mass_kg"):
        return "Fig. 4.5(b)"
    return "Fig. 4.3" if len(s.get("set_points") or []) > 2 else "Fig. 4.2"


def _draw_angle(ax, step: StepData) -> None:
    """Desired and measured angle of a closed-loop step, with its disturbance pulses marked."""
    t = _t(step)
    ax.plot(t, _col(step, "theta_ref_deg"), color=DESIRED, ls="--", lw=1.2, label="desired")
    ax.plot(t, _col(step, "theta_deg"), color=MEASURED, lw=1.0, label="measured")
    for k, pulse in enumerate(step.attrs["settings"].get("disturbances") or []):
        ax.axvspan(pulse["at_s"], pulse["at_s"] + max(pulse["duration_s"], 0.002 * max(t[-1], 1.0)), color="C3",
                   alpha=0.35, lw=0, label=f"disturbance {pulse['torque_Nm']:g} N m" if k == 0 else None)
    ax.set_ylabel("angle above rest \u03b8 (deg)")


def _metrics_text(metrics: dict) -> str:
    parts = []
    for key, label, fmt in (("rms_deg", "RMS error", "{:.2f} deg"), ("ssrms_deg", "steady-state RMS", "{:.2f} deg"),
                            ("rms_current_mA", "RMS current", "{:.1f} mA")):
        if key in metrics:
            parts.append(f"{label} {fmt.format(metrics[key])}")
    return ", ".join(parts)


def tracking_figure(session: SessionData, step: StepData) -> Figure | None:
    """Closed-loop tracking or regulation (Figs. 3.5, 3.6, 4.2, 4.3, 4.4): desired vs measured angle, current."""
    if "theta_deg" not in step.columns:
        return None
    kind = _closed_loop_kind(step)
    fig = _figure(kind)
    axes = fig.subplot_mosaic([["angle"], ["current"]], height_ratios=[2.0, 1.0], sharex=True)
    ax = axes["angle"]
    _draw_angle(ax, step)
    ax.set_title(_metrics_text(_step_metrics(session, step)), fontsize=9, loc="left")
    ax.tick_params(labelbottom=False)
    t, ax = _t(step), axes["current"]
    ax.plot(t, _col(step, "applied_mA"), color=CURRENT, lw=0.9, label="applied current")
    clamped = np.flatnonzero(np.asarray(step.columns["clamp"]) != 0)
    if clamped.size:
        ax.plot(t[clamped], _col(step, "command_mA")[clamped], "x", color="C3", ms=4,
                label=f"commanded, where clamped ({clamped.size} samples)")
    _figure_legend(fig, ncols=5)
    ax.set_ylabel("current (mA)")
    ax.set_xlabel("time in step (s)")
    s = step.attrs["settings"]
    mass = f", {s['added_mass_kg']:g} kg added" if s.get("added_mass_kg") else ""
    what = f"{kind.capitalize()}: {step.attrs.get('name', step.group)}{mass} (cf. {_source_figure(step)})"
    _title(fig, what, session)
    return fig


def fitness_figure(session: SessionData, step: StepData) -> Figure | None:
    """The controller's estimate of the muscle's fitness over a closed-loop step (Fig. 3.7)."""
    if "est_fitness" not in step.columns:
        return None
    fitness = _col(step, "est_fitness")
    fig = _figure("fitness")
    ax = fig.add_subplot()
    ax.plot(_t(step), fitness, color=MEASURED, label=f"estimated fitness (final {fitness[-1]:.3f})")
    ax.set_ylim(0.0, 1.05)
    ax.set_xlabel("time in step (s)")
    ax.set_ylabel("fitness \u03bc (1 = rested)")
    _figure_legend(fig)
    _title(fig, f"Fatigue estimate: {step.attrs.get('name', step.group)} (cf. Fig. 3.7)", session)
    return fig


def _normalised_contraction(step: StepData) -> tuple[np.ndarray, np.ndarray]:
    """Return a contraction step's times from the train's start (s) and torque above baseline (N m)."""
    train = list(step.attrs["phase_names"]).index("train")
    return contraction_torque(_col(step, "t_s"), _col(step, "torque_Nm"), np.asarray(step.columns["phase"]), train)


def _reference_contraction(session: SessionData, step: StepData) -> StepData | None:
    name = step.attrs["settings"].get("normalize_by")
    found = [s for s in session.steps.values() if s.attrs.get("name") == name and s.attrs.get("kind") == "contraction"]
    return found[0] if found else None


def contractions_figure(session: SessionData, step: StepData) -> Figure | None:
    """Fig. 4.5: (a) the reference contraction, (b) the regulation between, (c) this contraction.

    Both contractions are normalised by the reference's peak torque; (c) shades the normalised
    torque-time integral (lower = more fatigue).
    """
    ref = _reference_contraction(session, step)
    if ref is None:
        return None
    t_ref, y_ref = _normalised_contraction(ref)
    t_aft, y_aft = _normalised_contraction(step)
    peak = peak_torque(y_ref)
    if not (peak > 0) or t_aft.size < 2:
        return None
    groups = list(session.steps)
    between = [session.steps[g] for g in groups[groups.index(ref.group) + 1:groups.index(step.group)]
               if "theta_deg" in session.steps[g].columns]
    fig = _figure("contractions")
    axes = fig.subplot_mosaic([["a", "b", "b"], ["c", "c", "c"]] if between else [["a", "c", "c"]])
    ax = axes["a"]
    ax.plot(t_ref, y_ref / peak, color=MEASURED)
    ax.set_title(f"(a) {ref.attrs['name']}: peak {peak:.1f} N m", fontsize=9, loc="left")
    ax.set_ylabel("torque / reference peak")
    ax = axes["c"]
    ax.sharey(axes["a"])
    ntti = normalized_torque_time_integral(t_aft, y_aft, peak)
    ax.plot(t_aft, y_aft / peak, color=MEASURED)
    ax.fill_between(t_aft, 0.0, y_aft / peak, color=MEASURED, alpha=0.15, label=f"NT-T integral {ntti:.1f} s")
    ax.set_title(f"(c) {step.attrs['name']}, normalised by {ref.attrs['name']}'s peak", fontsize=9, loc="left")
    _legend(ax, loc="upper right")
    for key in ("a", "c"):
        axes[key].set_xlabel("time from the train's start (s)")
        axes[key].set_ylim(0.0, 1.15)
    if between:
        _draw_angle(axes["b"], between[0])
        axes["b"].set_title(f"(b) {between[0].attrs['name']}\n{_metrics_text(_step_metrics(session, between[0]))}",
                            fontsize=9, loc="left")
        axes["b"].set_xlabel("time in step (s)")
        _legend(axes["b"], loc="lower right")
    _title(fig, "Fatigue comparison \u2014 contractions before and after (cf. Fig. 4.5)", session)
    return fig


# --- comparisons across sessions --------------------------------------------------------------

def _session_label(session: SessionData) -> str:
    a = session.attrs
    return f"{CONTROLLER_LABELS.get(a.get('controller'), a.get('controller', '?'))} ({session.path.stem[:19]})"


def _comparison_title(fig: Figure, what: str, sessions: list[SessionData]) -> None:
    a = sessions[0].attrs
    fig.suptitle(f"{what}\nsubject {a.get('subject_id', '?')} \u00b7 protocol {a.get('protocol_name', '?')} "
                 f"\u00b7 {len(sessions)} trials", fontsize=11)


def fitness_comparison_figure(sessions: list[SessionData]) -> Figure | None:
    """Fig. 3.7: the fitness estimates of several trials of one protocol (first closed-loop step of each)."""
    curves = []
    for s in sessions:
        steps = [st for st in s.steps.values() if "est_fitness" in st.columns and st.columns["t_s"].size > 1]
        if steps:
            curves.append((s, steps[0]))
    if len(curves) < 2:
        return None
    fig = _figure("fitness-comparison")
    ax = fig.add_subplot()
    for k, (s, step) in enumerate(curves):
        fitness = _col(step, "est_fitness")
        ax.plot(_t(step), fitness, color=f"C{k % 10}", label=f"{_session_label(s)}: final {fitness[-1]:.3f}")
    ax.set_ylim(0.0, 1.05)
    ax.set_xlabel("time in step (s)")
    ax.set_ylabel("estimated fitness \u03bc")
    _figure_legend(fig, ncols=2)
    _comparison_title(fig, "Fatigue estimates compared (cf. Fig. 3.7)", [s for s, _ in curves])
    return fig


def contractions_comparison_figure(sessions: list[SessionData]) -> Figure | None:
    """Fig. 4.5(c): the normalised contraction after the task, for several trials of one protocol."""
    curves = []
    for s in sessions:
        for step in _steps(s, "contraction"):
            ref = _reference_contraction(s, step)
            if ref is not None:
                peak = peak_torque(_normalised_contraction(ref)[1])
                t, y = _normalised_contraction(step)
                if peak > 0 and t.size > 1:
                    curves.append((s, t, y / peak, normalized_torque_time_integral(t, y, peak)))
                break
    if len(curves) < 2:
        return None
    fig = _figure("contractions-comparison")
    ax = fig.add_subplot()
    for k, (s, t, y, ntti) in enumerate(curves):
        ax.plot(t, y, color=f"C{k % 10}", label=f"{_session_label(s)}: NT-T integral {ntti:.1f} s")
    ax.set_ylim(0.0, 1.15)
    ax.set_xlabel("time from the train's start (s)")
    ax.set_ylabel("torque / peak of the contraction before")
    _figure_legend(fig, ncols=2)
    _comparison_title(fig, "Contractions after the task compared (cf. Fig. 4.5(c))", [s for s, _, _, _ in curves])
    return fig


# --- which figures a session has, and saving them ---------------------------------------------

FigureFn = Callable[[SessionData, StepData], "Figure | None"]
STEP_FIGURES: dict[str, list[tuple[str | Callable[[StepData], str], FigureFn]]] = {
    "threshold_ramp": [("threshold-ramp", threshold_ramp_figure)],
    "push_pull": [("push-pull", push_pull_figure)],
    "isometric": [("torque-length", torque_length_figure), ("activation", activation_figure)],
    "pendulum": [("pendulum", pendulum_figure)],
    "sinusoid": [("sinusoid", sinusoid_figure)],
    "fatigue": [("fatigue-record", fatigue_record_figure), ("fatigue-fit", fatigue_fit_figure)],
    "closed_loop": [(_closed_loop_kind, tracking_figure), ("fitness", fitness_figure)],
    "contraction": [("contractions", contractions_figure)],
}


def _save(fig: Figure, out_dir: Path, stem: str) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / f"{stem}.png", out_dir / f"{stem}.pdf"]
    fig.savefig(paths[0], dpi=DPI)
    fig.savefig(paths[1])
    return paths


def _draw(name: str, where: str, draw: Callable[[], Figure | None]) -> Figure | None:
    """Draw one figure; one that fails is reported (:class:`FigureWarning`) and skipped."""
    try:
        return draw()
    except Exception as exc:   # one bad figure must not cost the report the others
        warnings.warn(f"{where}: figure {name} could not be drawn ({type(exc).__name__}: {exc})", FigureWarning,
                      stacklevel=4)
        return None


def draw_session_figures(session: SessionData) -> dict[str, Figure]:
    """Return every figure of a session by name; a name drawn for several steps gets the step's group appended.

    A figure that can't be drawn is reported (:class:`FigureWarning`) and left out; one with
    nothing to draw (a step without the samples it needs) is left out quietly.
    """
    drawn: list[tuple[str, StepData, Figure]] = []
    for step in session.steps.values():
        if step.columns["t_s"].size < 2:
            continue
        for name, fn in STEP_FIGURES.get(step.attrs.get("kind"), []):
            name = name(step) if callable(name) else name
            fig = _draw(name, str(session.path), lambda fn=fn, step=step: fn(session, step))
            if fig is not None:
                drawn.append((name, step, fig))
    names = [name for name, _, _ in drawn]
    return {f"{name}-{step.group}" if names.count(name) > 1 else name: fig for name, step, fig in drawn}


def _draw_session(session: SessionData, out_dir: Path) -> list[Path]:
    paths: list[Path] = []
    for name, fig in draw_session_figures(session).items():
        paths += _save(fig, out_dir, f"{session.path.stem}_{name}")
    return paths


def session_figures(session_path, out_dir) -> list[Path]:
    """Draw every figure of one session file; return the PNG and PDF paths written.

    Parameters
    ----------
    session_path : path-like
        A session file (identification or trial; complete, aborted or left by a killed process).
    out_dir : path-like
        Folder for ``<session stem>_<figure>.png`` and ``.pdf`` (created if needed).
    """
    return _draw_session(open_session(session_path), Path(out_dir))


def subject_figures(results_dir, subject_id: str, out_dir=None) -> list[Path]:
    """Draw every figure of every session of a subject, and the comparisons of their trials.

    Parameters
    ----------
    results_dir : path-like
        Root of the results.
    subject_id : str
    out_dir : path-like, optional
        Where the figures go; default ``results_dir/<subject>/figures``.

    Returns
    -------
    list of Path
        PNG and PDF files written, session by session (oldest first), then the comparisons.
        A file that can't be read (one being written is locked) is skipped with a :class:`FigureWarning`.
    """
    out = Path(out_dir) if out_dir is not None else Path(results_dir) / subject_id / "figures"
    paths: list[Path] = []
    by_protocol: dict[str, list[SessionData]] = defaultdict(list)
    for path in list_sessions(results_dir, subject_id):
        try:
            session = open_session(path)
        except (OSError, KeyError, ValueError) as exc:
            warnings.warn(f"{path}: not readable, no figures ({exc})", FigureWarning, stacklevel=2)
            continue
        paths += _draw_session(session, out)
        if session.attrs.get("controller"):
            by_protocol[str(session.attrs.get("protocol_name", "protocol"))].append(session)
    for protocol, sessions in by_protocol.items():
        if len(sessions) < 2:
            continue
        for name, fn in (("fitness-comparison", fitness_comparison_figure),
                         ("contractions-comparison", contractions_comparison_figure)):
            fig = _draw(name, f"subject {subject_id}, protocol {protocol}", lambda fn=fn: fn(sessions))
            if fig is not None:
                safe = re.sub(r"[^A-Za-z0-9_.-]+", "-", protocol).strip("-.") or "protocol"   # a name from YAML
                paths += _save(fig, out, f"{subject_id}_{safe}_{name}")
    return paths
