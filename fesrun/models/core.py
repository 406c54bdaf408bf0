r"""The knee model's one definition, compiled: every other form of it calls these functions.

The physics of eq. 2.2-2.7, 3.6 and 4.6 is written here once, as numba functions of a parameter
vector (:func:`leg_vector`, layout below). The same functions serve

* the public, vectorised functions of :mod:`fesrun.models.knee` and :mod:`fesrun.models.leg`
  (each function here takes floats or numpy arrays alike),
* the simulator's inner loop (:func:`rk4_free`, :func:`rk4_muscle`: a whole sample interval in
  one call) and the fits' forward model (:func:`simulate_held`),
* the NMPC's prediction models and Jacobians (:mod:`fesrun.control.knee_ocp`, which numba
  inlines into the solver's compiled loops) and its disturbance observer.

Shank equation (ERRATA "Sign of the passive torque"), theta direction, extension positive:

.. math:: \ddot\theta = -\beta\sin(\theta + \theta_{eq})
          + \alpha\left(\tau_p(\phi, \dot\phi) + \psi_l(\phi)\psi_v(\dot\phi)\,a\mu + \tau_{ext}\right),
          \qquad \phi = \pi/2 - \theta - \theta_{eq},\ \dot\phi = -\dot\theta

Two muscle models share the shank equation (``MUSCLE`` in the vector says which):

* chapter 2's (``MUSCLE`` 0): the torque-length parabola of eq. 2.4; the torque-velocity factor
  is eq. 2.5 (clipped to ``[0, c4]``) for the plant, or eq. 4.3's ``1 + c3 phi_dot``
  (``linear=True``), the differentiable form the NMPC and its observer predict with;
* section 5.1's (``MUSCLE`` 1, :class:`fesrun.models.knee.ExpTanhMuscle`): the exponential
  torque-length :math:`\psi_l = c_1 e^{-(\phi - c_2)^2/(2 c_3)}` and the torque-velocity
  :math:`\psi_v = c_4(1 + \tanh(c_5\dot\phi + 1/c_4))`, both positive everywhere and smooth (so
  ``linear`` changes nothing), in the vector's E1..E5.

``Ta = 0`` means no activation dynamics (section 5.1: "assumes that muscle activation is not
present"): the activation state *is* the stimulation, set at the start of each interval; eq. 5.7's
fatigue is then eq. 3.6 driven by the stimulation.

Parameter vector (float64): alpha 1/(kg m^2), beta 1/s^2, theta_eq rad, phi0 rad, d1..d6, c0..c3
(units as :class:`fesrun.models.knee.KneeParams`), c4 (``inf`` when the file gives none), Ta s,
T_f s, T_r s, mu_min, MUSCLE, E1 N m, E2 rad, E3 rad^2, E4, E5 s/rad. Without a fatigue model
T_f = T_r = inf and mu_min = 1: the fitness never moves.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

(ALPHA, BETA, THETA_EQ, PHI0, D1, D2, D3, D4, D5, D6, C0, C1, C2, C3, C4, TA, TF, TR, MU_MIN,
 MUSCLE, E1, E2, E3, E4, E5) = range(25)
N_LEG = E5 + 1
PARABOLIC, EXP_TANH = 0.0, 1.0          # p[MUSCLE]: chapter 2's muscle curves, or section 5.1's
HALF_PI = 0.5 * math.pi


def leg_vector(knee, Ta: float = math.nan, fatigue=None) -> np.ndarray:
    """Return the parameter vector of a knee (:class:`KneeParams`), activation time constant and fatigue model.

    ``Ta`` NaN: a knee alone (its activation row can't be used by mistake); ``fatigue`` None: the
    fitness never moves.
    """
    k = knee
    p = np.empty(N_LEG)
    p[ALPHA:C3 + 1] = (k.alpha, k.beta, k.theta_eq, k.phi0, k.d1, k.d2, k.d3, k.d4, k.d5, k.d6,
                       k.c0, k.c1, k.c2, k.c3)
    p[C4] = math.inf if k.c4 is None else k.c4
    m = getattr(k, "exp_tanh", None)
    if m is None:
        p[MUSCLE], p[E1:E5 + 1] = PARABOLIC, math.nan
    else:
        p[MUSCLE], p[E1:E5 + 1] = EXP_TANH, (m.c1, m.c2, m.c3, m.c4, m.c5)
    p[TA] = Ta
    if fatigue is None:
        p[TF], p[TR], p[MU_MIN] = math.inf, math.inf, 1.0
    else:
        p[TF], p[TR], p[MU_MIN] = fatigue.T_f, fatigue.T_r, fatigue.mu_min
    return p


# -- recruitment (floats or arrays) -----------------------------------------------------------------

@nb.njit(cache=True, error_model="numpy")
def normalized_stimulation(current_mA, threshold_mA, saturation_mA):
    r"""Normalised stimulation of eq. 2.7 as ERRATA corrects it, :math:`\mathrm{clip}((I - I_t)/(I_s - I_t), 0, 1)`."""
    return np.minimum(np.maximum((current_mA - threshold_mA) / (saturation_mA - threshold_mA), 0.0), 1.0)


@nb.njit(cache=True)
def stimulation_current(u, threshold_mA, saturation_mA):
    r"""Current in mA for normalised stimulation ``u`` (eq. 4.5): :math:`I_t + u(I_s - I_t)` for u > 0, else 0."""
    u = np.fmin(np.fmax(u, 0.0), 1.0)          # fmax: NaN asks for no stimulation, as u = 0 does
    return (u > 0.0) * (threshold_mA + u * (saturation_mA - threshold_mA))


# -- the terms of the shank equation (floats or arrays) ---------------------------------------------

@nb.njit(cache=True)
def passive_torque(phi, phi_dot, p):
    r"""Passive knee torque of eq. 2.2 in N m, :math:`d_1(\phi-\phi_0) + d_2\dot\phi + d_3e^{d_4\phi} - d_5e^{d_6\phi}`."""
    return (p[D1] * (phi - p[PHI0]) + p[D2] * phi_dot
            + p[D3] * np.exp(p[D4] * phi) - p[D5] * np.exp(p[D6] * phi))


@nb.njit(cache=True)
def passive_stiffness(phi, p):
    r""":math:`\partial\tau_p/\partial\phi` of eq. 2.2 in N m/rad."""
    return p[D1] + p[D3] * p[D4] * np.exp(p[D4] * phi) - p[D5] * p[D6] * np.exp(p[D6] * phi)


@nb.njit(cache=True)
def torque_length(phi, p):
    r"""Torque-length relationship in N m: eq. 2.4's :math:`c_2\phi^2 + c_1\phi + c_0`, or section 5.1's
    :math:`c_1 e^{-(\phi - c_2)^2/(2c_3)}`."""
    if p[MUSCLE] == EXP_TANH:
        return p[E1] * np.exp(-(phi - p[E2]) ** 2 / (2.0 * p[E3]))
    return (p[C2] * phi + p[C1]) * phi + p[C0]


@nb.njit(cache=True)
def torque_length_slope(phi, p):
    r""":math:`d\psi_l/d\phi` in N m/rad: :math:`2c_2\phi + c_1`, or :math:`-\psi_l(\phi - c_2)/c_3` (section 5.1)."""
    if p[MUSCLE] == EXP_TANH:
        return -torque_length(phi, p) * (phi - p[E2]) / p[E3]
    return 2.0 * p[C2] * phi + p[C1]


@nb.njit(cache=True)
def torque_velocity(phi_dot, p):
    r"""Torque-velocity factor (ERRATA: of :math:`\dot\phi`): eq. 2.5's :math:`\min(\max(0, 1 + c_3\dot\phi), c_4)`,
    or section 5.1's :math:`c_4(1 + \tanh(c_5\dot\phi + 1/c_4))`."""
    if p[MUSCLE] == EXP_TANH:
        return p[E4] * (1.0 + np.tanh(p[E5] * phi_dot + 1.0 / p[E4]))
    return np.minimum(np.maximum(0.0, 1.0 + p[C3] * phi_dot), p[C4])


@nb.njit(cache=True)
def torque_velocity_slope(phi_dot, p):
    r""":math:`d\psi_v/d\dot\phi` in s/rad: eq. 2.5's ``c3`` between the kinks (0 on the clipped branches), or
    section 5.1's :math:`c_4 c_5(1 - \tanh^2(c_5\dot\phi + 1/c_4))`."""
    if p[MUSCLE] == EXP_TANH:
        return p[E4] * p[E5] * (1.0 - np.tanh(p[E5] * phi_dot + 1.0 / p[E4]) ** 2)
    lin = 1.0 + p[C3] * phi_dot
    return p[C3] * ((lin > 0.0) & (lin < p[C4]))


@nb.njit(cache=True)
def gravity_torque(phi, p):
    r"""Gravity's torque on the shank in the theta direction, :math:`-m g l_c\cos\phi`, in N m."""
    return -(p[BETA] / p[ALPHA]) * np.cos(phi)


@nb.njit(cache=True)
def active_torque(phi, phi_dot, a, mu, p):
    r"""Quadriceps torque of eq. 2.3 with fatigue (eq. 3.2, 6.3), :math:`\psi_l\psi_v a\mu`, in N m."""
    return torque_length(phi, p) * torque_velocity(phi_dot, p) * a * mu


# -- the state equation (floats or arrays) ----------------------------------------------------------

@nb.njit(cache=True, inline="always")
def _psi_v(phi_dot, p, linear):
    """Eq. 4.3's ``1 + c3 phi_dot`` if ``linear``, else eq. 2.5; and its slope (0 on the clipped branches).

    Section 5.1's smooth tanh factor is the same either way.
    """
    lin = 1.0 + p[C3] * phi_dot
    if linear and p[MUSCLE] != EXP_TANH:
        return lin, p[C3] + 0.0 * lin
    return torque_velocity(phi_dot, p), torque_velocity_slope(phi_dot, p)


@nb.njit(cache=True, inline="always")
def shank_accel(theta, theta_dot, a, mu, tau_ext, p, linear):
    r""":math:`\ddot\theta` in rad/s^2 (module docstring); ``tau_ext`` N m on the shank, extension positive.

    ``linear``: eq. 4.3's torque-velocity (the prediction models), else eq. 2.5's (the plant).
    """
    phi = HALF_PI - theta - p[THETA_EQ]
    phi_dot = -theta_dot
    psi_v, _ = _psi_v(phi_dot, p, linear)
    tau = (passive_torque(phi, phi_dot, p) + torque_length(phi, p) * psi_v * a * mu + tau_ext)
    return -p[BETA] * np.sin(theta + p[THETA_EQ]) + p[ALPHA] * tau


@nb.njit(cache=True, inline="always")
def shank_accel_partials(theta, theta_dot, a, mu, p, linear):
    r"""Return :math:`\partial\ddot\theta` by theta, theta_dot, a and mu (eq. 4.14-4.16, eq. 6.12's row 2).

    ``dphi/dtheta = -1`` and ``dphi_dot/dtheta_dot = -1`` give the minus signs; on the clipped
    branches of eq. 2.5 the slope of :math:`\psi_v` is taken as 0.
    """
    phi = HALF_PI - theta - p[THETA_EQ]
    phi_dot = -theta_dot
    psi_v, dpsi_v = _psi_v(phi_dot, p, linear)
    psi_l = torque_length(phi, p)
    alpha = p[ALPHA]
    d_theta = (-p[BETA] * np.cos(theta + p[THETA_EQ])
               - alpha * (passive_stiffness(phi, p) + torque_length_slope(phi, p) * psi_v * a * mu))
    d_theta_dot = -alpha * (p[D2] + psi_l * dpsi_v * a * mu)
    d_a = alpha * psi_l * psi_v * mu
    d_mu = alpha * psi_l * psi_v * a
    return d_theta, d_theta_dot, d_a, d_mu


@nb.njit(cache=True, inline="always")
def activation_rate(u, a, p):
    r""":math:`\dot a = (u - a)/T_a` of eq. 2.6, in 1/s; 0 without activation dynamics (``Ta = 0``:
    the integrators set ``a = u`` at each interval's start)."""
    if p[TA] == 0.0:
        return 0.0 * (u - a)
    return (u - a) / p[TA]


@nb.njit(cache=True, inline="always")
def fatigue_rate(a, mu, p):
    r""":math:`\dot\mu = (\mu_{min} - \mu)a/T_f + (1 - \mu)(1 - a)/T_r` of eq. 3.6, in 1/s."""
    return (p[MU_MIN] - mu) * a / p[TF] + (1.0 - mu) * (1.0 - a) / p[TR]


@nb.njit(cache=True, inline="always")
def fatigue_partials(a, mu, p):
    r"""Return :math:`\partial\dot\mu/\partial a` and :math:`\partial\dot\mu/\partial\mu` of eq. 3.6."""
    return (p[MU_MIN] - mu) / p[TF] - (1.0 - mu) / p[TR], -a / p[TF] - (1.0 - a) / p[TR]


@nb.njit(cache=True, error_model="numpy")
def static_activation(phi, mu, tau_d, p):
    r"""Return the activation that holds the shank still at ``phi`` (rad), unclipped (eq. 4.17's ``a_eq``).

    At rest the activation enters the shank equation linearly:
    :math:`a = (m g l_c\cos\phi - \tau_p(\phi, 0) - \tau_d) / (\psi_l(\phi)\psi_v(0)\,\mu)`
    (:math:`\psi_v(0) = 1` for eq. 2.5, 1.136 for Table 5.1's tanh, ERRATA "Chapter 5"). Above 1 the
    muscle (at fitness ``mu``) can't hold the angle; below 0 the relaxed leg rests beyond it;
    ``inf`` where the muscle gives no torque. ``tau_d``: a further torque on the shank in N m,
    extension positive (the NMPC's estimated disturbance).
    """
    return -(passive_torque(phi, 0.0, p) + gravity_torque(phi, p) + tau_d) / (
        torque_length(phi, p) * torque_velocity(0.0 * phi, p) * mu)


# -- integration: a whole interval per call ---------------------------------------------------------

@nb.njit(cache=True, inline="always")
def _derivatives(x0, x1, x2, x3, u, tau_ext, p):
    return (x1, shank_accel(x0, x1, x2, x3, tau_ext, p, False), activation_rate(u, x2, p), fatigue_rate(x2, x3, p))


@nb.njit(cache=True)
def rk4_free(x, u, tau_ext, h, m, p):
    """Advance the free shank's state ``x`` (theta, theta_dot, a, mu) in place by ``m`` RK4 steps of ``h`` s.

    ``u`` (normalised stimulation) and ``tau_ext`` (N m) are held. Returns False if the state left
    the finite numbers (a leg the parameters make diverge).
    """
    x0, x1, x2, x3 = x[0], x[1], x[2], x[3]
    if p[TA] == 0.0:
        x2 = u                      # no activation dynamics (section 5.1): the stimulation acts at once
    h2, h6 = 0.5 * h, h / 6.0
    for _ in range(m):
        k10, k11, k12, k13 = _derivatives(x0, x1, x2, x3, u, tau_ext, p)
        k20, k21, k22, k23 = _derivatives(x0 + h2 * k10, x1 + h2 * k11, x2 + h2 * k12, x3 + h2 * k13, u, tau_ext, p)
        k30, k31, k32, k33 = _derivatives(x0 + h2 * k20, x1 + h2 * k21, x2 + h2 * k22, x3 + h2 * k23, u, tau_ext, p)
        k40, k41, k42, k43 = _derivatives(x0 + h * k30, x1 + h * k31, x2 + h * k32, x3 + h * k33, u, tau_ext, p)
        x0 += h6 * (k10 + 2.0 * (k20 + k30) + k40)
        x1 += h6 * (k11 + 2.0 * (k21 + k31) + k41)
        x2 += h6 * (k12 + 2.0 * (k22 + k32) + k42)
        x3 += h6 * (k13 + 2.0 * (k23 + k33) + k43)
    x[0], x[1], x[2], x[3] = x0, x1, x2, x3
    return math.isfinite(x0) and math.isfinite(x1)


@nb.njit(cache=True)
def rk4_muscle(x, u, h, m, p):
    """Advance activation and fitness (``x[2]``, ``x[3]``) in place by ``m`` RK4 steps of ``h`` s: the shank held."""
    a, mu = x[2], x[3]
    if p[TA] == 0.0:
        a = u                       # no activation dynamics (section 5.1)
    h2, h6 = 0.5 * h, h / 6.0
    for _ in range(m):
        ka1, km1 = activation_rate(u, a, p), fatigue_rate(a, mu, p)
        a2, m2 = a + h2 * ka1, mu + h2 * km1
        ka2, km2 = activation_rate(u, a2, p), fatigue_rate(a2, m2, p)
        a3, m3 = a + h2 * ka2, mu + h2 * km2
        ka3, km3 = activation_rate(u, a3, p), fatigue_rate(a3, m3, p)
        a4, m4 = a + h * ka3, mu + h * km3
        ka4, km4 = activation_rate(u, a4, p), fatigue_rate(a4, m4, p)
        a += h6 * (ka1 + 2.0 * (ka2 + ka3) + ka4)
        mu += h6 * (km1 + 2.0 * (km2 + km3) + km4)
    x[2], x[3] = a, mu


@nb.njit(cache=True)
def simulate_held(t, u, tau_ext, x0, max_step, p, out):
    """Integrate the free leg with inputs held between samples; the state at each sample goes to ``out`` (n, 4).

    Each interval is split into equal RK4 steps no longer than ``max_step`` s. Rows after a state
    that left the finite numbers stay NaN.
    """
    n = t.shape[0]
    x = np.empty(4)
    for i in range(4):
        x[i] = x0[i]
        out[0, i] = x0[i]
    for k in range(n - 1):
        dt = t[k + 1] - t[k]
        m = max(1, int(math.ceil(dt / max_step - 1e-9)))
        if not rk4_free(x, u[k], tau_ext[k], dt / m, m, p):
            out[k + 1:, :] = np.nan
            return
        for i in range(4):
            out[k + 1, i] = x[i]
