"""Test 2: passive stiffness and gravity from push/pull holds (section 2.2.3)."""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares, nnls

from ..errors import FitError
from .result import FitResult, rms

_D4_GRID = np.geomspace(1.0, 60.0, 36)      # hyperflexion exponent, 1/rad
_D6_GRID = -np.geomspace(1.0, 200.0, 44)    # hyperextension exponent, 1/rad


def hold_points(knee_rad, torque_Nm, segment, phase, phase_names) -> tuple[np.ndarray, np.ndarray]:
    """Return the mean angle (rad) and mean torque (N m) of each hold."""
    hold = phase == phase_names.index("hold")
    ids = np.unique(segment[hold])
    angles = np.array([np.mean(knee_rad[hold & (segment == i)]) for i in ids])
    torques = np.array([np.mean(torque_Nm[hold & (segment == i)]) for i in ids])
    return angles, torques


def _design(phi, d4, d6):
    # columns multiply (mgl, d1, k0+, k0-, d3, d5), all >= 0 (k0 = -d1 phi0 = k0+ - k0-)
    one = np.ones_like(phi)
    return np.column_stack([-np.cos(phi), phi, one, -one, np.exp(d4 * phi), -np.exp(d6 * phi)])


def fit_passive(knee_rad, torque_Nm) -> FitResult:
    r"""Fit eq. 2.2's stiffness terms and the gravity moment to the holds of Test 2.

    For fixed exponents ``d4``, ``d6`` the model is linear in ``(mgl, d1, d1*phi0, d3, d5)``, so a
    grid over the exponents with a non-negative linear solve at each point finds the global region;
    a nonlinear least-squares pass (``d3``, ``d5`` in log form) then refines all seven values.

    Parameters
    ----------
    knee_rad : ndarray (n,)
        Anatomical angle of each hold, rad.
    torque_Nm : ndarray (n,)
        Mean load-cell torque of each hold, N m, extension positive.

    Returns
    -------
    FitResult
        ``d1, phi0, d3, d4, d5, d6`` (eq. 2.2) and ``mgl`` in N m (``beta / alpha``; ``alpha``
        comes from Test 4).

    Notes
    -----
    Holds measure only the sum of the passive and the gravity torque, and no test of the source
    separates them: both are static functions of ``phi`` and enter every dynamic test as their
    sum. When an exponential term is slow (Table 2.1's participant 2 has ``d6 = -1.72``), it
    trades off against ``mgl cos(phi)`` and the split is not identifiable, while the sum -- all
    that a simulation or controller uses -- is.
    """
    phi, tau = np.asarray(knee_rad, float), np.asarray(torque_Nm, float)
    if phi.size < 5:
        raise FitError(f"Test 2 needs at least 5 holds to fit 7 parameters well, got {phi.size}")
    best = None
    for d4 in _D4_GRID:
        for d6 in _D6_GRID:
            coef, norm = nnls(_design(phi, d4, d6), tau)
            if best is None or norm < best[0]:
                best = (norm, d4, d6, coef)
    _, d4, d6, (mgl, d1, k0_pos, k0_neg, d3, d5) = best
    k0 = k0_pos - k0_neg

    def unpack(x):
        mgl_, d1_, k0_, ld3, d4_, ld5, d6_ = x
        return mgl_, d1_, k0_, np.exp(ld3), d4_, np.exp(ld5), d6_

    def residual(x):
        mgl_, d1_, k0_, d3_, d4_, d5_, d6_ = unpack(x)
        return d1_ * phi + k0_ + d3_ * np.exp(d4_ * phi) - d5_ * np.exp(d6_ * phi) - mgl_ * np.cos(phi) - tau

    tiny = 1e-30
    x0 = np.array([mgl, d1, k0, np.log(max(d3, tiny)), d4, np.log(max(d5, tiny)), d6])
    lo = [0.0, 0.0, -np.inf, np.log(tiny), 0.1, np.log(tiny), -200.0]
    hi = [np.inf, np.inf, np.inf, 10.0, 100.0, 10.0, -0.05]
    x0 = np.clip(x0, np.array(lo) + 1e-9, np.array(hi) - 1e-9)
    sol = least_squares(residual, x0, bounds=(lo, hi), x_scale="jac", max_nfev=2000)
    mgl, d1, k0, d3, d4, d5, d6 = unpack(sol.x)
    phi0 = -k0 / d1 if d1 > 1e-9 else 0.0
    result = FitResult(group="passive",
                       params={"mgl": mgl, "d1": d1, "phi0": phi0, "d3": d3, "d4": d4, "d5": d5, "d6": d6},
                       rms=rms(sol.fun), rms_unit="N m", method="eq. 2.2 + gravity, grid + least squares",
                       success=bool(sol.success), message=str(sol.message),
                       extra={"knee_rad": phi.tolist(), "torque_Nm": tau.tolist()})
    if d1 <= 1e-9 and abs(k0) > 1e-6:
        result.warnings.append("linear stiffness d1 fitted as 0: phi0 is undetermined")
    for name, value, bound in (("d4", d4, hi[4]), ("d6", d6, lo[6])):
        if abs(value - bound) < 1e-3 * abs(bound):
            result.warnings.append(f"{name} = {value:.4g} 1/rad is at its search bound: the holds don't show the "
                                   f"shape of that exponential term (its torque at the holds is still fitted); "
                                   f"hold more angles near {'full flexion' if name == 'd4' else 'full extension'} "
                                   f"to pin it")
    return result
