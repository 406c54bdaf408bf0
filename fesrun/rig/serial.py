"""The serial rig: a RehaStim2 stimulator and a sensor board on their ports, paced by the wall clock.

:func:`open_serial_rig` opens both devices (handshakes included) and returns a :class:`SerialRig`;
closing it stops stimulation first, then closes the ports. :func:`check_serial_rig` is what
``fesrun rig check`` runs: it opens the ports, handshakes, reads the sensors for a while and
closes -- it never sends a stimulation command (no InitChannelListMode, no StartChannelListMode).

The machine's arm, weights, drops and taps need the experimenter on a real rig: the rig's fixture
and disturbance are :mod:`fesrun.rig.manual`'s, which ask at the terminal (or an emulated lab's
scripted experimenter) while the session clock waits; :func:`check_protocol` refuses, before
anything starts, a protocol that needs them when nobody can answer.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from ..actuators import KNEE_MOTOR, QUADRICEPS
from ..devices.board_host import BoardSensors
from ..devices.rehastim2 import RehaStim2
from ..errors import DeviceError, InputError
from ..protocol.plans import PlanContext, compile_step
from .experimenter import make_experimenter
from .interfaces import Calibration, Rig, StimulationChannel
from .kinds import RigInputs, RigKind
from .manual import CuedTaps, ManualFixture
from .motor import SafeMotor
from .safety import SafeStimulator, StimulationLimits
from .serial_config import SERIAL_RIG_KEYS, SerialRigConfig, make_serial_description

SAMPLE_RATE_Hz = 100            # the board's streaming rate: the loop's


class WallClock:
    """Session time on the monotonic wall clock; :meth:`wait_until` sleeps to a sample's time.

    Session time stands still while :meth:`paused` (the experimenter's turn): the timeline of a
    step resumes where it stopped. ``paused_s`` is the wall time spent so.
    """

    def __init__(self):
        self._t0: float | None = None
        self.paused_s = 0.0

    @contextmanager
    def paused(self) -> Iterator[None]:
        """Stop session time for the block's duration."""
        self.now()
        start = time.monotonic()
        try:
            yield
        finally:
            waited = time.monotonic() - start
            self._t0 += waited
            self.paused_s += waited

    def now(self) -> float:
        if self._t0 is None:                    # the first look starts the session's clock
            self._t0 = time.monotonic()
        return time.monotonic() - self._t0

    def wait_until(self, t_s: float) -> float:
        """Sleep until session time ``t_s``; return how late it already was, s (0: on time)."""
        delay = t_s - self.now()
        if delay > 0:
            time.sleep(delay)
            return 0.0
        return -delay


class AngleLimitedSensors:
    """The board's sensors, with the rig's knee-angle limits: a reading outside them stops the run.

    A safety layer at the rig's edge, like the current clamp: whatever a controller or a plan does,
    the knee never stays outside the machine's range (the run stops, stimulation first).
    """

    def __init__(self, sensors: BoardSensors, calibration: Calibration, limits_deg: tuple[float, float]):
        self.sensors, self.calibration, self.limits_deg = sensors, calibration, limits_deg

    def read(self):
        reading = self.sensors.read()
        knee_deg = math.degrees(self.calibration.knee_rad(reading.encoder_counts))
        lo, hi = self.limits_deg
        if not lo <= knee_deg <= hi:
            raise DeviceError(f"the knee is at {knee_deg:.1f} deg, outside the rig's limits [{lo:g}, {hi:g}] deg")
        return reading

    def close(self) -> None:
        self.sensors.close()

    @property
    def counts(self) -> dict:
        return self.sensors.counts


@dataclass
class SerialRig(Rig):
    """A :class:`Rig` whose devices hold ports (``ports``): closing stops stimulation first, then closes them."""

    ports: tuple = ()

    def link_counts(self) -> dict:
        stimulator, sensors = self.ports[0], self.ports[1]
        return {"stimulator": dict(stimulator.counts), "sensors": dict(sensors.counts)}

    def close(self) -> None:
        try:
            self.stop()
        finally:
            for device in self.ports:
                try:
                    device.close()
                except DeviceError:
                    pass                        # (stop() above already said whether stimulation stopped)


def _devices(description: SerialRigConfig, clock: WallClock) -> tuple[RehaStim2, BoardSensors]:
    stimulator = RehaStim2(description.stimulator_port, channels=(description.quadriceps_channel,))
    sensors = BoardSensors(description.sensors_port, rate_Hz=SAMPLE_RATE_Hz, counts_per_rev=description.counts_per_rev,
                           N_per_unit=description.N_per_unit, offset=description.load_cell_offset,
                           stale_s=description.stale_ms / 1e3, now=clock.now)
    return stimulator, sensors


def _check_motor(description: SerialRigConfig, sensors: BoardSensors) -> None:
    """Refuse a rig file with a motor whose board says (HELLO) it drives none."""
    if description.motor is not None and not sensors.has_motor:
        raise DeviceError(f"the rig file has a motor, and the sensor board on {description.sensors_port} says it "
                          f"drives none (its HELLO has no MOTOR feature)")


def open_serial_rig(description: SerialRigConfig, inputs: RigInputs) -> SerialRig:
    """Open the rig's devices (stimulator first, so that a failed board leaves nothing armed) and build the rig."""
    clock = WallClock()
    device, sensors = _devices(description, clock)
    device.open()
    try:
        sensors.open()
    except BaseException:
        device.close()
        raise
    limits = StimulationLimits(max_mA=min(inputs.limits.max_mA, description.ceiling_mA),
                               slew_mA_per_s=min(inputs.limits.slew_mA_per_s, description.slew_mA_per_s))
    stimulator = SafeStimulator(device, limits, clock)
    calibration = Calibration(counts_per_rev=description.counts_per_rev, zero_counts=description.zero_counts,
                              lever_m=description.lever_m)
    actuators = {QUADRICEPS.name: StimulationChannel(QUADRICEPS.name, stimulator, description.quadriceps_channel)}
    if description.motor is not None:
        try:
            _check_motor(description, sensors)
        except DeviceError:
            sensors.close()
            device.close()
            raise
        actuators[KNEE_MOTOR.name] = SafeMotor(sensors, description.motor.for_person(inputs.person_motor), clock)
    limited = AngleLimitedSensors(sensors, calibration, description.knee_limits_deg)
    try:
        experimenter = make_experimenter(description.experimenter_port)
    except BaseException:
        sensors.close()
        device.close()
        raise

    def silence() -> None:
        """Before the experimenter acts: no stimulation, and the motor's drive disabled (not slewed to 0)."""
        for actuator in actuators.values():
            if isinstance(actuator, StimulationChannel):
                actuator.send(0.0)
            else:
                actuator.stop()

    fixture = ManualFixture(experimenter, limited, lambda reading: calibration.knee_rad(reading.encoder_counts),
                            clock, silence, description.prompt_timeout_s, description.lock_tolerance_deg)
    return SerialRig(stimulator=stimulator, sensors=limited, fixture=fixture, clock=clock, calibration=calibration,
                     actuators=actuators, disturbance=CuedTaps(fixture),
                     description={**description.as_dict(), "emulated": sensors.emulated},
                     ports=(device, sensors, experimenter))


@dataclass
class RigCheck:
    """What ``fesrun rig check`` found: the devices' answers and a second of readings."""

    stimulator_mode: str
    board: str
    samples: int
    knee_deg: tuple[float, float]
    force_N: tuple[float, float]
    counts: dict


def check_serial_rig(description: SerialRigConfig, seconds: float = 1.0) -> RigCheck:
    """Open both devices, handshake, read the sensors for ``seconds``, close; never stimulate."""
    clock = WallClock()
    device, sensors = _devices(description, clock)
    device.open()
    try:
        mode = device.stimulation_mode()
        sensors.open()
        try:
            readings, end = [], time.monotonic() + seconds
            while time.monotonic() < end:
                readings.append(sensors.read())
                time.sleep(1.0 / SAMPLE_RATE_Hz)
        finally:
            sensors.close()
    finally:
        device.close()
    calibration = Calibration(description.counts_per_rev, description.zero_counts, description.lever_m)
    knee = [float(calibration.knee_rad(r.encoder_counts)) * 57.29577951308232 for r in readings]
    force = [r.force_N for r in readings]
    hello = sensors.hello
    _check_motor(description, sensors)
    return RigCheck(stimulator_mode=mode.name.lower(),
                    board=f"protocol {hello.protocol_version}, firmware {hello.firmware_version}, "
                          f"{hello.counts_per_rev} counts/rev" + (", a knee motor output" if sensors.has_motor else "")
                          + (" (an EMULATOR: no person)" if sensors.emulated else ""),
                    samples=len(readings), knee_deg=(min(knee), max(knee)), force_N=(min(force), max(force)),
                    counts=dict(sensors.counts))


def hands_on(protocol) -> list[str]:
    """What each step of ``protocol`` needs the experimenter for, one line per step that does (dry plans)."""
    ctx = PlanContext(protocol.sample_rate_Hz)
    needs = []
    for step in protocol.steps:
        plan = compile_step(step, ctx, dry=True)
        what = []
        if np.isfinite(plan.lock_knee_rad).any():
            what.append("holding the leg for drops" if step.spec.by_hand else "locking the arm")
        ref = plan.reference
        if ref is not None and ref.added_mass_kg:
            what.append(f"hanging {ref.added_mass_kg:g} kg")
        if ref is not None and np.any(ref.disturbance_Nm != 0):
            what.append("tapping the shank")
        if what:
            needs.append(f"{step.name}: {', '.join(what)}")
    return needs


def check_protocol(description: SerialRigConfig, protocol) -> None:
    """Refuse (before anything starts) a protocol whose steps need the experimenter when nobody can answer."""
    if description.experimenter_port is not None:
        return
    needs = hands_on(protocol)
    if needs and not make_experimenter(None).available:
        raise InputError(f"{protocol.path}: these steps need the experimenter ({'; '.join(needs)}), who answers at "
                         f"this terminal, and fesrun's input is not a terminal: run it from one")


KIND = RigKind(name="serial", summary="a RehaStim2 stimulator and a sensor board on serial ports (a person in it)",
               keys=SERIAL_RIG_KEYS, make=make_serial_description, open=open_serial_rig, simulated=False,
               check_protocol=check_protocol)
