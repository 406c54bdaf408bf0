"""PD (section 3.5, Table 3.1 gains) and PID (section 4.3) on simulated legs, and the shared estimators.

Closed loops run the controller on a model that is not the plant (``loop.identified_model``:
recruitment a few mA off, so the plant receives a different u than the controller thinks).
Expected values come from the physics: the static stimulation that holds an angle
(``static_stimulation_for_angle``), eq. 2.6 solved exactly, eq. 3.6 by scipy.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from loop import identified_model, run_closed_loop, set_point, sinusoid, steps, virtual
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from fesrun.actuators import QUADRICEPS
from fesrun.control.base import ESTIMATE_UNITS, Reference
from fesrun.control.estimators import MuscleEstimator, VelocityFilter
from fesrun.control.pid import BUILDERS, KEYS, PIDController
from fesrun.control.registry import CONTROLLERS
from fesrun.models import (
    FatigueParams,
    activation_response,
    current_for_stimulation,
    fitness_response,
    normalized_stimulation,
)
from fesrun.models.knee import anatomical_angle, static_stimulation_for_angle

DT = 0.01
PD_TABLE_3_1 = {"kp": 1.9, "kd": 0.5, "velocity_cutoff_Hz": 10.0}
PID_DEFAULTS = {k.name: k.default for k in KEYS["pid"]}
HOLD = math.radians(40.0)

STIM = QUADRICEPS.name


def pd(model, **kw):
    return BUILDERS["pd"](model, DT, {**PD_TABLE_3_1, **kw})


def pid(model, **kw):
    return BUILDERS["pid"](model, DT, {**PID_DEFAULTS, **kw})


class WindingUp(PIDController):
    """The same PID without conditional integration: what the anti-windup test must tell apart."""

    def _integrate(self, e, pd):
        lim = self.integral_limit_rad_s
        self.error_integral_rad_times_s = min(lim, max(-lim, self.error_integral_rad_times_s + e * self.dt_s))


class Recording:
    def __init__(self, controller):
        self.c = controller
        self.name, self.dt_s, self.estimate_names = controller.name, controller.dt_s, controller.estimate_names
        self.actuators = controller.actuators
        self.rows = []

    def reset(self, t_s, theta_rad):
        self.c.reset(t_s, theta_rad)

    def update(self, *args):
        out = self.c.update(*args)
        self.rows.append(self.c.estimates())
        return out

    def estimates(self):
        return self.c.estimates()


# -- settings ------------------------------------------------------------------------------------

def test_keys_and_registry():
    assert {k.name: k.default for k in KEYS["pd"]} == {"kp": 1.9, "kd": 0.5, "velocity_cutoff_Hz": 10.0}
    assert [k.name for k in KEYS["pid"]] == ["kp", "ki", "kd", "velocity_cutoff_Hz", "integral_limit"]
    assert all("section 4.3 gives no gains" in k.help for k in KEYS["pid"] if k.name in ("kp", "ki", "kd"))
    for name in ("pd", "pid"):
        assert CONTROLLERS[name].keys is KEYS[name] and CONTROLLERS[name].build is BUILDERS[name]


def test_estimate_names():
    model = virtual("P1")
    assert pd(model).estimate_names == ("velocity_rad_s", "activation", "fitness", "error_rad")
    assert pid(model).estimate_names == ("velocity_rad_s", "activation", "fitness", "error_rad", "error_integral_rad_times_s")
    for c in (pd(model), pid(model)):
        assert set(c.estimate_names) <= set(ESTIMATE_UNITS)
        c.reset(0.0, 0.0)
        c.update(0.0, 0.0, Reference(0.1), {STIM: 0.0})
        assert len(c.estimates()) == len(c.estimate_names)


def test_control_law_units():
    """u = kp e + kd (theta_dot_ref - theta_dot) in rad and rad/s; 10 deg of error with kp = 1.9 is u = 0.33."""
    c = pd(virtual("P1"))
    c.reset(0.0, 0.0)
    u = c.update(0.0, 0.0, Reference(math.radians(10.0)), {STIM: 0.0})[STIM]
    assert u == pytest.approx(1.9 * math.radians(10.0), rel=1e-12)
    u = c.update(DT, 0.0, Reference(math.radians(10.0), theta_dot_rad_s=0.2), {STIM: 0.0})[STIM]
    assert u == pytest.approx(1.9 * math.radians(10.0) + 0.5 * 0.2, rel=1e-12)
    assert c.update(2 * DT, 0.5, Reference(0.0), {STIM: 0.0})[STIM] == 0.0      # clipped below, not negative
    assert c.update(3 * DT, 0.0, Reference(1.0), {STIM: 0.0})[STIM] == 1.0      # clipped above


# -- closed loop ---------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["P1", "P2", "P3"])
def test_pd_tracking_error_is_several_degrees(name):
    """Section 3.5: the PD with Table 3.1's gains tracks the sinusoid within several degrees (5.1-8.9 SSRMS)."""
    plant, model = identified_model(name)
    res = run_closed_loop(pd(model), plant, model, sinusoid(), 30.0)
    assert 4.0 < res.rms_error_deg(4, 30) < 15.0


