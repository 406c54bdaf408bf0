"""Safety of closed-loop steps: whatever a controller asks, the rig stays within the limits and stops on errors.

A scripted controller stands in for a real one, so the test controls exactly what is asked:
random stimulation including values outside [0, 1], a NaN, and an exception mid-trial. A second
actuator (a torque-limited motor written here, beside the simulated stimulator) shows that several
actuators run in one loop, each recorded, each told back, each stopped.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dataclasses import replace

from fesrun.actuators import KNEE_MOTOR, QUADRICEPS
from fesrun.control.base import Command
from fesrun.engine.link import control_link
from fesrun.engine.runner import Runner
from fesrun.errors import InputError, SafetyLimitError
from fesrun.io.store import SessionStore, open_session
from fesrun.io.subjects import find_virtual_subject, load_subject
from fesrun.protocol.plans import PlanContext, compile_step
from fesrun.protocol.schema import load_protocol
from fesrun.rig import SimRigConfig, StimulationLimits, make_sim_rig

PROTOCOL = """\
name: safety
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
steps:
  - closed_loop: {name: loop, duration_s: 3, set_points: [[0, 0], [1, 40]]}
"""
THRESHOLD_MA, SATURATION_MA = 25.0, 70.0


class Scripted:
    """A controller that returns the next of a list of commands (a stimulation, a dict per actuator, or raises)."""

    name = "scripted"
    dt_s = 0.01
    estimate_names = ("activation",)

    def __init__(self, values, actuators=(QUADRICEPS.name,)):
        self.values = list(values)
        self.actuators = actuators
        self.k = 0
        self.applied = []

    def reset(self, t_s, theta_rad):
        self.k = 0

    def update(self, t_s, theta_rad, reference, applied):
        self.applied.append(dict(applied))
        value = self.values[self.k]
        self.k += 1
        if isinstance(value, Exception):
            raise value
        return value if isinstance(value, dict) else Command({QUADRICEPS.name: value})

    def estimates(self):
        return (0.0,)

    def warnings(self):
        return []


class TorqueLimit:
    """A motor's safety layer, for these tests: clips the torque to +-limit N m and counts why."""

    def __init__(self, limit_Nm):
        self.limit_Nm = limit_Nm
        self.last_clamp = None
        self.clamp_counts = {"ceiling": 0}
        self.stopped = False

    def clamp(self, torque):
        if abs(torque) > self.limit_Nm:
            self.last_clamp = "ceiling"
            self.clamp_counts["ceiling"] += 1
            return math.copysign(self.limit_Nm, torque)
        self.last_clamp = None
        return torque


class Motor:
    """A knee motor on the simulated shank (its torque acts like a disturbance), behind :class:`TorqueLimit`."""

    name, unit = KNEE_MOTOR.name, "N m"

    def __init__(self, rig, limit_Nm=5.0):
        self.plant, self.safety, self.sent = rig.plant, TorqueLimit(limit_Nm), []
        self.stop_order = rig.stop_order = getattr(rig, "stop_order", [])

    def send(self, torque):
        applied = self.safety.clamp(torque)
        self.plant.tau_ext_Nm = applied
        self.sent.append(applied)
        return applied

    def stop(self):
        self.stop_order.append("motor")
        self.plant.tau_ext_Nm = 0.0
        self.safety.stopped = True


def model_subject(plant):
    """The controller's subject file: the plant's model with its own (different) recruitment."""
    return replace(plant, stimulation=replace(plant.stimulation, threshold_mA=THRESHOLD_MA, saturation_mA=SATURATION_MA))


def run(tmp_path, values, max_mA=60.0, slew=5000.0, actuators=(QUADRICEPS.name,), motor=False):
    protocol = load_protocol("safety.yaml", text=PROTOCOL, purpose="trial")
    step = protocol.steps[0]
    plant = load_subject(find_virtual_subject("P1"))
    rig = make_sim_rig(plant, SimRigConfig(), StimulationLimits(max_mA, slew), seed=1)
    rig.disturbance = None                  # the motor drives the shank's external torque here
    if motor:
        rig.actuators[KNEE_MOTOR.name] = Motor(rig)
        stop = rig.stimulator.stop

        def stimulator_stop():
            rig.stop_order.append("stimulator")
            stop()
        rig.stimulator.stop = stimulator_stop
    rig.start(35.0, 400.0)
    store = SessionStore.create(tmp_path, "S", "trial-test", {})
    controller = Scripted(values, actuators)
    link = control_link(controller, rig, model_subject(plant))
    runner = Runner(rig, store, 100.0)
    plan = compile_step(step, PlanContext(100.0, THRESHOLD_MA, SATURATION_MA))
    error = None
    try:
        runner.run_step(step, plan, link)
    except BaseException as exc:      # noqa: BLE001 -- the test looks at what got out
        error = exc
    store.finish("complete" if error is None else "aborted")
    return rig, controller, open_session(store.path).steps["01_loop"], error


