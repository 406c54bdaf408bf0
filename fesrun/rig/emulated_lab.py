"""A virtual participant on an emulated serial rig: what ``fesrun rig emulate`` runs.

The RehaStim2 and the sensor board each sit on a pseudo-terminal (:mod:`fesrun.devices.emulators`)
and speak their protocols byte for byte; behind them one plant -- the simulated rig's
(:class:`fesrun.rig.sim.SimPlant`) -- lives in wall-clock time: the board's every sample advances it
to that moment with the current the stimulator delivers then, and reads its knee angle and load
cell through the simulated rig's own sensors (:class:`fesrun.rig.sim.SimSensors`). A run on
``kind: serial`` with these ports is a run through the real drivers against a plant they don't know.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..devices.board_device import BoardDevice
from ..devices.emulators import BOARD, PtyEmulator
from ..devices.rehastim2_device import RehaStim2Device
from ..models.subject import Subject
from .interfaces import Calibration
from .sim import SimPlant, SimSensors


@dataclass(frozen=True)
class LabSettings:
    """The emulated rig's hardware: encoder, load cell and wiring (what its rig file must say too)."""

    counts_per_rev: int = 4096
    lever_m: float = 0.30
    N_per_unit: float = 0.01                    # load-cell raw units to N
    offset: float = 0.0
    noise_N: float = 0.5
    quadriceps_channel: int = 1
    substep_s: float = 1e-3


class EmulatedLab:
    """The two emulated devices and the plant behind them, until :meth:`close` (see the module docstring)."""

    def __init__(self, plant_subject: Subject, settings: LabSettings = LabSettings(), seed: int = 0):
        self.settings = settings
        self.plant = SimPlant(plant_subject, settings.substep_s)
        self._sensors = SimSensors(self.plant, Calibration(settings.counts_per_rev, 0, settings.lever_m),
                                   settings.noise_N, np.random.default_rng(seed))
        self._t0 = time.monotonic()
        self.stimulator = PtyEmulator(RehaStim2Device())
        self.board = PtyEmulator(BoardDevice(read_sensors=self._read, counts_per_rev=settings.counts_per_rev),
                                 wire=BOARD)

    def _read(self, now_s: float) -> tuple[int, int]:
        """The board's sample at ``now_s``: the plant advanced to then under the current delivered now."""
        with self.stimulator.lock:
            current, _width = self.stimulator.device.outputs.get(self.settings.quadriceps_channel, (0, 0))
        self.plant.set_current(float(current))
        self.plant.advance_to(max(self.plant.t, now_s - self._t0))
        reading = self._sensors.read()
        raw = round(reading.force_N / self.settings.N_per_unit + self.settings.offset)
        return reading.encoder_counts, raw

    def rig_file(self) -> str:
        """The text of a ``kind: serial`` rig file for these ports and this hardware."""
        s = self.settings
        return (f"kind: serial\n"
                f"stimulator: {{driver: rehastim2, port: {self.stimulator.port}, channel: {s.quadriceps_channel}}}\n"
                f"sensors:\n  driver: board\n  port: {self.board.port}\n  encoder_counts_per_rev: {s.counts_per_rev}\n"
                f"  load_cell: {{N_per_unit: {s.N_per_unit}, offset: {s.offset}, moment_arm_m: {s.lever_m}}}\n")

    def close(self) -> None:
        self.board.close()
        self.stimulator.close()

    def __enter__(self) -> EmulatedLab:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
