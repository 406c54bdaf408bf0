"""fesrun: identify, run and compare FES knee-extension experiments, on a rig or a simulator."""

__version__ = "0.2.0"
