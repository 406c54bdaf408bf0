"""Devices: the interfaces, rigs by kind (the simulated one so far), and the safety layers every command passes."""

from .config import SimRigConfig
from .factory import RIG_KINDS, open_rig
from .interfaces import Calibration, Reading, Rig, StimulationChannel, check_rig
from .kinds import RigDescription, RigInputs
from .safety import SafeStimulator, StimulationLimits
from .sim import make_sim_rig

__all__ = ["Calibration", "RIG_KINDS", "Reading", "Rig", "RigDescription", "RigInputs", "SafeStimulator",
           "SimRigConfig", "StimulationChannel", "StimulationLimits", "check_rig", "make_sim_rig", "open_rig"]
