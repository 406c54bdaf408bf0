"""The controllers ``fesrun trial`` knows, their settings, and how each is built from a subject file.

Settings of a controller come, lowest precedence first, from its defaults here, the subject file's
``control.<name>`` section (gains tuned for that participant, as Table 3.1 lists them), and the
trial protocol's ``controller`` section. Each is validated against the controller's keys, so a
misspelt gain is an error, not a silently used default.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import import_module
from typing import Callable

from ..actuators import KNEE_MOTOR, QUADRICEPS
from ..settings import Key


@dataclass(frozen=True)
class ControllerSpec:
    """One controller kind.

    Attributes
    ----------
    name : str
        Its name on the command line.
    title : str
        One line for ``--help`` and tables.
    source : str
        Where in the source it comes from.
    module : str
        Module (under ``fesrun.control``) holding ``KEYS``, ``BUILDERS`` (``build(subject, dt_s, settings,
        reference_rad=None)``) and, optionally, ``DESCRIBE`` (what ``fesrun controller show`` prints
        of its model); imported only when needed (the NMPC pulls in its compiled solver).
    actuators : tuple of str
        The actuators it drives (:mod:`fesrun.actuators`): a trial on a rig without one of them is
        refused before anything starts.
    default_protocol : str
        The built-in protocol ``fesrun trial`` runs without ``--protocol``.
    """

    name: str
    title: str
    source: str
    module: str
    actuators: tuple = (QUADRICEPS.name,)
    default_protocol: str = "regulation-40"

    def _module(self):
        return import_module(f"fesrun.control.{self.module}")

    @property
    def keys(self) -> list[Key]:
        """The settings this controller accepts (with defaults, ranges and meanings)."""
        return self._module().KEYS[self.name]

    @property
    def build(self) -> Callable:
        """``build(subject, dt_s, settings, reference_rad=None) -> Controller``."""
        return self._module().BUILDERS[self.name]

    @property
    def describe(self) -> Callable | None:
        """``describe(subject, settings, theta_rad, subject_path) -> dict``, or None."""
        return getattr(self._module(), "DESCRIBE", {}).get(self.name)


CONTROLLERS: dict[str, ControllerSpec] = {
    "pd": ControllerSpec("pd", "proportional-derivative feedback", "section 3.5 (Table 3.1 gains)", "pid"),
    "pid": ControllerSpec("pid", "PID feedback with anti-windup", "section 4.3", "pid"),
    "fc": ControllerSpec("fc", "fatigue-compensating NN backstepping controller", "chapter 3, eq. 3.12-3.45",
                         "fatigue_comp"),
    "nmpc": ControllerSpec("nmpc", "gradient-projection nonlinear model predictive control", "chapter 4",
                           "nmpc"),
    "switching": ControllerSpec("switching", "FES <-> motor switching on the estimated fatigue: feedback "
                                "linearisation + variable-gain super-twisting", "chapter 5, eq. 5.14-5.19",
                                "switching", actuators=(QUADRICEPS.name, KNEE_MOTOR.name),
                                default_protocol="switching-sinusoid"),
    "dca": ControllerSpec("dca", "dynamic control allocation of FES and motor by gradient-projection NMPC",
                          "chapter 6, eq. 6.7-6.13", "dca", actuators=(KNEE_MOTOR.name, QUADRICEPS.name),
                          default_protocol="dca-regulation"),
}
