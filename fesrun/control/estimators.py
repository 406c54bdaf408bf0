r"""State estimates shared by the controllers: velocity from the encoder, activation and fitness from the input.

Only the angle is measured (section 4.3). The velocity is a filtered backward difference; the
muscle activation (eq. 2.6 / 3.28) and fitness (eq. 3.6 / 3.27) are integrated from the
normalised stimulation that was applied, with the subject file's fitted ``Ta`` and fatigue
parameters, "as was done for the fatigue compensation controller in Chapter 3".
"""

from __future__ import annotations

import math

from ..models import FatigueParams


class VelocityFilter:
    r"""Rate of a sampled angle by a first-order filtered difference (a "dirty derivative").

    .. math:: v_k = a\,v_{k-1} + (1 - a)\,\frac{\theta_k - \theta_{k-1}}{\Delta t},\qquad a = e^{-2\pi f_c \Delta t}

    The encoder's quantisation (0.088 deg at 4096 counts/rev) makes a raw difference jump by
    ~8.8 deg/s at 100 Hz; the low pass trades that noise for a lag of :math:`1/(2\pi f_c)`.

    Parameters
    ----------
    dt_s : float
        Sample interval in s.
    cutoff_Hz : float
        Corner frequency of the low pass in Hz.
    """

    def __init__(self, dt_s: float, cutoff_Hz: float = 10.0):
        if not (dt_s > 0 and cutoff_Hz > 0):
            raise ValueError("dt_s and cutoff_Hz must be positive")
        self.dt_s = dt_s
        self.cutoff_Hz = cutoff_Hz
        self._a = math.exp(-2.0 * math.pi * cutoff_Hz * dt_s)
        self._last: float | None = None
        self.value = 0.0

    def reset(self, theta_rad: float, velocity_rad_s: float = 0.0) -> None:
        """Start from ``theta_rad`` at rest."""
        self._last = theta_rad
        self.value = velocity_rad_s

    def update(self, theta_rad: float) -> float:
        """Take the next sample and return the filtered rate in rad/s (a non-finite sample is skipped)."""
        if not math.isfinite(theta_rad):
            return self.value
        if self._last is None:
            self._last = theta_rad
        raw = (theta_rad - self._last) / self.dt_s
        self._last = theta_rad
        self.value = self._a * self.value + (1.0 - self._a) * raw
        return self.value


class MuscleEstimator:
    r"""Activation and fitness estimates integrated from the applied stimulation (eq. 3.27, 3.28).

    Over each interval the stimulation ``u`` is held, so eq. 2.6 is solved exactly,
    :math:`\hat a_{k+1} = u + (\hat a_k - u)e^{-\Delta t/T_a}`; eq. 3.6 is linear in the fitness
    for a given activation and is solved exactly with the activation held at its interval mean
    (as :func:`fesrun.models.fitness_response` does for the fits).

    Parameters
    ----------
    dt_s : float
        Sample interval in s.
    Ta : float
        Fitted activation time constant in s (eq. 3.28's :math:`2/\hat w`, ERRATA eq. 3.4).
    fatigue : FatigueParams or None
        Fitted fatigue parameters; ``None`` keeps the fitness at 1 (no fatigue model).
    """

    def __init__(self, dt_s: float, Ta: float, fatigue: FatigueParams | None):
        self.dt_s = dt_s
        self.Ta = Ta
        self.fatigue = fatigue
        # Ta = 0: no activation dynamics (section 5.1), the activation is the stimulation at once
        self._decay = math.exp(-dt_s / Ta) if Ta > 0.0 else 0.0
        self._mean_frac = (Ta / dt_s) * (1.0 - self._decay)
        self.activation = 0.0
        self.fitness = 1.0

    def reset(self, activation: float = 0.0, fitness: float = 1.0) -> None:
        """Start from a rested muscle (``fitness = 1``, eq. 3.27's :math:`\\hat\\mu(0)`)."""
        self.activation = activation
        self.fitness = fitness

    def advance(self, u: float) -> tuple[float, float]:
        """Integrate one interval with stimulation ``u`` held; return ``(activation, fitness)``."""
        a0 = self.activation
        a1 = u + (a0 - u) * self._decay
        f = self.fatigue
        if f is not None:
            a_mean = u + (a0 - u) * self._mean_frac
            rate = a_mean / f.T_f + (1.0 - a_mean) / f.T_r
            target = (f.mu_min * a_mean / f.T_f + (1.0 - a_mean) / f.T_r) / rate
            self.fitness = target + (self.fitness - target) * math.exp(-rate * self.dt_s)
        self.activation = a1
        return a1, self.fitness
