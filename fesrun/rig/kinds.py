"""What a kind of rig is: its description's settings, and how a rig of it is built.

A description is the validated content of a rig file (``--rig FILE``) or the built-in default:
plain values, one dataclass per kind. The kinds are listed in :data:`fesrun.rig.factory.RIG_KINDS`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Protocol

from ..models.subject import MotorModel, Subject
from ..settings import Key
from .interfaces import Rig
from .safety import StimulationLimits


class RigDescription(Protocol):
    """What every kind's description gives the experiments (before anything is opened).

    Attributes
    ----------
    kind : str
    actuators : dict of str to int
        The actuators the rig offers (:mod:`fesrun.actuators`), with their channel where they
        have one.
    quadriceps_channel : int
        Stimulator channel of the quadriceps electrodes.
    ceiling_mA, slew_mA_per_s, current_resolution_mA : float
        The rig's own stimulation limits and the stimulator's current step.
    lever_m : float
        Knee axis to the load cell (and to a weight hung on the arm), m.
    """

    kind: str
    actuators: dict
    quadriceps_channel: int
    ceiling_mA: float
    slew_mA_per_s: float
    current_resolution_mA: float
    lever_m: float

    def as_dict(self) -> dict:
        """The description as the session file records it (``kind`` included)."""


LATE_SAMPLES_TO_STOP = 5
"""Consecutive samples later than one sample interval that stop a wall-clock run, unless a rig's
description says otherwise (a serial rig file's ``late_samples_to_stop``)."""


@dataclass(frozen=True)
class RigInputs:
    """What a run gives its rig when it opens it.

    Attributes
    ----------
    limits : StimulationLimits
        The run's stimulation clamp (the rig's own ceiling and slew limit hold too).
    seed : int
        Seed of anything random in the rig (a simulator's sensor noise).
    realtime : bool
        Pace the run at wall-clock speed (a real rig always is).
    plant : Subject or None
        The virtual participant a simulated rig simulates; None for a rig with a person.
    person_motor : MotorModel or None
        The participant's motor limits (their subject file's ``motor`` section): a rig's knee
        motor runs within the lower of these and its own (:meth:`fesrun.rig.motor.MotorLimits.for_person`);
        None: the motor gets no current.
    plant_fitness : float
        A simulated muscle's fitness at the start (1: rested; a study's next trial after a rest: less).
    """

    limits: StimulationLimits
    seed: int
    realtime: bool
    plant: Subject | None = None
    person_motor: MotorModel | None = None
    plant_fitness: float = 1.0


@dataclass(frozen=True)
class RigKind:
    """One kind of rig.

    Attributes
    ----------
    name : str
        The rig file's ``kind``.
    summary : str
    keys : tuple of Key
        The rig file's settings besides ``kind``.
    make : callable
        ``make(doc, values) -> description`` from the checked values (``doc`` for ``file:line``
        errors of consistency between settings).
    open : callable
        ``open(description, inputs) -> Rig``.
    simulated : bool
        It simulates a participant (``inputs.plant``): a session on it is not a session on a person.
    check_protocol : callable, optional
        ``check_protocol(description, protocol)``: what this kind of rig refuses to run, before
        anything starts (raises :class:`~fesrun.errors.InputError`).
    """

    name: str
    summary: str
    keys: tuple[Key, ...]
    make: Callable[[Any, dict], RigDescription]
    open: Callable[[RigDescription, RigInputs], Rig]
    simulated: bool
    check_protocol: Callable[[RigDescription, Any], None] | None = None
