"""State equation of the leg (eq. 4.6 + eq. 3.6): rhs, Jacobians and the RK4 simulator.

References: the state equation typed out again below (from the module docstring and ERRATA "Sign of
the passive torque"), central finite differences, and scipy's solve_ivp (DOP853, rtol 1e-10).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fesrun.models import LegParams, jacobians, rhs, simulate
from fesrun.io.subjects import find_virtual_subject, load_subject

PARTICIPANTS = ["P1", "P2", "P3", "SCI1"]


@functools.lru_cache(maxsize=None)
def subject(name):
    return load_subject(find_virtual_subject(name))


def leg(name, fatigue=True, c4=None):
    s = subject(name)
    knee = s.knee if c4 is None else dataclasses.replace(s.knee, c4=c4)
    return LegParams(knee=knee, Ta=s.Ta, fatigue=s.fatigue if fatigue else None)


# -- the state equation, written out independently ---------------------------------------------

def ref_rhs(x, u, p, tau_ext=0.0):
    """x' for x = [theta, theta', a, mu], from J theta'' = -mgl sin(theta+theta_eq) + tau_p + tau_a + tau_ext."""
    k = p.knee
    theta, theta_dot, a, mu = (float(v) for v in x)
    phi = math.pi / 2 - theta - k.theta_eq
    phi_dot = -theta_dot
    tau_p = (k.d1 * (phi - k.phi0) + k.d2 * phi_dot + k.d3 * math.exp(k.d4 * phi)
             - k.d5 * math.exp(k.d6 * phi))
    psi_l = k.c2 * phi ** 2 + k.c1 * phi + k.c0
    psi_v = max(0.0, 1.0 + k.c3 * phi_dot)
    if k.c4 is not None:
        psi_v = min(psi_v, k.c4)
    J = 1.0 / k.alpha
    mgl = k.beta * J
    theta_ddot = (-mgl * math.sin(theta + k.theta_eq) + tau_p + psi_l * psi_v * a * mu + tau_ext) / J
    a_dot = (u - a) / p.Ta
    if p.fatigue is None:
        mu_dot = 0.0
    else:
        f = p.fatigue
        mu_dot = (f.mu_min - mu) * a / f.T_f + (1.0 - mu) * (1.0 - a) / f.T_r
    return [theta_dot, theta_ddot, a_dot, mu_dot]


def random_states(p, n, rng, margin=0.05):
    """States with phi in [0.1, 1.6] rad, away from the kinks of psi_v by ``margin`` in 1 + c3 phi'."""
    k = p.knee
    mu_lo = p.fatigue.mu_min if p.fatigue else 0.2
    out = []
    while len(out) < n:
        phi = rng.uniform(0.1, 1.6)
        theta_dot = rng.uniform(-4.0, 4.0)
        lin = 1.0 - k.c3 * theta_dot
        if abs(lin) < margin or (k.c4 is not None and abs(lin - k.c4) < margin):
            continue
        out.append([math.pi / 2 - phi - k.theta_eq, theta_dot, rng.uniform(0, 1), rng.uniform(mu_lo, 1.0),
                    rng.uniform(0, 1)])
    out = np.array(out)
    return out[:, :4], out[:, 4]


