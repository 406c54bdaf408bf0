"""Test 1: threshold and saturation currents from an isometric current ramp (section 2.2.2)."""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from ..errors import FitError
from ..models import normalized_stimulation
from .result import FitResult, rms


def settled_lead(t_s, phase, phase_names, settle_s: float = 1.0) -> np.ndarray:
    """Return the indices of the ramp's lead rest after ``settle_s`` s (the arm has reached its angle)."""
    lead = np.flatnonzero(phase == list(phase_names).index("lead"))
    if lead.size == 0:
        raise FitError("the ramp has no lead rest to measure the baseline and the noise")
    lead = lead[np.asarray(t_s)[lead] >= t_s[lead[0]] + settle_s]
    if lead.size < 10:
        raise FitError("the ramp's lead rest is too short to measure the noise (give lead_s >= 2 s)")
    return lead


def train_torques(t_s, torque_Nm, segment, phase, phase_names, average_last_s: float,
                  settle_s: float = 1.0) -> tuple[np.ndarray, float, float, list]:
    """Return per-train mean torques above baseline, and the load-cell noise.

    The baseline and the noise come from the lead rest before the first train (after
    ``settle_s``, when the arm has reached its angle); each train's torque is the mean over its
    last ``average_last_s`` seconds, as in the source. (Fatigue during the ramp is accounted for
    by pass 2, :mod:`fesrun.identify.joint`.)

    Returns
    -------
    torques : ndarray (n_trains,)
        Active torque of each train in N m.
    baseline_Nm, noise_Nm : float
        Relaxed torque and standard deviation of the load-cell noise in N m.
    windows : list of ndarray
        Sample indices averaged for each train.
    """
    t_s, torque = np.asarray(t_s), np.asarray(torque_Nm)
    lead = settled_lead(t_s, phase, phase_names, settle_s)
    baseline, noise = float(np.mean(torque[lead])), float(np.std(torque[lead], ddof=1))
    train_phase = phase_names.index("train")
    n_trains = int(segment[phase == train_phase].max()) + 1
    torques, windows = np.empty(n_trains), []
    for i in range(n_trains):
        idx = np.flatnonzero((segment == i) & (phase == train_phase))
        idx = idx[t_s[idx] > t_s[idx[-1]] - average_last_s + 1e-9]
        windows.append(idx)
        torques[i] = np.mean(torque[idx]) - baseline
    return torques, baseline, noise, windows


def rule_levels(currents_mA, torques_Nm, noise_Nm: float) -> tuple[float | None, float | None]:
    """Return the source's threshold (3 sigma) and saturation (1 %) currents, section 2.2.2.

    Threshold: the first current whose torque exceeds three times the load-cell noise.
    Saturation: the current that produced the last increase of more than 1 % over the previous
    train. Both can only be amplitudes of the ramp (ERRATA "Test 1").
    """
    currents, torques = np.asarray(currents_mA), np.asarray(torques_Nm)
    above = np.flatnonzero(torques > 3.0 * noise_Nm)
    if above.size == 0:
        return None, None
    first = int(above[0])
    rising = [k for k in range(first + 1, torques.size) if torques[k] > 1.01 * torques[k - 1]]
    last = rising[-1] if rising else first
    return float(currents[first]), float(currents[last])


def _curve(currents, threshold, saturation, peak):
    return peak * normalized_stimulation(currents, threshold, saturation)


def fit_recruitment(currents_mA, torques_Nm, noise_Nm: float, grid_step_mA: float = 0.25) -> FitResult:
    r"""Fit the piecewise-linear recruitment curve of eq. 2.7 to a current ramp.

    .. math:: \tau_k = F\,\operatorname{clip}\left(\frac{I_k - I_t}{I_s - I_t}, 0, 1\right)

    Unlike the 3-sigma / 1 % rule, the fitted kinks fall between the ramp's amplitudes. For each
    ``(I_t, I_s)`` on a grid the peak ``F`` is linear (solved exactly); the best grid point is then
    refined by least squares. ``I_s`` can't be placed above the highest amplitude (the data don't
    show where the plateau starts): that case gets a warning.

    Parameters
    ----------
    currents_mA : ndarray (n,)
        Currents the stimulator applied in each train, mA.
    torques_Nm : ndarray (n,)
        Active torque of each train, N m (baseline removed; fatigue removed where known).
    noise_Nm : float
        Load-cell noise, N m (for the rule's values and a sanity check).
    grid_step_mA : float
        Grid spacing of the initial search, mA.

    Returns
    -------
    FitResult
        ``threshold_mA``, ``saturation_mA``; ``extra`` holds the rule's values and the peak torque.
    """
    currents, torques = np.asarray(currents_mA, float), np.asarray(torques_Nm, float)
    if torques.max() <= 3.0 * noise_Nm:
        raise FitError(f"no train produced a significant torque (largest {torques.max():.2f} N m, "
                       f"3 sigma = {3 * noise_Nm:.2f} N m): check electrodes and the current range")
    lo, hi = 0.0, float(currents.max())
    grid = np.arange(lo, hi + 1e-9, grid_step_mA)
    it, is_ = np.meshgrid(grid, grid, indexing="ij")
    valid = is_ > it + grid_step_mA / 2
    it, is_ = it[valid], is_[valid]
    g = np.clip((currents[None, :] - it[:, None]) / (is_ - it)[:, None], 0.0, 1.0)
    gg = np.einsum("ij,ij->i", g, g)
    gy = g @ torques
    sse = torques @ torques - np.where(gg > 0, gy * gy / np.where(gg > 0, gg, 1.0), 0.0)
    best = int(np.argmin(sse))
    x0 = np.array([it[best], is_[best], gy[best] / gg[best]])

    def residual(x):
        return _curve(currents, x[0], max(x[1], x[0] + 1e-3), x[2]) - torques

    sol = least_squares(residual, x0, bounds=([lo, lo, 0.0], [hi, hi, np.inf]), x_scale=[1.0, 1.0, x0[2]])
    threshold, saturation, peak = (float(v) for v in sol.x)
    rule_t, rule_s = rule_levels(currents, torques, noise_Nm)
    result = FitResult(group="recruitment", params={"threshold_mA": threshold, "saturation_mA": saturation},
                       rms=rms(sol.fun), rms_unit="N m", method="piecewise-linear fit of eq. 2.7",
                       success=bool(sol.success), message=str(sol.message),
                       extra={"threshold_rule_mA": rule_t, "saturation_rule_mA": rule_s, "peak_torque_Nm": peak,
                              "noise_Nm": noise_Nm, "currents_mA": currents.tolist(),
                              "torques_Nm": torques.tolist()})
    if saturation >= hi - 0.5:
        result.warnings.append(f"saturation {saturation:.1f} mA is at the top of the ramp ({hi:g} mA): "
                               f"the true saturation may be higher")
    if threshold <= currents.min():
        result.warnings.append(f"threshold {threshold:.1f} mA is at or below the ramp's first amplitude "
                               f"({currents.min():g} mA): it is extrapolated")
    return result
