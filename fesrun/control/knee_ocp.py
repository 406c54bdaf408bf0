r"""The knee's optimal control problem for the NMPC: prediction models, equilibrium, terminal weight.

Two prediction models, compiled with numba for :mod:`fesrun.control.gradproj`:

* :data:`KNEE3` -- chapter 4's model, eq. 4.6 with eq. 4.3's torque-velocity
  :math:`\psi_v = 1 + c_3\dot\phi`: state ``[theta, theta_dot, a]``, fitness held at a constant.
* :data:`KNEE4` -- the same with the fitness as a fourth state (eq. 3.6), as chapter 6 adds it,
  so the prediction knows that the muscle it drives gets weaker.

Both take an input-disturbance torque ``tau_d`` (N m, extension positive) in the parameter vector:
the offset-free NMPC estimates it (:class:`fesrun.control.observer.DisturbanceObserver`) and the
equilibrium it regulates to includes it.

Both are the model's one definition (:mod:`fesrun.models.core`, with eq. 4.3's torque-velocity)
inlined into the solver's loops. Parameter vector (float64, see :func:`parameter_vector`): the
leg's (:func:`fesrun.models.core.leg_vector`), then tau_d and mu (the constant fitness of KNEE3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from scipy.linalg import solve_continuous_are

from ..actuators import QUADRICEPS
from ..models import core
from ..models.core import HALF_PI, N_LEG, TA, THETA_EQ
from ..models.knee import KneeParams
from ..models.subject import Subject
from .gradproj import OcpModel

# the leg's parameter vector (fesrun.models.core), then the two entries only the prediction models have
TAU_D, MU_CONST = N_LEG, N_LEG + 1
N_PARAMS = N_LEG + 2


HEUN_STEPS_PER_TA = 1.5
r"""The prediction's activation time constant is at least the horizon's grid step over this.

