"""The simulated rig's description: its settings (``kind: sim`` in a rig file, or the defaults)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import ClassVar

from ..actuators import KNEE_MOTOR, QUADRICEPS
from ..settings import Key


@dataclass(frozen=True)
class SimMotorConfig:
    """The simulated rig's knee motor (its ``motor`` section): a current-controlled drive on the knee.

    Attributes
    ----------
    torque_constant_Nm_per_A : float
        Knee torque per ampere, gearing included (Table 5.1's K_m = 6 N m/A), N m/A.
    max_current_A : float
        The drive's highest current, A.
    max_torque_Nm : float
        The device's highest knee torque (gearbox, attachment), N m: it lowers the current ceiling
        to ``max_torque_Nm / torque_constant_Nm_per_A``.
    slew_A_per_s : float
        Fastest change of the commanded current, A/s.
    current_time_constant_s : float
        First-order lag of the drive's current loop, s (0: the current follows its command at once).
    coulomb_friction_Nm : float
        Dry friction of the gearbox on the knee, N m (regularised: ``tanh(theta_dot / 0.05 rad/s)``).
    viscous_friction_Nm_s_per_rad : float
        Viscous friction of the gearbox, N m s/rad.
    winding_resistance_ohm : float
        Winding resistance, ohm, for the motor's electrical energy (an assumed 0.5 ohm by default).
    """

    torque_constant_Nm_per_A: float = 6.0
    max_current_A: float = 10.0
    max_torque_Nm: float = 60.0
    slew_A_per_s: float = 500.0
    current_time_constant_s: float = 0.0
    coulomb_friction_Nm: float = 0.0
    viscous_friction_Nm_s_per_rad: float = 0.0
    winding_resistance_ohm: float = 0.5


_MOTOR = SimMotorConfig()
SIM_MOTOR_KEYS = (
    Key("torque_constant_Nm_per_A", "number", default=_MOTOR.torque_constant_Nm_per_A, lo=0.0, lo_open=True,
        hi=1000.0, help="knee torque per ampere, gearing included, N m/A (Table 5.1: 6)"),
    Key("max_current_A", "number", default=_MOTOR.max_current_A, lo=0.0, hi=100.0,
        help="the drive's highest current, A"),
    Key("max_torque_Nm", "number", default=_MOTOR.max_torque_Nm, lo=0.0, hi=1000.0,
        help="the device's highest knee torque (gearbox, attachment), N m"),
    Key("slew_A_per_s", "number", default=_MOTOR.slew_A_per_s, lo=0.001, hi=1e6,
        help="fastest change of the current, A/s"),
    Key("current_time_constant_s", "number", default=_MOTOR.current_time_constant_s, lo=0.0, hi=1.0,
        help="lag of the drive's current loop, s (0: ideal)"),
    Key("coulomb_friction_Nm", "number", default=_MOTOR.coulomb_friction_Nm, lo=0.0, hi=50.0,
        help="dry friction of the gearbox on the knee, N m"),
    Key("viscous_friction_Nm_s_per_rad", "number", default=_MOTOR.viscous_friction_Nm_s_per_rad, lo=0.0, hi=50.0,
        help="viscous friction of the gearbox, N m s/rad"),
    Key("winding_resistance_ohm", "number", default=_MOTOR.winding_resistance_ohm, lo=0.0, hi=1000.0,
        help="winding resistance for the motor's electrical energy, ohm (default: an assumption)"),
)


@dataclass(frozen=True)
class SimRigConfig:
    """Realism and limits of the simulated rig.

    Attributes
    ----------
    counts_per_rev : int
        Encoder counts per revolution (1024-line quadrature encoder: 4096).
    lever_m : float
        Knee axis to load cell, in m.
    load_cell_noise_N : float
        Standard deviation of the load cell's noise in N.
    current_resolution_mA : float
        Smallest current step of the stimulator in mA.
    ceiling_mA : float
        The rig's absolute current ceiling in mA, whatever a participant's limit.
    slew_mA_per_s : float
        Fastest allowed rise of the current in mA/s.
    substep_s : float
        Largest RK4 integration step of the plant in s.
    fixture_speed_deg_s : float
        Peak speed of the arm moving to a locked angle, in deg/s.
    quadriceps_channel : int
        Stimulator channel wired to the quadriceps electrodes.
    channels : int
        Number of stimulator channels.
    motor : SimMotorConfig
        The knee motor (every simulated rig has one; only hybrid controllers drive it).
    """

    counts_per_rev: int = 4096
    lever_m: float = 0.30
    load_cell_noise_N: float = 0.5
    current_resolution_mA: float = 1.0
    ceiling_mA: float = 100.0
    slew_mA_per_s: float = 2000.0
    substep_s: float = 1e-3
    fixture_speed_deg_s: float = 90.0
    quadriceps_channel: int = 1
    channels: int = 8
    motor: SimMotorConfig = SimMotorConfig()
    kind: ClassVar[str] = "sim"

    @property
    def actuators(self) -> dict:
        """The actuators it offers: the quadriceps, on its stimulator channel, and the knee motor."""
        return {QUADRICEPS.name: self.quadriceps_channel, KNEE_MOTOR.name: None}

    def as_dict(self) -> dict:
        """The description as the session file records it."""
        return {"kind": self.kind, **asdict(self)}


_DEFAULT = SimRigConfig()
SIM_RIG_KEYS = (
    Key("counts_per_rev", "int", default=_DEFAULT.counts_per_rev, lo=4, help="encoder counts per revolution"),
    Key("lever_m", "number", default=_DEFAULT.lever_m, lo=0.01, hi=2.0, help="knee axis to load cell, m"),
    Key(
        "load_cell_noise_N",
        "number",
        default=_DEFAULT.load_cell_noise_N,
        lo=0.0,
        hi=100.0,
        help="load-cell noise sigma, N",
    ),
    Key(
        "current_resolution_mA",
        "number",
        default=_DEFAULT.current_resolution_mA,
        lo=0.0,
        hi=10.0,
        help="stimulator current step, mA",
    ),
    Key(
        "ceiling_mA",
        "number",
        default=_DEFAULT.ceiling_mA,
        lo=0.0,
        lo_open=True,
        hi=130.0,
        help="absolute current ceiling, mA",
    ),
    Key(
        "slew_mA_per_s",
        "number",
        default=_DEFAULT.slew_mA_per_s,
        lo=1.0,
        hi=1e6,
        help="fastest current rise, mA/s",
    ),
    Key(
        "substep_s",
        "number",
        default=_DEFAULT.substep_s,
        lo=1e-6,
        hi=1e-3,
        help="plant RK4 step, s (at most 1 ms)",
    ),
    Key(
        "fixture_speed_deg_s",
        "number",
        default=_DEFAULT.fixture_speed_deg_s,
        lo=1.0,
        hi=1000.0,
        help="arm speed when moving, deg/s",
    ),
    Key(
        "quadriceps_channel",
        "int",
        default=_DEFAULT.quadriceps_channel,
        lo=1,
        hi=8,
        help="channel of the quadriceps electrodes",
    ),
    Key("channels", "int", default=_DEFAULT.channels, lo=1, hi=8, help="stimulator channels"),
    Key("motor", "mapping", default=None,
        help="the knee motor: torque_constant_Nm_per_A, max_current_A, max_torque_Nm, slew_A_per_s, current_time_constant_s, "
             "coulomb_friction_Nm, viscous_friction_Nm_s_per_rad, winding_resistance_ohm (defaults otherwise)"),
)


def make_sim_description(doc, values: dict) -> SimRigConfig:
    """Return the simulated rig's description from its checked settings (``doc`` reports inconsistencies)."""
    if values["quadriceps_channel"] > values["channels"]:
        doc.fail(("quadriceps_channel",),
                 f"quadriceps_channel = {values['quadriceps_channel']} is above channels = {values['channels']}")
    from ..io.yamlio import check_mapping
    motor = SimMotorConfig(**check_mapping(doc, ("motor",), values["motor"] or {}, list(SIM_MOTOR_KEYS)))
    return SimRigConfig(**{**values, "motor": motor})
