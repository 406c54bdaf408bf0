"""Knee model of chapter 2 (eq. 2.2-2.5) against hand-written formulas and independent physics.

References used here, none of them produced by fesrun:
* eq. 2.2, 2.4, 2.5 typed out again below;
* ERRATA "Passive rest angle": P1's relaxed shank rests near theta = -18.5 deg (phi about 84.7 deg);
* root-finding of gravity + passive torque with scipy's brentq;
* the free leg integrated with scipy's solve_ivp and with fesrun's own RK4.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from fesrun.models import LegParams, anatomical_angle, shank_angle, simulate
from fesrun.models import knee as K
from fesrun.io.subjects import find_virtual_subject, load_subject

PARTICIPANTS = ["P1", "P2", "P3", "SCI1"]


@functools.lru_cache(maxsize=None)
def subject(name):
    return load_subject(find_virtual_subject(name))


# -- hand-written physics (the independent reference) ------------------------------------------

def tau_p_ref(phi, phi_dot, k):
    """Eq. 2.2, typed out: d1 (phi - phi0) + d2 phi' + d3 exp(d4 phi) - d5 exp(d6 phi)."""
    return (k.d1 * (phi - k.phi0) + k.d2 * phi_dot
            + k.d3 * math.exp(k.d4 * phi) - k.d5 * math.exp(k.d6 * phi))


def psi_l_ref(phi, k):
    """Eq. 2.4: c2 phi^2 + c1 phi + c0."""
    return k.c2 * phi * phi + k.c1 * phi + k.c0


def psi_v_ref(phi_dot, k):
    """Eq. 2.5 (ERRATA: of phi_dot): max(0, 1 + c3 phi_dot), capped at c4 when given."""
    v = 1.0 + k.c3 * phi_dot
    v = 0.0 if v < 0.0 else v
    if k.c4 is not None and v > k.c4:
        v = k.c4
    return v


def extension_torque_relaxed(phi, k):
    """Static torque on the relaxed shank, extension positive: tau_p(phi, 0) - m g l cos(phi)."""
    return tau_p_ref(phi, 0.0, k) - (k.beta / k.alpha) * math.cos(phi)


def rest_angle_ref(k):
    """Stable rest angle (rad) of the relaxed free shank: the root where the torque rises with flexion."""
    grid = np.linspace(-0.2, 2.5, 2701)
    vals = np.array([extension_torque_relaxed(g, k) for g in grid])
    idx = np.nonzero((vals[:-1] < 0.0) & (vals[1:] >= 0.0))[0]
    assert idx.size == 1, "expected one stable rest angle"
    i = idx[0]
    return brentq(lambda phi: extension_torque_relaxed(phi, k), grid[i], grid[i + 1], xtol=1e-14, rtol=1e-14)


def free_leg_rhs(t, x, k):
    """Relaxed shank, theta coordinates, written out from J theta'' = -mgl sin(theta+theta_eq) + tau_p."""
    theta, theta_dot = x
    phi = math.pi / 2 - theta - k.theta_eq
    return [theta_dot, -k.beta * math.sin(theta + k.theta_eq) + k.alpha * tau_p_ref(phi, -theta_dot, k)]


# -- eq. 2.2 -------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", PARTICIPANTS)
def test_passive_torque_matches_eq_2_2(name):
    k = subject(name).knee
    rng = np.random.default_rng(1)
    phi = rng.uniform(-0.1, 2.0, 200)
    phi_dot = rng.uniform(-5.0, 5.0, 200)
    expected = np.array([tau_p_ref(a, b, k) for a, b in zip(phi, phi_dot)])
    np.testing.assert_allclose(K.passive_torque(phi, phi_dot, k), expected, rtol=1e-12, atol=1e-12)
    # floats one at a time (the compiled scalar path the simulator's inner loop uses) give the same numbers
    scalar = [K.passive_torque(float(a), float(b), k) for a, b in zip(phi, phi_dot)]
    np.testing.assert_allclose(scalar, expected, rtol=1e-12, atol=1e-12)


