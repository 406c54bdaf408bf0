"""The device interface every rig implements, simulated or real.

Small ``typing.Protocol`` classes (as in bluesky's ``protocols.py``): the runner talks to these and
nothing else. :func:`check_rig` verifies a rig against them before a run starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from ..errors import DeviceError


@dataclass(frozen=True)
class Reading:
    """One sample of the rig's sensors.

    Attributes
    ----------
    t_s : float
        Session time of the sample in s.
    encoder_counts : int
        Knee encoder position in counts (see :class:`Calibration`).
    force_N : float
        Load-cell force in N, positive when the shank pushes towards extension.
    """

    t_s: float
    encoder_counts: int
    force_N: float


@runtime_checkable
class Stimulator(Protocol):
    """A current-controlled stimulator."""

    resolution_mA: float

    def start(self, frequency_Hz: float, pulse_width_us: float) -> None:
        """Configure the pulse train and arm the output at zero current."""

    def set_pulses(self, channel: int, current_mA: float, pulse_width_us: float) -> float:
        """Set one channel's pulses and return the current in mA the device applies."""

    def stop(self) -> None:
        """Set every output to zero. Idempotent; safe to call at any time."""


@runtime_checkable
class Sensors(Protocol):
    """Knee encoder and load cell."""

    def read(self) -> Reading:
        """Return the current sample."""


@runtime_checkable
class Fixture(Protocol):
    """The leg-extension machine's arm: held at an angle, or free to swing."""

    def lock(self, knee_rad: float) -> None:
        """Move the arm to the anatomical knee angle ``knee_rad`` and hold it there."""

    def release(self) -> None:
        """Let the arm swing freely."""


@runtime_checkable
class Clock(Protocol):
    """The time base of a run."""

    def now(self) -> float:
        """Return session time in s."""

    def wait_until(self, t_s: float) -> float:
        """Return once session time ``t_s`` has come; return how late that was, in s."""


@runtime_checkable
class Disturbance(Protocol):
    """An external torque on the shank (simulated rigs: the taps of the disturbance trials)."""

    def set_torque(self, torque_Nm: float) -> None:
        """Apply ``torque_Nm`` in N m, extension positive, until changed."""


@dataclass(frozen=True)
class Calibration:
    """How raw sensor values map to the knee angle and torque.

    Attributes
    ----------
    counts_per_rev : int
        Encoder counts per revolution (a 1024-line quadrature encoder gives 4096).
    zero_counts : int
        Count at full extension (anatomical angle 0); counts grow with flexion.
    lever_m : float
        Distance in m from the knee axis to the load cell's line of action.
    """

    counts_per_rev: int = 4096
    zero_counts: int = 0
    lever_m: float = 0.30

    def knee_rad(self, counts):
        """Return the anatomical knee angle in rad for encoder ``counts`` (int or array)."""
        return (counts - self.zero_counts) * (2.0 * math.pi / self.counts_per_rev)

    def torque_Nm(self, force_N):
        """Return the knee torque in N m (extension positive) for a load-cell force in N."""
        return force_N * self.lever_m


@dataclass
class Rig:
    """A complete rig: what the runner drives.

    ``stimulator`` is always the clamped one (:class:`fesrun.rig.safety.SafeStimulator`): the raw
    device is not reachable from here, so every command passes the clamp.
    """

    stimulator: Stimulator
    sensors: Sensors
    fixture: Fixture
    clock: Clock
    calibration: Calibration
    description: dict = field(default_factory=dict)
    disturbance: Disturbance | None = None      # only where the rig can push the shank itself

    def close(self) -> None:
        """Stop stimulation and release whatever the devices hold."""
        self.stimulator.stop()


def check_rig(rig: Rig) -> None:
    """Raise :class:`DeviceError` unless each device implements its interface (bluesky ``check_supports``)."""
    for name, proto in (("stimulator", Stimulator), ("sensors", Sensors), ("fixture", Fixture), ("clock", Clock)):
        device = getattr(rig, name)
        if not isinstance(device, proto):
            raise DeviceError(f"the rig's {name} ({type(device).__name__}) does not implement {proto.__name__}")
