"""How a controller meets a rig: its frame, and for every actuator it drives, the way there and back.

A controller speaks in its own subject file's frame and units: the shank angle of eq. 4.6 with
the file's ``theta_eq``; normalised stimulation ``u`` (eq. 4.5) for a stimulation channel, N m
for a motor. A rig speaks in encoder counts, mA and N m. The link converts, with the subject
file's *fitted* recruitment (never the plant's), and says which record columns the step adds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..actuators import ACTUATORS, QUADRICEPS
from ..control.base import ESTIMATE_UNITS, Controller
from ..errors import InputError
from ..models import current_for_stimulation, normalized_stimulation
from ..models.subject import Subject
from ..rig.interfaces import Actuator, Calibration, Rig

THRESHOLD_DEAD_BAND_MA = 0.5


class StimulationLink:
    """A stimulation channel: the controller's normalised ``u`` to mA and back (eq. 4.5 and eq. 2.7, ERRATA).

    Parameters
    ----------
    actuator : Actuator
    threshold_mA, saturation_mA : float
        The subject file's fitted recruitment.
    """

    def __init__(self, actuator: Actuator, threshold_mA: float, saturation_mA: float):
        self.name, self.actuator = actuator.name, actuator
        self.threshold_mA, self.saturation_mA = threshold_mA, saturation_mA

    def to_device(self, u: float) -> float:
        """Return the current for normalised stimulation ``u`` (eq. 4.5; 0 mA for u = 0, ERRATA).

        A NaN stays NaN, so that the clamp stops the trial instead of quietly sending 0 mA.
        """
        if u != u:
            return math.nan
        current = current_for_stimulation(u, self.threshold_mA, self.saturation_mA)
        # A current within half a mA of threshold gives no force (it rounds to the threshold at the
        # stimulator's whole-mA steps) but is felt: send nothing instead (e.g. an NMPC at rest).
        return 0.0 if current - self.threshold_mA < THRESHOLD_DEAD_BAND_MA else current

    def from_device(self, current_mA: float) -> float:
        """Return the normalised stimulation of an applied current (eq. 2.7 as ERRATA corrects it)."""
        return normalized_stimulation(current_mA, self.threshold_mA, self.saturation_mA)


class TorqueLink:
    """A motor: the controller's torque in N m is the device's."""

    def __init__(self, actuator: Actuator):
        self.name, self.actuator = actuator.name, actuator

    def to_device(self, torque_Nm: float) -> float:
        return torque_Nm

    def from_device(self, torque_Nm: float) -> float:
        return torque_Nm


@dataclass
class ControlLink:
    """A controller, the rig's encoder calibration and its frame, and a link per actuator it drives.

    Attributes
    ----------
    controller : Controller
    calibration : Calibration
        The rig's encoder calibration (counts to the anatomical angle).
    theta_eq_rad : float
        The controller's subject file's ``theta_eq``: ``theta = pi/2 - phi - theta_eq`` (eq. 4.6).
    actuators : tuple
        One :class:`StimulationLink` or :class:`TorqueLink` per entry of ``controller.actuators``, in order.
    """

    controller: Controller
    calibration: Calibration
    theta_eq_rad: float
    actuators: tuple

    def theta_rad(self, encoder_counts: int) -> float:
        """Return the controller-frame shank angle in rad for an encoder reading."""
        return 0.5 * math.pi - self.calibration.knee_rad(encoder_counts) - self.theta_eq_rad

    def columns(self) -> dict:
        """Return the closed-loop step's extra record columns (see :data:`fesrun.io.records.COLUMNS`).

        The quadriceps' current is in the record's own ``command_mA``, ``applied_mA`` and
        ``clamp``; any other actuator adds ``<name>_command_<unit>``, ``<name>_applied_<unit>`` and
        ``<name>_clamp``.
        """
        cols = {
            "theta_ref_deg": (np.float64, "deg", "reference: shank angle above the subject's rest (controller frame)"),
            "theta_deg": (np.float64, "deg", "measured shank angle in the controller's frame"),
            "u_command": (np.float64, "", "normalised stimulation the controller asked for (eq. 4.5)"),
            "disturbance_Nm": (np.float64, "N m", "torque the rig applied to the shank (simulated taps; NaN: a tap "
                                                  "by hand, not measured), extension +"),
            "control_ms": (np.float32, "ms", "wall time of the controller's whole update (estimators, solve) "
                                             "this sample"),
        }
        for link in self.actuators:
            if link.name != QUADRICEPS.name:
                unit = link.actuator.unit
                command, applied, clamp = actuator_columns(link)
                cols[command] = (np.float64, unit, f"{link.name}: what the controller asked for")
                cols[applied] = (np.float64, unit, f"{link.name}: what its safety layer let through")
                cols[clamp] = (np.int8, "", f"{link.name}: why its safety layer changed the command (0 not)")
        for name in self.controller.estimate_names:
            cols[f"est_{name}"] = (np.float64, ESTIMATE_UNITS.get(name, ""), f"controller estimate: {name}")
        return cols

    def attrs(self) -> dict:
        """Return what the step's metrics need of the actuators, for the step's attributes.

        The quadriceps' pulse train (``pulse_frequency_Hz``, ``pulse_width_us``: its charge) and per
        motor ``<name>_torque_constant_Nm_per_A`` and ``<name>_winding_resistance_ohm`` (its current
        and electrical energy from the recorded torque), from the rig's devices.
        """
        out: dict = {}
        for link in self.actuators:
            channel = link.actuator
            if isinstance(link, StimulationLink):
                out["pulse_frequency_Hz"] = float(getattr(channel, "frequency_Hz", math.nan))
                out["pulse_width_us"] = float(getattr(channel, "pulse_width_us", math.nan))
            else:
                limits = getattr(channel, "limits", None)
                if limits is not None:
                    out[f"{link.name}_torque_constant_Nm_per_A"] = float(limits.torque_constant_Nm_per_A)
                    out[f"{link.name}_winding_resistance_ohm"] = float(limits.winding_resistance_ohm)
                    out[f"{link.name}_max_current_A"] = float(limits.max_current_A)
        return out


def actuator_columns(link: StimulationLink | TorqueLink) -> tuple[str, str, str]:
    """Return the record columns of an actuator other than the quadriceps: its command, applied value, clamp."""
    tag = link.actuator.unit.replace(" ", "")
    return f"{link.name}_command_{tag}", f"{link.name}_applied_{tag}", f"{link.name}_clamp"


def missing_actuators(controller_actuators: tuple, offered: dict) -> list[str]:
    """Return the actuators a controller drives that a rig description doesn't offer."""
    return [name for name in controller_actuators if name not in offered]


def control_link(controller: Controller, rig: Rig, model: Subject) -> ControlLink:
    """Link ``controller`` (built on the subject file ``model``) to the actuators of ``rig`` it drives.

    Raises
    ------
    InputError
        The rig lacks one of them (the experiments check the rig's description before anything
        starts; this guards a rig that was built otherwise).
    """
    missing = missing_actuators(controller.actuators, rig.actuators)
    if missing:
        raise InputError(f"the {controller.name} controller drives {', '.join(missing)}, which this rig doesn't "
                         f"have (it has: {', '.join(rig.actuators) or 'none'})")
    links = []
    for name in controller.actuators:
        actuator = rig.actuators[name]
        if ACTUATORS[name].device_unit == "mA":
            s = model.stimulation
            links.append(StimulationLink(actuator, s.threshold_mA, s.saturation_mA))
        else:
            links.append(TorqueLink(actuator))
    for link in links:                  # any first-call cost of the conversions now, not in the first sample
        link.from_device(link.to_device(0.0))
    return ControlLink(controller, rig.calibration, model.knee.theta_eq, tuple(links))
