"""The hybrid knee's models: section 5.1's muscle curves, no activation dynamics, eq. 5.8-5.9, eq. 6.7 and 6.12-6.13.

Expected values are written out from the source's formulas here, not taken from the code under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fesrun.control.hybrid_ocp import HYBRID, MOTOR_SCALE, hybrid_f, hybrid_jac, shared_equilibrium
from fesrun.control.knee_ocp import parameter_vector, terminal_weight
from fesrun.errors import SubjectFileError
from fesrun.io.subjects import find_virtual_subject, load_subject, subject_text
from fesrun.models import core
from fesrun.models.switched import FES, MOTOR, accel_partials, input_gain
from fesrun.rig.config import SimMotorConfig, SimRigConfig
from fesrun.rig.safety import StimulationLimits
from fesrun.rig.sim import make_sim_rig

SCI2 = load_subject(find_virtual_subject("SCI2"))
SCI1 = load_subject(find_virtual_subject("SCI1"))
# Table 5.1
C1, C2, C3, C4, C5 = 248.7, 1.382, 0.820, 0.587, 1.105


def test_section_5_1_curves_are_the_printed_ones_and_positive_everywhere():
    p = SCI2.knee.vector
    for phi in (-0.3, 0.0, 0.7, C2, 2.0, 3.0):
        assert core.torque_length(phi, p) == pytest.approx(C1 * math.exp(-(phi - C2) ** 2 / (2 * C3)), rel=1e-12)
    for rate in (-20.0, -1.0, 0.0, 0.5, 20.0):
        assert core.torque_velocity(rate, p) == pytest.approx(C4 * (1 + math.tanh(C5 * rate + 1 / C4)), rel=1e-12)
    assert core.torque_velocity(0.0, p) == pytest.approx(1.136, abs=5e-4)          # ERRATA "Chapter 5"
    grid = np.linspace(-1.0, 3.5, 200)
    # (positive for every rate a knee reaches; beyond about -30 rad/s 1 + tanh rounds to 0 in float64)
    assert np.all(core.torque_length(grid, p) * core.torque_velocity(np.linspace(-15, 15, 200), p) > 0.0)


@pytest.mark.parametrize("x", [0.1, 0.9, 1.6])
def test_section_5_1_slopes_match_finite_differences(x):
    p, h = SCI2.knee.vector, 1e-6
    assert core.torque_length_slope(x, p) == pytest.approx(
        (core.torque_length(x + h, p) - core.torque_length(x - h, p)) / (2 * h), rel=1e-6)
    assert core.torque_velocity_slope(x, p) == pytest.approx(
        (core.torque_velocity(x + h, p) - core.torque_velocity(x - h, p)) / (2 * h), rel=1e-6)


def test_without_activation_dynamics_the_stimulation_acts_at_once_and_fatigues_by_eq_5_7():
    """Ta = 0 (section 5.1): a held arm's muscle state is u at once; the fitness follows eq. 5.7's closed form."""
    p = SCI2.leg_params().vector
    x = np.array([0.3, 0.0, 0.0, 1.0])
    u, t = 0.4, 3.0
    core.rk4_muscle(x, u, 1e-3, int(t / 1e-3), p)
    f = SCI2.fatigue
    rate = u / f.T_f + (1 - u) / f.T_r                        # eq. 5.7 is linear in mu for a held u
    target = (f.mu_min * u / f.T_f + (1 - u) / f.T_r) / rate
    assert x[2] == u
    assert x[3] == pytest.approx(target + (1.0 - target) * math.exp(-rate * t), rel=1e-9)


def test_the_switched_input_gain_is_eq_5_9_and_its_jacobian_matches_finite_differences():
    p = SCI2.knee.vector
    theta, rate, mu = 0.4, -0.3, 0.7
    phi = math.pi / 2 - theta - SCI2.knee.theta_eq
    expected = C1 * math.exp(-(phi - C2) ** 2 / (2 * C3)) * C4 * (1 + math.tanh(C5 * -rate + 1 / C4)) * mu
    assert input_gain(theta, rate, mu, FES, 6.0, p) == pytest.approx(expected, rel=1e-12)
    assert input_gain(theta, rate, mu, MOTOR, 6.0, p) == 6.0
    for sigma, u1 in ((FES, 0.3), (MOTOR, 2.0)):
        def accel(th, thd, m, u):
            a, tau = (u, 0.0) if sigma == FES else (0.0, 6.0 * u)
            return core.shank_accel(th, thd, a, m, tau, p, False)
        got = accel_partials(theta, rate, u1, mu, sigma, 6.0, p)
        h = 1e-6
        args = [theta, rate, mu, u1]
        for i in range(4):
            up, down = list(args), list(args)
            up[i] += h
            down[i] -= h
            assert got[i] == pytest.approx((accel(*up) - accel(*down)) / (2 * h), rel=1e-5, abs=1e-6), (sigma, i)


def test_the_hybrid_jacobians_match_finite_differences():
    p = np.concatenate((parameter_vector(SCI1), (40.0,)))
    x, u = np.array([0.5, -0.2, 0.3, 0.8]), np.array([0.25, 0.4])
    A, B = np.zeros((4, 4)), np.zeros((4, 2))
    hybrid_jac(x, u, p, A, B)
    h = 1e-6
    for j in range(4):
        up, down, dxu, dxd = x.copy(), x.copy(), np.zeros(4), np.zeros(4)
        up[j] += h
        down[j] -= h
        hybrid_f(up, u, p, dxu)
        hybrid_f(down, u, p, dxd)
        np.testing.assert_allclose(A[:, j], (dxu - dxd) / (2 * h), rtol=1e-5, atol=1e-6)
    for j in range(2):
        up, down, dxu, dxd = u.copy(), u.copy(), np.zeros(4), np.zeros(4)
        up[j] += h
        down[j] -= h
        hybrid_f(x, up, p, dxu)
        hybrid_f(x, down, p, dxd)
        np.testing.assert_allclose(B[:, j], (dxu - dxd) / (2 * h), rtol=1e-5, atol=1e-6)
    assert B[2, 0] == 0.0 and B[1, 0] == pytest.approx(SCI1.knee.alpha * p[MOTOR_SCALE])   # ERRATA eq. 6.12


def test_eq_6_13_follows_from_the_printed_linearisation_with_the_stray_entry_removed():
    """ERRATA "Eq. 6.12": the Riccati step on the printed A, B (B[2, 0] = 0), Q, R gives eq. 6.13's P."""
    A = np.array([[0, 1, 0, 0], [-217, -24.1, -440, -72.9], [0, 0, -50, 0], [0, 0, -0.345, -0.085]])
    B = np.array([[0, 0], [3.64, 0], [0, 50], [0, 0]])
    P = terminal_weight(A, B, np.diag([200, 20, 20, 50.0]), np.diag([1, 20.0]))
    printed = np.array([[65.5, 0.381, -0.513, 14.9], [0.381, 0.162, -0.318, -0.189],
                        [-0.513, -0.318, 1.20, -0.203], [14.9, -0.189, -0.203, 424]])
    np.testing.assert_allclose(P, printed, rtol=6e-3)


