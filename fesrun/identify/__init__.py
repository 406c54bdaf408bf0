"""Fits: one function per identification procedure, arrays in, :class:`FitResult` out (models, scipy)."""

from .fatigue import fit_fatigue_ode, fit_fatigue_split
from .isometric import fit_activation, fit_torque_length
from .passive import fit_passive
from .pendulum import fit_pendulum
from .recruitment import fit_recruitment, rule_levels
from .result import FitResult
from .sinusoid import fit_torque_velocity

__all__ = ["FitResult", "fit_activation", "fit_fatigue_ode", "fit_fatigue_split", "fit_passive", "fit_pendulum",
           "fit_recruitment", "fit_torque_length", "fit_torque_velocity", "rule_levels"]
