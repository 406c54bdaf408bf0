r"""Recruitment (eq. 2.7, ERRATA) and first-order muscle activation (eq. 2.6)."""

from __future__ import annotations

import numpy as np

from . import core
from .knee import ArrayLike
from .recurrence import solve_linear_recurrence


def normalized_stimulation(current_mA: ArrayLike, threshold_mA: float, saturation_mA: float) -> ArrayLike:
    r"""Return the normalised stimulation of eq. 2.7 as corrected by ERRATA.

    .. math:: u = \operatorname{clip}\left(\frac{I - I_t}{I_s - I_t}, 0, 1\right)

    The printed eq. 2.7 and eq. 6.5 read :math:`(I_s - I)/(I_s - I_t)`, which runs backwards.

    Parameters
    ----------
    current_mA : float or ndarray
        Stimulation current amplitude in mA.
    threshold_mA, saturation_mA : float
        :math:`I_t < I_s` in mA (Test 1).

    Returns
    -------
    float or ndarray
        ``u`` in [0, 1].
    """
    return core.normalized_stimulation(_number_or_array(current_mA), float(threshold_mA), float(saturation_mA))


def current_for_stimulation(u: ArrayLike, threshold_mA: float, saturation_mA: float) -> ArrayLike:
    r"""Return the current in mA for a normalised stimulation ``u`` (eq. 4.5, ERRATA).

    :math:`I = I_t + u (I_s - I_t)` for ``u > 0`` and ``I = 0`` for ``u = 0``: no sub-threshold
    current is ever sent.
    """
    return core.stimulation_current(_number_or_array(u), float(threshold_mA), float(saturation_mA))


def _number_or_array(value) -> ArrayLike:
    """A float as a float, anything else as a float array (what the compiled functions take)."""
    if isinstance(value, float):
        return value
    value = np.asarray(value, dtype=float)
    return float(value) if value.ndim == 0 else value


def activation_response(u: np.ndarray, dt_s: ArrayLike, Ta: float, a0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    r"""Return the activation at each sample and its mean over each interval, for a held input.

    Eq. 2.6 solved exactly for a zero-order-hold input: :math:`u_k` applied on
    :math:`[t_k, t_k + \Delta t_k)` gives :math:`a_{k+1} = u_k + (a_k - u_k)e^{-\Delta t_k/T_a}`.
    With a step input this is ERRATA's :math:`a(t) = 1 - e^{-t/T_a}`.

    Parameters
    ----------
    u : ndarray, shape (n,)
        Normalised stimulation held from each sample to the next.
    dt_s : ndarray, shape (n,) or float
        Interval from each sample to the next, in s.
    Ta : float
        Activation time constant in s.
    a0 : float
        Activation at the first sample.

    Returns
    -------
    a : ndarray, shape (n,)
        Activation at each sample time.
    a_mean : ndarray, shape (n,)
        Mean activation over each interval (what drives fatigue between samples).
    """
    u = np.asarray(u, dtype=float)
    dt = np.broadcast_to(np.asarray(dt_s, dtype=float), u.shape)
    decay = np.exp(-dt / Ta)
    a, _ = solve_linear_recurrence(-dt / Ta, u * (1.0 - decay), a0)
    frac = np.where(dt > 0, (Ta / np.where(dt > 0, dt, 1.0)) * (1.0 - decay), 1.0)
    a_mean = u + (a - u) * frac
    return a, a_mean
