"""Pass 2: one fit of recruitment, activation and fatigue to every isometric record of a session.

Test 1's ramp, Test 3's contractions and the fatigue protocol all measure the same thing at a
locked angle: torque = amplitude x activation x fitness, with the activation of eq. 2.6 driven by
the recruitment of eq. 2.7 and the fitness of eq. 3.6 integrated over the whole session from a
rested start. Fitted one at a time, each test assumes the others' values; for a fast-fatiguing
participant (Table 6.1: T_f = 2.9 s) the ramp alone fatigues the muscle to a fraction of its
strength, and test-by-test corrections settle on a consistent but wrong answer. Fitted together,
the shared values are pinned by all records at once.

The amplitudes (one per record: the ramp's, each contraction's, the fatigue protocol's) enter
linearly and are solved exactly for each trial of the six shared values (variable projection).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from ..errors import FitError
from ..models import FatigueParams
from ..models.fatigue import activation_and_fitness
from .fatigue import FATIGUE_BOUNDS
from .result import FitResult, rms, warn_at_bounds

TA_BOUNDS = (0.003, 3.0)   # activation time constant search range, s

SHARED = ("threshold_mA", "saturation_mA", "Ta", "T_f", "T_r", "mu_min")


@dataclass
class IsometricRecord:
    """Samples of one locked-angle record whose torque has one amplitude.

    Attributes
    ----------
    name : str
        e.g. ``ramp``, ``contraction_3``, ``fatigue``.
    index : ndarray of int
        Positions of the samples in the session timeline.
    active_torque_Nm : ndarray
        Torque above the relaxed baseline at those samples, N m.
    knee_rad : float
        Locked angle, rad.
    """

    name: str
    index: np.ndarray
    active_torque_Nm: np.ndarray
    knee_rad: float


def fit_isometric_joint(t_s, applied_mA, records: list[IsometricRecord], init: dict,
                        fix_recruitment: bool = False, current_max_mA: float = 130.0) -> FitResult:
    r"""Fit :math:`I_t, I_s, T_a, T_f, T_r, \mu_{min}` to all isometric records at once.

    Each record's torque above baseline is modelled as :math:`F_r\,a(t)\,\mu(t)`, where
    :math:`F_r` is its unfatigued full-activation torque (:math:`\psi_l` at its angle),
    :math:`a` follows eq. 2.6 from the applied current through eq. 2.7, and :math:`\mu` follows
    eq. 3.6 from the session's start.

    Parameters
    ----------
    t_s, applied_mA : ndarray (n,)
        The session timeline (s, mA), with a zero-current sample after each step.
    records : list of IsometricRecord
    init : dict
        Starting values of :data:`SHARED` (pass 1's).
    fix_recruitment : bool
        Hold ``threshold_mA``, ``saturation_mA`` at ``init`` (no ramp in this session).
    current_max_mA : float
        Upper bound of the recruitment currents.

    Returns
    -------
    FitResult
        The six shared values; ``extra["amplitudes_Nm"]`` maps record names to :math:`F_r`,
        ``extra["record_rms"]`` to each record's RMS in N m. RMS over all samples, N m.
    """
    t_s = np.asarray(t_s, float)
    current = np.asarray(applied_mA, float)
    if not records:
        raise FitError("no isometric records to fit")
    idx = [r.index for r in records]
    ys = [np.asarray(r.active_torque_Nm, float) for r in records]

    def unpack(x):
        if fix_recruitment:
            it, is_ = init["threshold_mA"], init["saturation_mA"]
            rest = x
        else:
            it, is_ = x[0], x[0] + np.exp(x[1])
            rest = x[2:]
        return it, is_, np.exp(rest[0]), np.exp(rest[1]), np.exp(rest[2]), rest[3]

    def shapes(x):
        it, is_, Ta, T_f, T_r, mu_min = unpack(x)
        a, mu = activation_and_fitness(t_s, current, it, is_, Ta, FatigueParams(T_f, T_r, mu_min))
        return a * mu

    def project(x):
        g_all = shapes(x)
        residuals, amplitudes = [], []
        for i, y in zip(idx, ys):
            g = g_all[i]
            gg = float(g @ g)
            F = float(g @ y) / gg if gg > 0 else 0.0
            amplitudes.append(F)
            residuals.append(y - F * g)
        return residuals, amplitudes

    def residual(x):
        return np.concatenate(project(x)[0])

    gap = max(init["saturation_mA"] - init["threshold_mA"], 1.0)
    tail = [np.log(init["Ta"]), np.log(init["T_f"]), np.log(init["T_r"]), np.clip(init["mu_min"], 0.0, 0.95)]
    fb = FATIGUE_BOUNDS
    tail_lo = [np.log(TA_BOUNDS[0]), np.log(fb["T_f"][0]), np.log(fb["T_r"][0]), fb["mu_min"][0]]
    tail_hi = [np.log(TA_BOUNDS[1]), np.log(fb["T_f"][1]), np.log(fb["T_r"][1]), fb["mu_min"][1]]
    tail_scale = [0.05, 0.05, 0.05, 0.02]
    if fix_recruitment:
        x0, lo, hi, scale = tail, tail_lo, tail_hi, tail_scale
    else:
        x0 = [init["threshold_mA"], np.log(gap)] + tail
        lo = [0.0, np.log(0.5)] + tail_lo
        hi = [current_max_mA, np.log(current_max_mA)] + tail_hi
        scale = [0.5, 0.02] + tail_scale
    x0 = np.clip(np.array(x0, float), np.array(lo) + 1e-9, np.array(hi) - 1e-9)
    sol = least_squares(residual, x0, bounds=(lo, hi), x_scale=scale, diff_step=1e-6)
    it, is_, Ta, T_f, T_r, mu_min = unpack(sol.x)
    residuals, amplitudes = project(sol.x)
    result = FitResult(group="isometric_joint",
                     params=dict(zip(SHARED, (float(it), float(is_), float(Ta), float(T_f), float(T_r),
                                              float(mu_min))))
                     if not fix_recruitment else
                     dict(zip(SHARED[2:], (float(Ta), float(T_f), float(T_r), float(mu_min)))),
                     rms=rms(np.concatenate(residuals)), rms_unit="N m",
                     method="joint fit of every isometric record (eq. 2.6, 2.7, 3.6), session-wide fitness",
                     success=bool(sol.success), message=str(sol.message),
                     extra={"amplitudes_Nm": {r.name: F for r, F in zip(records, amplitudes)},
                            "record_rms": {r.name: rms(res) for r, res in zip(records, residuals)},
                            "knee_rad": {r.name: r.knee_rad for r in records}})
    warn_at_bounds(result, {"Ta": Ta, "T_f": T_f, "T_r": T_r},
                   {"Ta": TA_BOUNDS, "T_f": FATIGUE_BOUNDS["T_f"], "T_r": FATIGUE_BOUNDS["T_r"]})
    if mu_min >= FATIGUE_BOUNDS["mu_min"][1] - 1e-3:
        result.warnings.append(f"mu_min = {mu_min:.3g} is at its upper bound: the records show no fatigue")
    return result
