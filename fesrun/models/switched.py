r"""The switched hybrid knee of chapter 5 (eq. 5.1-5.10): FES *or* a motor drives the shank.

Eq. 5.8 in fesrun's shank frame (ERRATA "Sign of the passive torque"):

.. math:: \ddot\theta = -\beta\sin(\theta + \theta_{eq}) + \alpha\left(\tau_p(\phi, \dot\phi) + B_\sigma u_1\right),
          \qquad B_\sigma = \psi_l(\phi)\psi_v(\dot\phi)\,\mu\,\sigma_k + K_m\sigma_m \quad\text{(eq. 5.9)}

with :math:`\sigma_k = 1, \sigma_m = 0` while FES drives (``u_1`` the normalised stimulation) and
:math:`\sigma_k = 0, \sigma_m = 1` while the motor does (``u_1`` its current, A). It is the model's one
definition (:mod:`fesrun.models.core`): the stimulated torque is the core's
:math:`\psi_l\psi_v a\mu` with ``a = u_1`` (section 5.1 has no activation dynamics), the motor's an
external torque. Eq. 5.9's :math:`\kappa_k, \kappa_m` scale ``u_1`` and cancel in the feedback
linearisation (eq. 5.14), so they are left out (Table 5.2 sets both to 1).

Every function takes floats (they are what a 100 Hz controller calls).
"""

from __future__ import annotations

import numba as nb

from . import core
from .core import ALPHA, HALF_PI, THETA_EQ

FES, MOTOR = 0, 1          # sigma: which actuator drives (eq. 5.10)


@nb.njit(cache=True)
def drift_accel(theta, theta_dot, p):
    r"""Return the shank's acceleration with no input, rad/s^2: :math:`-\beta\sin(\theta+\theta_{eq}) + \alpha\tau_p`."""
    return core.shank_accel(theta, theta_dot, 0.0, 1.0, 0.0, p, False)


@nb.njit(cache=True)
def input_gain(theta, theta_dot, mu, sigma, torque_constant_Nm_per_A, p):
    r"""Return :math:`B_\sigma` of eq. 5.9: N m per unit stimulation (FES) or per ampere (motor).

    :math:`\psi_l\psi_v\mu` with section 5.1's curves is positive for every state and fitness above 0
    (eq. 5.9's argument that the linearisation is always defined); with chapter 2's parabola it
    can vanish, and the caller must not divide by it then.
    """
    if sigma == MOTOR:
        return torque_constant_Nm_per_A
    phi = HALF_PI - theta - p[THETA_EQ]
    return core.torque_length(phi, p) * core.torque_velocity(-theta_dot, p) * mu


@nb.njit(cache=True)
def linearizing_torque(theta, theta_dot, accel_wanted, p):
    r"""Return the actuator torque :math:`B_\sigma u_1` (N m) that gives the shank ``accel_wanted`` (rad/s^2).

    Eq. 5.14 solved for the torque: :math:`B_\sigma u_1 = (\ddot\theta_{want} - f_{drift})/\alpha`
    with :math:`\ddot\theta_{want} = \ddot q_d - u_2` (so that :math:`\dot e_2 = u_2`, eq. 5.15).
    """
    return (accel_wanted - drift_accel(theta, theta_dot, p)) / p[ALPHA]


@nb.njit(cache=True)
def accel_partials(theta, theta_dot, u1, mu, sigma, torque_constant_Nm_per_A, p):
    r"""Return the Jacobian row of eq. 5.8's :math:`\ddot\theta`: by theta, theta_dot, mu and ``u_1``."""
    if sigma == MOTOR:
        d_theta, d_theta_dot, _, _ = core.shank_accel_partials(theta, theta_dot, 0.0, mu, p, False)
        return d_theta, d_theta_dot, 0.0, p[ALPHA] * torque_constant_Nm_per_A
    d_theta, d_theta_dot, d_a, d_mu = core.shank_accel_partials(theta, theta_dot, u1, mu, p, False)
    return d_theta, d_theta_dot, d_mu, d_a
