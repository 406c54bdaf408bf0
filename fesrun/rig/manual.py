"""What the experimenter does on a real rig, asked for at the moment a step needs it.

:class:`ManualFixture` is the serial rig's :class:`~fesrun.rig.interfaces.Fixture`: locking the
machine's arm at an angle, freeing it, holding the relaxed leg by hand and dropping it (the
pendulum), hanging a weight. :class:`CuedTaps` is its
:class:`~fesrun.rig.interfaces.Disturbance`: the taps of a disturbance trial, cued on the terminal.

While a request waits for its answer:

* stimulation is off (every actuator commanded to 0), and the session clock is paused
  (:meth:`fesrun.rig.serial.WallClock.paused`): the step's timeline resumes where it stopped, so
  no sample is late and no settle time is lost to the wait;
* the sensors are read every 10 ms, so the emergency switch, a lost link or a knee outside the
  rig's limits stop the run as they would during a step;
* a lock is checked against the encoder: the answer is accepted once the knee reads within
  ``tolerance_deg`` of the angle asked, otherwise the request is repeated with the reading;
* no answer within ``timeout_s`` stops the run (stimulation is already off), as does ``a``.

A drop is a cue, not a request: the swing is recorded from the cue on, and the pendulum fit starts
each swing where the leg really left the hand (:func:`fesrun.identify.pendulum.swings`).
"""

from __future__ import annotations

import math
import time
from typing import Callable

from ..errors import DeviceError
from .experimenter import ABORT, DONE, Experimenter, Request

POLL_s = 0.01


class ManualFixture:
    """The experimenter's hands on a real rig (see the module docstring).

    Parameters
    ----------
    experimenter : Experimenter
    sensors
        The rig's sensors (with its knee-angle limits), read while waiting.
    knee_rad : callable
        ``knee_rad(reading) -> float``: the anatomical knee angle of a reading.
    clock
        The rig's :class:`~fesrun.rig.serial.WallClock` (paused while waiting).
    silence : callable
        Commands every actuator to zero.
    timeout_s : float
        Longest wait for an answer.
    tolerance_deg : float
        How close to the angle asked a locked or held knee must read.
    """

    def __init__(self, experimenter: Experimenter, sensors, knee_rad: Callable, clock, silence: Callable[[], None],
                 timeout_s: float = 300.0, tolerance_deg: float = 3.0):
        self.experimenter, self.sensors, self.knee_rad, self.clock = experimenter, sensors, knee_rad, clock
        self.silence, self.timeout_s, self.tolerance_deg = silence, timeout_s, tolerance_deg
        self.locked = False                     # (a free arm is the machine's resting state)
        self.mass_kg = 0.0
        self.requests = 0                       # how many requests were answered (recorded with the session)

    def lock(self, knee_rad: float) -> None:
        deg = math.degrees(knee_rad)
        self.ask(Request("lock", f"Lock the machine's arm at a knee angle of {deg:.1f} deg (0 = full extension).",
                         knee_deg=deg), at_rad=knee_rad)
        self.locked = True

    def release(self) -> None:
        if self.locked:
            self.ask(Request("release", "Unlock the machine's arm so that the leg swings freely."))
            self.locked = False

    def hold(self, knee_rad: float) -> None:
        deg = math.degrees(knee_rad)
        what = "Unlock the machine's arm. " if self.locked else ""
        self.ask(Request("hold", f"{what}Hold the relaxed leg by the shank at {deg:.1f} deg (0 = full extension); "
                                 f"let go at once when this terminal says LET GO.", knee_deg=deg), at_rad=knee_rad)
        self.locked = False

    def let_go(self) -> None:
        self.experimenter.cue(Request("let_go", "LET GO of the leg now."))

    def add_mass(self, mass_kg: float) -> None:
        if mass_kg == self.mass_kg:
            return
        text = (f"Hang {mass_kg:g} kg on the arm at the load cell." if mass_kg else "Take the weight off the arm.")
        if mass_kg and self.mass_kg:
            text = f"Replace the {self.mass_kg:g} kg weight on the arm by {mass_kg:g} kg."
        self.ask(Request("mass", text, mass_kg=mass_kg))
        self.mass_kg = mass_kg

    def ask(self, request: Request, at_rad: float | None = None) -> None:
        """Ask, then wait for the answer with stimulation off and the clock paused (module docstring)."""
        with self.clock.paused():
            self.silence()
            self.experimenter.ask(request)
            deadline = time.monotonic() + self.timeout_s
            while True:
                reading = self.sensors.read()   # (raises on the emergency switch, a lost link, the knee's limits)
                answer = self.experimenter.poll()
                if answer == ABORT:
                    raise DeviceError(f"the experimenter stopped the run when asked: {request.text}")
                if answer == DONE:
                    if at_rad is None:
                        break
                    off_deg = math.degrees(self.knee_rad(reading) - at_rad)
                    if abs(off_deg) <= self.tolerance_deg:
                        break
                    self.experimenter.ask(Request(
                        request.do, f"The knee reads {math.degrees(self.knee_rad(reading)):.1f} deg, not "
                                    f"{math.degrees(at_rad):.1f} +- {self.tolerance_deg:g} deg. {request.text}",
                        knee_deg=request.knee_deg))
                    deadline = time.monotonic() + self.timeout_s
                if time.monotonic() > deadline:
                    raise DeviceError(f"no answer within {self.timeout_s:g} s when asked: {request.text} "
                                      f"(stimulation was off while waiting)")
                time.sleep(POLL_s)
        self.requests += 1


class CuedTaps:
    """Taps of the shank by hand, cued on the terminal: their torque is not measured (recorded as NaN)."""

    measured = False

    def __init__(self, fixture: ManualFixture):
        self.fixture = fixture
        self._tapping = False

    def announce(self, pulses: list[tuple[float, float]]) -> None:
        """Before a step with taps: say when they come (``(at_s, torque_Nm)`` from the step's start)."""
        when = ", ".join(f"{at:g} s" for at, _ in pulses)
        self.fixture.ask(Request("taps", f"This step has {len(pulses)} tap(s) of the shank, at {when} from its "
                                         f"start: tap when this terminal says TAP."))

    def set_torque(self, torque_Nm: float) -> None:
        if torque_Nm:
            way = "towards extension" if torque_Nm > 0 else "towards flexion"
            self.fixture.experimenter.cue(Request("tap", f"TAP the shank now ({way})", torque_Nm=torque_Nm))
            self._tapping = True
        elif self._tapping:
            self.fixture.experimenter.cue(Request("tap_end", "(end of the tap)"))
            self._tapping = False
