"""The serial rig: a RehaStim2 stimulator and a sensor board on their ports, paced by the wall clock.

:func:`open_serial_rig` opens both devices (handshakes included) and returns a :class:`SerialRig`;
closing it stops stimulation first, then closes the ports. :func:`check_serial_rig` is what
``fesrun rig check`` runs: it opens the ports, handshakes, reads the sensors for a while and
closes -- it never sends a stimulation command (no InitChannelListMode, no StartChannelListMode).

The machine's arm, weights and taps need the experimenter on a real rig; :class:`ManualFixture`
refuses them until the prompts that ask for them exist, so that no step silently runs without them.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from ..devices.board_host import BoardSensors
from ..devices.rehastim2 import RehaStim2
from ..errors import DeviceError
from .interfaces import Calibration, Rig, StimulationChannel
from .kinds import RigInputs, RigKind
from .safety import SafeStimulator, StimulationLimits
from .serial_config import SERIAL_RIG_KEYS, SerialRigConfig, make_serial_description

SAMPLE_RATE_Hz = 100            # the board's streaming rate: the loop's


class WallClock:
    """Session time on the monotonic wall clock; :meth:`wait_until` sleeps to a sample's time."""

    def __init__(self):
        self._t0: float | None = None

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


class ManualFixture:
    """The arm of a machine fesrun can't move: locking it, hanging weights need the experimenter (not yet asked)."""

    def lock(self, knee_rad: float) -> None:
        raise DeviceError("this step holds the arm at an angle: on a serial rig the experimenter must do it, and "
                          "fesrun does not ask for it yet -- run the step's protocol on the simulated rig")

    def release(self) -> None:
        return None                             # (a free arm is the machine's resting state)

    def add_mass(self, mass_kg: float) -> None:
        if mass_kg:
            raise DeviceError("this step hangs a weight on the arm: fesrun does not ask the experimenter for it "
                              "yet on a serial rig")


@dataclass
class SerialRig(Rig):
    """A :class:`Rig` whose devices hold ports (``ports``): closing stops stimulation first, then closes them."""

    ports: tuple = ()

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
    return SerialRig(stimulator=stimulator,
                     sensors=AngleLimitedSensors(sensors, calibration, description.knee_limits_deg),
                     fixture=ManualFixture(), clock=clock,
                     calibration=calibration,
                     actuators={name: StimulationChannel(name, stimulator, channel)
                                for name, channel in description.actuators.items()},
                     description={**description.as_dict(), "emulated": sensors.emulated}, ports=(device, sensors))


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
    return RigCheck(stimulator_mode=mode.name.lower(),
                    board=f"protocol {hello.protocol_version}, firmware {hello.firmware_version}, "
                          f"{hello.counts_per_rev} counts/rev",
                    samples=len(readings), knee_deg=(min(knee), max(knee)), force_N=(min(force), max(force)),
                    counts=dict(sensors.counts))


KIND = RigKind(name="serial", summary="a RehaStim2 stimulator and a sensor board on serial ports (a person in it)",
               keys=SERIAL_RIG_KEYS, make=make_serial_description, open=open_serial_rig, simulated=False)