def test_random_commands_never_leave_the_limits(tmp_path):
    rng = np.random.default_rng(7)
    values = rng.uniform(-2.0, 3.0, 300).tolist()
    rig, controller, step, error = run(tmp_path, values, max_mA=60.0)
    assert error is None
    applied = step.columns["applied_mA"]
    assert applied.max() <= 60.0 + 1e-9 and applied.min() >= 0.0
    # eq. 4.5 never asks above saturation, and nothing between 0 and threshold is sent
    assert step.columns["command_mA"].max() <= SATURATION_MA + 1e-6
    commanded = step.columns["command_mA"]
    assert not ((commanded > 0) & (commanded < THRESHOLD_MA)).any()
    # a current below threshold is applied only on the slew limit's ramp up from zero
    below = (applied > 0) & (applied < THRESHOLD_MA - 1.0)
    assert np.all(step.columns["clamp"][below] == 2)
    # the controller is told what was applied, not what it asked (u from the clamped current)
    told = np.array([a[QUADRICEPS.name] for a in controller.applied[1:]])
    expected = np.clip((applied[:-1] - THRESHOLD_MA) / (SATURATION_MA - THRESHOLD_MA), 0.0, 1.0)
    assert told == pytest.approx(expected, abs=1e-6)
    assert rig.plant.current_mA == 0.0            # nothing after the step


def test_a_nan_command_stops_stimulation(tmp_path):
    values = [0.5] * 100 + [math.nan] + [0.5] * 200
    rig, controller, step, error = run(tmp_path, values)
    assert isinstance(error, SafetyLimitError)
    assert rig.plant.current_mA == 0.0 and rig.stimulator.stopped
    assert step.columns["t_s"].size == 100        # the samples before it are kept


def test_a_controller_error_stops_stimulation_first(tmp_path):
    values = [0.6] * 150 + [RuntimeError("estimator diverged")] + [0.5] * 150
    rig, controller, step, error = run(tmp_path, values)
    assert isinstance(error, RuntimeError)
    assert rig.plant.current_mA == 0.0 and rig.stimulator.stopped
    assert step.columns["applied_mA"][:150].max() > 0


def test_commands_that_round_to_the_threshold_send_nothing(tmp_path):
    """u so small that the current would round to the threshold (no force, only felt) sends 0 mA."""
    tiny = 0.4 / (SATURATION_MA - THRESHOLD_MA)           # 0.4 mA above threshold
    rig, controller, step, error = run(tmp_path, [tiny] * 100 + [0.5] * 200)
    assert error is None
    assert np.all(step.columns["command_mA"][:100] == 0.0)
    assert step.columns["command_mA"][150] == pytest.approx(THRESHOLD_MA + 0.5 * (SATURATION_MA - THRESHOLD_MA))


def test_two_actuators_in_one_loop_each_limited_recorded_and_told_back(tmp_path):
    """A controller that drives the quadriceps and a knee motor: both are commanded every sample through
    their own safety layers, both are recorded, and the controller is told what each applied."""
    rng = np.random.default_rng(3)
    u = rng.uniform(0.0, 1.0, 300)
    torque = rng.uniform(-12.0, 12.0, 300)               # beyond the motor's 5 N m limit at times
    values = [{QUADRICEPS.name: float(a), KNEE_MOTOR.name: float(b)} for a, b in zip(u, torque)]
    rig, controller, step, error = run(tmp_path, values, actuators=(QUADRICEPS.name, KNEE_MOTOR.name), motor=True)
    assert error is None
    cols = step.columns
    np.testing.assert_allclose(cols["knee_motor_command_Nm"], torque)
    expected = np.clip(torque, -5.0, 5.0)
    np.testing.assert_allclose(cols["knee_motor_applied_Nm"], expected)
    assert np.array_equal(cols["knee_motor_clamp"] != 0, np.abs(torque) > 5.0)
    np.testing.assert_allclose(cols["u_command"], u)
    told = controller.applied
    assert told[0] == {QUADRICEPS.name: 0.0, KNEE_MOTOR.name: 0.0}
    assert [a[KNEE_MOTOR.name] for a in told[1:]] == pytest.approx(expected[:-1].tolist())
    counts = rig.clamp_counts()
    assert counts[KNEE_MOTOR.name]["ceiling"] == int(np.count_nonzero(np.abs(torque) > 5.0))
    assert set(counts) == {"stimulator", KNEE_MOTOR.name}


