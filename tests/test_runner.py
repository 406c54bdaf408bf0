"""The sampled loop (fesrun.engine.runner.Runner) on a simulated rig, with a session store in tmp_path.

What is checked: one row per planned sample at 1/rate spacing, the plan's commands recorded as
they were asked for, the applied current never above the rig's limit and the clamp column saying
why it changed, the arm locked and freed where the plan says, nothing stimulated after a step,
an error in the loop propagating with nothing sent after it, and the deadline rule (consecutive
late samples only).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from fesrun.errors import DeadlineError, SafetyLimitError
from fesrun.protocol.plans import PlanContext, compile_step
from fesrun.protocol.schema import load_protocol
from fesrun.rig import SimRigConfig, StimulationLimits, make_sim_rig
from fesrun.engine.runner import Runner
from fesrun.io.store import SessionStore, open_session
from fesrun.io.subjects import find_virtual_subject, load_subject

RATE_HZ = 100.0
DT = 1.0 / RATE_HZ
PULSE_WIDTH_US = 400.0
CTX = PlanContext(RATE_HZ, threshold_mA=23.2, saturation_mA=76.8)

PROTOCOL = """\
name: runner-test
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 100}
steps:
  - threshold_ramp: {name: ramp, knee_deg: 60, first_mA: 20, last_mA: 60, count: 3, train_s: 0.5, rest_s: 0.5,
                     average_last_s: 0.5, lead_s: 2}
  - push_pull: {name: holds, knee_deg: [0, 20, 45, 60, 80], settle_s: 2, hold_s: 0.5}
  - pendulum: {name: drop, release_knee_deg: 5, drops: 1, hold_s: 1.5, record_s: 1}
  - isometric: {name: iso, knee_deg: [20, 40, 60], current_mA: saturation, settle_s: 1.5, baseline_s: 0.5,
                train_s: 0.5, rest_s: 0.5, average_last_s: 0.5}
  - threshold_ramp: {name: over, knee_deg: 60, first_mA: 20, last_mA: 100, count: 3, train_s: 0.5, rest_s: 0.5,
                     average_last_s: 0.5, lead_s: 2}
