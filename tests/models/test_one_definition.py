"""The knee model is written once (fesrun.models.core); every form of it must agree with the others.

The forms: the vectorised functions (models.knee, models.leg.rhs/jacobians), the simulator's
inner loop (rig.sim.SimPlant: core.rk4_free and core.rk4_muscle a whole interval per call), the
fits' forward model (models.leg.simulate), the NMPC's prediction models and Jacobians
(control.knee_ocp.KNEE3/KNEE4, inlined into the solver) and its disturbance observer. The
independent reference is the state equation typed out again in tests/models/test_leg.py
(``ref_rhs``) and scipy's solve_ivp.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fesrun.control.knee_ocp import KNEE3, KNEE4, MU_CONST, TAU_D, equilibrium, jacobians_at, parameter_vector
from fesrun.control.observer import DisturbanceObserver
from fesrun.models import LegParams, jacobians, rhs, simulate
from fesrun.models import knee as K
from fesrun.rig.sim import SimPlant

from test_leg import PARTICIPANTS, ref_rhs, subject


def linear_branch_states(s, n, rng):
    """States where eq. 2.5's psi_v is on its linear branch (0 < 1 + c3 phi' < c4): there the NMPC's
    eq. 4.3 and the plant's eq. 2.5 are the same function."""
    k = s.knee
    out = []
    while len(out) < n:
        theta_dot = rng.uniform(-3.0, 3.0)
        lin = 1.0 - k.c3 * theta_dot
        if not 0.05 < lin < (k.c4 or math.inf) - 0.05:
            continue
        phi = rng.uniform(0.1, 1.6)
        out.append((math.pi / 2 - phi - k.theta_eq, theta_dot, rng.uniform(0, 1), rng.uniform(0.2, 1.0),
                    rng.uniform(0, 1)))
    return np.array(out)


