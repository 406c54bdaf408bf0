r"""Knee extension model of the source's chapter 2 (eq. 2.1-2.5) in the shank frame of eq. 4.6.

Angles
------
Two angles describe the same shank (ERRATA "Sign of the passive torque"):

* ``phi`` -- the anatomical knee angle in rad: 0 at full extension, flexion positive.
  It is what the rig's encoder reports and what protocols speak in (``knee_deg``).
* ``theta`` -- the shank angle of eq. 4.1/4.6 in rad, positive towards extension:
  :math:`\phi = \pi/2 - \theta - \theta_{eq}`, :math:`\dot\phi = -\dot\theta`.
  :math:`\theta + \theta_{eq}` is the shank's angle from hanging vertically, so gravity is
  :math:`-\beta\sin(\theta+\theta_{eq}) = -\beta\cos\phi` (per unit inertia).

The shank equation, derived once (ERRATA) and used everywhere in fesrun, in the theta direction:

.. math:: J\ddot\theta = -m g l_c \sin(\theta + \theta_{eq}) + \tau_p(\phi, \dot\phi) + \tau_a + \tau_{ext}

``tau_p`` of eq. 2.2 is the torque resisting an increase of ``phi`` (a spring towards ``phi0``
with damping), hence it pushes ``theta`` up: ``+tau_p`` in the theta direction. This is eq. 4.1/4.6;
eq. 2.1, 5.1, 6.1 and 6.7 print other signs. With Table 2.1's participant 1 the relaxed shank then
rests near ``theta = -18.5 deg`` (``phi = 84.7 deg``), as ERRATA "Passive rest angle" says.

Every function takes floats or numpy arrays alike. Each calls the model's one compiled definition
in :mod:`fesrun.models.core` with the parameters' vector (:attr:`KneeParams.vector`); the
simulator, the fits' forward model and the NMPC use that definition too.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from functools import cached_property

import numpy as np

from . import core

HALF_PI = core.HALF_PI
ArrayLike = float | np.ndarray    # a value or an array of values


@dataclass(frozen=True)
class ExpTanhMuscle:
    r"""Section 5.1's torque-length and torque-velocity relationships (Table 5.1 names), in place of c0..c4.

    .. math:: \psi_l(\phi) = c_1 e^{-(\phi - c_2)^2/(2c_3)},\qquad
              \psi_v(\dot\phi) = c_4\left[1 + \tanh\left(c_5\dot\phi + 1/c_4\right)\right]

    Both are positive for every angle and rate, so the switched system's input gain of eq. 5.9
    never vanishes and the feedback linearisation of eq. 5.14 is always defined. With Table 5.1's
    values :math:`\psi_v(0) = 1.136`, not 1 (ERRATA "Chapter 5").

    Attributes
    ----------
    c1 : float
        Peak isometric torque, N m.
    c2 : float
        Anatomical angle of the peak, rad.
    c3 : float
        Width of the curve, rad^2.
    c4 : float
        Torque-velocity scale (dimensionless).
    c5 : float
        Torque-velocity slope, s/rad.
    """

    c1: float
    c2: float
    c3: float
    c4: float
    c5: float

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in fields(cls)]


@dataclass(frozen=True)
class KneeParams:
    r"""Subject-specific knee parameters, Table 2.1 names.

    Attributes
    ----------
    alpha : float
        :math:`1/J` in 1/(kg m^2), J the shank-and-foot inertia about the knee. Test 4.
    beta : float
        :math:`m g l_c / J` in 1/s^2 (Table 2.1's "N/kg m^2"). Tests 2 and 4.
    theta_eq : float
        Offset in rad between the eq. 4.6 shank angle and the anatomical angle,
        :math:`\phi = \pi/2 - \theta - \theta_{eq}`. A coordinate convention: it cancels in the
        physics and no test can measure it (see ``fesrun.identify``).
    phi0 : float
        Rest angle of the linear passive stiffness in rad (eq. 2.2). Test 2.
    d1, d3, d5 : float
        Passive stiffness coefficients in N m (eq. 2.2). Test 2.
    d2 : float
        Passive damping in N m s/rad (eq. 2.2). Test 4.
    d4, d6 : float
        Exponents in 1/rad of hyperflexion (``d4 > 0``) and hyperextension (``d6 < 0``). Test 2.
    c0, c1, c2 : float
        Torque-length parabola in N m, N m/rad, N m/rad^2 (eq. 2.4). Test 3.
    c3 : float
        Torque-velocity slope in s/rad (eq. 2.5). Test 5.
    c4 : float or None
        Eccentric plateau of eq. 2.5 (dimensionless). The source's tables don't give it; ``None``
        leaves the linear branch unbounded above (as eq. 4.3 does).
    exp_tanh : ExpTanhMuscle or None
        Section 5.1's muscle curves (chapter 5's participant, a subject file's ``muscle`` section);
        when given, they replace c0..c4 (which are then NaN).
    """

    alpha: float
    beta: float
    theta_eq: float
    phi0: float
    d1: float
    d2: float
    d3: float
    d4: float
    d5: float
    d6: float
    c0: float
    c1: float
    c2: float
    c3: float
    c4: float | None = None
    exp_tanh: ExpTanhMuscle | None = None

    @cached_property
    def vector(self) -> np.ndarray:
        """The parameters as :mod:`fesrun.models.core` takes them (computed once; do not modify)."""
        return core.leg_vector(self)

    @property
    def mgl(self) -> float:
        """Gravity moment amplitude :math:`m g l_c` in N m (``beta / alpha``)."""
        return self.beta / self.alpha

    @classmethod
    def names(cls) -> list[str]:
        """Return the parameter names in file order (the knee section's; ``exp_tanh`` is a section of its own)."""
        return [f.name for f in fields(cls) if f.name != "exp_tanh"]


def anatomical_angle(theta: ArrayLike, theta_eq: float) -> ArrayLike:
    r"""Return the anatomical knee angle :math:`\phi = \pi/2 - \theta - \theta_{eq}` in rad."""
    return HALF_PI - theta - theta_eq


def shank_angle(phi: ArrayLike, theta_eq: float) -> ArrayLike:
    r"""Return the eq. 4.6 shank angle :math:`\theta = \pi/2 - \phi - \theta_{eq}` in rad."""
    return HALF_PI - phi - theta_eq


def passive_torque(phi: ArrayLike, phi_dot: ArrayLike, p: KneeParams) -> ArrayLike:
    r"""Return the passive knee torque of eq. 2.2 in N m.

    .. math:: \tau_p = d_1(\phi - \phi_0) + d_2\dot\phi + d_3 e^{d_4\phi} - d_5 e^{d_6\phi}

    Parameters
    ----------
    phi : float or ndarray
        Anatomical knee angle in rad (0 = full extension, flexion positive).
    phi_dot : float or ndarray
        Its rate in rad/s.
    p : KneeParams
        ``d1..d6`` and ``phi0``.

    Returns
    -------
    float or ndarray
        Torque in N m resisting an increase of ``phi`` (i.e. acting towards extension when positive).
    """
    return core.passive_torque(phi, phi_dot, p.vector)


def passive_stiffness(phi: ArrayLike, p: KneeParams) -> ArrayLike:
    r"""Return :math:`\partial\tau_p/\partial\phi` of eq. 2.2 in N m/rad."""
    return core.passive_stiffness(phi, p.vector)


def torque_length(phi: ArrayLike, p: KneeParams) -> ArrayLike:
    r"""Return the torque-length relationship of eq. 2.4, :math:`c_2\phi^2 + c_1\phi + c_0`, in N m."""
    return core.torque_length(phi, p.vector)


def torque_length_slope(phi: ArrayLike, p: KneeParams) -> ArrayLike:
    r"""Return :math:`d\psi_l/d\phi = 2c_2\phi + c_1` in N m/rad."""
    return core.torque_length_slope(phi, p.vector)


def torque_velocity(phi_dot: ArrayLike, p: KneeParams) -> ArrayLike:
    r"""Return the torque-velocity factor of eq. 2.5 (ERRATA: a function of :math:`\dot\phi`).

    .. math:: \psi_v = \min(\max(0,\ 1 + c_3\dot\phi),\ c_4)

    ``phi_dot`` in rad/s; positive (flexion) lengthens the quadriceps and raises the factor.
    Without ``c4`` the upper branch is unbounded, as in eq. 4.3.
    """
    return core.torque_velocity(phi_dot, p.vector)


def torque_velocity_slope(phi_dot: ArrayLike, p: KneeParams) -> ArrayLike:
    r"""Return :math:`d\psi_v/d\dot\phi` of eq. 2.5 in s/rad (0 on the clipped branches)."""
    return core.torque_velocity_slope(phi_dot, p.vector)


def active_torque(phi: ArrayLike, phi_dot: ArrayLike, activation: ArrayLike, fitness: ArrayLike,
                  p: KneeParams) -> ArrayLike:
    r"""Return the quadriceps torque of eq. 2.3 with fatigue, :math:`\psi_l\psi_v a \mu`, in N m.

    ``activation`` and ``fitness`` (the fatigue state :math:`\mu` of eq. 3.6) are in [0, 1].
    The fatigue factor multiplies the active torque as in eq. 3.2 and eq. 6.3.
    """
    return core.active_torque(phi, phi_dot, activation, fitness, p.vector)


def gravity_torque(phi: ArrayLike, p: KneeParams) -> ArrayLike:
    r"""Return gravity's torque on the shank in the theta direction, :math:`-m g l_c\cos\phi`, in N m."""
    return core.gravity_torque(phi, p.vector)


def load_cell_torque(phi: ArrayLike, phi_dot: ArrayLike, activation: ArrayLike, fitness: ArrayLike, p: KneeParams,
                     phi_ddot: ArrayLike = 0.0) -> ArrayLike:
    r"""Return the torque the shank exerts on a fixture that holds it, in N m, extension positive.

    .. math:: \tau_{cell} = \tau_a + \tau_p - m g l_c\cos\phi + J\ddot\phi

    The fixture imposes ``phi(t)``; the load cell carries whatever the shank's own torques do not
    spend on accelerating it (``J phi_ddot`` in the phi direction is ``-J theta_ddot``).
    """
    v = p.vector
    return (core.active_torque(phi, phi_dot, activation, fitness, v) + core.passive_torque(phi, phi_dot, v)
            + core.gravity_torque(phi, v) + phi_ddot / p.alpha)


def relaxed_torque(phi: ArrayLike, p: KneeParams) -> ArrayLike:
    r"""Return the torque the relaxed, still leg exerts at ``phi`` (rad), extension positive, in N m.

    .. math:: \tau_p(\phi, 0) - m g l_c\cos\phi

    What Test 2's holds measure, and the only static torque any test of the source sees.
    """
    return core.passive_torque(phi, 0.0, p.vector) + core.gravity_torque(phi, p.vector)


def rest_angle(p: KneeParams, lo_rad: float = -0.3, hi_rad: float = 2.6) -> float | None:
    """Return the anatomical angle in rad where the relaxed, free shank rests, or ``None``.

    The first stable zero of :func:`relaxed_torque` in ``[lo_rad, hi_rad]`` (the torque rises
    through zero with flexion there), by a grid and bisection.
    """
    grid = np.linspace(lo_rad, hi_rad, 600)
    crossing = np.flatnonzero(np.diff(np.sign(relaxed_torque(grid, p))) > 0)
    if crossing.size == 0:
        return None
    a, b = float(grid[crossing[0]]), float(grid[crossing[0] + 1])
    for _ in range(60):
        mid = 0.5 * (a + b)
        if relaxed_torque(mid, p) < 0.0:
            a = mid
        else:
            b = mid
    return 0.5 * (a + b)


def static_stimulation_for_angle(phi: ArrayLike, p: KneeParams, fitness: float = 1.0) -> ArrayLike:
    r"""Return the normalised activation that holds the shank still at ``phi`` (rad).

    Static balance of the shank equation: :math:`\psi_l a \mu = m g l_c\cos\phi - \tau_p(\phi, 0)`.
    Values outside [0, 1] mean the angle can't be held (it is flexed past rest, or beyond the
    muscle's strength).
    """
    return core.static_activation(phi, fitness, 0.0, p.vector)


STANDARD_GRAVITY = 9.80665   # m/s^2
POUND_KG = 0.45359237


def with_added_mass(p: KneeParams, mass_kg: float, lever_m: float) -> KneeParams:
    r"""Return the knee parameters with a point mass added to the machine's arm at ``lever_m`` from the knee.

    Section 4.3's fatigue trials add a 15 lb weight to the arm and tell the controller's model.
    The mass moves with the shank, on its axis: it adds :math:`m r^2` to the inertia and
    :math:`m g r` to the gravity moment, :math:`J' = 1/\alpha + m r^2`,
    :math:`\alpha' = 1/J'`, :math:`\beta' = (m g l_c + m g r)\,\alpha'`; the muscle and passive
    torques are unchanged.
    """
    if mass_kg == 0.0:
        return p
    inertia = 1.0 / p.alpha + mass_kg * lever_m ** 2
    mgl = p.mgl + mass_kg * STANDARD_GRAVITY * lever_m
    alpha = 1.0 / inertia
    return replace(p, alpha=alpha, beta=mgl * alpha)
