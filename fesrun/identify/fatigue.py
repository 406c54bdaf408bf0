"""Fatigue model parameters from the potentiation/fatigue/recovery protocol (section 3.4.1)."""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from ..errors import FitError
from ..models import FatigueParams, activation_response, fitness_response, normalized_stimulation
from .result import FitResult, rms, warn_at_bounds

# Search ranges of the fatigue parameters: T_f, T_r in s, mu_min dimensionless.
FATIGUE_BOUNDS = {"T_f": (0.5, 5000.0), "T_r": (1.0, 20000.0), "mu_min": (0.0, 0.99)}


def fit_fatigue_ode(t_s, applied_mA, fit_index, active_torque_Nm, threshold_mA: float, saturation_mA: float,
                    Ta: float, init: FatigueParams | None = None) -> FitResult:
    r"""Fit eq. 3.6 to the whole isometric record -- the default fatigue fit.

    The activation (eq. 2.6) and the fitness (eq. 3.6) are integrated over the *session* from its
    start (a rested muscle, :math:`\mu = 1`) with the applied current, so the potentiation
    trains' fatigue, the recovery trains' fatigue and every earlier step's stimulation are all
    accounted for -- the two biases of the source's split fits (ERRATA "Fatigue identification").
    The measured torque above baseline is modelled as :math:`F\,a(t)\,\mu(t)`.

    Parameters
    ----------
    t_s, applied_mA : ndarray (n,)
        The session's whole timeline: sample times (s) and applied current (mA), including a
        zero-current sample after each step so that gaps between steps are rests.
    fit_index : ndarray of int
        Samples of ``t_s`` whose torque is fitted (the fatigue protocol's).
    active_torque_Nm : ndarray, same length as ``fit_index``
        Load-cell torque above the relaxed baseline at those samples, N m.
    threshold_mA, saturation_mA, Ta : float
        Recruitment (Test 1) and activation time constant (Test 3).
    init : FatigueParams, optional
        Starting point (e.g. the split fit's).

    Returns
    -------
    FitResult
        ``T_f`` (s), ``T_r`` (s), ``mu_min``; ``extra["peak_torque_Nm"]`` is :math:`F`. RMS in N m.
    """
    t_s = np.asarray(t_s, float)
    idx = np.asarray(fit_index)
    y = np.asarray(active_torque_Nm, float)
    dt = np.diff(t_s, append=t_s[-1])
    u = normalized_stimulation(np.asarray(applied_mA, float), threshold_mA, saturation_mA)
    a, a_mean = activation_response(u, dt, Ta)
    a_fit = a[idx]
    if a_fit.max() < 0.05:
        raise FitError("the fatigue protocol never activated the muscle (is the current above threshold?)")
    start = init or FatigueParams(T_f=30.0, T_r=100.0, mu_min=0.2)
    F0 = float(np.percentile(y[a_fit > 0.9 * a_fit.max()], 95)) if np.any(a_fit > 0.5) else float(y.max())

    def model(x):
        p = FatigueParams(T_f=float(np.exp(x[0])), T_r=float(np.exp(x[1])), mu_min=float(x[2]))
        mu = fitness_response(a_mean, dt, p)
        return x[3] * a_fit * mu[idx]

    x0 = np.array([np.log(start.T_f), np.log(start.T_r), np.clip(start.mu_min, 0.0, 0.95), F0])
    b = FATIGUE_BOUNDS
    lo = [np.log(b["T_f"][0]), np.log(b["T_r"][0]), b["mu_min"][0], 0.0]
    hi = [np.log(b["T_f"][1]), np.log(b["T_r"][1]), b["mu_min"][1], 10.0 * max(F0, 1.0)]
    x0 = np.clip(x0, np.array(lo) + 1e-9, np.array(hi) - 1e-9)
    sol = least_squares(lambda x: model(x) - y, x0, bounds=(lo, hi), x_scale=[0.1, 0.1, 0.05, 0.05 * F0])
    T_f, T_r, mu_min, F = float(np.exp(sol.x[0])), float(np.exp(sol.x[1])), float(sol.x[2]), float(sol.x[3])
    result = FitResult(group="fatigue", params={"T_f": T_f, "T_r": T_r, "mu_min": mu_min},
                       rms=rms(sol.fun), rms_unit="N m", method="eq. 3.6 over the whole session record",
                       success=bool(sol.success), message=str(sol.message), extra={"peak_torque_Nm": F})
    # mu_min = 0 is a physical edge (Table 6.1), not a search artefact: only its upper bound warns
    warn_at_bounds(result, {"T_f": T_f, "T_r": T_r}, {"T_f": FATIGUE_BOUNDS["T_f"], "T_r": FATIGUE_BOUNDS["T_r"]})
    if mu_min >= FATIGUE_BOUNDS["mu_min"][1] - 1e-3:
        result.warnings.append(f"mu_min = {mu_min:.3g} is at its upper bound: the record shows no fatigue")
    return result


