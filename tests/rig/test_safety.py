"""The stimulation clamp (fesrun.rig.safety.SafeStimulator) with a fake device and a fake clock."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fesrun.errors import SafetyLimitError
from fesrun.rig.safety import SafeStimulator, StimulationLimits


class FakeDevice:
    """Records every call; applies exactly what it is sent (so the clamp's own rounding shows)."""

    def __init__(self, resolution_mA=1.0, fail_on_set=None, fail_on_start=None):
        self.resolution_mA = resolution_mA
        self.calls = []
        self.fail_on_set = fail_on_set
        self.fail_on_start = fail_on_start

    def start(self, frequency_Hz, pulse_width_us):
        self.calls.append(("start", frequency_Hz, pulse_width_us))
        if self.fail_on_start is not None:
            raise self.fail_on_start

    def set_pulses(self, channel, current_mA, pulse_width_us):
        self.calls.append(("set", channel, current_mA, pulse_width_us))
        if self.fail_on_set is not None:
            raise self.fail_on_set
        return current_mA

    def stop(self):
        self.calls.append(("stop",))

    @property
    def stops(self):
        return sum(1 for c in self.calls if c[0] == "stop")

    @property
    def sent(self):
        return [c[2] for c in self.calls if c[0] == "set"]


class FakeClock:
    def __init__(self, t=0.0):
        self.t = t

    def now(self):
        return self.t

    def wait_until(self, t_s):
        self.t = t_s
        return 0.0


def make(max_mA=80.0, slew=2000.0, resolution=1.0, **device_kw):
    device = FakeDevice(resolution, **device_kw)
    clock = FakeClock()
    stim = SafeStimulator(device, StimulationLimits(max_mA=max_mA, slew_mA_per_s=slew), clock)
    stim.start(35.0, 400.0)
    return stim, device, clock


def primed(max_mA=80.0, slew=2000.0, resolution=1.0, **device_kw):
    """Started, 0 mA commanded at t = 0, clock moved to t = 1 s: the slew limit no longer binds."""
    stim, device, clock = make(max_mA, slew, resolution, **device_kw)
    stim.set_pulses(1, 0.0, 400.0)
    clock.t = 1.0
    return stim, device, clock


# -- limits ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("max_mA,slew,match", [
    (-1.0, 100.0, "is not a current"),
    (float("nan"), 100.0, "is not a current"),
    (float("inf"), 100.0, "is not a current"),
    (80.0, 0.0, "must be positive"),
    (80.0, -5.0, "must be positive"),
    (80.0, float("nan"), "must be positive"),
])
def test_limits_validation(max_mA, slew, match):
    with pytest.raises(SafetyLimitError, match=match):
        StimulationLimits(max_mA=max_mA, slew_mA_per_s=slew)


# -- ceiling and negative ------------------------------------------------------------------------------

def test_ceiling_clamps_and_is_reported_and_counted():
    stim, device, clock = primed(max_mA=80.0)
    assert stim.set_pulses(1, 100.0, 400.0) == 80.0
    assert stim.last_clamp == "ceiling"
    assert stim.clamp_counts["ceiling"] == 1
    assert device.sent[-1] == 80.0
    clock.t = 2.0
    assert stim.set_pulses(1, 1e6, 400.0) == 80.0
    assert stim.clamp_counts["ceiling"] == 2
    # an ordinary command clears last_clamp but not the count
    clock.t = 3.0
    assert stim.set_pulses(1, 50.0, 400.0) == 50.0
    assert stim.last_clamp is None
    assert stim.clamp_counts == {"ceiling": 2, "slew": 0, "negative": 0}


@pytest.mark.parametrize("command", [-0.001, -5.0, -1e9])
def test_negative_commands_give_zero(command):
    stim, device, clock = primed()
    assert stim.set_pulses(1, command, 400.0) == 0.0
    assert stim.last_clamp == "negative"
    assert stim.clamp_counts["negative"] == 1
    assert device.sent[-1] == 0.0


def test_exactly_at_ceiling_is_not_a_clamp():
    stim, _, _ = primed(max_mA=80.0)
    assert stim.set_pulses(1, 80.0, 400.0) == 80.0
    assert stim.last_clamp is None


# -- slew limit ------------------------------------------------------------------------------------------