Heun's method on the lag :math:`\dot a = (u - a)/T_a` multiplies the error by :math:`1 - z + z^2/2`
per step, :math:`z = h/T_a`: beyond :math:`z = 2` it grows, and the prediction (and the solve) goes to
NaN. An identified ``Ta`` below ``h / 1.5`` (6.7 ms on 51 points over 0.5 s; a fit at its 3 ms floor
does this) is predicted as ``h / 1.5``: a lag shorter than the grid step is one the controller
can't act on anyway. The muscle estimator keeps the identified ``Ta`` (it is exact at any step).
"""


def parameter_vector(subject: Subject, tau_d_Nm: float = 0.0, fitness: float = 1.0,
                     grid_step_s: float = 0.0) -> np.ndarray:
    """Return the prediction models' parameter vector for a subject file's fitted parameters.

    The leg's vector (:func:`fesrun.models.core.leg_vector`; the fitness never moves without a
    fatigue model; ``Ta`` at least ``grid_step_s / 1.5``, :data:`HEUN_STEPS_PER_TA`), the
    input-disturbance torque ``tau_d_Nm`` and KNEE3's constant fitness.
    """
    Ta = max(subject.Ta, grid_step_s / HEUN_STEPS_PER_TA)
    return np.concatenate((core.leg_vector(subject.knee, Ta, subject.fatigue), (tau_d_Nm, fitness)))


@nb.njit(inline="always")
def knee3_f(x, u, p, dx):
    """Eq. 4.6: [theta_dot, theta_ddot, (u - a)/Ta] with the fitness held at p[MU_CONST]."""
    dx[0] = x[1]
    dx[1] = core.shank_accel(x[0], x[1], x[2], p[MU_CONST], p[TAU_D], p, True)
    dx[2] = core.activation_rate(u[0], x[2], p)


@nb.njit(inline="always")
def knee3_jac(x, u, p, A, B):
    """Eq. 4.13-4.16 at any point (A[1, :] written as derivatives in theta: dphi/dtheta = -1)."""
    d_theta, d_theta_dot, d_a, _ = core.shank_accel_partials(x[0], x[1], x[2], p[MU_CONST], p, True)
    A[0, 0] = 0.0
    A[0, 1] = 1.0
    A[0, 2] = 0.0
    A[1, 0] = d_theta
    A[1, 1] = d_theta_dot
    A[1, 2] = d_a
    A[2, 0] = 0.0
    A[2, 1] = 0.0
    A[2, 2] = -1.0 / p[TA]
    B[0, 0] = 0.0
    B[1, 0] = 0.0
    B[2, 0] = 1.0 / p[TA]


@nb.njit(inline="always")
def knee4_f(x, u, p, dx):
    """Eq. 4.6 with the fitness state of eq. 3.6: [theta_dot, theta_ddot, a_dot, mu_dot]."""
    dx[0] = x[1]
    dx[1] = core.shank_accel(x[0], x[1], x[2], x[3], p[TAU_D], p, True)
    dx[2] = core.activation_rate(u[0], x[2], p)
    dx[3] = core.fatigue_rate(x[2], x[3], p)


@nb.njit(inline="always")
def knee4_jac(x, u, p, A, B):
    """Jacobians of :func:`knee4_f` (eq. 6.12's structure for the FES-only knee)."""
    for i in range(4):
        for j in range(4):
            A[i, j] = 0.0
        B[i, 0] = 0.0
    A[0, 1] = 1.0
    A[1, 0], A[1, 1], A[1, 2], A[1, 3] = core.shank_accel_partials(x[0], x[1], x[2], x[3], p, True)
    A[2, 2] = -1.0 / p[TA]
    A[3, 2], A[3, 3] = core.fatigue_partials(x[2], x[3], p)
    B[2, 0] = 1.0 / p[TA]


# One input, the quadriceps' normalised stimulation in [0, 1] (eq. 4.5).
KNEE3 = OcpModel(nx=3, nu=1, f=knee3_f, jac=knee3_jac, name="knee, eq. 4.6", inputs=(QUADRICEPS.name,),
                 u_min=(0.0,), u_max=(1.0,))
KNEE4 = OcpModel(nx=4, nu=1, f=knee4_f, jac=knee4_jac, name="knee with fatigue, eq. 4.6 + 3.6",
                 inputs=(QUADRICEPS.name,), u_min=(0.0,), u_max=(1.0,))


def jacobians_at(model: OcpModel, x: np.ndarray, u: float, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (A, B) of ``model`` at ``(x, u)`` (eq. 4.13)."""
    A, B = np.zeros((model.nx, model.nx)), np.zeros((model.nx, model.nu))
    model.jac(np.asarray(x, dtype=float), np.array([u], dtype=float), p, A, B)
    return A, B


@dataclass(frozen=True)
class Equilibrium:
    """The state and input that hold a set point (eq. 4.17's ``a_eq``, ``u_eq``).

    Attributes
    ----------
    theta_rad : float
        The set point (controller frame).
    activation : float
        Activation that holds it, clipped to [0, 1].
    u : float
        The stimulation that keeps that activation (= ``activation``, eq. 4.4).
    required : float
        The unclipped activation: above 1 the set point can't be held (with this fitness), below
        0 the passive torque alone holds the leg beyond it.
    """

    theta_rad: float
    activation: float
    u: float
    required: float

    @property
    def feasible(self) -> bool:
        return 0.0 <= self.required <= 1.0


@nb.njit(cache=True)
def required_activation(theta, mu, tau_d, p):
    r"""Return the activation that holds set point ``theta`` (rad) at fitness ``mu`` against ``tau_d`` (N m), unclipped.

    Eq. 4.17's :math:`a_{eq}` (:func:`fesrun.models.core.static_activation`); ``inf`` where the
    muscle gives no torque. ``p``: a leg's or the prediction models' parameter vector.
    """
    phi = HALF_PI - theta - p[THETA_EQ]
    if not core.torque_length(phi, p) * mu > 0.0:
        return math.inf
    return core.static_activation(phi, mu, tau_d, p)


def equilibrium(knee: KneeParams, theta_rad: float, fitness: float = 1.0, tau_d_Nm: float = 0.0) -> Equilibrium:
    r"""Solve :math:`f(x_{des}, u_{des}) = 0` for a set point (section 4.2.2).

    At rest (:math:`\dot\theta = 0`) the activation enters eq. 4.6 linearly (:func:`required_activation`).
    """
    required = float(required_activation(theta_rad, fitness, tau_d_Nm, knee.vector))
    a = min(max(required, 0.0), 1.0)
    return Equilibrium(theta_rad, a, a, required)


@nb.njit(cache=True)
def _bracket(grid, x):
    """Return (i, w): ``x`` lies between grid[i] and grid[i + 1] at fraction w (clamped to the grid's ends)."""
    n = grid.shape[0]
    if n == 1 or x <= grid[0]:
        return 0, 0.0
    if x >= grid[n - 1]:
        return n - 2, 1.0
    i = np.searchsorted(grid, x) - 1
    return i, (x - grid[i]) / (grid[i + 1] - grid[i])


@nb.njit(cache=True)
def interpolate_table(grid_x, grid_y, table, x, y, out):
    """Write the bilinear interpolation of ``table`` (nx, ny, m, m) at (x, y) into ``out`` (m, m)."""
    i, wx = _bracket(grid_x, x)
    j, wy = _bracket(grid_y, y)
    i1 = min(i + 1, grid_x.shape[0] - 1)
    j1 = min(j + 1, grid_y.shape[0] - 1)
    m = out.shape[0]
    for a in range(m):
        for b in range(m):
            out[a, b] = ((1.0 - wx) * ((1.0 - wy) * table[i, j, a, b] + wy * table[i, j1, a, b])
                         + wx * ((1.0 - wy) * table[i1, j, a, b] + wy * table[i1, j1, a, b]))


def terminal_weight(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Solve the algebraic Riccati equation eq. 4.12, :math:`PA + A^TP - PBR^{-1}B^TP + Q = 0`, for P."""
    P = solve_continuous_are(np.asarray(A, float), np.asarray(B, float), np.asarray(Q, float),
                             np.atleast_2d(np.asarray(R, float)))
    return 0.5 * (P + P.T)


def closed_loop_poles(A: np.ndarray, B: np.ndarray, R: np.ndarray, P: np.ndarray) -> np.ndarray:
    r"""Return the eigenvalues of :math:`A - B R^{-1} B^T P` (the LQR the terminal weight belongs to)."""
    K = np.linalg.solve(np.atleast_2d(R), B.T @ P)
    return np.linalg.eigvals(A - B @ K)
