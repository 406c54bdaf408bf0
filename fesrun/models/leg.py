r"""The shank with activation and fatigue: state-space model of eq. 4.6 extended by eq. 3.6.

State :math:`x = [\theta, \dot\theta, a, \mu]` (rad, rad/s, -, -), input ``u`` = normalised
stimulation in [0, 1] (eq. 2.7 / 4.5), optional external torque :math:`\tau_{ext}` in N m
(a disturbance or, later, a motor) acting in the theta (extension) direction:

.. math::

    \dot x = f(x, u) = \begin{bmatrix}
        x_2 \\
        -\beta\sin(x_1 + \theta_{eq}) + \alpha\left(\tau_p(\phi,\dot\phi)
            + \psi_l(\phi)\psi_v(\dot\phi)\,x_3 x_4 + \tau_{ext}\right) \\
        (u - x_3)/T_a \\
        (\mu_{min} - x_4)x_3/T_f + (1 - x_4)(1 - x_3)/T_r
    \end{bmatrix},\qquad \phi = \pi/2 - x_1 - \theta_{eq},\ \dot\phi = -x_2

Eq. 4.6 is the case :math:`\mu \equiv 1`; eq. 6.7's fatigue row is eq. 3.6 with :math:`a` for ``x``.
Without fatigue parameters the fitness stays constant.

Everything here calls the model's one compiled definition, :mod:`fesrun.models.core`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from . import core
from .fatigue import FatigueParams
from .knee import KneeParams

STATE_NAMES = ("theta", "theta_dot", "activation", "fitness")


@dataclass(frozen=True)
class LegParams:
    """Everything the state equation needs.

    Attributes
    ----------
    knee : KneeParams
    Ta : float
        Activation time constant in s (eq. 2.6).
    fatigue : FatigueParams or None
        ``None``: no fatigue, the fitness state stays where it starts.
    """

    knee: KneeParams
    Ta: float
    fatigue: FatigueParams | None = None

    @cached_property
    def vector(self) -> np.ndarray:
        """The parameters as :mod:`fesrun.models.core` takes them (computed once; do not modify)."""
        return core.leg_vector(self.knee, self.Ta, self.fatigue)


def rhs(t: float, x, u, p: LegParams, tau_ext=0.0) -> np.ndarray:
    r"""Return :math:`\dot x = f(x, u)` (see module docstring).

    Parameters
    ----------
    t : float
        Time in s (the model is time-invariant; kept for the common signature).
    x : array_like, shape (4,) or (4, n)
        State ``[theta rad, theta_dot rad/s, activation, fitness]``.
    u : float or ndarray
        Normalised stimulation in [0, 1].
    p : LegParams
    tau_ext : float or ndarray
        External torque in N m, extension positive.

    Returns
    -------
    ndarray, shape like ``x``
    """
    x = np.asarray(x, dtype=float)
    v = p.vector
    theta, theta_dot, a, mu = x[0], x[1], x[2], x[3]
    rows = (theta_dot, core.shank_accel(theta, theta_dot, a, mu, tau_ext, v, False), core.activation_rate(u, a, v),
            core.fatigue_rate(a, mu, v))
    return np.array(np.broadcast_arrays(*rows))


def jacobians(t: float, x, u: float, p: LegParams) -> tuple[np.ndarray, np.ndarray]:
    r"""Return the analytic Jacobians :math:`\partial f/\partial x` (4x4) and :math:`\partial f/\partial u` (4x1).

    For the NMPC of chapter 4 and the DCA of chapter 6; tested against finite differences.
    On the clipped branches of eq. 2.5 the derivative of :math:`\psi_v` is taken as 0.

    Parameters
    ----------
    t : float
        Time in s (unused).
    x : array_like, shape (4,)
        State.
    u : float
        Normalised stimulation.
    p : LegParams

    Returns
    -------
    A : ndarray, shape (4, 4)
    B : ndarray, shape (4, 1)
    """
    theta, theta_dot, a, mu = (float(v) for v in np.asarray(x, dtype=float))
    v = p.vector
    A = np.zeros((4, 4))
    A[0, 1] = 1.0
    A[1, :] = core.shank_accel_partials(theta, theta_dot, a, mu, v, False)
    A[2, 2] = -1.0 / p.Ta
    A[3, 2:] = core.fatigue_partials(a, mu, v)
    B = np.zeros((4, 1))
    B[2, 0] = 1.0 / p.Ta
    return A, B


def simulate(p: LegParams, t_s: np.ndarray, u: np.ndarray, x0, max_step_s: float = 1e-3,
             tau_ext: np.ndarray | None = None) -> np.ndarray:
    """Integrate the leg with inputs held between samples and return the state at each sample.

    Parameters
    ----------
    p : LegParams
    t_s : ndarray, shape (n,)
        Increasing sample times in s.
    u : ndarray, shape (n,)
        Normalised stimulation held from ``t_s[k]`` to ``t_s[k+1]``.
    x0 : array_like, shape (4,)
        State at ``t_s[0]``.
    max_step_s : float
        Largest RK4 substep in s; each interval is split into equal substeps no longer than this.
    tau_ext : ndarray, shape (n,), optional
        External torque in N m held like ``u``.

    Returns
    -------
    ndarray, shape (n, 4)
        Rows after the state left the finite numbers (parameters that make the leg diverge) are NaN.
    """
    t_s = np.ascontiguousarray(t_s, dtype=float)
    n = t_s.size
    u = np.ascontiguousarray(np.broadcast_to(np.asarray(u, dtype=float), (n,)))
    ext = np.zeros(n) if tau_ext is None else np.ascontiguousarray(np.broadcast_to(np.asarray(tau_ext, float), (n,)))
    out = np.empty((n, 4))
    if n:
        core.simulate_held(t_s, u, ext, np.asarray(x0, dtype=float), float(max_step_s), p.vector, out)
    return out
