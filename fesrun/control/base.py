r"""The one interface every controller implements, and what it is given each sample.

Frames and units
----------------
A controller works in the shank angle :math:`\theta` of *its own* subject file (eq. 4.1/4.6):
rad, extension positive, :math:`\phi = \pi/2 - \theta - \theta_{eq}`. For an identified subject
:math:`\theta = 0` is the relaxed rest ("relative to the equilibrium position", Fig. 4.1), so a
40 deg set point lifts the shank 40 deg above where it hangs. The runner converts the encoder's
anatomical angle with the subject's ``theta_eq``; the controller never sees the plant.

Actuators
---------
A controller drives the actuators it names in :attr:`Controller.actuators` (the names of
:mod:`fesrun.actuators`: ``quadriceps``, ``knee_motor``); a trial on a rig that lacks one is
refused before anything starts. Each sample the runner calls :meth:`Controller.update` with the
measured angle, the reference, and the value each actuator actually applied over the past
interval (after the rig's safety layer: what the muscle got, so the activation and fatigue
estimates follow eq. 2.6 / 3.6 of the truth that was sent). The controller returns a
:data:`Command`, one value per actuator, for the next interval: normalised stimulation ``u`` in
[0, 1] for a stimulation channel (eq. 4.5 maps it to a current), N m for a motor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from collections.abc import Mapping
from typing import Protocol, runtime_checkable


@dataclass(frozen=True)
class Reference:
    """The desired shank angle at one sample, with its time derivatives (eq. 3.12: ``q_d``).

    Attributes
    ----------
    theta_rad : float
        Desired shank angle in rad (controller frame, extension positive).
    theta_dot_rad_s : float
        Its rate in rad/s.
    theta_ddot_rad_s2 : float
        Its acceleration in rad/s^2 (the FC controller's NN input, eq. 3.33).
    """

    theta_rad: float
    theta_dot_rad_s: float = 0.0
    theta_ddot_rad_s2: float = 0.0


Command = dict          # actuator name -> value over the next interval, e.g. {"quadriceps": 0.42}


@runtime_checkable
class Controller(Protocol):
    """A feedback controller sampled at ``dt_s``.

    Attributes
    ----------
    name : str
        Short name (``pd``, ``pid``, ``fc``, ``nmpc``).
    dt_s : float
        Sample interval in s.
    actuators : tuple of str
        The actuators it drives (:mod:`fesrun.actuators`), the keys of its commands.
    estimate_names : tuple of str
        Names of what :meth:`estimates` returns, in order; their units are in
        :data:`ESTIMATE_UNITS`. The runner records them with every sample.
    """

    name: str
    dt_s: float
    actuators: tuple
    estimate_names: tuple

    def reset(self, t_s: float, theta_rad: float) -> None:
        """Start a trial at time ``t_s`` with the shank at ``theta_rad`` (rested muscle, no history)."""

    def update(self, t_s: float, theta_rad: float, reference: Reference, applied: Mapping[str, float]) -> Command:
        """Return the command of each actuator for the interval starting at ``t_s``.

        ``applied`` holds, per actuator, what the rig applied over the previous interval (in the
        controller's units: normalised stimulation, N m).
        """

    def estimates(self) -> tuple:
        """Return the current internal estimates, in the order of ``estimate_names``."""

    def warnings(self) -> list[str]:
        """Return what a trial should tell its user of this controller's run (e.g. set points it can't hold)."""


# Units of every estimate a controller may expose (recorded as ``est_<name>`` columns).
ESTIMATE_UNITS = {
    "velocity_rad_s": "rad/s",
    "activation": "",
    "fitness": "",
    "error_rad": "rad",
    "error_integral_rad_times_s": "rad s",
    "filtered_error_rad_s": "rad/s",
    "desired_activation": "",
    "nn_output": "",
    "disturbance_Nm": "N m",
    "solve_ms": "ms",
    "iterations": "",
    "cost": "",
    "u_des": "",
    "motor_des_Nm": "N m",
    "mode": "",
    "sliding_s": "rad/s",
    "sta_integral": "rad/s^2",
    "torque_Nm": "N m",
}


def clip_unit(u: float) -> float:
    """Return ``u`` clipped to the stimulation box [0, 1]; NaN becomes 0 (no stimulation).

    Every controller passes its output through this, so none can ask for more than saturation
    or for a negative stimulation, whatever its internal state (the rig clamps again in mA).
    """
    if not u > 0.0:          # also catches NaN
        return 0.0
    return 1.0 if u > 1.0 else float(u)


# Guards every controller applies to its inputs (a glitching encoder must not poison its state).
_MAX_CATCH_UP = 100   # intervals the muscle estimate catches up after a late sample (1 s at 100 Hz)
_MAX_ANGLE_RAD = 2.0 * math.pi   # no shank is a turn away from rest: a larger reading is a fault
_MAX_RATE = 1.0e3                # rad/s and rad/s^2: beyond any reference a leg could follow


def plausible_angle(theta_rad: float) -> bool:
    """True for a finite angle within a turn (False for NaN, infinities and encoder glitches).

    An implausible value is kept out of the filters and integrators, where it would linger for
    many samples; the controller stimulates nothing for that sample instead.
    """
    return abs(theta_rad) <= _MAX_ANGLE_RAD          # False for NaN


def plausible_reference(ref: Reference) -> bool:
    """True when the reference's angle is plausible and its rate and acceleration finite and bounded."""
    return (plausible_angle(ref.theta_rad) and abs(ref.theta_dot_rad_s) <= _MAX_RATE
            and abs(ref.theta_ddot_rad_s2) <= _MAX_RATE)


def elapsed_intervals(t_s: float, t_last_s: float | None, dt_s: float) -> int:
    """Return how many whole sample intervals lie between the last sample and ``t_s``.

    0 for the first sample after a reset (no interval has been applied yet), 1 normally, more
    after a late sample (capped at 100, so a clock jump can't stall the loop).
    """
    if t_last_s is None or not math.isfinite(t_s):
        return 0
    return max(0, min(_MAX_CATCH_UP, round((t_s - t_last_s) / dt_s)))