def test_passive_torque_terms_by_hand():
    """Each term of eq. 2.2 in isolation, with round numbers."""
    base = dict(alpha=1.0, beta=1.0, theta_eq=0.0, phi0=0.0, d1=0.0, d2=0.0, d3=0.0, d4=0.0, d5=0.0,
                d6=0.0, c0=0.0, c1=0.0, c2=0.0, c3=0.0)
    cases = [  # (params, phi, phi_dot, expected)
        (dict(d1=2.0, phi0=0.5), 1.5, 0.0, 2.0),                  # linear spring about phi0
        (dict(d2=3.0), 0.3, -2.0, -6.0),                          # damping, sign of phi_dot
        (dict(d3=0.5, d4=2.0), 1.0, 0.0, 0.5 * math.e ** 2),      # hyperflexion: pushes to extension
        (dict(d5=0.25, d6=-3.0), -1.0, 0.0, -0.25 * math.e ** 3),  # hyperextension: pushes to flexion
    ]
    for changes, phi, phi_dot, expected in cases:
        k = K.KneeParams(**{**base, **changes})
        assert K.passive_torque(phi, phi_dot, k) == pytest.approx(expected, rel=1e-14)


@pytest.mark.parametrize("name", PARTICIPANTS)
def test_passive_stiffness_is_derivative_of_eq_2_2(name):
    k = subject(name).knee
    phi = np.linspace(0.0, 1.8, 37)
    h = 1e-6
    fd = (K.passive_torque(phi + h, 0.0, k) - K.passive_torque(phi - h, 0.0, k)) / (2 * h)
    np.testing.assert_allclose(K.passive_stiffness(phi, k), fd, rtol=1e-6, atol=1e-6)


# -- eq. 2.4 / 2.5 -------------------------------------------------------------------------------

@pytest.mark.parametrize("name", PARTICIPANTS)
def test_torque_length_parabola(name):
    k = subject(name).knee
    phi = np.linspace(0.0, 2.0, 41)
    np.testing.assert_allclose(K.torque_length(phi, k), [psi_l_ref(p, k) for p in phi], rtol=1e-13, atol=1e-12)
    h = 1e-6
    fd = (K.torque_length(phi + h, k) - K.torque_length(phi - h, k)) / (2 * h)
    np.testing.assert_allclose(K.torque_length_slope(phi, k), fd, rtol=1e-7, atol=1e-6)
    # vertex of the parabola at -c1 / (2 c2): slope zero there
    assert K.torque_length_slope(-k.c1 / (2 * k.c2), k) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("name", PARTICIPANTS)
@pytest.mark.parametrize("c4", [None, 1.3])
def test_torque_velocity_clip_and_cap(name, c4):
    k = dataclasses.replace(subject(name).knee, c4=c4)
    v0 = -1.0 / k.c3                       # extension speed where the linear branch reaches 0
    phi_dot = np.concatenate([np.linspace(2.0 * v0, -2.0 * v0, 81), [v0 - 1.0, 0.0, 10.0 / k.c3]])
    expected = [psi_v_ref(v, k) for v in phi_dot]
    np.testing.assert_allclose(K.torque_velocity(phi_dot, k), expected, rtol=1e-13, atol=1e-13)
    scalar = [K.torque_velocity(float(v), k) for v in phi_dot]
    np.testing.assert_allclose(scalar, expected, rtol=1e-13, atol=1e-13)
    # the clip at 0: fast shortening gives no torque, never a negative one
    assert K.torque_velocity(v0 - 1.0, k) == 0.0
    assert K.torque_velocity(0.0, k) == pytest.approx(1.0)
    fast_lengthening = K.torque_velocity(10.0 / k.c3, k)
    assert fast_lengthening == pytest.approx(11.0 if c4 is None else c4)


@pytest.mark.parametrize("c4", [None, 1.3])
def test_torque_velocity_slope_vs_finite_differences(c4):
    k = dataclasses.replace(subject("P1").knee, c4=c4)
    v0 = -1.0 / k.c3
    v_cap = None if c4 is None else (c4 - 1.0) / k.c3
    rng = np.random.default_rng(2)
    v = rng.uniform(3 * v0, -3 * v0, 400)
    kinks = [v0] + ([] if v_cap is None else [v_cap])
    v = v[np.min(np.abs(v[:, None] - np.array(kinks)[None, :]), axis=1) > 1e-3]
    h = 1e-6
    fd = (K.torque_velocity(v + h, k) - K.torque_velocity(v - h, k)) / (2 * h)
    np.testing.assert_allclose(K.torque_velocity_slope(v, k), fd, rtol=1e-7, atol=1e-7)


