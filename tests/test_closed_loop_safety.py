"""Safety of closed-loop steps: whatever a controller asks, the rig stays within the limits and stops on errors.

A scripted controller stands in for a real one, so the test controls exactly what is asked:
random stimulation including values outside [0, 1], a NaN, and an exception mid-trial.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fesrun.control.base import Command
from fesrun.errors import SafetyLimitError
from fesrun.protocol.plans import PlanContext, compile_step
from fesrun.protocol.schema import load_protocol
from fesrun.rig import SimRigConfig, StimulationLimits, make_sim_rig
from fesrun.engine.runner import ControlLink, Runner
from fesrun.io.store import SessionStore, open_session
from fesrun.io.subjects import find_virtual_subject, load_subject

PROTOCOL = """\
name: safety
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
steps:
  - closed_loop: {name: loop, duration_s: 3, set_points: [[0, 0], [1, 40]]}
"""
THRESHOLD_MA, SATURATION_MA = 25.0, 70.0


class Scripted:
    """A controller that returns the next of a list of stimulations (or raises)."""

    name = "scripted"
    dt_s = 0.01
    estimate_names = ("activation",)

    def __init__(self, values):
        self.values = list(values)
        self.k = 0
        self.applied = []

    def reset(self, t_s, theta_rad):
        self.k = 0

    def update(self, t_s, theta_rad, reference, applied_u):
        self.applied.append(applied_u)
        value = self.values[self.k]
        self.k += 1
        if isinstance(value, Exception):
            raise value
        return Command(value)

    def estimates(self):
        return (0.0,)


def run(tmp_path, values, max_mA=60.0, slew=5000.0):
    protocol = load_protocol("safety.yaml", text=PROTOCOL, purpose="trial")
    step = protocol.steps[0]
    plant = load_subject(find_virtual_subject("P1"))
    rig = make_sim_rig(plant, SimRigConfig(), StimulationLimits(max_mA, slew), seed=1)
    rig.stimulator.start(35.0, 400.0)
    store = SessionStore.create(tmp_path, "S", "trial-test", {})
    controller = Scripted(values)
    link = ControlLink(controller, rig.calibration, plant.knee.theta_eq, THRESHOLD_MA, SATURATION_MA)
    runner = Runner(rig, store, 1, 400.0, 100.0)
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
    told = np.array(controller.applied[1:])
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