def test_the_shared_equilibrium_splits_the_holding_torque_50_50_and_holds_the_shank():
    p = np.concatenate((parameter_vector(SCI1), (40.0,)))
    theta = math.radians(40.0)
    k = SCI1.knee
    phi = math.pi / 2 - theta - k.theta_eq
    passive = k.d1 * (phi - k.phi0) + k.d3 * math.exp(k.d4 * phi) - k.d5 * math.exp(k.d6 * phi)
    holding = k.beta / k.alpha * math.sin(theta + k.theta_eq) - passive        # static balance of eq. 6.7
    muscle = k.c2 * phi ** 2 + k.c1 * phi + k.c0
    eq = shared_equilibrium(theta, p, 0.5, 40.0)
    assert eq.torque_Nm == pytest.approx(holding, rel=1e-9)
    assert eq.activation == pytest.approx(0.5 * holding / muscle, rel=1e-9)
    assert eq.activation == pytest.approx(0.083, abs=0.01)                     # eq. 6.11's printed 0.083
    assert eq.motor_Nm == pytest.approx(0.5 * holding, rel=1e-9)
    dx = np.zeros(4)
    HYBRID.f(eq.x_des, np.array([eq.motor_Nm / 40.0, eq.activation]), p, dx)
    assert dx[0] == 0.0 and abs(dx[1]) < 1e-9 and abs(dx[2]) < 1e-12           # an equilibrium but for mu (mu_d = 1)


