"""Recruitment (eq. 2.7 per ERRATA), activation (eq. 2.6) and fatigue (eq. 3.6) on sampled records.

References: ERRATA's corrected eq. 2.7 and activation step response, closed forms of the linear
ODEs, a plain Python loop of the exact one-step solution, and scipy's solve_ivp / quad.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fesrun.models import (FatigueParams, activation_response, current_for_stimulation, fatigue_rate,
                           fitness_response, normalized_stimulation)
from fesrun.io.subjects import find_virtual_subject, load_subject

PARTICIPANTS = ["P1", "P2", "P3", "SCI1"]


@functools.lru_cache(maxsize=None)
def subject(name):
    return load_subject(find_virtual_subject(name))


def recruitment(name):
    st = subject(name).stimulation
    return st.threshold_mA, st.saturation_mA


# -- eq. 2.7 as corrected by ERRATA -----------------------------------------------------------------

@pytest.mark.parametrize("name", PARTICIPANTS)
def test_normalized_stimulation_follows_errata(name):
    It, Is = recruitment(name)
    cases = [  # (current, expected u)
        (0.0, 0.0),
        (It - 5.0, 0.0),
        (It, 0.0),
        (It + 0.25 * (Is - It), 0.25),      # the printed (I_s - I)/(I_s - I_t) would give 0.75
        (It + 0.5 * (Is - It), 0.5),
        (Is, 1.0),
        (Is + 20.0, 1.0),
    ]
    for current, expected in cases:
        got = normalized_stimulation(current, It, Is)
        assert isinstance(got, float)
        assert got == pytest.approx(expected, abs=1e-12), current
    I = np.linspace(0.0, 100.0, 1001)
    expected = np.clip((I - It) / (Is - It), 0.0, 1.0)
    np.testing.assert_allclose(normalized_stimulation(I, It, Is), expected, rtol=1e-14, atol=1e-15)
    # monotone non-decreasing in the current (the printed form runs backwards)
    assert np.all(np.diff(normalized_stimulation(I, It, Is)) >= 0)


@pytest.mark.parametrize("name", PARTICIPANTS)
def test_current_for_stimulation_inverts_eq_2_7(name):
    It, Is = recruitment(name)
    u = np.concatenate([np.random.default_rng(0).uniform(1e-9, 1.0, 500), [1e-12, 0.5, 1.0]])
    current = current_for_stimulation(u, It, Is)
    np.testing.assert_allclose(current, It + u * (Is - It), rtol=1e-14)
    np.testing.assert_allclose(normalized_stimulation(current, It, Is), u, rtol=1e-9, atol=1e-12)
    assert np.all(current >= It) and np.all(current <= Is)
    # u = 0 sends no current at all (no sub-threshold current), scalar and array
    assert current_for_stimulation(0.0, It, Is) == 0.0
    assert isinstance(current_for_stimulation(0.0, It, Is), float)
    np.testing.assert_array_equal(current_for_stimulation(np.zeros(3), It, Is), np.zeros(3))
    # the very smallest positive u already starts at threshold
    assert current_for_stimulation(1e-12, It, Is) == pytest.approx(It)


def test_current_for_stimulation_never_exceeds_saturation_or_goes_negative():
    It, Is = recruitment("P1")
    assert current_for_stimulation(1.5, It, Is) == pytest.approx(Is)
    assert current_for_stimulation(-0.3, It, Is) == 0.0


# -- activation, eq. 2.6 ------------------------------------------------------------------------------

@pytest.mark.parametrize("name", PARTICIPANTS)
def test_activation_step_response_closed_form(name):
    Ta = subject(name).Ta
    t = np.arange(0.0, 2.0, 1e-3)
    a, a_mean = activation_response(np.ones_like(t), 1e-3, Ta)
    # ERRATA "Activation step response": a(t) = 1 - exp(-t/Ta)
    np.testing.assert_allclose(a, 1.0 - np.exp(-t / Ta), rtol=1e-10, atol=1e-13)
    # mean over [t, t + dt] of 1 - exp(-s/Ta): 1 - Ta/dt (exp(-t/Ta) - exp(-(t+dt)/Ta))
    mean_ref = 1.0 - Ta / 1e-3 * (np.exp(-t / Ta) - np.exp(-(t + 1e-3) / Ta))
    np.testing.assert_allclose(a_mean, mean_ref, rtol=1e-9, atol=1e-12)


def test_activation_release_from_full_activation():
    Ta = 0.18
    t = np.arange(0.0, 1.0, 0.01)
    a, _ = activation_response(np.zeros_like(t), 0.01, Ta, a0=1.0)
    np.testing.assert_allclose(a, np.exp(-t / Ta), rtol=1e-10)


def _random_record(rng, n):
    """Held inputs with irregular intervals: many short ones, a few long ones, a repeated timestamp."""
    dt = rng.uniform(1e-4, 0.05, n)
    dt[rng.integers(0, n, 5)] = rng.uniform(0.5, 2.0, 5)
    dt[n // 2] = 0.0
    u = rng.choice([0.0, 1.0, 0.3], n)
    u = np.where(rng.uniform(size=n) < 0.4, rng.uniform(0, 1, n), u)
    # hold each level for a few samples, as a stimulation train would
    u = np.repeat(u[: n // 4], 4)[:n]
    return u, dt


def _activation_ivp(u, dt, Ta, a0):
    """a at each sample and the mean over each interval, from solve_ivp of [a, integral of a]."""
    n = len(u)
    a = np.empty(n)
    mean = np.empty(n)
    x = a0
    for k in range(n):
        a[k] = x
        if dt[k] == 0.0:
            mean[k] = x
            continue
        sol = solve_ivp(lambda t, y: [(u[k] - y[0]) / Ta, y[0]], (0.0, dt[k]), [x, 0.0], method="DOP853",
                        rtol=1e-11, atol=1e-13)
        x = sol.y[0, -1]
        mean[k] = sol.y[1, -1] / dt[k]
    return a, mean


@pytest.mark.parametrize("name", PARTICIPANTS)
def test_activation_response_matches_solve_ivp_with_variable_intervals(name):
    Ta = subject(name).Ta
    rng = np.random.default_rng(20)
    u, dt = _random_record(rng, 240)
    a, a_mean = activation_response(u, dt, Ta, a0=0.2)
    a_ref, mean_ref = _activation_ivp(u, dt, Ta, 0.2)
    np.testing.assert_allclose(a, a_ref, rtol=1e-8, atol=1e-10)
    # a_mean against the quadrature of a(t) over each interval
    np.testing.assert_allclose(a_mean, mean_ref, rtol=1e-8, atol=1e-10)


def test_a_mean_vs_scipy_quad_of_the_trajectory():
    from scipy.integrate import quad
    Ta = 0.18
    u = np.array([1.0, 1.0, 0.0, 0.6, 0.6, 0.0])
    dt = np.array([0.05, 0.3, 0.02, 1.0, 0.001, 0.4])
    a, a_mean = activation_response(u, dt, Ta)
    a_start = 0.0
    for k in range(len(u)):
        # trajectory over the interval from a direct solve_ivp with dense output, integrated by quad
        sol = solve_ivp(lambda t, y: [(u[k] - y[0]) / Ta], (0.0, dt[k]), [a_start], method="DOP853",
                        rtol=1e-12, atol=1e-14, dense_output=True)
        integral, _ = quad(lambda s: sol.sol(s)[0], 0.0, dt[k], epsabs=1e-13, epsrel=1e-12)
        assert a[k] == pytest.approx(a_start, rel=1e-9, abs=1e-12)
        assert a_mean[k] == pytest.approx(integral / dt[k], rel=1e-8, abs=1e-11)
        a_start = sol.y[0, -1]


def _exact_loop(u, dt, Ta, a0):
    """The exact zero-order-hold step, one sample at a time in plain Python."""
    a = np.empty(len(u))
    x = a0
    for k in range(len(u)):
        a[k] = x
        x = u[k] + (x - u[k]) * math.exp(-dt[k] / Ta)
    return a


@pytest.mark.parametrize("Ta", [0.18, 0.02])
def test_activation_long_record_and_huge_gap(Ta):
    rng = np.random.default_rng(21)
    n = 200_000
    dt = rng.uniform(0.5e-3, 1.5e-3, n)
    dt[n // 3] = 3600.0                       # an hour's pause in the record
    dt[2 * n // 3] = 1e5
    u = np.repeat(rng.uniform(0, 1, n // 500), 500)
    u[n // 3] = 0.7                          # held through the pause
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        a, a_mean = activation_response(u, dt, Ta, a0=0.1)
    assert np.all(np.isfinite(a)) and np.all(np.isfinite(a_mean))
    assert np.all((a >= 0.0) & (a <= 1.0)) and np.all((a_mean >= 0.0) & (a_mean <= 1.0))
    np.testing.assert_allclose(a, _exact_loop(u, dt, Ta, 0.1), rtol=1e-9, atol=1e-12)
    # after the hour the activation has settled at the held input
    assert a[n // 3 + 1] == pytest.approx(0.7, abs=1e-15)
    # the mean over the hour is the held input, up to Ta/3600 of the initial offset
    assert a_mean[n // 3] == pytest.approx(0.7 + (a[n // 3] - 0.7) * Ta / 3600.0, rel=1e-12)


def test_activation_zero_interval_mean_is_the_sample():
    a, a_mean = activation_response(np.array([1.0, 1.0, 0.0]), np.array([0.1, 0.0, 0.1]), 0.18)
    assert np.all(np.isfinite(a_mean))
    assert a[2] == a[1]
    assert a_mean[1] == pytest.approx(a[1])


# -- fatigue, eq. 3.6 ---------------------------------------------------------------------------------

def test_fatigue_rate_by_hand():
    p = FatigueParams(T_f=40.0, T_r=80.0, mu_min=0.2)
    # (mu_min - mu) a / T_f + (1 - mu)(1 - a) / T_r
    assert fatigue_rate(0.5, 0.6, p) == pytest.approx((0.2 - 0.6) * 0.5 / 40 + 0.4 * 0.5 / 80)
    assert fatigue_rate(1.0, 0.2, p) == pytest.approx(0.0, abs=1e-15)     # fully fatigued at saturation
    assert fatigue_rate(0.0, 1.0, p) == pytest.approx(0.0, abs=1e-15)     # rested, no stimulation


def _session(rng, total_s, dt_nominal=0.02):
    """A session: ten potentiation trains, 3 min at saturation, then 1 s recovery trains every 15 s.

    Returns sample times (jittered) and the stimulation u held over each interval.
    """
    n = int(total_s / dt_nominal)
    t = np.cumsum(np.concatenate([[0.0], rng.uniform(0.6, 1.4, n - 1) * dt_nominal]))

    def schedule(tt):
        if tt < 60.0:                          # 10 trains of 2 s every 6 s
            return 1.0 if (tt % 6.0) < 2.0 else 0.0
        if tt < 240.0:                         # fatigue phase
            return 1.0
        if tt < 600.0:                         # recovery trains
            return 1.0 if (tt % 15.0) < 1.0 else 0.0
        return 0.6 if (tt % 20.0) < 5.0 else 0.0   # a sub-maximal block

    u = np.array([schedule(tt) for tt in t])
    return t, u


def _muscle_ivp(t, u, Ta, p, a0=0.0, mu0=1.0, chunk_s=5.0):
    """[a, mu] from solve_ivp of eq. 2.6 + eq. 3.6, driven by the continuous activation.

    Integrated segment by segment of held ``u`` (long segments cut into pieces of ``chunk_s``), and
    compared only at the ends of the pieces, where the solver's error is controlled (its dense
    output between steps is not accurate enough for a 1e-8 comparison of the activation).
    Returns the sample indices and the states there.
    """
    n = len(t)
    idx, states = [0], [(a0, mu0)]
    x = np.array([a0, mu0])
    k = 0
    while k < n - 1:
        j = k + 1
        while j < n - 1 and u[j] == u[k] and t[j + 1] - t[k] <= chunk_s:
            j += 1
        uk = u[k]

        def f(_, y):
            a, mu = y
            return [(uk - a) / Ta, (p.mu_min - mu) * a / p.T_f + (1.0 - mu) * (1.0 - a) / p.T_r]

        sol = solve_ivp(f, (t[k], t[j]), x, method="DOP853", rtol=1e-11, atol=1e-13)
        assert sol.success
        x = sol.y[:, -1]
        idx.append(j)
        states.append(tuple(x))
        k = j
    return np.array(idx), np.array(states)


@pytest.fixture(scope="module")
def session():
    return _session(np.random.default_rng(30), 1200.0)


@pytest.mark.parametrize("name", PARTICIPANTS)
def test_fitness_response_matches_solve_ivp_over_a_session(name, session):
    s = subject(name)
    t, u = session
    dt = np.diff(t, append=t[-1] + 0.02)
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        a, a_mean = activation_response(u, dt, s.Ta)
        mu = fitness_response(a_mean, dt, s.fatigue)
    idx, ref = _muscle_ivp(t, u, s.Ta, s.fatigue)
    assert len(idx) > 300                      # compared all along the session
    np.testing.assert_allclose(a[idx], ref[:, 0], atol=1e-8)
    assert np.max(np.abs(mu[idx] - ref[:, 1])) < 1e-5     # measured: 5e-9 (P3) to 5e-7 (SCI1)
    assert np.all(np.isfinite(mu))
    assert np.all((a >= 0.0) & (a <= 1.0 + 1e-12))
    assert np.all((mu >= s.fatigue.mu_min - 1e-12) & (mu <= 1.0 + 1e-12))
    assert ref[:, 1].min() < 0.8               # the session really fatigues the muscle


def test_fitness_sci1_mu_min_zero_no_underflow_trouble():
    """SCI1: mu_min = 0 and T_f = 2.9 s: 20 min at saturation drives mu to ~e^-400, then recovery."""
    s = subject("SCI1")
    p = s.fatigue
    assert p.mu_min == 0.0 and p.T_f == pytest.approx(2.9)
    dt = 0.01
    n_on, n_off = 120_000, 60_000                         # 20 min on, 10 min off
    u = np.concatenate([np.ones(n_on), np.zeros(n_off)])
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        a, a_mean = activation_response(u, dt, s.Ta)
        mu = fitness_response(a_mean, dt, p)
    assert np.all(np.isfinite(mu)) and np.all(mu >= 0.0) and np.all(mu <= 1.0)
    t = np.arange(n_on + n_off) * dt
    # during the long train a = 1 (after a few Ta): d mu/dt = -mu / T_f, mu decays towards 0
    t1 = 1.0
    i1 = int(round(t1 / dt))
    i_end = n_on
    decay_ref = mu[i1] * np.exp(-(t[i1:i_end + 1] - t1) / p.T_f)
    # (relative agreement down to ~1e-12; below that the rounding of a = 1 - O(1e-16) sets a floor
    # mu* = (1 - a) T_f / T_r of ~1e-17, physically zero)
    np.testing.assert_allclose(mu[i1:i_end + 1], decay_ref, rtol=1e-6, atol=1e-15)
    assert mu[i_end] < 1e-15
    # recovery with a = 0 (after the activation tail): mu = 1 - (1 - mu_t2) exp(-(t - t2)/T_r)
    i2 = n_on + 100                                       # 1 s after the stimulation stops (50 Ta)
    rec_ref = 1.0 - (1.0 - mu[i2]) * np.exp(-(t[i2:] - t[i2]) / p.T_r)
    np.testing.assert_allclose(mu[i2:], rec_ref, rtol=0, atol=1e-9)
    assert mu[-1] == pytest.approx(1.0 - math.exp(-599.0 / p.T_r), abs=1e-6)


def test_fitness_huge_gap_recovers_fully():
    p = subject("P2").fatigue
    a_mean = np.array([1.0] * 100 + [0.0] + [0.0])
    dt = np.array([0.1] * 100 + [3600.0 * 24] + [0.1])
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        mu = fitness_response(a_mean, dt, p)
    # 10 s at saturation from rest: closed form with a = 1, then a day's rest: back to 1
    assert mu[100] == pytest.approx(p.mu_min + (1 - p.mu_min) * math.exp(-10.0 / p.T_f), rel=1e-12)
    assert mu[101] == pytest.approx(1.0, abs=1e-15)


def test_fitness_constant_activation_closed_form():
    """Constant a: mu -> mu* = (mu_min a/T_f + (1-a)/T_r)/lam with rate lam = a/T_f + (1-a)/T_r."""
    p = FatigueParams(T_f=43.3, T_r=72.0, mu_min=0.188)
    a = 0.4
    lam = a / p.T_f + (1 - a) / p.T_r
    mu_star = (p.mu_min * a / p.T_f + (1 - a) / p.T_r) / lam
    dt = np.random.default_rng(31).uniform(0.001, 2.0, 3000)
    t = np.concatenate([[0.0], np.cumsum(dt)[:-1]])
    mu = fitness_response(np.full_like(dt, a), dt, p, mu0=0.9)
    np.testing.assert_allclose(mu, mu_star + (0.9 - mu_star) * np.exp(-lam * t), rtol=1e-10)
