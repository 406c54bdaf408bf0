"""The physics: parameter dataclasses and the vectorised dynamics, on one compiled definition (:mod:`.core`)."""

from .activation import activation_response, current_for_stimulation, normalized_stimulation
from .fatigue import FatigueParams, fatigue_rate, fitness_response
from .knee import KneeParams, anatomical_angle, shank_angle
from .leg import LegParams, jacobians, rhs, simulate

__all__ = [
    "FatigueParams", "KneeParams", "LegParams", "activation_response", "anatomical_angle",
    "current_for_stimulation", "fatigue_rate", "fitness_response", "jacobians",
    "normalized_stimulation", "rhs", "shank_angle", "simulate",
]