def test_slew_caps_increases_to_slew_times_elapsed():
    stim, device, clock = make(slew=2000.0, resolution=0.0)
    assert stim.set_pulses(1, 0.0, 400.0) == 0.0        # t = 0
    clock.t = 0.010
    assert stim.set_pulses(1, 60.0, 400.0) == pytest.approx(20.0)     # 2000 mA/s * 10 ms
    assert stim.last_clamp == "slew"
    clock.t = 0.015
    assert stim.set_pulses(1, 60.0, 400.0) == pytest.approx(30.0)     # + 2000 * 5 ms
    clock.t = 0.030
    assert stim.set_pulses(1, 60.0, 400.0) == pytest.approx(60.0)     # cap 60: met exactly
    assert stim.last_clamp is None
    assert stim.clamp_counts["slew"] == 2
    # no time elapsed: no rise at all
    assert stim.set_pulses(1, 70.0, 400.0) == pytest.approx(60.0)
    assert stim.last_clamp == "slew"


def test_slew_never_delays_decreases():
    stim, device, clock = primed(slew=100.0)
    clock.t = 2.0
    assert stim.set_pulses(1, 60.0, 400.0) == 60.0
    # same instant: a drop to any lower value is immediate
    assert stim.set_pulses(1, 10.0, 400.0) == 10.0
    assert stim.last_clamp is None
    assert stim.set_pulses(1, 0.0, 400.0) == 0.0
    assert stim.clamp_counts["slew"] == 0


def test_slew_limit_is_per_channel():
    stim, device, clock = make(slew=1000.0, resolution=0.0)
    stim.set_pulses(1, 0.0, 400.0)
    clock.t = 0.5
    stim.set_pulses(1, 50.0, 400.0)
    # channel 2 has had no command yet: it starts from zero, not from channel 1's 50 mA
    assert stim.set_pulses(2, 50.0, 400.0) == 0.0
    clock.t = 0.51
    assert stim.set_pulses(2, 50.0, 400.0) == pytest.approx(10.0)
    assert stim.set_pulses(1, 60.0, 400.0) == pytest.approx(60.0)


def test_random_commands_never_rise_faster_than_slew_unquantised():
    rng = np.random.default_rng(40)
    stim, device, clock = make(max_mA=80.0, slew=1500.0, resolution=0.0)
    prev_t, prev_i = clock.t, stim.set_pulses(1, 0.0, 400.0)
    for _ in range(2000):
        clock.t += rng.uniform(0.0, 0.03)
        applied = stim.set_pulses(1, float(rng.uniform(-20, 120)), 400.0)
        assert 0.0 <= applied <= 80.0
        assert applied <= prev_i + 1500.0 * (clock.t - prev_t) + 1e-9
        prev_t, prev_i = clock.t, applied


def test_quantisation_never_exceeds_the_slew_cap():
    stim, device, clock = make(max_mA=80.0, slew=1000.0, resolution=1.0)
    stim.set_pulses(1, 0.0, 400.0)
    clock.t = 0.0106                                   # cap 10.6 mA
    applied = stim.set_pulses(1, 10.55, 400.0)         # below the cap, rounds to 11
    assert applied <= 1000.0 * 0.0106 + 1e-9


# -- quantisation -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("max_mA,res,command,expected", [
    (77.5, 2.0, 100.0, 76.0),       # ceiling 77.5 would round to 78: must go down
    (77.5, 2.0, 77.4, 76.0),        # unclamped but rounding up would cross the ceiling
    (77.5, 2.0, 77.5, 76.0),
    (77.5, 2.0, 75.2, 76.0),        # rounding up below the ceiling is fine
    (80.0, 2.0, 80.0, 80.0),
    (80.0, 2.5, 79.0, 80.0),
    (80.0, 3.0, 200.0, 78.0),
    (80.0, 0.5, 33.3, 33.5),
    (1.5, 2.0, 5.0, 0.0),           # a ceiling below one step: nothing at all
])
def test_quantisation_table(max_mA, res, command, expected):
    stim, device, clock = primed(max_mA=max_mA, resolution=res, slew=1e6)
    applied = stim.set_pulses(1, command, 400.0)
    assert applied == pytest.approx(expected, abs=1e-12)
    assert applied <= max_mA


