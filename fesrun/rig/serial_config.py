"""The serial rig's description: a RehaStim2 and a sensor board on their ports (``kind: serial`` in a rig file).

Example (``rigs/rehastim2.yaml``)::

    kind: serial
    stimulator: {driver: rehastim2, port: /dev/ttyUSB0, channel: 1}
    sensors:
      driver: board
      port: /dev/ttyACM0
      encoder_counts_per_rev: 4096
      encoder_zero_counts: 0
      load_cell: {N_per_unit: 0.01, offset: 0, moment_arm_m: 0.30}
    ceiling_mA: 100
    slew_mA_per_s: 2000
    prompt_timeout_s: 300          # the experimenter's longest answer (locking the arm...), s
    motor: {driver: board, torque_constant_Nm_per_A: 2.0, max_current_A: 8, slew_A_per_s: 100}   # hybrid rigs

Steps that need the experimenter (lock the arm, hang a weight, hold and drop the leg, tap) ask at
fesrun's terminal (:mod:`fesrun.rig.manual`); an emulated lab names its scripted experimenter's
port instead (``experimenter: {port: ...}``).

Nested sections are checked key by key with ``file:line`` errors like every other file.
"""

from __future__ import annotations

import math

from dataclasses import asdict, dataclass
from typing import ClassVar

from ..actuators import KNEE_MOTOR, QUADRICEPS
from ..devices import sciencemode2 as sm2
from ..io.yamlio import check_mapping
from ..settings import Key
from .kinds import LATE_SAMPLES_TO_STOP
from .motor import MotorLimits

STIMULATOR_KEYS = (
    Key("driver", "str", required=True, choices=("rehastim2",), help="the stimulator's driver"),
    Key("port", "str", required=True, help="its serial port (a device path or a pyserial URL)"),
    Key("channel", "int", default=1, lo=1, hi=sm2.N_CHANNELS, help="the channel of the quadriceps electrodes"),
)
LOAD_CELL_KEYS = (
    Key("N_per_unit", "number", required=True, help="load-cell force per raw unit, N"),
    Key("offset", "number", default=0.0, help="raw reading at zero force"),
    Key("moment_arm_m", "number", required=True, lo=0.01, hi=2.0, help="knee axis to the load cell, m"),
)
SENSOR_KEYS = (
    Key("driver", "str", required=True, choices=("board",), help="the sensor board's driver (docs/board-protocol.md)"),
    Key("port", "str", required=True, help="its serial port"),
    Key("encoder_counts_per_rev", "int", required=True, lo=4, help="encoder counts per revolution"),
    Key("encoder_zero_counts", "int", default=0, help="encoder count at full extension"),
    Key("load_cell", "mapping", required=True, help="N_per_unit, offset, moment_arm_m"),
    Key("stale_ms", "number", default=50.0, lo=1.0, hi=1000.0, help="no new sample for this long stops the run, ms"),
)
MOTOR_KEYS = (
    Key("driver", "str", required=True, choices=("board",), help="the motor's drive: the sensor board's motor output"),
    Key("torque_constant_Nm_per_A", "number", required=True, lo=0.0, lo_open=True, hi=1000.0,
        help="knee torque per ampere, gearing included, N m/A (positive current extends the knee)"),
    Key("max_current_A", "number", required=True, lo=0.0, lo_open=True, hi=32.767,
        help="the drive's highest current magnitude, A (the board's command is signed 16-bit mA)"),
    Key("max_torque_Nm", "number", default=None, lo=0.0, hi=1000.0,
        help="the device's highest knee torque (gearbox, attachment), N m: lowers the current ceiling"),
    Key("slew_A_per_s", "number", default=100.0, lo=0.001, hi=1e6, help="fastest change of the current, A/s"),
    Key("winding_resistance_ohm", "number", default=None, lo=0.0, hi=1000.0,
        help="the motor's winding resistance, ohm (from its data sheet): the trial's motor energy"),
)
EXPERIMENTER_KEYS = (
    Key("port", "str", required=True, help="the scripted experimenter's port (an emulated lab's)"),
)
SERIAL_RIG_KEYS = (
    Key("stimulator", "mapping", required=True, help="driver: rehastim2, port, channel"),
    Key("sensors", "mapping", required=True, help="driver: board, port, encoder_counts_per_rev, load_cell"),
    Key("ceiling_mA", "number", default=100.0, lo=0.0, lo_open=True, hi=float(sm2.MAX_CURRENT_mA),
        help="the rig's absolute current ceiling, mA (whatever a participant's limit)"),
    Key("slew_mA_per_s", "number", default=2000.0, lo=1.0, hi=1e6, help="fastest current rise, mA/s"),
    Key("knee_limits_deg", "numbers", default=[-5.0, 120.0], lo=-30.0, hi=180.0, min_items=2,
        help="the knee angles the rig allows, deg (0 = full extension): outside them the run stops"),
    Key("motor", "mapping", default=None, help="a hybrid rig's knee motor: driver: board, torque_constant_Nm_per_A, "
                                               "max_current_A, slew_A_per_s"),
    Key("experimenter", "mapping", default=None,
        help="port: the emulated lab's scripted experimenter; leave out for the person at fesrun's terminal"),
    Key("prompt_timeout_s", "number", default=300.0, lo=1.0, hi=3600.0,
        help="longest wait for the experimenter's answer (stimulation is off meanwhile), s"),
    Key("late_samples_to_stop", "int", default=LATE_SAMPLES_TO_STOP, lo=1, hi=100,
        help="consecutive samples later than one sample interval that stop a run (the loop's deadline)"),
    Key("lock_tolerance_deg", "number", default=3.0, lo=0.1, hi=20.0,
        help="how close to the angle asked a locked or held knee must read, deg"),
)