def test_a_chapter_5_subject_file_reads_back_and_refuses_two_muscle_models(tmp_path):
    assert SCI2.knee.exp_tanh is not None and SCI2.Ta == 0.0 and SCI2.motor.torque_constant_Nm_per_A == 6.0
    assert load_subject(tmp_path / "x.yaml", text=subject_text(SCI2)) == SCI2
    bad = find_virtual_subject("SCI2").read_text().replace("  d6: -28.56\n", "  d6: -28.56\n  c0: 43.2\n")
    line = bad.splitlines().index("  c0: 43.2") + 1
    with pytest.raises(SubjectFileError, match=rf"x.yaml:{line}: knee.c0: the muscle section"):
        load_subject(tmp_path / "x.yaml", text=bad)


def test_a_muscle_section_without_a_knee_is_refused(tmp_path):
    text = "id: X\nmuscle: {model: exp_tanh, c1: 248.7, c2: 1.382, c3: 0.82, c4: 0.587, c5: 1.105}\n" \
           "stimulation: {max_mA: 80}\n"
    with pytest.raises(SubjectFileError, match=r"x.yaml:2: muscle: section 5.1's curves belong to a knee"):
        load_subject(tmp_path / "x.yaml", require_model=False, text=text)


def test_the_simulated_motors_current_loop_runs_while_the_arm_is_locked_too():
    config = SimRigConfig(motor=SimMotorConfig(current_time_constant_s=0.05))
    rig = make_sim_rig(SCI1, config, StimulationLimits(60.0, 2000.0), seed=1, person_motor=SCI1.motor)
    rig.fixture.lock(1.0)
    rig.start(35.0, 400.0)
    motor = rig.actuators["knee_motor"]
    motor.send(0.3)                                          # (the first command starts the slew limit's clock)
    rig.clock.wait_until(0.01)
    assert motor.send(0.3) == pytest.approx(0.3)             # 0.05 A, within one sample's slew
    start = rig.plant.motor_current_A
    rig.clock.wait_until(0.06)
    assert rig.plant.motor_current_A == pytest.approx(0.05 - (0.05 - start) * math.exp(-1.0), rel=1e-6)
    assert rig.plant.motor_current_A > 0.03


def test_the_simulated_motor_follows_its_current_loop_and_holds_the_leg_where_its_torque_balances():
    config = SimRigConfig(motor=SimMotorConfig(current_time_constant_s=0.02))
    rig = make_sim_rig(SCI1, config, StimulationLimits(60.0, 2000.0), seed=1, person_motor=SCI1.motor)
    plant, motor = rig.plant, rig.actuators["knee_motor"]
    rig.start(35.0, 400.0)
    got = 0.0
    for k in range(100):                                          # ramp to 3 A within the slew limit, then hold
        got = motor.send(18.0)
        rig.clock.wait_until(0.01 * (k + 1))
    assert got == pytest.approx(18.0)
    t0, i0 = plant.t, plant.motor_current_A
    rig.clock.wait_until(t0 + 0.02)
    assert plant.motor_current_A == pytest.approx(3.0 - (3.0 - i0) * math.exp(-1.0), rel=1e-6)   # one time constant
    rig.clock.wait_until(t0 + 20.0)                               # the leg comes to rest with the motor's 18 N m
    phi = plant.knee_rad()
    k = SCI1.knee
    passive = k.d1 * (phi - k.phi0) + k.d3 * math.exp(k.d4 * phi) - k.d5 * math.exp(k.d6 * phi)
    assert passive - k.beta / k.alpha * math.cos(phi) + 18.0 == pytest.approx(0.0, abs=1e-3)
    rig.stop()
    assert plant.motor_current_A == 0.0


def test_the_rigs_own_torque_limit_lowers_the_motors_ceiling_as_the_persons_does():
    config = SimRigConfig(motor=SimMotorConfig(max_current_A=10.0, max_torque_Nm=12.0))   # 2 A at 6 N m/A
    rig = make_sim_rig(SCI1, config, StimulationLimits(60.0, 2000.0), seed=1, person_motor=SCI1.motor)
    assert rig.actuators["knee_motor"].limits.max_current_A == pytest.approx(2.0)
    rig = make_sim_rig(SCI1, SimRigConfig(), StimulationLimits(60.0, 2000.0), seed=1, person_motor=SCI1.motor)
    assert rig.actuators["knee_motor"].limits.max_current_A == pytest.approx(min(8.0, 40.0 / 6.0))   # the person's
