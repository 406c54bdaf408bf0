r"""Muscle fatigue model of Riener et al. as used in the source (eq. 3.6, eq. 6.6)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import core
from .activation import activation_response, normalized_stimulation
from .knee import ArrayLike
from .recurrence import solve_linear_recurrence


@dataclass(frozen=True)
class FatigueParams:
    r"""Fatigue model parameters (Table 3.1).

    Attributes
    ----------
    T_f : float
        Fatigue time constant in s.
    T_r : float
        Recovery time constant in s.
    mu_min : float
        Fitness of a fully fatigued muscle, in [0, 1) (Table 6.1's 0 is accepted, ERRATA).
    """

    T_f: float
    T_r: float
    mu_min: float


def fatigue_rate(a: ArrayLike, mu: ArrayLike, p: FatigueParams) -> ArrayLike:
    r"""Return :math:`\dot\mu` of eq. 3.6 in 1/s.

    .. math:: \dot\mu = \frac{(\mu_{min} - \mu)\,a}{T_f} + \frac{(1 - \mu)(1 - a)}{T_r}

    ``a`` is the muscle activation in [0, 1] (eq. 6.6 writes it :math:`a_{ke}`; eq. 3.6 ``x``).
    """
    vector = np.full(core.N_LEG, np.nan)          # only the fatigue entries: eq. 3.6 reads nothing else
    vector[core.TF], vector[core.TR], vector[core.MU_MIN] = p.T_f, p.T_r, p.mu_min
    return core.fatigue_rate(a, mu, vector)


def fitness_response(a_mean: np.ndarray, dt_s: ArrayLike, p: FatigueParams, mu0: float = 1.0) -> np.ndarray:
    r"""Return the fitness :math:`\mu` at each sample for a sampled activation history.

    Over each interval eq. 3.6 is linear in :math:`\mu` with rate
    :math:`\lambda = a/T_f + (1-a)/T_r`; holding ``a`` at its interval mean (exact for the
    homogeneous part, since :math:`\lambda` is linear in ``a``) gives
    :math:`\mu_{k+1} = \mu^*_k + (\mu_k - \mu^*_k) e^{-\lambda_k \Delta t_k}`.
    Vectorised over the whole record, so a fit can integrate a session in milliseconds.

    Parameters
    ----------
    a_mean : ndarray, shape (n,)
        Mean activation over each interval from sample k to k+1.
    dt_s : ndarray or float
        Interval lengths in s.
    p : FatigueParams
    mu0 : float
        Fitness at the first sample (1 = rested).

    Returns
    -------
    ndarray, shape (n,)
        Fitness at each sample time.
    """
    a = np.asarray(a_mean, dtype=float)
    dt = np.broadcast_to(np.asarray(dt_s, dtype=float), a.shape)
    lam = a / p.T_f + (1.0 - a) / p.T_r
    mu_star = (p.mu_min * a / p.T_f + (1.0 - a) / p.T_r) / lam
    log_decay = -lam * dt
    mu, _ = solve_linear_recurrence(log_decay, mu_star * (1.0 - np.exp(log_decay)), mu0)
    return mu


def activation_and_fitness(t_s: np.ndarray, applied_mA: np.ndarray, threshold_mA: float, saturation_mA: float,
                           Ta: float, fatigue: FatigueParams) -> tuple[np.ndarray, np.ndarray]:
    """Return activation and fitness at each sample of a timeline, from a rested start (eq. 2.7, 2.6, 3.6).

    ``t_s`` in s and ``applied_mA`` in mA, each current held until the next sample.
    """
    dt = np.diff(t_s, append=t_s[-1])
    u = normalized_stimulation(applied_mA, threshold_mA, saturation_mA)
    a, a_mean = activation_response(u, dt, Ta)
    return a, fitness_response(a_mean, dt, fatigue)