@dataclass(frozen=True)
class SerialRigConfig:
    """A rig of real devices on serial ports (see the module docstring); its fields are the file's."""

    stimulator_port: str
    sensors_port: str
    counts_per_rev: int
    N_per_unit: float
    lever_m: float
    quadriceps_channel: int = 1
    zero_counts: int = 0
    load_cell_offset: float = 0.0
    stale_ms: float = 50.0
    ceiling_mA: float = 100.0
    slew_mA_per_s: float = 2000.0
    knee_limits_deg: tuple[float, float] = (-5.0, 120.0)
    experimenter_port: str | None = None
    motor: MotorLimits | None = None
    prompt_timeout_s: float = 300.0
    lock_tolerance_deg: float = 3.0
    late_samples_to_stop: int = LATE_SAMPLES_TO_STOP
    current_resolution_mA: float = float(sm2.CURRENT_RESOLUTION_mA)   # the RehaStim2's 2 mA steps
    kind: ClassVar[str] = "serial"

    @property
    def actuators(self) -> dict:
        """The actuators it offers: the quadriceps, on its stimulator channel; the knee motor if it has one."""
        motor = {KNEE_MOTOR.name: None} if self.motor is not None else {}
        return {QUADRICEPS.name: self.quadriceps_channel, **motor}

    def as_dict(self) -> dict:
        """The description as the session file records it."""
        return {"kind": self.kind, **asdict(self)}


def make_serial_description(doc, values: dict) -> SerialRigConfig:
    """Return the serial rig's description from its checked top-level settings; check its sections."""
    stimulator = check_mapping(doc, ("stimulator",), values["stimulator"], list(STIMULATOR_KEYS))
    sensors = check_mapping(doc, ("sensors",), values["sensors"], list(SENSOR_KEYS))
    load_cell = check_mapping(doc, ("sensors", "load_cell"), sensors["load_cell"], list(LOAD_CELL_KEYS))
    if load_cell["N_per_unit"] == 0:
        doc.fail(("sensors", "load_cell", "N_per_unit"), "sensors.load_cell.N_per_unit = 0: every force would read 0")
    limits = values["knee_limits_deg"]
    if len(limits) != 2 or limits[0] >= limits[1]:
        doc.fail(("knee_limits_deg",), f"knee_limits_deg = {limits} must be [lowest, highest] with lowest < highest")
    motor = values["motor"]
    if motor is not None:
        motor = check_mapping(doc, ("motor",), motor, list(MOTOR_KEYS))
        resistance = motor["winding_resistance_ohm"]
        ceiling = motor["max_current_A"]
        if motor["max_torque_Nm"] is not None:
            ceiling = min(ceiling, motor["max_torque_Nm"] / motor["torque_constant_Nm_per_A"])
        motor = MotorLimits(motor["torque_constant_Nm_per_A"], ceiling, motor["slew_A_per_s"],
                            math.nan if resistance is None else resistance)
    experimenter = values["experimenter"]
    if experimenter is not None:
        experimenter = check_mapping(doc, ("experimenter",), experimenter, list(EXPERIMENTER_KEYS))["port"]
    if stimulator["port"] == sensors["port"]:
        doc.fail(("sensors", "port"), f"sensors.port = {sensors['port']!r} is the stimulator's port too")
    return SerialRigConfig(stimulator_port=stimulator["port"], sensors_port=sensors["port"],
                           counts_per_rev=sensors["encoder_counts_per_rev"], N_per_unit=load_cell["N_per_unit"],
                           lever_m=load_cell["moment_arm_m"], quadriceps_channel=stimulator["channel"],
                           zero_counts=sensors["encoder_zero_counts"], load_cell_offset=load_cell["offset"],
                           stale_ms=sensors["stale_ms"], ceiling_mA=values["ceiling_mA"],
                           slew_mA_per_s=values["slew_mA_per_s"], knee_limits_deg=(limits[0], limits[1]),
                           experimenter_port=experimenter, motor=motor, prompt_timeout_s=values["prompt_timeout_s"],
                           lock_tolerance_deg=values["lock_tolerance_deg"],
                           late_samples_to_stop=values["late_samples_to_stop"])
