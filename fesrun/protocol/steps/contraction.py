"""Section 4.3: one isometric contraction at a locked angle (fatigue before and after a trial, Fig. 4.5)."""

from __future__ import annotations

import math

import numpy as np

from ...settings import Key
from ..kinds import KNEE_RANGE, LEVELS, TRIAL, StepFigure, StepKind, duration_key
from ..plans import resolve_level

KEYS = (
    Key("knee_deg", "number", default=60.0, help="locked knee angle, deg", **KNEE_RANGE),
    Key("current_mA", "number_or_name", default="saturation", lo=0.0, hi=130.0, choices=LEVELS,
        help="train current, mA, or 'saturation'"),
    duration_key("settle_s", 2.0, "move, settle and measure the relaxed torque, s"),
    duration_key("duration_s", None, "length of the train, s", required=True),
    Key("normalize_by", "str", default=None,
        help="name of an earlier contraction step: this one's torque-time integral is divided by "
             "that one's peak torque (normalised torque-time integral, s)"),
)


def check_in_protocol(doc, step, earlier: list) -> None:
    ref = step.params["normalize_by"]
    if ref is not None and ref not in {s.name for s in earlier if s.kind == step.kind}:
        doc.fail(("steps", step.index, step.kind, "normalize_by"),
                 f"steps[{step.index}].contraction.normalize_by = {ref!r} is not an earlier contraction step")


def compile_plan(p: dict, b, ctx, dry: bool) -> dict:
    current = resolve_level(p["current_mA"], ctx, dry)
    lock = math.radians(p["knee_deg"])
    b.add(p["settle_s"], "settle", 0.0, lock)
    b.add(p["duration_s"], "train", current, lock, 0)
    return {"current_mA": current}


def metrics(record, plan, calibration, earlier: dict) -> dict:
    """Peak torque, torque-time integral and, after ``normalize_by``'s contraction, the NT-T integral (section 4.3)."""
    from ...analysis.metrics import contraction_torque, normalized_torque_time_integral, peak_torque
    cols = record.view()
    t = cols["t_s"] - cols["t_s"][0]
    torque = calibration.torque_Nm(cols["force_N"])
    tt, active = contraction_torque(t, torque, cols["phase"], list(record.attrs["phase_names"]).index("train"))
    out = {"peak_torque_Nm": peak_torque(active), "torque_time_integral_Nms": float(np.trapezoid(active, tt))}
    ref = record.attrs["settings"]["normalize_by"]
    if ref is not None:
        out["normalized_by"] = ref
        out["ntti_s"] = normalized_torque_time_integral(tt, active, earlier.get(ref, {}).get("peak_torque_Nm",
                                                                                            math.nan))
    return out


def normalised_contraction(step) -> tuple[np.ndarray, np.ndarray]:
    """Return a recorded contraction's times from the train's start (s) and torque above baseline (N m)."""
    from ...analysis import plotting as P
    from ...analysis.metrics import contraction_torque
    train = list(step.attrs["phase_names"]).index("train")
    return contraction_torque(P.col(step, "t_s"), P.col(step, "torque_Nm"), np.asarray(step.columns["phase"]), train)


def reference_contraction(session, step):
    """Return the recorded contraction ``step`` is normalised by, or None."""
    name = step.attrs["settings"].get("normalize_by")
    found = [s for s in session.steps.values() if s.attrs.get("name") == name and s.attrs.get("kind") == KIND.name]
    return found[0] if found else None


def normalised_to_reference(session, step):
    """Return ``(ref, t_ref, y_ref, t, y, peak_Nm)`` for a recorded contraction that names a reference.

    ``t``, ``y`` and ``t_ref``, ``y_ref``: times from the train's start (s) and torque above
    baseline (N m) of the contraction and its reference; ``peak_Nm``: the reference's peak. None
    without the reference, a positive peak or two samples of the contraction.
    """
    from ...analysis.metrics import peak_torque
    ref = reference_contraction(session, step)
    if ref is None:
        return None
    t_ref, y_ref = normalised_contraction(ref)
    t, y = normalised_contraction(step)
    peak = peak_torque(y_ref)
    if not (peak > 0) or t.size < 2:
        return None
    return ref, t_ref, y_ref, t, y, peak


def figure(fig, session, step) -> bool:
    """Fig. 4.5: (a) the reference contraction, (b) the regulation between, (c) this contraction.

    Both contractions are normalised by the reference's peak torque; (c) shades the normalised
    torque-time integral (lower = more fatigue).
    """
    from ...analysis import plotting as P
    from ...analysis.metrics import normalized_torque_time_integral
    from .closed_loop import draw_angle, metrics_text
    pair = normalised_to_reference(session, step)
    if pair is None:
        return False
    ref, t_ref, y_ref, t_aft, y_aft, peak = pair
    groups = list(session.steps)
    between = [session.steps[g] for g in groups[groups.index(ref.group) + 1:groups.index(step.group)]
               if "theta_deg" in session.steps[g].columns]
    axes = fig.subplot_mosaic([["a", "b", "b"], ["c", "c", "c"]] if between else [["a", "c", "c"]])
    ax = axes["a"]
    ax.plot(t_ref, y_ref / peak, color=P.MEASURED)
    ax.set_title(f"(a) {ref.attrs['name']}: peak {peak:.1f} N m", fontsize=9, loc="left")
    ax.set_ylabel("torque / reference peak")
    ax = axes["c"]
    ax.sharey(axes["a"])
    ntti = normalized_torque_time_integral(t_aft, y_aft, peak)
    ax.plot(t_aft, y_aft / peak, color=P.MEASURED)
    ax.fill_between(t_aft, 0.0, y_aft / peak, color=P.MEASURED, alpha=0.15, label=f"NT-T integral {ntti:.1f} s")
    ax.set_title(f"(c) {step.attrs['name']}, normalised by {ref.attrs['name']}'s peak", fontsize=9, loc="left")
    P.legend(ax, loc="upper right")
    for key in ("a", "c"):
        axes[key].set_xlabel("time from the train's start (s)")
        axes[key].set_ylim(0.0, 1.15)
    if between:
        draw_angle(axes["b"], between[0])
        axes["b"].set_title(f"(b) {between[0].attrs['name']}\n{metrics_text(P.step_metrics(session, between[0]))}",
                            fontsize=9, loc="left")
        axes["b"].set_xlabel("time in step (s)")
        P.legend(axes["b"], loc="lower right")
    P.title(fig, "Fatigue comparison \u2014 contractions before and after (cf. Fig. 4.5)", session)
    return True


KIND = StepKind(
    name="contraction", source="4.3", summary="one isometric contraction at a locked angle (fatigue before/after a trial)",
    keys=KEYS, phases=("settle", "train"), compile=compile_plan, experiments=frozenset({TRIAL}),
    check_in_protocol=check_in_protocol, metrics=metrics, figures=(StepFigure("contractions", 6.5, figure),),
    metric_names=("peak_torque_Nm", "torque_time_integral_Nms", "ntti_s"))