# -- rhs -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", PARTICIPANTS)
@pytest.mark.parametrize("fatigue", [True, False])
def test_rhs_matches_written_out_state_equation(name, fatigue):
    p = leg(name, fatigue)
    rng = np.random.default_rng(10)
    X, U = random_states(p, 100, rng)
    tau = rng.uniform(-20, 20, len(U))
    for x, u, te in zip(X, U, tau):
        np.testing.assert_allclose(rhs(0.0, x, u, p, te), ref_rhs(x, u, p, te), rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("name", PARTICIPANTS)
def test_rhs_vectorised_equals_per_column(name):
    p = leg(name)
    rng = np.random.default_rng(11)
    X, U = random_states(p, 64, rng, margin=0.0)
    tau = rng.uniform(-5, 5, len(U))
    batch = rhs(0.0, X.T, U, p, tau)
    assert batch.shape == (4, len(U))
    cols = np.array([rhs(0.0, X[i], float(U[i]), p, float(tau[i])) for i in range(len(U))]).T
    np.testing.assert_allclose(batch, cols, rtol=1e-14, atol=1e-12)
    # a scalar input broadcasts over the columns, and rows 3-4 don't depend on theta
    batch_scalar_u = rhs(0.0, X.T, 0.3, p)
    np.testing.assert_allclose(batch_scalar_u[2], (0.3 - X[:, 2]) / p.Ta, rtol=1e-13)


def test_rhs_without_fatigue_keeps_fitness_rate_zero_vectorised():
    p = leg("P1", fatigue=False)
    X = np.tile(np.array([[0.2], [0.1], [0.5], [0.7]]), (1, 5))
    out = rhs(0.0, X, 1.0, p)
    assert out.shape == (4, 5)
    assert np.all(out[3] == 0.0)


# -- Jacobians --------------------------------------------------------------------------------------

def fd_jacobians(x, u, p):
    x = np.asarray(x, dtype=float)
    A = np.zeros((4, 4))
    for j in range(4):
        h = 1e-6 * max(1.0, abs(x[j]))
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        A[:, j] = (np.asarray(ref_rhs(xp, u, p)) - np.asarray(ref_rhs(xm, u, p))) / (2 * h)
    h = 1e-6
    B = ((np.asarray(ref_rhs(x, u + h, p)) - np.asarray(ref_rhs(x, u - h, p))) / (2 * h)).reshape(4, 1)
    return A, B


@pytest.mark.parametrize("name", PARTICIPANTS)
@pytest.mark.parametrize("fatigue,c4", [(True, None), (False, None), (True, 1.4)])
def test_jacobians_match_central_differences(name, fatigue, c4):
    p = leg(name, fatigue, c4)
    rng = np.random.default_rng(12)
    X, U = random_states(p, 60, rng)
    for x, u in zip(X, U):
        A, B = jacobians(0.0, x, float(u), p)
        A_fd, B_fd = fd_jacobians(x, float(u), p)
        assert A.shape == (4, 4) and B.shape == (4, 1)
        scale = max(1.0, np.max(np.abs(A_fd)))
        np.testing.assert_allclose(A, A_fd, rtol=1e-6, atol=1e-7 * scale, err_msg=f"x={x}, u={u}")
        np.testing.assert_allclose(B, B_fd, rtol=1e-8, atol=1e-8)


def test_jacobians_cover_both_psi_v_branches():
    """The random states above really visit the clipped branch (psi_v = 0) and the capped one."""
    p = leg("P1", True, 1.4)
    X, _ = random_states(p, 60, np.random.default_rng(12))
    lin = 1.0 - p.knee.c3 * X[:, 1]
    assert np.any(lin < 0) and np.any((lin > 0) & (lin < 1.4)) and np.any(lin > 1.4)


# -- simulate vs solve_ivp --------------------------------------------------------------------------

def solve_piecewise(p, t_s, u, x0, tau_ext=None):
    """Integrate ref_rhs with solve_ivp over each hold interval of ``u``; state at every sample."""
    t_s = np.asarray(t_s, dtype=float)
    out = np.empty((len(t_s), 4))
    out[0] = x0
    x = np.asarray(x0, dtype=float)
    # merge consecutive equal inputs into one segment so the reference takes long steps
    k = 0
    n = len(t_s)
    while k < n - 1:
        j = k + 1
        ext_k = 0.0 if tau_ext is None else tau_ext[k]
        while j < n - 1 and u[j] == u[k] and (tau_ext is None or tau_ext[j] == ext_k):
            j += 1
        sol = solve_ivp(lambda t, y: ref_rhs(y, u[k], p, ext_k), (t_s[k], t_s[j]), x, method="DOP853",
                        rtol=1e-10, atol=1e-12, t_eval=t_s[k + 1:j + 1])
        assert sol.success
        out[k + 1:j + 1] = sol.y.T
        x = sol.y[:, -1]
        k = j
    return out


@pytest.mark.parametrize("name", PARTICIPANTS)
@pytest.mark.parametrize("phi0_deg", [5.0, 40.0])
def test_simulate_pendulum_drop_matches_solve_ivp(name, phi0_deg):
    p = leg(name)
    k = p.knee
    x0 = [math.pi / 2 - math.radians(phi0_deg) - k.theta_eq, 0.0, 0.0, 1.0]
    t = np.linspace(0.0, 3.0, 301)
    u = np.zeros_like(t)
    x = simulate(p, t, u, x0)
    ref = solve_piecewise(p, t, u, x0)
    assert np.max(np.abs(x[:, 0] - ref[:, 0])) < 1e-5
    assert np.max(np.abs(x[:, 1] - ref[:, 1])) < 1e-4
    # it really swings: a drop of tens of degrees
    assert np.ptp(x[:, 0]) > math.radians(10.0)


def _piecewise_input(rng, total_s):
    """Sample times with irregular spacing and a held input that changes at some of them."""
    edges = [0.0]
    while edges[-1] < total_s:
        edges.append(edges[-1] + rng.uniform(0.15, 0.6))
    t, u = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        level = float(rng.choice([0.0, 1.0, rng.uniform(0.0, 1.0)]))
        m = max(2, int((b - a) / 0.02))
        ts = np.linspace(a, b, m, endpoint=False)
        t.extend(ts)
        u.extend([level] * m)
    t.append(edges[-1])
    u.append(0.0)
    return np.array(t), np.array(u)


@pytest.mark.parametrize("name", PARTICIPANTS)
def test_simulate_stimulated_free_leg_matches_solve_ivp(name):
    p = leg(name)
    k = p.knee
    rng = np.random.default_rng({"P1": 1, "P2": 2, "P3": 3, "SCI1": 4}[name])
    t, u = _piecewise_input(rng, 4.0)
    x0 = [math.pi / 2 - math.radians(70.0) - k.theta_eq, 0.0, 0.0, 1.0]
    x = simulate(p, t, u, x0)
    ref = solve_piecewise(p, t, u, x0)
    assert np.max(np.abs(x[:, 0] - ref[:, 0])) < 1e-5
    np.testing.assert_allclose(x[:, 2:], ref[:, 2:], atol=1e-7)
    # the input moved the leg and fatigued the muscle a little
    assert np.ptp(x[:, 0]) > math.radians(5.0)
    assert x[-1, 3] < 1.0


def test_simulate_external_torque_holds_leg_at_hand_computed_value():
    """tau_ext = m g l cos phi - tau_p(phi, 0) holds the relaxed leg at phi (no stimulation)."""
    p = leg("P2")
    k = p.knee
    phi = math.radians(30.0)
    tau_p = k.d1 * (phi - k.phi0) + k.d3 * math.exp(k.d4 * phi) - k.d5 * math.exp(k.d6 * phi)
    hold = (k.beta / k.alpha) * math.cos(phi) - tau_p
    t = np.linspace(0.0, 3.0, 31)
    theta = math.pi / 2 - phi - k.theta_eq
    x = simulate(p, t, np.zeros_like(t), [theta, 0.0, 0.0, 1.0], tau_ext=np.full_like(t, hold))
    assert np.max(np.abs(x[:, 0] - theta)) < 1e-9
    x_less = simulate(p, t, np.zeros_like(t), [theta, 0.0, 0.0, 1.0], tau_ext=np.full_like(t, 0.9 * hold))
    assert abs(x_less[-1, 0] - theta) > math.radians(1.0)


def test_simulate_with_external_torque_matches_solve_ivp():
    p = leg("P3")
    k = p.knee
    rng = np.random.default_rng(5)
    t, u = _piecewise_input(rng, 2.0)
    tau = np.round(rng.uniform(-5, 5, len(t)), 0)
    # keep tau constant over the same segments as u so the reference can merge them
    for i in range(1, len(t)):
        if u[i] == u[i - 1]:
            tau[i] = tau[i - 1]
    x0 = [math.pi / 2 - math.radians(60.0) - k.theta_eq, 0.0, 0.0, 1.0]
    x = simulate(p, t, u, x0, tau_ext=tau)
    ref = solve_piecewise(p, t, u, x0, tau_ext=tau)
    assert np.max(np.abs(x[:, 0] - ref[:, 0])) < 1e-5


# -- invariants ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", PARTICIPANTS)
def test_without_fatigue_params_fitness_is_constant(name):
    p = leg(name, fatigue=False)
    rng = np.random.default_rng(6)
    t, u = _piecewise_input(rng, 3.0)
    x0 = [math.pi / 2 - 1.2 - p.knee.theta_eq, 0.0, 0.0, 0.7]
    x = simulate(p, t, u, x0)
    assert np.all(x[:, 3] == 0.7)


@pytest.mark.parametrize("name", PARTICIPANTS)
def test_fitness_and_activation_stay_in_range(name):
    p = leg(name)
    rng = np.random.default_rng(7)
    n = 600
    t = np.cumsum(np.concatenate([[0.0], rng.uniform(0.01, 0.09, n - 1)]))
    u = rng.choice([0.0, 1.0, 0.5], n) * (rng.uniform(size=n) < 0.8)
    u[: n // 3] = 1.0                          # a long stretch at saturation: fatigue down towards mu_min
    x0 = [math.pi / 2 - 1.2 - p.knee.theta_eq, 0.0, 0.0, 1.0]
    x = simulate(p, t, u, x0)
    a, mu = x[:, 2], x[:, 3]
    assert np.all(np.isfinite(x))
    assert np.all((a >= -1e-12) & (a <= 1.0 + 1e-12))
    assert np.all((mu >= p.fatigue.mu_min - 1e-12) & (mu <= 1.0 + 1e-12))
    assert mu.min() < 0.95                     # fatigue did happen (the bounds are not vacuous)
