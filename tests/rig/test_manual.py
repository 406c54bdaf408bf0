"""The experimenter's requests on a real rig (fesrun.rig.manual): asked at a terminal, answered by a key.

The terminal is a pseudo-terminal (the test types into its master end); the sensors are a stand-in
whose knee angle the test sets, so that each rule can be seen on its own: stimulation off before
the request, the session clock paused while it waits, the sensors read meanwhile, a lock checked
against the encoder, the timeout, the abort.
"""

from __future__ import annotations

import math
import os
import threading
import time

import pytest

from fesrun.errors import DeviceError
from fesrun.rig.experimenter import TerminalExperimenter
from fesrun.rig.manual import CuedTaps, ManualFixture
from fesrun.rig.serial import WallClock


class Knee:
    """Sensors whose knee reads ``deg``; ``fail`` (an exception) is raised by the next read."""

    def __init__(self, deg: float = 30.0):
        self.deg, self.fail, self.reads = deg, None, 0

    def read(self):
        self.reads += 1
        if self.fail is not None:
            raise self.fail
        return self.deg


@pytest.fixture
def terminal():
    master, slave = os.openpty()                    # (cooked, as a terminal is: Enter ends a line)
    inp, out = os.fdopen(slave, "r", buffering=1), open(os.devnull, "w")
    yield master, TerminalExperimenter(inp, out)
    inp.close()
    out.close()
    os.close(master)


def fixture_on(terminal, knee, timeout_s=5.0, events=None):
    _, experimenter = terminal
    events = events if events is not None else []
    clock = WallClock()
    fixture = ManualFixture(experimenter, knee, lambda deg: math.radians(deg), clock,
                            silence=lambda: events.append(("silence", knee.reads)), timeout_s=timeout_s,
                            tolerance_deg=3.0)
    return fixture, clock, events


def type_later(master, text, after_s):
    def typing():
        time.sleep(after_s)
        os.write(master, text.encode())
    threading.Thread(target=typing, daemon=True).start()


def test_a_lock_waits_for_the_key_with_stimulation_off_and_the_clock_paused(terminal):
    knee = Knee(60.5)
    fixture, clock, events = fixture_on(terminal, knee)
    before = clock.now()
    type_later(terminal[0], "\n", 0.3)
    wall = time.monotonic()
    fixture.lock(math.radians(60.0))
    waited = time.monotonic() - wall
    assert waited >= 0.3
    assert events == [("silence", 0)]               # every actuator to 0 before the request, nothing read yet
    assert knee.reads >= 10                         # the sensors were watched while it waited (every 10 ms)
    assert clock.now() - before < 0.05              # the session clock stood still meanwhile
    assert clock.paused_s >= 0.3
    assert fixture.locked and fixture.requests == 1


def test_a_lock_the_encoder_does_not_confirm_is_asked_again(terminal):
    knee = Knee(50.0)                               # 10 deg off: the experimenter locked the wrong hole
    fixture, _, _ = fixture_on(terminal, knee)
    type_later(terminal[0], "\n", 0.1)              # answered, but the knee reads 50 deg

    def correct():
        time.sleep(0.4)
        knee.deg = 59.0                             # within 3 deg now
        os.write(terminal[0], b"\n")
    threading.Thread(target=correct, daemon=True).start()
    wall = time.monotonic()
    fixture.lock(math.radians(60.0))
    assert time.monotonic() - wall >= 0.4           # the first answer was not enough


def test_no_answer_within_the_timeout_stops_the_run(terminal):
    fixture, _, events = fixture_on(terminal, Knee(), timeout_s=0.3)
    with pytest.raises(DeviceError, match="no answer within 0.3 s"):
        fixture.add_mass(2.0)
    assert events                                    # stimulation was off while it waited


def test_the_experimenter_can_stop_the_run_at_a_request(terminal):
    fixture, _, _ = fixture_on(terminal, Knee())
    type_later(terminal[0], "a\n", 0.1)
    with pytest.raises(DeviceError, match="experimenter stopped the run"):
        fixture.add_mass(5.0)


def test_a_sensor_fault_during_a_wait_stops_it(terminal):
    knee = Knee()
    fixture, _, _ = fixture_on(terminal, knee)
    knee.fail = DeviceError("the emergency switch is pressed")
    with pytest.raises(DeviceError, match="emergency switch"):
        fixture.lock(math.radians(30.0))


def test_a_drop_and_a_tap_are_cues_that_do_not_wait(terminal):
    fixture, _, _ = fixture_on(terminal, Knee())
    taps = CuedTaps(fixture)
    wall = time.monotonic()
    fixture.let_go()
    taps.set_torque(5.0)
    taps.set_torque(0.0)
    assert time.monotonic() - wall < 0.05
    assert not taps.measured                        # (the runner records their torque as NaN)


def test_a_weight_already_hanging_is_not_asked_for_again(terminal):
    fixture, _, _ = fixture_on(terminal, Knee())
    type_later(terminal[0], "\n", 0.05)
    fixture.add_mass(2.0)
    fixture.add_mass(2.0)                           # no second request: it would time out otherwise
    assert fixture.requests == 1 and fixture.mass_kg == 2.0