@pytest.mark.parametrize("name", PARTICIPANTS)
def test_active_gravity_and_cell_torque_by_hand(name):
    k = subject(name).knee
    rng = np.random.default_rng(3)
    mgl = k.beta / k.alpha
    for _ in range(50):
        phi, phi_dot = rng.uniform(0.0, 1.8), rng.uniform(-3.0, 3.0)
        a, mu, phi_ddot = rng.uniform(0, 1), rng.uniform(0.2, 1), rng.uniform(-10, 10)
        tau_a = psi_l_ref(phi, k) * psi_v_ref(phi_dot, k) * a * mu
        assert K.active_torque(phi, phi_dot, a, mu, k) == pytest.approx(tau_a, rel=1e-12, abs=1e-12)
        assert K.gravity_torque(phi, k) == pytest.approx(-mgl * math.cos(phi), rel=1e-12, abs=1e-12)
        cell = tau_a + tau_p_ref(phi, phi_dot, k) - mgl * math.cos(phi) + phi_ddot / k.alpha
        assert K.load_cell_torque(phi, phi_dot, a, mu, k, phi_ddot) == pytest.approx(cell, rel=1e-12, abs=1e-10)


@pytest.mark.parametrize("name", PARTICIPANTS)
def test_angle_conversions(name):
    k = subject(name).knee
    theta = np.linspace(-1.0, 1.0, 11)
    phi = anatomical_angle(theta, k.theta_eq)
    np.testing.assert_allclose(phi, math.pi / 2 - theta - k.theta_eq, rtol=0, atol=1e-15)
    np.testing.assert_allclose(shank_angle(phi, k.theta_eq), theta, rtol=0, atol=1e-15)
    # theta + theta_eq = 0 is the shank hanging vertically: phi = 90 deg
    assert anatomical_angle(-k.theta_eq, k.theta_eq) == pytest.approx(math.pi / 2)


# -- ERRATA "Passive rest angle" ------------------------------------------------------------------

def test_p1_rest_angle_by_root_finding_matches_errata():
    k = subject("P1").knee
    phi_rest = rest_angle_ref(k)
    theta_rest = math.pi / 2 - phi_rest - k.theta_eq
    assert math.degrees(theta_rest) == pytest.approx(-18.5, abs=0.05)
    assert math.degrees(phi_rest) == pytest.approx(84.7, abs=0.05)
    # the shank does not rest at theta = 0 ("relative to equilibrium" is loose wording)
    assert abs(math.degrees(theta_rest)) > 15.0


@pytest.mark.parametrize("phi_start_deg", [20.0, 60.0, 100.0])
def test_p1_free_leg_comes_to_rest_near_errata_angle(phi_start_deg):
    s = subject("P1")
    k = s.knee
    p = LegParams(knee=k, Ta=s.Ta, fatigue=s.fatigue)
    theta0 = shank_angle(math.radians(phi_start_deg), k.theta_eq)
    t = np.linspace(0.0, 40.0, 401)
    x = simulate(p, t, np.zeros_like(t), [theta0, 0.0, 0.0, 1.0])
    theta_end, theta_dot_end = x[-1, 0], x[-1, 1]
    assert math.degrees(theta_end) == pytest.approx(-18.5, abs=0.05)
    assert math.degrees(anatomical_angle(theta_end, k.theta_eq)) == pytest.approx(84.7, abs=0.05)
    assert abs(theta_dot_end) < 1e-6
    # and it agrees with the root of gravity + passive torque
    assert anatomical_angle(theta_end, k.theta_eq) == pytest.approx(rest_angle_ref(k), abs=1e-6)


@pytest.mark.parametrize("name", PARTICIPANTS)
def test_free_leg_rest_with_solve_ivp_matches_root(name):
    """Independent of fesrun's integrator: the hand-written free shank, solve_ivp, long enough."""
    k = subject(name).knee
    phi_rest = rest_angle_ref(k)
    theta0 = math.pi / 2 - math.radians(30.0) - k.theta_eq
    sol = solve_ivp(free_leg_rhs, (0.0, 60.0), [theta0, 0.0], args=(k,), method="LSODA", rtol=1e-10, atol=1e-12)
    assert sol.success
    phi_end = math.pi / 2 - sol.y[0, -1] - k.theta_eq
    assert phi_end == pytest.approx(phi_rest, abs=1e-6)
    # at rest no stimulation is needed (and none could flex the knee further)
    assert K.static_stimulation_for_angle(phi_rest, k) == pytest.approx(0.0, abs=1e-9)