"""


@functools.lru_cache(maxsize=None)
def steps():
    protocol = load_protocol("runner-test.yaml", text=PROTOCOL)
    return {step.name: step for step in protocol.steps}


@functools.lru_cache(maxsize=None)
def p1():
    return load_subject(find_virtual_subject("P1"))


def make_rig(max_mA=80.0, slew=2000.0, seed=1):
    rig = make_sim_rig(p1(), SimRigConfig(), StimulationLimits(max_mA, slew), seed=seed)
    rig.start(35.0, PULSE_WIDTH_US)
    return rig


@pytest.fixture
def store(tmp_path):
    s = SessionStore.create(tmp_path / "results", "P1", "runnertest", {"test": "runner"})
    yield s
    s.finish("aborted", "test teardown")   # does nothing if the test finished it


def plan_of(name):
    step = steps()[name]
    return step, compile_step(step, CTX)


class DeviceLog:
    """Record every call that reaches the raw (simulated) stimulator, in order, into ``events``."""

    def __init__(self, rig, events):
        self.device = rig.stimulator._device
        self.events = events
        self.sent = []                       # (command to the device, applied)
        self.stops = 0
        set_pulses, stop = self.device.set_pulses, self.device.stop

        def logged_set_pulses(channel, current_mA, pulse_width_us):
            applied = set_pulses(channel, current_mA, pulse_width_us)
            self.sent.append((current_mA, applied))
            self.events.append(("set_pulses", current_mA))
            return applied

        def logged_stop():
            self.stops += 1
            self.events.append(("stop",))
            stop()

        self.device.set_pulses = logged_set_pulses
        self.device.stop = logged_stop


class FixtureLog:
    """A fixture that records (sample index, 'lock'/'release', angle) and moves the real arm."""

    def __init__(self, fixture, clock, events=None):
        self.fixture, self.clock = fixture, clock
        self.calls = []
        self.events = events if events is not None else []

    def _k(self):
        return int(round(self.clock.now() * RATE_HZ))

    def lock(self, knee_rad):
        self.calls.append((self._k(), "lock", knee_rad))
        self.events.append(("lock", knee_rad))
        self.fixture.lock(knee_rad)

    def release(self):
        self.calls.append((self._k(), "release", None))
        self.events.append(("release",))
        self.fixture.release()

    def hold(self, knee_rad):
        self.calls.append((self._k(), "hold", knee_rad))
        self.events.append(("hold", knee_rad))
        self.fixture.hold(knee_rad)

    def let_go(self):
        self.calls.append((self._k(), "let_go", None))
        self.events.append(("let_go",))
        self.fixture.let_go()


def expected_fixture_calls(lock_rad, by_hand=False):
    """Where the arm must be locked or freed: each change of the plan's lock angle (NaN = free).

    In a step whose holds are by hand (the pendulum) a hold and a drop instead of a lock and a release.
    """
    calls, previous = [], math.nan
    free, held = ("let_go", "hold") if by_hand else ("release", "lock")
    for k, lock in enumerate(lock_rad):
        same = lock == previous or (math.isnan(lock) and math.isnan(previous))
        if not same:
            calls.append((k, free, None) if math.isnan(lock) else (k, held, lock))
        previous = lock
    return calls


# --- one step ------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["ramp", "holds", "drop", "iso"])
def test_one_step_records_the_plan_on_the_rig(store, name):
    limit = 80.0
    rig = make_rig(max_mA=limit)
    events = []
    device = DeviceLog(rig, events)
    rig.fixture = FixtureLog(rig.fixture, rig.clock, events)
    step, plan = plan_of(name)
    runner = Runner(rig, store, RATE_HZ)

    record = runner.run_step(step, plan)
    c = record.view()

    # one row per planned sample, at 1/rate from the step's start
    assert record.filled == plan.n
    assert all(column.shape == (plan.n,) for column in c.values())
    np.testing.assert_allclose(c["t_s"], np.arange(plan.n) * DT, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.diff(c["t_s"]), DT, rtol=0, atol=1e-9)
    # the plan's commands, as asked for
    np.testing.assert_array_equal(c["command_mA"], plan.current_mA.astype(np.float32))
    np.testing.assert_array_equal(c["segment"], plan.segment)
    np.testing.assert_array_equal(c["phase"], plan.phase)
    # applied: never above the limit nor above the command; unchanged (to the mA grid) when not clamped
    resolution = rig.stimulator.resolution_mA
    assert c["applied_mA"].max() <= limit
    assert np.all(c["applied_mA"] <= c["command_mA"] + resolution / 2)   # at most rounded to the 1 mA grid
    unclamped = c["clamp"] == 0
    np.testing.assert_array_equal(c["applied_mA"][unclamped], np.round(c["command_mA"][unclamped]))
    assert set(np.unique(c["clamp"])) <= {0, 2}        # within the limit: only the slew limit acts
    if plan.current_mA.max() > 0:
        assert c["applied_mA"].max() == pytest.approx(plan.current_mA.max(), abs=resolution / 2)
    # every sample was sent to the device, then one 0 mA command ends the step
    assert [a for _, a in device.sent[:-1]] == c["applied_mA"].tolist()
    assert device.sent[-1] == (0.0, 0.0)
    assert rig.plant.current_mA == 0.0 and rig.plant.u == 0.0

    # the arm is locked (and freed) exactly where the plan says, and the column records it
    np.testing.assert_array_equal(c["lock_knee_deg"], np.degrees(plan.lock_knee_rad).astype(np.float32))
    assert rig.fixture.calls == expected_fixture_calls(plan.lock_knee_rad.tolist(), by_hand=name == "drop")
    knee_deg = np.degrees(rig.calibration.knee_rad(c["encoder_counts"].astype(float)))
    ends = np.flatnonzero(np.diff(np.append(plan.segment * 16 + plan.phase, -1)) != 0)   # last sample of each part
    for k in ends:
        lock = plan.lock_knee_rad[k]
        if math.isnan(lock):
            assert abs(knee_deg[k] - 5.0) > 10.0      # the released leg swung away from the release angle
        else:
            assert knee_deg[k] == pytest.approx(math.degrees(lock), abs=0.2)

    assert rig.plant.locked == (not math.isnan(plan.lock_knee_rad[-1]))
    # and the store has the same rows on disk
    store.finish("complete")
    data = open_session(store.path).steps[step.group]
    assert data.attrs["status"] == "complete" and data.attrs["n_samples"] == plan.n
    for column in ("t_s", "command_mA", "applied_mA", "clamp", "encoder_counts", "lock_knee_deg"):
        np.testing.assert_array_equal(data.columns[column], c[column])


def test_steps_in_sequence_continue_in_time_and_stop_between(store):
    rig = make_rig()
    events = []
    DeviceLog(rig, events)
    runner = Runner(rig, store, RATE_HZ)
    t_end = 0.0
    for name in ("ramp", "iso"):
        step, plan = plan_of(name)
        record = runner.run_step(step, plan)
        assert record.view()["t_s"][0] == pytest.approx(t_end, abs=1e-9)
        t_end += plan.n * DT
        assert events[-1] == ("set_pulses", 0.0)
        assert rig.plant.current_mA == 0.0


# --- the clamp -----------------------------------------------------------------------------------

def test_commands_above_the_limit_are_clamped_and_say_why(store):
    limit = 50.0
    rig = make_rig(max_mA=limit)
    device = DeviceLog(rig, [])
    step, plan = plan_of("over")                  # trains of 20, 60 and 100 mA
    assert plan.current_mA.max() == 100.0
    record = Runner(rig, store, RATE_HZ).run_step(step, plan)
    c = record.view()

    np.testing.assert_array_equal(c["command_mA"], plan.current_mA.astype(np.float32))   # the ask is kept
    assert c["applied_mA"].max() == limit
    assert max(sent for sent, _ in device.sent) <= limit       # nothing above it reached the device
    assert np.all(c["applied_mA"] <= limit)

    clamp, applied, command = c["clamp"], c["applied_mA"], c["command_mA"]
    # 1 = ceiling: exactly the samples held at the limit below a higher command
    ceiling = clamp == 1
    assert ceiling.any()
    np.testing.assert_array_equal(applied[ceiling], limit)
    assert np.all(command[ceiling] > limit)
    # 2 = slew: the rising edges, limited to 2000 mA/s * 10 ms = 20 mA a sample
    slew = clamp == 2
    assert slew.any()
    assert np.all(applied[slew] < np.minimum(command[slew], limit))
    assert np.diff(np.append(0.0, applied)).max() <= 20.0 + 1e-6
    # 0: untouched
    np.testing.assert_array_equal(applied[clamp == 0], command[clamp == 0])
    assert not np.any(clamp == 3)

    # each train, sample by sample: the 60 mA and 100 mA trains rise 20, 40 then hold at 50 (ceiling)
    for train_mA in (60.0, 100.0):
        k = int(np.flatnonzero(plan.current_mA == train_mA)[0])
        assert applied[k:k + 4].tolist() == [20.0, 40.0, 50.0, 50.0]
        assert clamp[k:k + 4].tolist() == [2, 2, 1, 1]
    k = int(np.flatnonzero(plan.current_mA == 20.0)[0])           # 0 -> 20 mA is within the slew limit
    assert applied[k] == 20.0 and clamp[k] == 0

    counts = rig.stimulator.clamp_counts
    assert counts["ceiling"] == int(ceiling.sum()) and counts["slew"] == int(slew.sum())
    store.finish("complete")
    np.testing.assert_array_equal(open_session(store.path).steps[step.group].columns["clamp"], clamp)


def test_a_non_finite_command_stops_the_stimulator(store):
    rig = make_rig()
    events = []
    device = DeviceLog(rig, events)
    step, plan = plan_of("ramp")
    k_bad = int(np.flatnonzero(plan.current_mA > 0)[0]) + 10
    plan.current_mA[k_bad] = math.nan
    with pytest.raises(SafetyLimitError, match="not a finite number"):
        Runner(rig, store, RATE_HZ).run_step(step, plan)
    assert len(device.sent) == k_bad                 # nothing of the bad command was sent
    assert events[-1] == ("stop",)
    assert rig.plant.current_mA == 0.0 and rig.stimulator.stopped


# --- an error inside the loop --------------------------------------------------------------------

class FailingSensors:
    """Sensors whose ``read()`` raises ``exc`` on call ``fail_at`` (1-based), else delegates."""

    def __init__(self, sensors, fail_at, exc, events):
        self.sensors, self.fail_at, self.exc, self.events = sensors, fail_at, exc, events
        self.calls = 0

    def read(self):
        self.calls += 1
        if self.calls == self.fail_at:
            self.events.append(("failed",))
            raise self.exc
        return self.sensors.read()


@pytest.mark.parametrize("exc", [RuntimeError("encoder cable"), KeyboardInterrupt()], ids=["RuntimeError", "Ctrl-C"])
def test_a_sensor_error_propagates_and_nothing_is_sent_after_it(store, exc):
    rig = make_rig()
    events = []
    device = DeviceLog(rig, events)
    rig.fixture = FixtureLog(rig.fixture, rig.clock, events)
    step, plan = plan_of("ramp")
    fail_at = int(np.flatnonzero(plan.current_mA > 0)[0]) + 20     # in the middle of the first train
    rig.sensors = FailingSensors(rig.sensors, fail_at, exc, events)
    runner = Runner(rig, store, RATE_HZ)

    try:
        runner.run_step(step, plan)
    except BaseException as raised:             # a KeyboardInterrupt must not end the test session
        assert raised is exc
    else:
        pytest.fail("run_step did not raise")

    failed = events.index(("failed",))
    assert events[failed + 1:] == [("stop",)]    # the stimulator is stopped first; no command, no arm move
    assert len(device.sent) == fail_at - 1       # one per sample read before it
    assert device.sent[-1][1] > 0                # it failed while stimulating
    store.finish("aborted", "sensor failed")
    data = open_session(store.path).steps[step.group]
    assert data.attrs["status"] == "aborted" and data.attrs["n_samples"] == fail_at - 1
    np.testing.assert_array_equal(data.columns["applied_mA"], [a for _, a in device.sent])


# --- the deadline ---------------------------------------------------------------------------------

class LateClock:
    """The sim clock, reporting the lateness ``lateness(k)`` for the wait that ends sample ``k``."""

    def __init__(self, clock, lateness):
        self.clock, self.lateness = clock, lateness
        self.waits = 0

    def now(self):
        return self.clock.now()

    def wait_until(self, t_s):
        self.clock.wait_until(t_s)
        k = self.waits
        self.waits += 1
        return self.lateness(k)


LATE, ON_TIME = 1.5 * DT, 0.0


@pytest.mark.parametrize("max_late, start", [(5, 0), (5, 37), (3, 120)])
def test_consecutive_late_samples_raise_deadline_error(store, max_late, start):
    rig = make_rig()
    device = DeviceLog(rig, [])
    rig.clock = LateClock(rig.clock, lambda k: LATE if k >= start else ON_TIME)
    step, plan = plan_of("ramp")
    runner = Runner(rig, store, RATE_HZ, max_late_samples=max_late)
    with pytest.raises(DeadlineError, match=f"{max_late} times in a row"):
        runner.run_step(step, plan)
    assert rig.clock.waits == start + max_late        # raised on the max_late-th late sample, not later
    assert len(device.sent) == start + max_late       # and nothing sent after it
    store.finish("aborted", "deadline")
    assert open_session(store.path).steps[step.group].attrs["n_samples"] == start + max_late


@pytest.mark.parametrize("pattern", [
    [LATE] * 4 + [ON_TIME],                 # 4 late of 5 allowed, then one on time, again and again
    [LATE, ON_TIME],
    [LATE] * 4 + [DT],                      # exactly one interval late is not late
    [0.99 * DT],                            # late, but by less than a sample: never counts
], ids=["4-late-1-on-time", "alternating", "exactly-one-interval", "under-one-interval"])
def test_late_samples_interleaved_with_on_time_ones_do_not_stop_the_run(store, pattern):
    rig = make_rig()
    rig.clock = LateClock(rig.clock, lambda k: pattern[k % len(pattern)])
    step, plan = plan_of("ramp")
    record = Runner(rig, store, RATE_HZ, max_late_samples=5).run_step(step, plan)
    assert record.filled == plan.n
    assert rig.clock.waits == plan.n


def test_ctrl_c_is_answered_even_when_the_process_started_ignoring_it():
    """A shell starts background jobs with SIGINT ignored; a stimulating run must still stop on it."""
    import os
    import signal
    import time

    from fesrun.engine.guard import sigterm_as_interrupt
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with sigterm_as_interrupt():
            with pytest.raises(KeyboardInterrupt):
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(1.0)                 # the handler raises at the next bytecode
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN    # restored afterwards
    finally:
        signal.signal(signal.SIGINT, previous)
