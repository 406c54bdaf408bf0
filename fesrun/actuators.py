"""The actuators fesrun knows by name: what a rig offers and a controller drives.

A rig exposes its actuators by these names (each behind its safety layer, :mod:`fesrun.rig`); a
controller declares the names it drives and gets the applied value of each every sample
(:mod:`fesrun.control.base`). Values cross between the two in the units below.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ActuatorKind:
    """One actuator name.

    Attributes
    ----------
    name : str
    device_unit : str
        What the rig's device takes and reports (``mA``, ``N m``).
    control_unit : str
        What a controller commands ("" for normalised stimulation, eq. 4.5; ``N m`` for a motor).
    meaning : str
    """

    name: str
    device_unit: str
    control_unit: str
    meaning: str


QUADRICEPS = ActuatorKind("quadriceps", "mA", "", "stimulation of the quadriceps (the protocol's channel); "
                                                 "controllers command normalised stimulation u in [0, 1] (eq. 4.5)")
KNEE_MOTOR = ActuatorKind("knee_motor", "N m", "N m", "a motor at the knee (hybrid rigs, chapters 5-6), "
                                                    "torque on the shank, extension positive")
ACTUATORS: dict[str, ActuatorKind] = {a.name: a for a in (QUADRICEPS, KNEE_MOTOR)}
