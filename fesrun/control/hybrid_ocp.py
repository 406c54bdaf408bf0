r"""The hybrid knee's optimal control problem for dynamic control allocation (chapter 6).

Eq. 6.7: the knee of eq. 4.6 with the fitness state of eq. 6.6 and a motor torque on the shank,

.. math:: \dot x = \begin{bmatrix} x_2 \\
          -\beta\sin(x_1 + \theta_{eq}) + \alpha(\tau_p + \psi_l\psi_v x_3 x_4 + u_1 + \tau_d) \\
          (u_2 - x_3)/T_a \\ (\mu_{min} - x_4)x_3/T_f + (1 - x_4)(1 - x_3)/T_r \end{bmatrix},
          \qquad x = [\theta, \dot\theta, a, \mu],\ u = [\tau_m, u_{ke}]

(the signs of ERRATA "Sign of the passive torque"; ``tau_d`` the offset-free NMPC's disturbance,
:mod:`fesrun.control.knee_ocp`). It is the model's one definition (:mod:`fesrun.models.core`)
with eq. 4.3's torque-velocity, inlined into the gradient-projection solver's loops, so the DCA
shares the NMPC's solver (:mod:`fesrun.control.gradproj`) and parameter vector
(:func:`fesrun.control.knee_ocp.parameter_vector`).

The Jacobians have eq. 6.12's structure with ERRATA's correction: the motor torque drives only
the shank's acceleration, ``B = [[0, 0], [alpha, 0], [0, 1/Ta], [0, 0]]`` (the printed
``B[2, 0] = 6.25`` is a stray entry); in the solver the motor's column is scaled (``MOTOR_SCALE``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from ..actuators import KNEE_MOTOR, QUADRICEPS
from ..models import core
from ..models.core import ALPHA, HALF_PI, TA, THETA_EQ
from .gradproj import OcpModel
from .knee_ocp import N_PARAMS, TAU_D

# The solver takes one step size for both inputs, so the motor's torque is solved for as a fraction of
# a scale (the motor's limit, N m): both inputs are then of order 1 and the steps suit both. The scale is
# the parameter vector's entry after the NMPC's (fesrun.control.knee_ocp.parameter_vector).
MOTOR_SCALE = N_PARAMS
N_HYBRID_PARAMS = N_PARAMS + 1


@nb.njit(inline="always")
def hybrid_f(x, u, p, dx):
    """Eq. 6.7: [theta_dot, theta_ddot, a_dot, mu_dot] with the motor torque u[0] p[MOTOR_SCALE] (N m) and
    the stimulation u[1]."""
    dx[0] = x[1]
    dx[1] = core.shank_accel(x[0], x[1], x[2], x[3], u[0] * p[MOTOR_SCALE] + p[TAU_D], p, True)
    dx[2] = core.activation_rate(u[1], x[2], p)
    dx[3] = core.fatigue_rate(x[2], x[3], p)


@nb.njit(inline="always")
def hybrid_jac(x, u, p, A, B):
    """Jacobians of :func:`hybrid_f` (eq. 6.12 with ERRATA's B[2, 0] = 0)."""
    for i in range(4):
        for j in range(4):
            A[i, j] = 0.0
        B[i, 0] = 0.0
        B[i, 1] = 0.0
    A[0, 1] = 1.0
    A[1, 0], A[1, 1], A[1, 2], A[1, 3] = core.shank_accel_partials(x[0], x[1], x[2], x[3], p, True)
    A[2, 2] = -1.0 / p[TA]
    A[3, 2], A[3, 3] = core.fatigue_partials(x[2], x[3], p)
    B[1, 0] = p[ALPHA] * p[MOTOR_SCALE]
    B[2, 1] = 1.0 / p[TA]


# Two inputs: the motor's torque as a fraction of p[MOTOR_SCALE] (its box is the subject file's motor
# limit) and the quadriceps' normalised stimulation in [0, 1].
HYBRID = OcpModel(nx=4, nu=2, f=hybrid_f, jac=hybrid_jac, name="hybrid knee, eq. 6.7",
                  inputs=(KNEE_MOTOR.name, QUADRICEPS.name), u_min=(-math.inf, 0.0), u_max=(math.inf, 1.0))
MOTOR, STIM = 0, 1          # the inputs' indices


@dataclass(frozen=True)
class SharedEquilibrium:
    r"""The desired state and inputs of a set point when FES and motor share its torque (eq. 6.11, ERRATA).

    The torque that holds the shank still at the set point (against gravity, the passive torque
    and the estimated disturbance) is split: ``fes_share`` of it from the stimulated muscle *when
    rested* (:math:`\psi_l\psi_v(0)\,a_{des} = s\,\tau_{req}`, as the printed ``u_des = 0.083`` is),
    the rest from the motor. The desired fitness is 1: eq. 6.12's ``A[3, 2] = -0.345`` is the
    linearisation at :math:`\mu_d = 1`, and the cost then weighs every loss of fitness.

    Attributes
    ----------
    theta_rad : float
    torque_Nm : float
        The torque that holds the set point, N m (extension positive).
    activation : float
        Desired activation (= desired stimulation), clipped to [0, 1].
    motor_Nm : float
        Desired motor torque, N m: the remainder, clipped to the motor's limit.
    """

    theta_rad: float
    torque_Nm: float
    activation: float
    motor_Nm: float

    @property
    def x_des(self) -> np.ndarray:
        return np.array([self.theta_rad, 0.0, self.activation, 1.0])

    @property
    def u_des(self) -> np.ndarray:
        return np.array([self.motor_Nm, self.activation])


@nb.njit(cache=True)
def holding_torque(theta, tau_d, p):
    """Return the torque in N m that holds the shank still at ``theta`` (rad) against gravity, the passive
    torque and ``tau_d`` (N m): the static balance of eq. 6.7's second row."""
    phi = HALF_PI - theta - p[THETA_EQ]
    return -(core.passive_torque(phi, 0.0, p) + core.gravity_torque(phi, p) + tau_d)


@nb.njit(cache=True)
def rested_muscle_torque(theta, p):
    r"""Return :math:`\psi_l(\phi)\psi_v(0)` in N m: the torque of full activation of a rested muscle at ``theta``."""
    phi = HALF_PI - theta - p[THETA_EQ]
    return core.torque_length(phi, p) * core.torque_velocity(0.0, p)


def shared_equilibrium(theta_rad: float, p: np.ndarray, fes_share: float, motor_limit_Nm: float,
                       tau_d_Nm: float = 0.0, fitness: float = 1.0) -> SharedEquilibrium:
    """Return the set point's :class:`SharedEquilibrium` for a prediction parameter vector ``p``.

    The desired activation is the rested muscle's share; the desired motor torque is what that
    activation leaves at ``fitness`` (1, the source's: the motor's desired torque never grows as the
    muscle tires; the estimated fitness: the motor's desired torque takes up the muscle's shortfall).
    """
    torque = float(holding_torque(theta_rad, tau_d_Nm, p))
    muscle = float(rested_muscle_torque(theta_rad, p))
    a = min(max(fes_share * torque / muscle, 0.0), 1.0) if muscle > 0.0 else 0.0
    motor = min(max(torque - muscle * a * fitness, -motor_limit_Nm), motor_limit_Nm)
    return SharedEquilibrium(theta_rad, torque, a, motor)
