r"""The knee's optimal control problem for the NMPC: prediction models, equilibrium, terminal weight.

Two prediction models, compiled with numba for :mod:`fesrun.control.gradproj`:

* :data:`KNEE3` -- chapter 4's model, eq. 4.6 with eq. 4.3's torque-velocity
  :math:`\psi_v = 1 + c_3\dot\phi`: state ``[theta, theta_dot, a]``, fitness held at a constant.
* :data:`KNEE4` -- the same with the fitness as a fourth state (eq. 3.6), as chapter 6 adds it,
  so the prediction knows that the muscle it drives gets weaker.

Both take an input-disturbance torque ``tau_d`` (N m, extension positive) in the parameter vector:
the offset-free NMPC estimates it (:class:`fesrun.control.observer.DisturbanceObserver`) and the
equilibrium it regulates to includes it.

Parameter vector (float64, see :func:`parameter_vector`): alpha, beta, theta_eq, phi0, d1..d6,
c0..c3, Ta, T_f, T_r, mu_min, tau_d, mu (the constant fitness of KNEE3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from scipy.linalg import solve_continuous_are

from ..models.knee import KneeParams, passive_torque, torque_length
from ..subjects import Subject
from .gradproj import OcpModel

# indices into the parameter vector
(ALPHA, BETA, THETA_EQ, PHI0, D1, D2, D3, D4, D5, D6, C0, C1, C2, C3, TA, TF, TR, MU_MIN, TAU_D,
 MU_CONST) = range(20)
N_PARAMS = 20
HALF_PI = 0.5 * math.pi


def parameter_vector(subject: Subject, tau_d_Nm: float = 0.0, fitness: float = 1.0) -> np.ndarray:
    """Return the prediction models' parameter vector for a subject file's fitted parameters."""
    k, f = subject.knee, subject.fatigue
    p = np.zeros(N_PARAMS)
    p[ALPHA:C3 + 1] = [k.alpha, k.beta, k.theta_eq, k.phi0, k.d1, k.d2, k.d3, k.d4, k.d5, k.d6,
                       k.c0, k.c1, k.c2, k.c3]
    p[TA] = subject.Ta
    if f is not None:
        p[TF], p[TR], p[MU_MIN] = f.T_f, f.T_r, f.mu_min
    else:                              # no fatigue model: the fitness never moves
        p[TF], p[TR], p[MU_MIN] = math.inf, math.inf, 1.0
    p[TAU_D] = tau_d_Nm
    p[MU_CONST] = fitness
    return p


@nb.njit(inline="always")
def _accel_terms(theta, theta_dot, a, mu, p):
    """Return (theta_ddot, psi_l, psi_v, dpsi_l/dphi, passive stiffness) of eq. 4.6 with eq. 4.3."""
    phi = HALF_PI - theta - p[THETA_EQ]
    phi_dot = -theta_dot
    e4 = p[D3] * math.exp(p[D4] * phi)
    e6 = p[D5] * math.exp(p[D6] * phi)
    tau_p = p[D1] * (phi - p[PHI0]) + p[D2] * phi_dot + e4 - e6
    psi_l = (p[C2] * phi + p[C1]) * phi + p[C0]
    psi_v = 1.0 + p[C3] * phi_dot
    acc = -p[BETA] * math.sin(theta + p[THETA_EQ]) + p[ALPHA] * (tau_p + psi_l * psi_v * a * mu + p[TAU_D])
    stiffness = p[D1] + p[D4] * e4 - p[D6] * e6
    return acc, psi_l, psi_v, 2.0 * p[C2] * phi + p[C1], stiffness


@nb.njit(inline="always")
def knee3_f(x, u, p, dx):
    """Eq. 4.6: [theta_dot, theta_ddot, (u - a)/Ta] with the fitness held at p[MU_CONST]."""
    acc, _, _, _, _ = _accel_terms(x[0], x[1], x[2], p[MU_CONST], p)
    dx[0] = x[1]
    dx[1] = acc
    dx[2] = (u[0] - x[2]) / p[TA]


@nb.njit(inline="always")
def knee3_jac(x, u, p, A, B):
    """Eq. 4.13-4.16 at any point (A[1, :] written as derivatives in theta: dphi/dtheta = -1)."""
    mu = p[MU_CONST]
    _, psi_l, psi_v, dpsi_l, stiffness = _accel_terms(x[0], x[1], x[2], mu, p)
    alpha = p[ALPHA]
    A[0, 0] = 0.0
    A[0, 1] = 1.0
    A[0, 2] = 0.0
    A[1, 0] = -p[BETA] * math.cos(x[0] + p[THETA_EQ]) - alpha * (stiffness + dpsi_l * psi_v * x[2] * mu)
    A[1, 1] = -alpha * (p[D2] + psi_l * p[C3] * x[2] * mu)
    A[1, 2] = alpha * psi_l * psi_v * mu
    A[2, 0] = 0.0
    A[2, 1] = 0.0
    A[2, 2] = -1.0 / p[TA]
    B[0, 0] = 0.0
    B[1, 0] = 0.0
    B[2, 0] = 1.0 / p[TA]


@nb.njit(inline="always")
def knee4_f(x, u, p, dx):
    """Eq. 4.6 with the fitness state of eq. 3.6: [theta_dot, theta_ddot, a_dot, mu_dot]."""
    acc, _, _, _, _ = _accel_terms(x[0], x[1], x[2], x[3], p)
    dx[0] = x[1]
    dx[1] = acc
    dx[2] = (u[0] - x[2]) / p[TA]
    dx[3] = (p[MU_MIN] - x[3]) * x[2] / p[TF] + (1.0 - x[3]) * (1.0 - x[2]) / p[TR]


@nb.njit(inline="always")
def knee4_jac(x, u, p, A, B):
    """Jacobians of :func:`knee4_f` (eq. 6.12's structure for the FES-only knee)."""
    mu = x[3]
    _, psi_l, psi_v, dpsi_l, stiffness = _accel_terms(x[0], x[1], x[2], mu, p)
    alpha = p[ALPHA]
    for i in range(4):
        for j in range(4):
            A[i, j] = 0.0
        B[i, 0] = 0.0
    A[0, 1] = 1.0
    A[1, 0] = -p[BETA] * math.cos(x[0] + p[THETA_EQ]) - alpha * (stiffness + dpsi_l * psi_v * x[2] * mu)
    A[1, 1] = -alpha * (p[D2] + psi_l * p[C3] * x[2] * mu)
    A[1, 2] = alpha * psi_l * psi_v * mu
    A[1, 3] = alpha * psi_l * psi_v * x[2]
    A[2, 2] = -1.0 / p[TA]
    A[3, 2] = (p[MU_MIN] - mu) / p[TF] - (1.0 - mu) / p[TR]
    A[3, 3] = -x[2] / p[TF] - (1.0 - x[2]) / p[TR]
    B[2, 0] = 1.0 / p[TA]


KNEE3 = OcpModel(nx=3, nu=1, f=knee3_f, jac=knee3_jac, name="knee, eq. 4.6")
KNEE4 = OcpModel(nx=4, nu=1, f=knee4_f, jac=knee4_jac, name="knee with fatigue, eq. 4.6 + 3.6")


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


def equilibrium(knee: KneeParams, theta_rad: float, fitness: float = 1.0, tau_d_Nm: float = 0.0) -> Equilibrium:
    r"""Solve :math:`f(x_{des}, u_{des}) = 0` for a set point (section 4.2.2).

    At rest (:math:`\dot\theta = 0`) the activation enters eq. 4.6 linearly:
    :math:`a = (\beta/\alpha \sin(\theta + \theta_{eq}) - \tau_p(\phi, 0) - \tau_d) / (\psi_l(\phi)\,\mu)`.
    """
    phi = HALF_PI - theta_rad - knee.theta_eq
    gravity = knee.beta / knee.alpha * math.sin(theta_rad + knee.theta_eq)
    active = float(torque_length(phi, knee)) * fitness
    needed = gravity - float(passive_torque(phi, 0.0, knee)) - tau_d_Nm
    required = needed / active if active > 0 else math.inf
    a = min(max(required, 0.0), 1.0)
    return Equilibrium(theta_rad, a, a, required)


def terminal_weight(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Solve the algebraic Riccati equation eq. 4.12, :math:`PA + A^TP - PBR^{-1}B^TP + Q = 0`, for P."""
    P = solve_continuous_are(np.asarray(A, float), np.asarray(B, float), np.asarray(Q, float),
                             np.atleast_2d(np.asarray(R, float)))
    return 0.5 * (P + P.T)


def closed_loop_poles(A: np.ndarray, B: np.ndarray, R: np.ndarray, P: np.ndarray) -> np.ndarray:
    r"""Return the eigenvalues of :math:`A - B R^{-1} B^T P` (the LQR the terminal weight belongs to)."""
    K = np.linalg.solve(np.atleast_2d(R), B.T @ P)
    return np.linalg.eigvals(A - B @ K)