@pytest.mark.parametrize("name", PARTICIPANTS)
def test_prediction_model_equals_the_plant_model_and_the_reference(name):
    s = subject(name)
    leg = s.leg_params()
    rng = np.random.default_rng(3)
    tau_d = 2.5
    p = parameter_vector(s, tau_d_Nm=tau_d)
    for theta, theta_dot, a, mu, u in linear_branch_states(s, 50, rng):
        x4 = np.array([theta, theta_dot, a, mu])
        dx4 = np.zeros(4)
        KNEE4.f(x4, np.array([u]), p, dx4)
        np.testing.assert_allclose(dx4, rhs(0.0, x4, u, leg, tau_ext=tau_d), rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(dx4, ref_rhs(x4, u, leg, tau_d), rtol=1e-12, atol=1e-10)
        # chapter 4's three states: the fitness a constant in the parameters
        p3 = p.copy()
        p3[MU_CONST] = mu
        dx3 = np.zeros(3)
        KNEE3.f(x4[:3].copy(), np.array([u]), p3, dx3)
        np.testing.assert_allclose(dx3, dx4[:3], rtol=1e-14, atol=1e-13)
        # and the Jacobians (analytic, each) are the same matrices
        A4, B4 = jacobians_at(KNEE4, x4, u, p)
        A, B = jacobians(0.0, x4, u, leg)
        np.testing.assert_allclose(A4, A, rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(B4, B, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("name", PARTICIPANTS)
def test_observer_predicts_with_the_same_model(name):
    s = subject(name)
    leg = s.leg_params()
    obs = DisturbanceObserver(s.knee, 0.01)
    obs.disturbance_Nm = -1.7
    p = parameter_vector(s, tau_d_Nm=-1.7)
    rng = np.random.default_rng(5)
    for theta, theta_dot, a, mu, _ in linear_branch_states(s, 30, rng):
        dx = np.zeros(4)
        KNEE4.f(np.array([theta, theta_dot, a, mu]), np.array([0.0]), p, dx)
        assert obs._accel(theta, theta_dot, a, mu) == pytest.approx(dx[1], rel=1e-14, abs=1e-12)
        # and both are the independent reference's (on eq. 2.5's linear branch, eq. 4.3 is eq. 2.5)
        x = np.array([theta, theta_dot, a, mu])
        assert obs._accel(theta, theta_dot, a, mu) == pytest.approx(ref_rhs(x, 0.0, leg, -1.7)[1], rel=1e-12,
                                                                    abs=1e-10)


def test_equilibrium_is_the_static_balance_of_the_knee_model():
    """The NMPC's set-point equilibrium and the identification's hold stimulation are one formula (eq. 4.17)."""
    s = subject("P2")
    k = s.knee
    for deg in (5.0, 20.0, 40.0, 60.0):
        theta = math.radians(deg)
        eq = equilibrium(k, theta, fitness=0.8)
        phi = K.anatomical_angle(theta, k.theta_eq)
        assert eq.required == pytest.approx(float(K.static_stimulation_for_angle(phi, k, fitness=0.8)), rel=1e-13)
        # and the state equation is at rest there
        x = [theta, 0.0, eq.required, 0.8]
        assert rhs(0.0, x, eq.required, dataclasses.replace(s.leg_params(), fatigue=None))[1] == \
            pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("name", PARTICIPANTS)
def test_simulator_inner_loop_equals_simulate_and_solve_ivp(name):
    """The simulated rig's compiled inner loop, the fits' forward model and an independent integrator agree."""
    s = subject(name)
    leg = LegParams(knee=s.knee, Ta=s.Ta, fatigue=s.fatigue)
    plant = SimPlant(s)
    t = np.arange(0.0, 3.0 + 1e-9, 0.01)
    u = 0.4 * (1.0 - np.cos(2 * math.pi * t / 1.5)) * 0.5
    states = [plant.x]
    for k in range(t.size - 1):
        plant.u = float(u[k])
        plant.advance_to(t[k + 1])
        states.append(plant.x)
    loop = np.array(states)
    fits = simulate(leg, t, u, loop[0])
    np.testing.assert_allclose(loop, fits, rtol=1e-12, atol=1e-12)

    ref = np.empty_like(loop)
    ref[0] = loop[0]
    for k in range(t.size - 1):                    # the input is held over each interval: integrate per interval
        sol = solve_ivp(lambda tt, x: ref_rhs(x, u[k], leg), (t[k], t[k + 1]), ref[k], method="DOP853",
                        rtol=1e-11, atol=1e-12)
        ref[k + 1] = sol.y[:, -1]
    np.testing.assert_allclose(loop[:, 0], ref[:, 0], atol=1e-8)
    np.testing.assert_allclose(loop[:, 1], ref[:, 1], atol=1e-7)
    np.testing.assert_allclose(loop[:, 2:], ref[:, 2:], atol=1e-9)


def test_scalar_and_array_calls_of_the_compiled_functions_agree():
    s = subject("P3")
    leg = s.leg_params()
    rng = np.random.default_rng(9)
    X = np.array([rng.uniform(-0.5, 1.0, 40), rng.uniform(-3, 3, 40), rng.uniform(0, 1, 40), rng.uniform(0.3, 1, 40)])
    U = rng.uniform(0, 1, 40)
    vectorised = rhs(0.0, X, U, leg)
    one_by_one = np.array([rhs(0.0, X[:, i], float(U[i]), leg) for i in range(40)]).T
    np.testing.assert_allclose(vectorised, one_by_one, rtol=1e-15, atol=1e-15)
    phi = rng.uniform(0.0, 1.6, 40)
    np.testing.assert_allclose(K.relaxed_torque(phi, s.knee), [K.relaxed_torque(float(x), s.knee) for x in phi],
                               rtol=1e-15, atol=1e-13)


def test_the_disturbance_acts_as_an_external_torque_in_every_form():
    s = subject("P1")
    p = parameter_vector(s)
    x = np.array([0.3, 0.1, 0.4, 0.9])
    base, pushed = np.zeros(4), np.zeros(4)
    KNEE4.f(x, np.array([0.2]), p, base)
    p[TAU_D] = 3.0
    KNEE4.f(x, np.array([0.2]), p, pushed)
    assert pushed[1] - base[1] == pytest.approx(s.knee.alpha * 3.0, rel=1e-12)
    assert rhs(0.0, x, 0.2, s.leg_params(), tau_ext=3.0)[1] - rhs(0.0, x, 0.2, s.leg_params())[1] == \
        pytest.approx(s.knee.alpha * 3.0, rel=1e-12)