def test_a_controller_error_stops_stimulation_then_the_motor(tmp_path):
    values = [{QUADRICEPS.name: 0.5, KNEE_MOTOR.name: 3.0}] * 100 + [RuntimeError("allocation diverged")]
    rig, controller, step, error = run(tmp_path, values, actuators=(QUADRICEPS.name, KNEE_MOTOR.name), motor=True)
    assert isinstance(error, RuntimeError)
    assert rig.stop_order[:2] == ["stimulator", "motor"]          # stimulation first
    assert rig.plant.current_mA == 0.0 and rig.plant.tau_ext_Nm == 0.0
    assert step.columns["knee_motor_applied_Nm"][:100] == pytest.approx(3.0)


def test_an_actuator_that_fails_to_stop_does_not_keep_the_others_going():
    """Rig.stop tells every actuator to stop, stimulation first, even when one of them raises; the
    first failure is raised afterwards."""
    plant = load_subject(find_virtual_subject("P1"))
    rig = make_sim_rig(plant, SimRigConfig(), StimulationLimits(60.0, 5000.0), seed=1)
    broken, motor = Motor(rig), Motor(rig)
    del rig.actuators[KNEE_MOTOR.name]             # (the simulated rig's own motor: replaced by these two, in order)

    def failing_stop():
        broken.stop_order.append("broken")
        raise OSError("serial port gone")
    broken.stop = failing_stop
    rig.actuators["broken_motor"], rig.actuators[KNEE_MOTOR.name] = broken, motor
    rig.start(35.0, 400.0)
    rig.stimulator.set_pulses(1, 40.0, 400.0)
    motor.send(3.0)
    with pytest.raises(OSError, match="serial port gone"):
        rig.stop()
    assert rig.stop_order == ["broken", "motor"]
    assert rig.plant.current_mA == 0.0 and rig.plant.tau_ext_Nm == 0.0


def test_a_link_to_an_actuator_the_rig_lacks_is_refused(tmp_path):
    plant = load_subject(find_virtual_subject("P1"))
    rig = make_sim_rig(plant, SimRigConfig(), StimulationLimits(60.0, 5000.0), seed=1)
    del rig.actuators[KNEE_MOTOR.name]             # a rig without the simulated rig's motor
    controller = Scripted([], actuators=(QUADRICEPS.name, KNEE_MOTOR.name))
    with pytest.raises(InputError, match="knee_motor, which this rig doesn't have"):
        control_link(controller, rig, model_subject(plant))



def test_after_a_closed_loop_step_the_rigs_own_motor_gives_no_torque(tmp_path):
    """The simulated rig's knee motor behind its safety layer: a step that ends leaves no torque on the leg
    (a rest or contraction step after it must not be pushed by the last command)."""
    protocol = load_protocol("safety.yaml", text=PROTOCOL, purpose="trial")
    step = protocol.steps[0]
    plant = load_subject(find_virtual_subject("SCI1"))
    rig = make_sim_rig(plant, SimRigConfig(), StimulationLimits(60.0, 5000.0), seed=1, person_motor=plant.motor)
    rig.start(35.0, 400.0)
    store = SessionStore.create(tmp_path, "S", "trial-test", {})
    controller = Scripted([{QUADRICEPS.name: 0.0, KNEE_MOTOR.name: 12.0}] * 300, (QUADRICEPS.name, KNEE_MOTOR.name))
    runner = Runner(rig, store, 100.0)
    runner.run_step(step, compile_step(step, PlanContext(100.0, THRESHOLD_MA, SATURATION_MA)),
                    control_link(controller, rig, model_subject(plant)))
    store.finish("complete")
    recorded = open_session(store.path).steps["01_loop"].columns["knee_motor_applied_Nm"]
    assert recorded[-1] == pytest.approx(12.0)                  # it pushed during the step
    assert rig.plant.motor_command_A == 0.0 and rig.plant.motor_current_A == 0.0
