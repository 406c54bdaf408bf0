"""Trial metrics (sections 3.5 and 4.3): RMS errors over windows, RMS current, fatigue, per-sample times.

Every function takes plain arrays (as a step's record or a session file holds them) and returns
plain numbers, so the report can compute the same figures from stored files.
"""

from __future__ import annotations

import math

import numpy as np


def rms(values: np.ndarray) -> float:
    """Return the root mean square of ``values`` (NaN for none)."""
    values = np.asarray(values, dtype=float)
    return float(np.sqrt(np.mean(values ** 2))) if values.size else math.nan


def window_mask(t_s: np.ndarray, window_s: tuple[float, float]) -> np.ndarray:
    """Return the samples with ``from <= t < to`` (times relative to the step's start, s)."""
    lo, hi = window_s
    return (t_s >= lo - 1e-9) & (t_s < hi - 1e-9)


def tracking_metrics(t_s: np.ndarray, theta_deg: np.ndarray, theta_ref_deg: np.ndarray, applied_mA: np.ndarray,
                     windows_s: dict) -> dict:
    """Return the RMS error over the whole step and each window, and the RMS current.

    Parameters
    ----------
    t_s : ndarray
        Sample times from the step's start, s.
    theta_deg, theta_ref_deg : ndarray
        Measured and desired angle, deg (controller frame).
    applied_mA : ndarray
        Current the stimulator applied, mA.
    windows_s : dict
        ``name: (from_s, to_s)``; ``ssrms`` and ``transient`` give ``ssrms_deg`` and
        ``transient_rms_deg``, other names ``rms_<name>_deg``.

    Returns
    -------
    dict
        ``rms_deg`` (whole step, Table 3.2's RMS), ``ssrms_deg``, ``transient_rms_deg``,
        ``rms_current_mA`` (Table 3.3), ``max_error_deg``, ``mean_error_deg`` over the ssrms window,
        and one entry per further window.
    """
    error = np.asarray(theta_deg, float) - np.asarray(theta_ref_deg, float)
    out = {"rms_deg": rms(error), "rms_current_mA": rms(applied_mA), "max_error_deg": float(np.max(np.abs(error)))}
    for name, window in windows_s.items():
        values = error[window_mask(t_s, window)]
        if name == "ssrms":
            out["ssrms_deg"] = rms(values)
            out["mean_error_ss_deg"] = float(np.mean(values)) if values.size else math.nan
        elif name == "transient":
            out["transient_rms_deg"] = rms(values)
        else:
            out[f"rms_{name}_deg"] = rms(values)
    return out


def time_stats(times_ms: np.ndarray) -> dict:
    """Return the median, 99th percentile and maximum of per-sample times in ms (``{median, p99, max}``)."""
    times_ms = np.asarray(times_ms, dtype=float)
    if not times_ms.size:
        return {"median": math.nan, "p99": math.nan, "max": math.nan}
    return {"median": float(np.median(times_ms)), "p99": float(np.percentile(times_ms, 99)),
            "max": float(np.max(times_ms))}


def contraction_torque(t_s: np.ndarray, torque_Nm: np.ndarray, phase: np.ndarray, train_phase: int,
                       baseline_s: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Return the times (s, from the train's start) and the stimulated torque of a contraction step, N m.

    The relaxed torque (passive and gravity, the mean of the last ``baseline_s`` before the train)
    is subtracted, so what remains is the muscle's (as Fig. 4.5 plots it).
    """
    t_s, torque_Nm, phase = (np.asarray(v) for v in (t_s, torque_Nm, phase))
    train = phase == train_phase
    if not train.any():
        return np.zeros(0), np.zeros(0)
    start = t_s[train][0]
    before = (~train) & (t_s < start) & (t_s >= start - baseline_s)
    baseline = float(np.mean(torque_Nm[before])) if before.any() else 0.0
    return t_s[train] - start, torque_Nm[train] - baseline


def peak_torque(torque_Nm: np.ndarray) -> float:
    """Return the peak of a contraction's torque, N m (the normaliser of section 4.3)."""
    return float(np.max(torque_Nm)) if np.size(torque_Nm) else math.nan


def normalized_torque_time_integral(t_s: np.ndarray, torque_Nm: np.ndarray, reference_peak_Nm: float) -> float:
    """Return the integral of torque / reference peak over the contraction, s (section 4.3's NT-T integral).

    A lower value means more fatigue (19.1 s after NMPC against 14.2 s after PID in section 4.3).
    """
    if not (reference_peak_Nm > 0) or np.size(t_s) < 2:
        return math.nan
    return float(np.trapezoid(np.asarray(torque_Nm) / reference_peak_Nm, np.asarray(t_s)))
