"""Trial protocols: schema of closed_loop and contraction steps, their plans and metric windows."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fesrun.errors import ProtocolFileError
from fesrun.protocol.plans import PlanContext, compile_step
from fesrun.protocol.schema import builtin_protocol, load_protocol

HEAD = """\
name: t
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
steps:
"""
CTX = PlanContext(100.0, threshold_mA=25.0, saturation_mA=70.0)


def load(steps: str):
    return load_protocol("t.yaml", text=HEAD + steps, purpose="trial")


def plan_of(steps: str, index: int = 0):
    protocol = load(steps)
    return compile_step(protocol.steps[index], CTX)


@pytest.mark.parametrize("steps, line, message", [
    ("  - closed_loop: {duration_s: 10}\n", 5, "needs exactly one reference"),
    ("  - closed_loop: {duration_s: 10, set_points: [[0, 0]], sinusoid: {high_deg: 4, period_s: 2}}\n", 5,
     "needs exactly one reference"),
    ("  - closed_loop: {duration_s: 10, set_points: [[0, 0], [12, 40]]}\n", 5, "outside the step"),
    ("  - closed_loop: {duration_s: 10, set_points: [[0, 0], [5, 400]]}\n", 5, "outside [-30.0, 120.0]"),
    ("  - closed_loop: {duration_s: 10, set_points: [[0, 0], [5]]}\n", 5, "must be [t_s, target_deg]"),
    ("  - closed_loop: {duration_s: 10, sinusoid: {low_deg: 10, high_deg: 5, period_s: 2}}\n", 5,
     "must be above low_deg"),
    ("  - closed_loop: {duration_s: 10, sinusoid: {high_deg: 45, period: 2}}\n", 5, "unknown key"),
    ("  - closed_loop:\n      duration_s: 10\n      set_points: [[0, 40]]\n"
     "      disturbances: [{at_s: 9.95, torque_Nm: 10}]\n", 8, "ends after the step"),
    ("  - closed_loop: {duration_s: 10, set_points: [[0, 40]], ssrms_s: [5, 12]}\n", 5, "must be [from, to]"),
    ("  - closed_loop: {duration_s: 10, set_points: [[0, 40]], added_mass_kg: -1}\n", 5, "outside [0, 50]"),
    ("  - contraction: {duration_s: 2, normalize_by: before}\n  - closed_loop: {duration_s: 10, set_points: [[0, 40]]}\n",
     5, "is not an earlier contraction step"),
    ("  - rest: {duration_s: 2}\n", 4, "needs at least one closed_loop step"),
    ("  - push_pull: {}\n  - closed_loop: {duration_s: 10, set_points: [[0, 40]]}\n", 5, "is an identification step"),
])
def test_bad_trial_steps_are_reported_with_their_line(steps, line, message):
    with pytest.raises(ProtocolFileError) as info:
        load(steps)
    text = str(info.value)
    assert f"t.yaml:{line}:" in text and message in text, text


def test_set_point_plan_and_windows_follow_tables_4_1_and_4_2():
    plan = plan_of("  - closed_loop: {duration_s: 35, set_points: [[0, 0], [5, 40], [15, 20], [25, 60]]}\n")
    ref = plan.reference
    t = np.arange(plan.n) / 100.0
    assert plan.closed_loop and np.isnan(plan.current_mA).all() and np.isnan(plan.lock_knee_rad).all()
    assert np.degrees(ref.theta_rad[(t >= 5) & (t < 15)]) == pytest.approx(40.0)
    assert np.degrees(ref.theta_rad[t >= 25]) == pytest.approx(60.0)
    assert np.all(ref.theta_rad[t < 5] == 0.0) and np.all(ref.theta_dot_rad_s == 0.0)
    w = ref.windows_s
    # Table 4.2: transients 5-10, 15-20, 25-30 s; steady states 10-15, 20-25, 30-35 s
    assert w["transient_1"] == (5, 10) and w["ssrms_1"] == (10, 15)
    assert w["transient_2"] == (15, 20) and w["ssrms_2"] == (20, 25)
    assert w["transient_3"] == (25, 30) and w["ssrms_3"] == (30, 35)
    assert w["ssrms"] == (30, 35)


def test_default_windows_of_the_regulation_and_tracking_protocols():
    reg = compile_step(load_protocol(builtin_protocol("regulation-40"), purpose="trial").steps[0], CTX)
    assert reg.reference.windows_s["ssrms"] == (10, 30) and reg.reference.windows_s["transient"] == (5, 10)
    trk = compile_step(load_protocol(builtin_protocol("tracking-30s"), purpose="trial").steps[0], CTX)
    # section 3.5: the steady state ignores the first two periods of the 2 s sinusoid
    assert trk.reference.windows_s["ssrms"] == (4.0, 30.0)


def test_sinusoid_reference_and_its_derivatives():
    plan = plan_of("  - closed_loop: {duration_s: 4, sinusoid: {low_deg: 0, high_deg: 45, period_s: 2}}\n")
    ref = plan.reference
    theta = ref.theta_rad
    assert theta.min() == pytest.approx(0.0, abs=1e-12)
    assert theta.max() == pytest.approx(math.radians(45.0), rel=1e-6)
    assert theta[100] == pytest.approx(math.radians(45.0))         # the top at half a period
    # the derivatives are those of the angle (central differences)
    dt = 0.01
    assert ref.theta_dot_rad_s[1:-1] == pytest.approx((theta[2:] - theta[:-2]) / (2 * dt), abs=2e-3)
    assert ref.theta_ddot_rad_s2[1:-1] == pytest.approx((theta[2:] - 2 * theta[1:-1] + theta[:-2]) / dt ** 2,
                                                       abs=5e-3)


def test_disturbance_pulses_and_weight():
    plan = plan_of("  - closed_loop:\n      duration_s: 30\n      set_points: [[0, 40]]\n"
                   "      disturbances: [{at_s: 15, torque_Nm: -10, duration_s: 0.1}]\n      added_mass_kg: 6.8\n")
    pushed = np.flatnonzero(plan.reference.disturbance_Nm)
    assert pushed.size == 10 and pushed[0] == 1500
    assert np.all(plan.reference.disturbance_Nm[pushed] == -10.0)
    assert plan.reference.added_mass_kg == 6.8 and plan.reference.model_knows_mass


def test_contraction_plan():
    plan = plan_of("  - contraction: {knee_deg: 60, duration_s: 2, settle_s: 2}\n"
                   "  - closed_loop: {duration_s: 1, set_points: [[0, 40]]}\n")
    assert plan.n == 400 and np.all(plan.lock_knee_rad == pytest.approx(math.radians(60)))
    assert np.all(plan.current_mA[:200] == 0.0) and np.all(plan.current_mA[200:] == 70.0)   # saturation


def test_every_builtin_trial_protocol_loads():
    for name in ("regulation-40", "regulation-multi", "disturbance", "tracking-30s", "tracking-120s",
                 "fatigue-comparison"):
        protocol = load_protocol(builtin_protocol(name), purpose="trial")
        assert any(step.kind == "closed_loop" for step in protocol.steps)