def fit_fatigue_split(t_s, active_torque_Nm, phase, phase_names, segment, rise_s: float = 1.0) -> FitResult:
    r"""The source's two closed-form fits (section 3.4.1), kept for comparison; biased (ERRATA).

    Fatigue phase, assuming :math:`\mu = 1` at its start and :math:`a = 1` throughout:
    :math:`\mu(t) = \mu_{min} + (1 - \mu_{min})e^{-t/T_f}`. Recovery, assuming :math:`a = 0`:
    :math:`\mu(t) = 1 + (\mu_{r0} - 1)e^{-t/T_r}`, :math:`\mu_{r0}` the first recovery train.
    Torques are normalised by the fatigue phase's first plateau.

    Parameters
    ----------
    t_s, active_torque_Nm, phase, segment : ndarray (n,)
        The fatigue step: s, torque above baseline N m, phase index, train index.
    phase_names : sequence of str
    rise_s : float
        Start of the fatigue phase skipped while the activation rises, s.

    Returns
    -------
    FitResult
        ``T_f``, ``T_r``, ``mu_min``; ``extra["mu_r0"]``.
    """
    names = list(phase_names)
    t_s, y = np.asarray(t_s, float), np.asarray(active_torque_Nm, float)
    fat = np.flatnonzero(phase == names.index("fatigue_train"))
    if fat.size == 0:
        raise FitError("the fatigue step has no fatigue phase")
    t_fat0 = t_s[fat[0]]
    fat = fat[t_s[fat] >= t_fat0 + rise_s]
    ref_window = fat[t_s[fat] < t_s[fat[0]] + 0.5]
    reference = float(np.mean(y[ref_window]))
    if reference <= 0:
        raise FitError("no torque at the start of the fatigue phase")
    tf, mf = t_s[fat] - t_s[fat[0]], y[fat] / reference

    def fatigue_res(x):
        return x[1] + (1.0 - x[1]) * np.exp(-tf / x[0]) - mf

    s1 = least_squares(fatigue_res, [30.0, 0.2], bounds=([0.1, 0.0], [1e4, 0.99]))
    T_f, mu_min = (float(v) for v in s1.x)
    rec_p = names.index("recovery_train")
    rec_trains = np.unique(segment[phase == rec_p])
    t_end = t_s[np.flatnonzero(phase == names.index("fatigue_train"))[-1]]
    times, values = [], []
    for j in rec_trains:
        idx = np.flatnonzero((phase == rec_p) & (segment == j))
        idx = idx[t_s[idx] > t_s[idx[-1]] - 0.5 + 1e-9]
        times.append(float(t_s[idx[0]] - t_end))
        values.append(float(np.mean(y[idx]) / reference))
    times, values = np.array(times), np.array(values)
    mu_r0 = float(values[0])

    def recovery_res(x):
        return 1.0 + (mu_r0 - 1.0) * np.exp(-(times - times[0]) / x[0]) - values

    s2 = least_squares(recovery_res, [100.0], bounds=([0.1], [1e5]))
    T_r = float(s2.x[0])
    return FitResult(group="fatigue", params={"T_f": T_f, "T_r": T_r, "mu_min": mu_min},
                     rms=rms(np.concatenate([s1.fun, s2.fun])), rms_unit="",
                     method="split closed-form fits of section 3.4.1 (biased, ERRATA)",
                     success=bool(s1.success and s2.success), extra={"mu_r0": mu_r0})
