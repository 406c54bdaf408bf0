r"""Offset-free estimation: the shank's velocity and an input-disturbance torque from the encoder alone.

A fitted model never matches a person: a few N m of gravity, passive or active torque the model
gets wrong leave a model-based controller holding the wrong angle. The standard remedy
(offset-free MPC) estimates that error as a constant torque :math:`\tau_d` acting on the shank,

.. math:: \ddot\theta = f_2(\theta, \dot\theta, \hat a, \hat\mu) + \alpha\,\tau_d,\qquad \dot\tau_d = 0,

with a Luenberger observer on :math:`[\theta, \dot\theta, \tau_d]` driven by the measured angle;
the NMPC then predicts with :math:`\tau_d` and regulates to the equilibrium that includes it, so
a constant model error leaves no steady-state offset. The activation and fitness come from the
muscle estimator (integrated from the applied stimulation), as in chapters 3 and 4.

The observer gains place the three poles of the linearised error dynamics (double integrator plus
constant disturbance, sampled at ``dt``) at :math:`e^{-\omega_o dt}` (Ackermann's formula).
"""

from __future__ import annotations

import math

import numpy as np

from ..models import core
from ..models.knee import KneeParams


MAX_RATE_RAD_S = 50.0          # no shank swings faster: beyond it the estimate has diverged
MAX_DISTURBANCE_NM = 500.0     # an order beyond any model error or tap


def observer_gains(dt_s: float, alpha: float, bandwidth_rad_s: float) -> np.ndarray:
    """Return gains ``[l1, l2, l3]`` that put the observer's poles at ``exp(-bandwidth * dt)`` (triple)."""
    Phi = np.array([[1.0, dt_s, 0.5 * alpha * dt_s ** 2], [0.0, 1.0, alpha * dt_s], [0.0, 0.0, 1.0]])
    H = np.array([[1.0, 0.0, 0.0]])
    z = math.exp(-bandwidth_rad_s * dt_s)
    # Filter form x+ = x- + L (y - H x-), x-(k+1) = Phi x+(k): the error obeys e+ = (Phi - L H Phi) e+,
    # so Ackermann's formula is applied to the pair (Phi, C = H Phi).
    O = np.vstack([H @ Phi, H @ Phi @ Phi, H @ Phi @ Phi @ Phi])      # observability matrix of (Phi, C)
    coeffs = np.poly([z, z, z])                                       # desired characteristic polynomial
    pPhi = (coeffs[0] * np.linalg.matrix_power(Phi, 3) + coeffs[1] * Phi @ Phi + coeffs[2] * Phi
            + coeffs[3] * np.eye(3))
    return pPhi @ np.linalg.solve(O, np.array([0.0, 0.0, 1.0]))


class DisturbanceObserver:
    """Velocity and input-disturbance estimate for the offset-free NMPC (see module docstring).

    Parameters
    ----------
    knee : KneeParams
        The controller's (fitted) knee model.
    dt_s : float
        Sample interval in s.
    bandwidth_rad_s : float
        Observer bandwidth: higher follows faster, lower smooths the encoder's quantisation more.
    instant_activation : bool
        The muscle has no activation dynamics (section 5.1): the activation given at each update
        held over the whole past interval, instead of moving from the last one to it.
    """

    def __init__(self, knee: KneeParams, dt_s: float, bandwidth_rad_s: float = 10.0, instant_activation: bool = False):
        self.knee = knee
        self.instant_activation = instant_activation
        self.dt_s = dt_s
        self.bandwidth_rad_s = bandwidth_rad_s
        self.gains = observer_gains(dt_s, knee.alpha, bandwidth_rad_s)
        self._p = knee.vector
        self.theta = 0.0
        self.velocity = 0.0
        self.disturbance_Nm = 0.0
        self._a = 0.0
        self._mu = 1.0
        self._known_Nm = 0.0        # a torque the controller knows it applied (a motor's) over the interval

    def reset(self, theta_rad: float, activation: float = 0.0, fitness: float = 1.0) -> None:
        """Start at rest at ``theta_rad`` with no disturbance."""
        self.theta, self.velocity, self.disturbance_Nm = theta_rad, 0.0, 0.0
        self._a, self._mu = activation, fitness

    def _accel(self, theta: float, theta_dot: float, a: float, mu: float) -> float:
        """The model's acceleration (eq. 4.6, eq. 4.3's torque-velocity) with the estimated disturbance."""
        return core.shank_accel(theta, theta_dot, a, mu, self.disturbance_Nm + self._known_Nm, self._p, True)

    def update(self, theta_rad: float, activation: float, fitness: float,
               known_torque_Nm: float = 0.0) -> tuple[float, float]:
        """Predict over the last interval (Heun), correct with the measured angle; return (velocity, tau_d).

        ``known_torque_Nm``: a torque on the shank the controller knows it applied over the last
        interval (a knee motor's, extension positive); it is part of the prediction, not of ``tau_d``.
        """
        self._known_Nm = known_torque_Nm if math.isfinite(known_torque_Nm) else 0.0
        h = self.dt_s
        a0, a1 = self._a, activation          # activation at the start and end of the interval
        if self.instant_activation:
            a0 = activation                   # (held over the interval: it is the stimulation that was applied)
        th, thd = self.theta, self.velocity
        acc0 = self._accel(th, thd, a0, self._mu)
        th_p, thd_p = th + h * thd, thd + h * acc0
        acc1 = self._accel(th_p, thd_p, a1, fitness)
        if not (math.isfinite(acc1) and math.isfinite(theta_rad)):
            # the estimate left the model's range, or the reading is no number (a glitch): start again
            self.reset(theta_rad if math.isfinite(theta_rad) else th, activation, fitness)
            return self.velocity, self.disturbance_Nm
        th_pred = th + 0.5 * h * (thd + thd_p)
        thd_pred = thd + 0.5 * h * (acc0 + acc1)
        innovation = theta_rad - th_pred
        l1, l2, l3 = self.gains
        self.theta = th_pred + l1 * innovation
        self.velocity = thd_pred + l2 * innovation
        self.disturbance_Nm += l3 * innovation
        self._a, self._mu = activation, fitness
        if not (abs(self.theta - theta_rad) <= 1.0 and abs(self.velocity) <= MAX_RATE_RAD_S
                and abs(self.disturbance_Nm) <= MAX_DISTURBANCE_NM):
            self.reset(theta_rad, activation, fitness)   # diverged (NaN included): no estimate beats a wild one
        return self.velocity, self.disturbance_Nm