# -- static holding stimulation --------------------------------------------------------------------

HOLD_ANGLES_DEG = [15.0, 30.0, 45.0, 60.0]


def _holdable(name):
    k = subject(name).knee
    out = []
    for deg in HOLD_ANGLES_DEG:
        u = float(K.static_stimulation_for_angle(math.radians(deg), k))
        if 0.02 < u < 0.98:
            out.append((name, deg))
    return out


HOLD_CASES = [case for name in PARTICIPANTS for case in _holdable(name)]


def test_hold_cases_cover_every_participant():
    assert {name for name, _ in HOLD_CASES} == set(PARTICIPANTS)


@pytest.mark.parametrize("name,deg", HOLD_CASES)
def test_static_stimulation_balances_torques_by_hand(name, deg):
    k = subject(name).knee
    phi = math.radians(deg)
    u = float(K.static_stimulation_for_angle(phi, k))
    # psi_l a + tau_p - m g l cos phi = 0 at rest with a = u, mu = 1, psi_v(0) = 1
    residual = psi_l_ref(phi, k) * u + tau_p_ref(phi, 0.0, k) - (k.beta / k.alpha) * math.cos(phi)
    assert residual == pytest.approx(0.0, abs=1e-9)
    # with reduced fitness more activation is needed, in inverse proportion
    assert float(K.static_stimulation_for_angle(phi, k, fitness=0.5)) == pytest.approx(2 * u, rel=1e-12)


@pytest.mark.parametrize("name,deg", HOLD_CASES)
def test_static_stimulation_really_holds_the_leg(name, deg):
    s = subject(name)
    k = s.knee
    phi = math.radians(deg)
    u = float(K.static_stimulation_for_angle(phi, k))
    p = LegParams(knee=k, Ta=s.Ta, fatigue=None)          # fatigue disabled
    theta = shank_angle(phi, k.theta_eq)
    t = np.linspace(0.0, 5.0, 51)
    x = simulate(p, t, np.full_like(t, u), [theta, 0.0, u, 1.0])
    assert np.max(np.abs(x[:, 0] - theta)) < 1e-8
    assert np.max(np.abs(x[:, 1])) < 1e-7
    # and the test can fail: 10 % less stimulation lets the knee flex by a visible amount
    x_weak = simulate(p, t, np.full_like(t, 0.9 * u), [theta, 0.0, 0.9 * u, 1.0])
    assert anatomical_angle(x_weak[-1, 0], k.theta_eq) - phi > math.radians(0.5)


@pytest.mark.parametrize("name,deg", HOLD_CASES)
def test_static_stimulation_holds_with_solve_ivp(name, deg):
    """The same hold, integrated from hand-written dynamics with solve_ivp."""
    s = subject(name)
    k = s.knee
    phi_target = math.radians(deg)
    u = float(K.static_stimulation_for_angle(phi_target, k))

    def f(t, x):
        theta, theta_dot, a = x
        phi, phi_dot = math.pi / 2 - theta - k.theta_eq, -theta_dot
        tau = tau_p_ref(phi, phi_dot, k) + psi_l_ref(phi, k) * psi_v_ref(phi_dot, k) * a
        return [theta_dot, -k.beta * math.sin(theta + k.theta_eq) + k.alpha * tau, (u - a) / s.Ta]

    theta0 = math.pi / 2 - phi_target - k.theta_eq
    sol = solve_ivp(f, (0.0, 5.0), [theta0, 0.0, u], method="DOP853", rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(sol.y[0] - theta0)) < 1e-8


def test_static_stimulation_outside_range_flags_unholdable_angles():
    k = subject("P2").knee
    # flexed past rest: gravity + passive already pull to extension, a negative activation would be needed
    assert K.static_stimulation_for_angle(math.radians(85.0), k) < 0.0
    # SCI1 at full extension: (mgl - tau_p(0)) / c0 = (17.6 + 107.1) / 43.2, about 2.9 > 1
    assert K.static_stimulation_for_angle(0.0, subject("SCI1").knee) > 1.0
