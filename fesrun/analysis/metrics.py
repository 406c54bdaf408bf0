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


# -- per actuator (hybrid trials, chapters 5-6) --------------------------------------------------------

FES_MODE, MOTOR_MODE = 0.0, 1.0      # a switching controller's est_mode


def switch_times(t_s: np.ndarray, mode: np.ndarray) -> list:
    """Return ``[[t_s, "motor" | "fes"], ...]``: when a switching controller's mode changed, and to which actuator."""
    mode = np.asarray(mode, dtype=float)
    changes = np.flatnonzero(np.diff(mode) != 0.0) + 1
    return [[float(t_s[k]), "motor" if mode[k] == MOTOR_MODE else "fes"] for k in changes]


def motor_phases(switches: list) -> list:
    """Return the durations in s of the *completed* motor phases (a switch to the motor, then back to FES)."""
    out, start = [], None
    for t, to in switches:
        if to == "motor":
            start = t
        elif start is not None:
            out.append(t - start)
            start = None
    return out


def smoothed_rate(t_s: np.ndarray, angle_rad: np.ndarray, window_s: float = 0.05) -> np.ndarray:
    """Return the rate of a sampled angle, rad/s: a central difference of its ``window_s`` moving average.

    The encoder's steps (1.5 mrad) differentiated sample by sample would add a positive bias to
    any power clipped at zero (:func:`motor_energy`); the window trades it for a 25 ms lag.
    """
    t_s, angle_rad = np.asarray(t_s, float), np.asarray(angle_rad, float)
    if t_s.size < 3:
        return np.zeros_like(angle_rad)
    dt = float(np.median(np.diff(t_s)))
    n = max(1, int(round(window_s / dt)))
    kernel = np.ones(n) / n
    smooth = np.convolve(np.pad(angle_rad, (n // 2, n - 1 - n // 2), mode="edge"), kernel, mode="valid")
    return np.gradient(smooth, t_s)


def motor_energy(dt_s: float, current_A: np.ndarray, torque_Nm: np.ndarray, rate_rad_s: np.ndarray,
                 resistance_ohm: float) -> float:
    r"""Return the motor's electrical energy in J, :math:`\int \max(0,\ R I^2 + \tau\dot\theta)\,dt`.

    The drive's input power is the winding's loss plus the mechanical power (back-EMF times
    current, :math:`k_t I\dot\theta = \tau\dot\theta`); a drive without regeneration takes nothing back
    when it brakes, so negative power counts as 0. NaN without a winding resistance.
    """
    if not math.isfinite(resistance_ohm):
        return math.nan
    current_A, torque_Nm, rate_rad_s = (np.asarray(v, float) for v in (current_A, torque_Nm, rate_rad_s))
    power = resistance_ohm * current_A ** 2 + torque_Nm * rate_rad_s
    return float(np.sum(np.maximum(power, 0.0)) * dt_s)


def actuator_metrics(t_s: np.ndarray, u_command: np.ndarray, applied_mA: np.ndarray, theta_deg: np.ndarray,
                     attrs: dict, motor_Nm: np.ndarray | None = None, fitness: np.ndarray | None = None,
                     mode: np.ndarray | None = None) -> dict:
    """Return a hybrid trial's figures per actuator (chapters 5-6), from a closed-loop step's recorded columns.

    Parameters
    ----------
    t_s : ndarray
        Sample times from the step's start, s.
    u_command : ndarray
        Normalised stimulation the controller asked for.
    applied_mA : ndarray
        Current the stimulator applied, mA.
    theta_deg : ndarray
        Measured shank angle, deg (extension positive): the motor's mechanical power.
    attrs : dict
        The step's attributes: ``pulse_frequency_Hz``, ``pulse_width_us`` and, with a motor,
        ``knee_motor_torque_constant_Nm_per_A`` and ``knee_motor_winding_resistance_ohm``.
    motor_Nm : ndarray, optional
        Torque the knee motor's safety layer let through, N m.
    fitness : ndarray, optional
        The controller's fitness estimate.
    mode : ndarray, optional
        A switching controller's mode (0 FES, 1 motor).

    Returns
    -------
    dict
        ``rms_stimulation``, ``stimulation_charge_mC`` (:math:`\\sum I f_s w_p \\Delta t`), ``time_fes_s``;
        with a motor ``rms_motor_torque_Nm``, ``rms_motor_current_A``, ``motor_energy_J``
        (:func:`motor_energy`), ``time_motor_s``; ``fitness_min``; ``switch_times_s`` and
        ``motor_phases_s`` (empty without a switching controller).
    """
    t_s = np.asarray(t_s, float)
    dt = float(np.median(np.diff(t_s))) if t_s.size > 1 else math.nan
    applied_mA = np.asarray(applied_mA, float)
    charge_per_mA_s = attrs.get("pulse_frequency_Hz", math.nan) * attrs.get("pulse_width_us", math.nan) * 1e-6
    out = {"rms_stimulation": rms(u_command),
           "stimulation_charge_mC": float(np.sum(applied_mA) * charge_per_mA_s * dt),
           "time_fes_s": float(np.count_nonzero(applied_mA > 0.0) * dt)}
    if motor_Nm is not None:
        kt = attrs.get("knee_motor_torque_constant_Nm_per_A", math.nan)
        current = np.asarray(motor_Nm, float) / kt
        rate = smoothed_rate(t_s, np.radians(theta_deg))
        out.update(rms_motor_torque_Nm=rms(motor_Nm), rms_motor_current_A=rms(current),
                   motor_energy_J=motor_energy(dt, current, motor_Nm, rate,
                                               attrs.get("knee_motor_winding_resistance_ohm", math.nan)),
                   time_motor_s=float(np.count_nonzero(np.abs(current) >= 1e-3) * dt))
    if fitness is not None:            # (every closed-loop step with a fitness estimate reports it too)
        out["fitness_min"] = float(np.min(fitness)) if np.size(fitness) else math.nan
    switches = switch_times(t_s, mode) if mode is not None else []
    out["switch_times_s"] = switches
    out["motor_phases_s"] = motor_phases(switches)
    return out