@pytest.mark.parametrize("max_mA", [77.5, 80.0, 63.3, 41.0])
@pytest.mark.parametrize("res", [2.0, 0.5, 0.25, 3.0, 0.7])
def test_quantisation_on_grid_and_under_ceiling(max_mA, res):
    rng = np.random.default_rng(41)
    stim, device, clock = primed(max_mA=max_mA, resolution=res, slew=1e6)
    for command in np.concatenate([rng.uniform(-10, 150, 300), [max_mA, max_mA - res / 2, max_mA + 1e-12]]):
        clock.t += 1.0
        applied = stim.set_pulses(1, float(command), 400.0)
        assert applied <= max_mA, (command, applied)
        assert applied >= 0.0
        steps = applied / res
        assert abs(steps - round(steps)) < 1e-9, (command, applied)
        # and as close to the allowed value as the grid permits
        assert abs(applied - min(max(command, 0.0), max_mA)) <= res + 1e-9


def test_quantisation_ceiling_exact_on_decimal_grid():
    stim, device, clock = primed(max_mA=77.3, resolution=0.1, slew=1e6)
    applied = stim.set_pulses(1, 100.0, 400.0)
    assert applied <= 77.3


# -- bad commands, device faults, stop -------------------------------------------------------------------

@pytest.mark.parametrize("command", [float("nan"), float("inf"), float("-inf"), "10", None, [10.0]])
def test_non_finite_command_raises_and_stops(command):
    stim, device, clock = primed()
    stops_before = device.stops
    with pytest.raises(SafetyLimitError, match="not a finite number"):
        stim.set_pulses(1, command, 400.0)
    assert device.stops == stops_before + 1
    assert device.calls[-1] == ("stop",)
    assert stim.stopped
    # nothing non-finite ever reached the device
    assert all(isinstance(c, float) and math.isfinite(c) for c in device.sent)


@pytest.mark.parametrize("command", [np.float32(10.0), np.int64(10)])
def test_finite_numpy_scalars_are_accepted(command):
    stim, device, clock = primed()
    assert stim.set_pulses(1, command, 400.0) == pytest.approx(10.0)


def test_numpy_float64_is_accepted():
    stim, device, clock = primed()
    assert stim.set_pulses(1, np.float64(12.0), 400.0) == 12.0


class LinkLost(OSError):
    pass


def test_device_fault_stops_and_propagates():
    stim, device, clock = primed()
    device.fail_on_set = LinkLost("serial link lost")
    stops_before = device.stops
    with pytest.raises(LinkLost, match="serial link lost"):
        stim.set_pulses(1, 20.0, 400.0)
    assert device.stops == stops_before + 1
    assert stim.stopped


def test_device_fault_on_start_stops_and_propagates():
    device = FakeDevice(1.0, fail_on_start=LinkLost("no reply"))
    stim = SafeStimulator(device, StimulationLimits(80.0, 2000.0), FakeClock())
    with pytest.raises(LinkLost, match="no reply"):
        stim.start(35.0, 400.0)
    assert device.stops == 1 and stim.stopped


def test_keyboard_interrupt_inside_device_stops_too():
    stim, device, clock = primed()
    device.fail_on_set = KeyboardInterrupt()
    with pytest.raises(KeyboardInterrupt):
        stim.set_pulses(1, 20.0, 400.0)
    assert device.calls[-1] == ("stop",)


@pytest.mark.parametrize("setup", ["never started", "stopped", "after fault"])
def test_commands_when_not_running_raise(setup):
    device = FakeDevice(1.0)
    clock = FakeClock()
    stim = SafeStimulator(device, StimulationLimits(80.0, 2000.0), clock)
    if setup != "never started":
        stim.start(35.0, 400.0)
        if setup == "stopped":
            stim.stop()
        else:
            with pytest.raises(SafetyLimitError):
                stim.set_pulses(1, float("nan"), 400.0)
    sent_before = list(device.sent)
    with pytest.raises(SafetyLimitError, match="after stop"):
        stim.set_pulses(1, 10.0, 400.0)
    assert device.sent == sent_before            # nothing reached the device
    assert device.calls[-1] == ("stop",)         # and it was told to stop again


def test_stop_is_idempotent_and_restart_starts_from_zero():
    stim, device, clock = primed(slew=1000.0)
    clock.t = 2.0
    stim.set_pulses(1, 50.0, 400.0)
    stim.stop()
    stim.stop()
    stim.stop()
    assert stim.stopped and device.stops == 3
    # restart: the slew limit ramps from zero again, not from the 50 mA before the stop
    stim.start(35.0, 400.0)
    assert stim.set_pulses(1, 50.0, 400.0) == 0.0
    clock.t = 2.01
    assert stim.set_pulses(1, 50.0, 400.0) == pytest.approx(10.0)
