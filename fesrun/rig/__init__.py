"""Devices: the interface, the simulated rig, and the stimulation clamp every command passes."""

from .config import SimRigConfig, load_rig_config
from .interfaces import Calibration, Reading, Rig, check_rig
from .safety import SafeStimulator, StimulationLimits
from .sim import make_sim_rig

__all__ = ["Calibration", "Reading", "Rig", "SafeStimulator", "SimRigConfig", "StimulationLimits",
           "check_rig", "load_rig_config", "make_sim_rig"]