def pd_offset_from_statics(plant, model, kp, fitness):
    """The steady offset a P controller leaves at HOLD: kp e (as the plant receives it) holds HOLD - e."""
    phi_rest_theta0 = anatomical_angle(0.0, model.knee.theta_eq)    # model frame theta = 0 is the rest

    def residual(e):
        u_model = kp * e
        current = current_for_stimulation(u_model, model.stimulation.threshold_mA, model.stimulation.saturation_mA)
        u_plant = normalized_stimulation(current, plant.stimulation.threshold_mA, plant.stimulation.saturation_mA)
        phi = phi_rest_theta0 - (HOLD - e)
        return u_plant - static_stimulation_for_angle(phi, plant.knee, fitness)

    return brentq(residual, 1e-4, HOLD)


@pytest.mark.parametrize("name", ["P1", "P2", "P3"])
def test_pid_removes_the_offset_pd_leaves(name):
    """A 40 deg hold: PD settles where kp e balances the leg's statics; the integral takes the offset away."""
    plant, model = identified_model(name)
    res_pd = run_closed_loop(pd(model), plant, model, set_point(HOLD), 20.0)
    res_pid = run_closed_loop(pid(model), plant, model, set_point(HOLD), 20.0)
    late = res_pd.t >= 15.0
    offset_pd = float(np.mean(res_pd.theta_ref[late] - res_pd.theta[late]))
    expected = pd_offset_from_statics(plant, model, 1.9, float(np.mean(res_pd.fitness[late])))
    assert offset_pd == pytest.approx(expected, abs=math.radians(0.5))
    assert math.degrees(offset_pd) > 3.0
    offset_pid = float(np.mean(res_pid.theta_ref[late] - res_pid.theta[late]))
    assert abs(math.degrees(offset_pid)) < 0.3
    assert res_pid.rms_error_deg(15, 20) < 0.5
    assert math.degrees(np.max(res_pid.theta - HOLD)) < 5.0       # defaults: overshoot of the step < 5 deg


@pytest.mark.parametrize("name", ["P1", "P3"])
def test_integral_does_not_wind_up_while_saturated(name):
    """100 deg above rest is past full extension: unreachable at u = 1. After 10 s there, 40 deg.

    The integral limit is set out of the way (100 rad s) so that only the conditional integration
    acts. The wind-up version keeps stimulating long after the reference came down.
    """
    plant, model = identified_model(name)
    ref = steps([(0.0, math.radians(100.0)), (10.0, HOLD)])
    settle = {}
    for cls in (PIDController, WindingUp):
        c = pid(model, integral_limit=100.0)
        c.__class__ = cls
        rec = Recording(c)
        res = run_closed_loop(rec, plant, model, ref, 20.0)
        integral = np.array(rec.rows)[:, c.estimate_names.index("error_integral_rad_times_s")]
        after = res.t >= 10.0
        err = np.degrees(np.abs(res.theta_ref - res.theta))[after]
        outside = np.flatnonzero(err > 2.0)
        settle[cls] = res.t[after][outside[-1]] - 10.0 if outside.size else 0.0
        if cls is PIDController:
            assert np.all(res.u[(res.t > 4.0) & (res.t < 10.0)] > 0.95)     # at the limit, the leg up
            assert integral[999] < 0.5 / c.ki                             # not grown: < half a full u
            assert np.max(integral[400:1000]) - integral[400] < 0.05
    assert settle[PIDController] < 5.0
    assert settle[WindingUp] > 6.0                                        # the test can tell


