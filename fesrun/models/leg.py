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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .fatigue import FatigueParams, fatigue_rate
from .knee import (NUMPY, KneeParams, anatomical_angle, passive_stiffness, passive_torque,
                   torque_length, torque_length_slope, torque_velocity, torque_velocity_slope)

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


def _rhs(x0, x1, x2, x3, u, p: LegParams, tau_ext, ops):
    k = p.knee
    phi = anatomical_angle(x0, k.theta_eq)
    phi_dot = -x1
    tau = (passive_torque(phi, phi_dot, k, ops)
           + torque_length(phi, k) * torque_velocity(phi_dot, k, ops) * x2 * x3 + tau_ext)
    acc = -k.beta * ops.sin(x0 + k.theta_eq) + k.alpha * tau
    da = (u - x2) / p.Ta
    dmu = 0.0 * x3 if p.fatigue is None else fatigue_rate(x2, x3, p.fatigue)     # 0 shaped like x3
    return x1, acc, da, dmu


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
    return np.array(_rhs(x[0], x[1], x[2], x[3], u, p, tau_ext, NUMPY))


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
    x = np.asarray(x, dtype=float)
    theta, theta_dot, a, mu = x
    k = p.knee
    phi = anatomical_angle(theta, k.theta_eq)
    phi_dot = -theta_dot
    psi_l = torque_length(phi, k)
    psi_v = torque_velocity(phi_dot, k)
    A = np.zeros((4, 4))
    A[0, 1] = 1.0
    # d(phi)/d(theta) = -1 and d(phi_dot)/d(theta_dot) = -1 give the minus signs below.
    A[1, 0] = (-k.beta * np.cos(theta + k.theta_eq)
               - k.alpha * (passive_stiffness(phi, k) + torque_length_slope(phi, k) * psi_v * a * mu))
    A[1, 1] = -k.alpha * (k.d2 + psi_l * torque_velocity_slope(phi_dot, k) * a * mu)
    A[1, 2] = k.alpha * psi_l * psi_v * mu
    A[1, 3] = k.alpha * psi_l * psi_v * a
    A[2, 2] = -1.0 / p.Ta
    if p.fatigue is not None:
        f = p.fatigue
        A[3, 2] = (f.mu_min - mu) / f.T_f - (1.0 - mu) / f.T_r
        A[3, 3] = -a / f.T_f - (1.0 - a) / f.T_r
    B = np.zeros((4, 1))
    B[2, 0] = 1.0 / p.Ta
    return A, B


def scalar_rhs(p: LegParams):
    """Return ``f(theta, theta_dot, a, mu, u, tau_ext) -> (4 derivatives)`` for floats, fast.

    The same equations as :func:`rhs` with every parameter bound as a local constant, because
    the simulator and the response fits call it millions of times; ``tests/models`` checks the
    two agree to rounding.
    """
    k, fat = p.knee, p.fatigue
    alpha, beta, te, phi0 = k.alpha, k.beta, k.theta_eq, k.phi0
    d1, d2, d3, d4, d5, d6 = k.d1, k.d2, k.d3, k.d4, k.d5, k.d6
    c0, c1, c2, c3, c4 = k.c0, k.c1, k.c2, k.c3, k.c4
    Ta = p.Ta
    Tf, Tr, mn = (fat.T_f, fat.T_r, fat.mu_min) if fat is not None else (1.0, 1.0, 1.0)
    exp, sin = math.exp, math.sin
    half_pi = math.pi / 2
    no_fatigue = fat is None

    def f(th, thd, a, mu, u, ext):
        phi = half_pi - th - te
        psi_v = 1.0 - c3 * thd                 # phi_dot = -theta_dot
        if psi_v < 0.0:
            psi_v = 0.0
        elif c4 is not None and psi_v > c4:
            psi_v = c4
        tau = (d1 * (phi - phi0) - d2 * thd + d3 * exp(d4 * phi) - d5 * exp(d6 * phi)
               + ((c2 * phi + c1) * phi + c0) * psi_v * a * mu + ext)
        dmu = 0.0 if no_fatigue else (mn - mu) * a / Tf + (1.0 - mu) * (1.0 - a) / Tr
        return thd, -beta * sin(th + te) + alpha * tau, (u - a) / Ta, dmu

    return f


def rk4_step(f, x: tuple, u: float, h: float, tau_ext: float = 0.0) -> tuple:
    """Advance the state by one classical Runge-Kutta step of ``h`` s (``f`` from :func:`scalar_rhs`)."""
    x0, x1, x2, x3 = x
    k1 = f(x0, x1, x2, x3, u, tau_ext)
    h2 = 0.5 * h
    k2 = f(x0 + h2 * k1[0], x1 + h2 * k1[1], x2 + h2 * k1[2], x3 + h2 * k1[3], u, tau_ext)
    k3 = f(x0 + h2 * k2[0], x1 + h2 * k2[1], x2 + h2 * k2[2], x3 + h2 * k2[3], u, tau_ext)
    k4 = f(x0 + h * k3[0], x1 + h * k3[1], x2 + h * k3[2], x3 + h * k3[3], u, tau_ext)
    h6 = h / 6.0
    return (x0 + h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
            x1 + h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
            x2 + h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
            x3 + h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]))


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
    """
    t_s = np.asarray(t_s, dtype=float)
    u = np.asarray(u, dtype=float)
    n = t_s.size
    out = np.empty((n, 4))
    x = tuple(float(v) for v in x0)
    out[0] = x
    ext = np.zeros(n) if tau_ext is None else np.asarray(tau_ext, dtype=float)
    f = scalar_rhs(p)
    dts = np.diff(t_s).tolist()
    u_list, ext_list = u.tolist(), ext.tolist()
    for k in range(n - 1):
        dt = dts[k]
        m = max(1, math.ceil(dt / max_step_s - 1e-9))
        h = dt / m
        uk, ek = u_list[k], ext_list[k]
        for _ in range(m):
            x = rk4_step(f, x, uk, h, ek)
        out[k + 1] = x
    return out


def rk4_step_muscle(a: float, mu: float, u: float, h: float, p: LegParams) -> tuple[float, float]:
    """Advance activation and fitness (rows 3-4) by one RK4 step of ``h`` s: the shank held still.

    Written out for speed (the simulator calls it a thousand times per simulated second of every
    isometric test); rows 3 and 4 of :func:`rhs`, eq. 2.6 and eq. 3.6.
    """
    Ta = p.Ta
    h2 = 0.5 * h
    a2 = a + h2 * (u - a) / Ta
    a3 = a + h2 * (u - a2) / Ta
    a4 = a + h * (u - a3) / Ta
    a_next = a + h / 6.0 * ((u - a) + 2.0 * ((u - a2) + (u - a3)) + (u - a4)) / Ta
    f = p.fatigue
    if f is None:
        return a_next, mu
    Tf, Tr, mn = f.T_f, f.T_r, f.mu_min
    k1 = (mn - mu) * a / Tf + (1.0 - mu) * (1.0 - a) / Tr
    m = mu + h2 * k1
    k2 = (mn - m) * a2 / Tf + (1.0 - m) * (1.0 - a2) / Tr
    m = mu + h2 * k2
    k3 = (mn - m) * a3 / Tf + (1.0 - m) * (1.0 - a3) / Tr
    m = mu + h * k3
    k4 = (mn - m) * a4 / Tf + (1.0 - m) * (1.0 - a4) / Tr
    return a_next, mu + h / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)
