"""The one stimulation clamp every command passes on its way to a stimulator.

* a ceiling: the lowest of the participant's ``max_mA``, the protocol's and the rig's ceiling;
* a slew limit on increases (decreases are always allowed: less current is always safe);
* the device's resolution, rounded so that the ceiling is never exceeded;
* anything that isn't a finite number stops the stimulator and raises :class:`SafetyLimitError`.

Nothing is clipped silently: :attr:`SafeStimulator.last_clamp` says why the last command was
changed, and the runner records it with the sample and counts it in the run's summary.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

from ..errors import SafetyLimitError
from .interfaces import Clock, Stimulator


@dataclass(frozen=True)
class StimulationLimits:
    """Limits of one run.

    Attributes
    ----------
    max_mA : float
        Highest current any channel may receive, in mA.
    slew_mA_per_s : float
        Fastest allowed rise of a channel's current, in mA/s.
    """

    max_mA: float
    slew_mA_per_s: float

    def __post_init__(self):
        if not (self.max_mA >= 0 and math.isfinite(self.max_mA)):
            raise SafetyLimitError(f"max_mA = {self.max_mA} is not a current")
        if not (self.slew_mA_per_s > 0):
            raise SafetyLimitError(f"slew_mA_per_s = {self.slew_mA_per_s} must be positive")


class SafeStimulator:
    """Wrap a device stimulator with :class:`StimulationLimits`.

    Parameters
    ----------
    device : Stimulator
    limits : StimulationLimits
    clock : Clock
        Gives the time between commands for the slew limit.
    """

    CEILING, SLEW, NEGATIVE = "ceiling", "slew", "negative"

    def __init__(self, device: Stimulator, limits: StimulationLimits, clock: Clock):
        self._device = device
        self.limits = limits
        self._clock = clock
        self.resolution_mA = device.resolution_mA
        self._last: dict[int, tuple[float, float]] = {}   # channel -> (time s, current mA)
        self.last_clamp: str | None = None
        self.clamp_counts = {self.CEILING: 0, self.SLEW: 0, self.NEGATIVE: 0}
        self.stopped = True

    def start(self, frequency_Hz: float, pulse_width_us: float) -> None:
        """Start the device's pulse train at zero current."""
        self._last.clear()
        self.stopped = False
        try:
            self._device.start(frequency_Hz, pulse_width_us)
        except BaseException:
            self.stop()
            raise

    def clamp(self, channel: int, current_mA: float) -> tuple[float, str | None]:
        """Return the current the limits allow for a command, and why it changed (or ``None``)."""
        if isinstance(current_mA, bool) or not (isinstance(current_mA, numbers.Real) and math.isfinite(current_mA)):
            raise SafetyLimitError(f"stimulation command {current_mA!r} mA on channel {channel} is not a finite number")
        reason = None
        current = float(current_mA)
        if current < 0.0:
            current, reason = 0.0, self.NEGATIVE
        if current > self.limits.max_mA:
            current, reason = self.limits.max_mA, self.CEILING
        now = self._clock.now()
        # A channel's first command rises from 0 mA over no time: it is sent as 0 (conservative).
        t_prev, i_prev = self._last.get(channel, (now, 0.0))
        rise_cap = i_prev + self.limits.slew_mA_per_s * max(now - t_prev, 0.0)
        if current > rise_cap + 1e-9:
            current, reason = rise_cap, self.SLEW
        cap = min(self.limits.max_mA, rise_cap)
        res = self.resolution_mA
        if res > 0:
            quantised = round(current / res) * res
            if quantised > cap + 1e-9:
                quantised -= res          # never round over the ceiling or the slew cap
            current = min(max(quantised, 0.0), cap)
        return float(current), reason

    def set_pulses(self, channel: int, current_mA: float, pulse_width_us: float) -> float:
        """Clamp, send, and return the current in mA the device applies.

        Any error (a bad command, a device fault) stops the device before it propagates.
        """
        try:
            if self.stopped:
                raise SafetyLimitError("stimulation command after stop(); call start() first")
            current, reason = self.clamp(channel, current_mA)
            self.last_clamp = reason
            if reason is not None:
                self.clamp_counts[reason] += 1
            applied = self._device.set_pulses(channel, current, pulse_width_us)
            self._last[channel] = (self._clock.now(), applied)
            return applied
        except BaseException:
            self.stop()
            raise

    def stop(self) -> None:
        """Stop the device (idempotent); the device's stop runs whatever happens before it."""
        try:
            self.stopped = True
            self._last.clear()
        finally:
            self._device.stop()