def test_integral_does_not_wind_up_below_zero():
    """A reference below rest can't be reached with u >= 0; the integral must not go negative meanwhile."""
    plant, model = identified_model("P2")
    c = pid(model, integral_limit=100.0)
    rec = Recording(c)
    res = run_closed_loop(rec, plant, model, steps([(0.0, math.radians(-20.0)), (10.0, HOLD)]), 16.0)
    integral = np.array(rec.rows)[:, c.estimate_names.index("error_integral_rad_times_s")]
    assert np.all(res.u[res.t < 10.0] == 0.0)
    assert abs(integral[999]) < 1e-12
    assert res.rms_error_deg(14, 16) < 1.0                   # reached 40 deg within 4 s of the step


def test_integral_limit_bounds_the_integral():
    c = pid(virtual("P1"), integral_limit=0.05)
    c.reset(0.0, 0.0)
    for k in range(500):     # a small error that never saturates the output: integrates until the limit
        c.update(k * DT, 0.0, Reference(0.02), {STIM: 0.0})
        assert abs(c.error_integral_rad_times_s) <= 0.05
    assert c.error_integral_rad_times_s == pytest.approx(0.05)
    assert pid(virtual("P1")).integral_limit_rad_s == pytest.approx(1.0 / PID_DEFAULTS["ki"])


def test_pd_reports_the_fitness_estimate():
    """Table 3.5 lists the PD's fatigue estimate: the estimator integrates the applied u with the model's parameters."""
    plant, model = identified_model("P2")
    rec = Recording(pd(model))
    res = run_closed_loop(rec, plant, model, sinusoid(), 20.0)
    fit = np.array(rec.rows)[:, 2]
    _, a_mean = activation_response(res.u, DT, model.Ta)
    expected = fitness_response(a_mean, DT, model.fatigue)
    np.testing.assert_allclose(fit, expected, rtol=1e-9)
    assert fit[-1] < 0.9


# -- the shared estimators -----------------------------------------------------------------------

@pytest.mark.parametrize("cutoff", [2.0, 10.0, 30.0])
def test_velocity_filter_converges_to_a_ramps_slope(cutoff):
    f = VelocityFilter(DT, cutoff)
    f.reset(0.3)
    slope = -0.7
    values = [f.update(0.3 + slope * DT * k) for k in range(1, 400)]
    assert values[-1] == pytest.approx(slope, rel=1e-9)
    # a first-order low pass of the difference: one sample in, it has moved (1 - e^{-2 pi fc dt}) of the way
    assert values[0] == pytest.approx((1 - math.exp(-2 * math.pi * cutoff * DT)) * slope, rel=1e-12)


def test_muscle_estimator_matches_the_models_and_the_ode():
    rng = np.random.default_rng(4)
    u = np.repeat(rng.uniform(0, 1, 60), 25)            # 15 s of held levels
    Ta, fat = 0.18, FatigueParams(T_f=20.0, T_r=90.0, mu_min=0.2)
    est = MuscleEstimator(DT, Ta, fat)
    est.reset()
    got = np.array([(est.activation, est.fitness)] + [est.advance(uk) for uk in u[:-1]])
    a, a_mean = activation_response(u, DT, Ta)
    np.testing.assert_allclose(got[:, 0], a, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(got[:, 1], fitness_response(a_mean, DT, fat), rtol=1e-12)
    # against the continuous ODEs (eq. 2.6, eq. 3.6) integrated by scipy, each level held for 25 samples
    x, ref = [0.0, 1.0], [[0.0, 1.0]]
    for level in range(60):
        uk = u[25 * level]

        def rhs(_, x, uk=uk):
            return [(uk - x[0]) / Ta, (fat.mu_min - x[1]) * x[0] / fat.T_f + (1 - x[1]) * (1 - x[0]) / fat.T_r]

        sol = solve_ivp(rhs, (0.0, 25 * DT), x, t_eval=DT * np.arange(1, 26), rtol=1e-10, atol=1e-12)
        ref.extend(sol.y.T)
        x = sol.y[:, -1]
    ref = np.array(ref)[:u.size]
    np.testing.assert_allclose(got[:, 0], ref[:, 0], atol=1e-7)
    np.testing.assert_allclose(got[:, 1], ref[:, 1], atol=1e-5)
    assert got[-1, 1] < 0.8


def test_muscle_estimator_catches_up_after_a_late_sample():
    c = pd(virtual("P1"))
    c.reset(0.0, 0.0)
    c.update(0.0, 0.0, Reference(0.0), {STIM: 0.0})    # first sample: no interval applied yet
    assert c.muscle.activation == 0.0
    c.update(3 * DT, 0.0, Reference(0.0), {STIM: 1.0}) # three intervals at u = 1
    assert c.muscle.activation == pytest.approx(1 - math.exp(-3 * DT / virtual("P1").Ta), rel=1e-12)
