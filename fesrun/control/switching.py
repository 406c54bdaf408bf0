r"""Fatigue-based switching between FES and a knee motor (chapter 5): feedback linearisation + VGSTA.

Each sample (100 Hz by default):

1. the fitness estimate advances with the stimulation that was applied (eq. 5.7, the subject
   file's fatigue model; without activation dynamics the stimulation is the activation);
2. the velocity comes from the encoder by the disturbance observer (which knows the motor torque
   that was applied);
3. the logic-based switching domain of section 5.4 picks the actuator: FES until the *estimated*
   fitness falls below ``to_motor_below`` (0.5), then the motor until it has recovered to
   ``to_fes_at`` (0.9); the band between the two keeps the switching from chattering (Zeno);
4. the errors :math:`e_1 = q_d - \theta`, :math:`e_2 = \dot q_d - \dot\theta` and the sliding variable
   :math:`s = e_2 + \alpha e_1` give the variable-gain super-twisting input :math:`u_3` (eq. 5.19, constant
   gains as section 5.4 chose), :math:`u_2 = -\alpha e_2 + u_3` (eq. 5.17);
5. the feedback linearisation (eq. 5.14) turns :math:`u_2` into the torque the active actuator must
   give, and that into its command: a normalised stimulation :math:`\tau / (\psi_l\psi_v\hat\mu)` or a
   motor torque. The torque itself is the same law whichever actuator is active, so it is
   continuous across a switch: only the actuator changes.

How the loop is integrated
--------------------------
The super-twisting loop is stiff (ERRATA "Chapter 5"): linearised, :math:`\dot s = -k_1 k_3 s + e_0`,
:math:`\dot e_0 = -k_2 k_3^2 s`, an oscillator of :math:`\sqrt{k_2 k_3^2}` = 589 rad/s with Table 5.2's
gains, far above what a 100 Hz loop can follow: discretised explicitly at 10 ms it diverges
(:math:`h^2 k_2 k_3^2 = 35`). fesrun therefore discretises the controller's own states *implicitly*
(backward Euler, as Acary & Brogliato and Brogliato et al. do for sliding-mode controllers): the
sliding variable at the next sample, :math:`s^+`, solves

.. math:: s^+ + h k_1\phi_1(s^+) + h^2 k_2\phi_2(s^+) = s + h e_0,

then :math:`e_0^+ = e_0 - h k_2\phi_2(s^+)` and :math:`u_3 = (s^+ - s)/h`. With :math:`r = \sqrt{|s^+|}`
the left side is a quadratic in ``r`` (so it is solved in closed form), it is monotone (so the
solution is unique), and inside :math:`|s + h e_0| \le h^2k_2/2` the solution is :math:`s^+ = 0` exactly:
the discrete loop is stable at any sample rate and does not chatter. The plant is integrated
finely and separately by the rig (RK4 at ``substep_s`` <= 1 ms on the simulated rig); within a
sample the controller holds its command, so the plant's steps need not resolve the 589 rad/s of
the continuous loop. While the active actuator saturates, :math:`e_0` is held (conditional
integration), so the integral does not wind up; it is held too while the motor's safety layer holds back
the last command (the run's ceiling, the device's and the person's, may be below the subject file's).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from ..actuators import KNEE_MOTOR, QUADRICEPS
from ..errors import InputError
from ..models.subject import Subject
from ..models.switched import FES, MOTOR, input_gain, linearizing_torque
from ..settings import Key
from .base import Command, Reference, clip_unit, plausible_angle, plausible_reference
from .estimators import MuscleEstimator
from .observer import DisturbanceObserver

STIM_NAME, MOTOR_NAME = QUADRICEPS.name, KNEE_MOTOR.name
MIN_GAIN_NM = 1.0      # below this muscle torque per unit stimulation the muscle can't be linearised (chapter 2's
                       # parabola can vanish; section 5.1's curves never do): the command saturates instead

KEYS = {"switching": [
    Key("alpha", "number", default=16.4, lo=0.0, lo_open=True, hi=1000.0,
        help="slope of the sliding surface s = e2 + alpha e1, 1/s (Table 5.2: 16.4)"),
    Key("k1", "number", default=0.58, lo=0.0, lo_open=True, hi=1e4, help="VGSTA gain k1 (Table 5.2: 0.58)"),
    Key("k2", "number", default=97.6, lo=0.0, lo_open=True, hi=1e6, help="VGSTA gain k2 (Table 5.2: 97.6)"),
    Key("k3", "number", default=59.6, lo=0.0, hi=1e4, help="VGSTA gain k3 (Table 5.2: 59.6; 0: the plain super-twisting)"),
    Key("to_motor_below", "number", default=0.5, lo=0.0, hi=1.0,
        help="estimated fitness below which the motor takes over (section 5.4: 0.5)"),
    Key("to_fes_at", "number", default=0.9, lo=0.0, hi=0.99,
        help="estimated fitness at which FES takes over again (section 5.4: 0.9; below 1, which recovery only "
             "approaches)"),
    Key("observer_bandwidth_rad_s", "number", default=10.0, lo=0.5, hi=200.0,
        help="bandwidth of the velocity (and disturbance) observer, rad/s"),
]}


def phi1(s: float, k3: float) -> float:
    r""":math:`\phi_1(s) = |s|^{1/2}\mathrm{sign}(s) + k_3 s` of eq. 5.19."""
    return math.copysign(math.sqrt(abs(s)), s) + k3 * s


def phi2(s: float, k3: float) -> float:
    r""":math:`\phi_2(s) = \tfrac12\mathrm{sign}(s) + \tfrac32 k_3|s|^{1/2}\mathrm{sign}(s) + k_3^2 s` of eq. 5.19 (0 at s = 0)."""
    if s == 0.0:
        return 0.0
    return math.copysign(0.5 + 1.5 * k3 * math.sqrt(abs(s)), s) + k3 * k3 * s


def implicit_sta_step(s: float, e0: float, h: float, k1: float, k2: float, k3: float) -> tuple[float, float, float]:
    """One backward-Euler step of the VGSTA loop (module docstring); return ``(u3, e0_next, s_next)``.

    ``s``: the sliding variable now; ``e0``: the integral state; ``h``: the sample interval, s.
    """
    c = s + h * e0
    dead = 0.5 * h * h * k2
    if abs(c) <= dead:
        s_next = 0.0
        e0_next = -s / h                  # the set-valued sign(0) that keeps s at 0 (|e0_next - e0| <= h k2 / 2)
    else:
        a = 1.0 + h * k1 * k3 + h * h * k2 * k3 * k3
        b = h * k1 + 1.5 * h * h * k2 * k3
        r = (-b + math.sqrt(b * b + 4.0 * a * (abs(c) - dead))) / (2.0 * a)
        s_next = math.copysign(r * r, c)
        e0_next = e0 - h * k2 * phi2(s_next, k3)
    return (s_next - s) / h, e0_next, s_next


class SwitchingController:
    """The chapter 5 switching controller (see module docstring).

    Parameters
    ----------
    subject : Subject
        Fitted parameters: knee (and muscle curves), fatigue, ``motor``.
    dt_s : float
    settings : dict
        Validated settings (:data:`KEYS`).
    """

    name = "switching"
    actuators = (STIM_NAME, MOTOR_NAME)

    def __init__(self, subject: Subject, dt_s: float, settings: dict, reference_rad=None):
        self.subject, self.dt_s, self.settings = subject, dt_s, dict(settings)
        self.alpha, self.k1, self.k2, self.k3 = (settings[k] for k in ("alpha", "k1", "k2", "k3"))
        self.to_motor_below, self.to_fes_at = settings["to_motor_below"], settings["to_fes_at"]
        self.motor_limit_Nm = subject.motor.torque_limit_Nm
        self.p = subject.knee.vector
        self.muscle = MuscleEstimator(dt_s, subject.Ta, subject.fatigue)
        self.observer = DisturbanceObserver(subject.knee, dt_s, settings["observer_bandwidth_rad_s"],
                                            instant_activation=subject.Ta == 0.0)
        self.estimate_names = ("velocity_rad_s", "activation", "fitness", "mode", "sliding_s", "sta_integral",
                               "torque_Nm")
        self.reset(0.0, 0.0)
        self.update(0.0, 0.0, Reference(0.0), {STIM_NAME: 0.0, MOTOR_NAME: 0.0})    # first-call costs now
        self.reset(0.0, 0.0)

    def reset(self, t_s: float, theta_rad: float) -> None:
        self.muscle.reset()
        self.observer.reset(theta_rad)
        self.mode = FES
        self.e0 = 0.0
        self._last_motor_Nm = 0.0
        self._est = (0.0, 0.0, 1.0, float(FES), 0.0, 0.0, 0.0)

    def _switch(self, mu: float) -> None:
        """The logic-based domain of section 5.4 (eq. 5.10 with hysteresis)."""
        if self.mode == FES and mu < self.to_motor_below:
            self.mode = MOTOR
        elif self.mode == MOTOR and mu >= self.to_fes_at:
            self.mode = FES

    def update(self, t_s: float, theta_rad: float, reference: Reference, applied: Mapping[str, float]) -> Command:
        a, mu = self.muscle.advance(clip_unit(applied[STIM_NAME]))
        if not (plausible_angle(theta_rad) and plausible_reference(reference)):
            self._est = (self.observer.velocity, a, mu, float(self.mode), 0.0, self.e0, 0.0)
            return {STIM_NAME: 0.0, MOTOR_NAME: 0.0}
        velocity, _ = self.observer.update(theta_rad, a, mu, applied[MOTOR_NAME])
        self._switch(mu)
        h = self.dt_s
        e1 = reference.theta_rad - theta_rad
        e2 = reference.theta_dot_rad_s - velocity
        s = e2 + self.alpha * e1
        u3, e0_next, _ = implicit_sta_step(s, self.e0, h, self.k1, self.k2, self.k3)
        u2 = -self.alpha * e2 + u3                                               # eq. 5.17
        torque = linearizing_torque(theta_rad, velocity, reference.theta_ddot_rad_s2 - u2, self.p)   # eq. 5.14
        if not math.isfinite(torque):            # (a state the model can't linearise: ask nothing this sample)
            torque = 0.0
        # the run's motor ceiling (the device's and the person's) may be below the subject file's: a last
        # motor command the rig did not apply counts as saturation too
        held_back = abs(applied[MOTOR_NAME] - self._last_motor_Nm) > 1e-2 * max(1.0, abs(self._last_motor_Nm))
        if self.mode == FES:
            gain = input_gain(theta_rad, velocity, mu, FES, 0.0, self.p)
            wanted = torque / gain if gain > MIN_GAIN_NM else (math.inf if torque > 0.0 else 0.0)
            stim = clip_unit(wanted)
            saturated = stim != wanted
            command = {STIM_NAME: stim, MOTOR_NAME: 0.0}
        else:
            motor = min(max(torque, -self.motor_limit_Nm), self.motor_limit_Nm)
            saturated = motor != torque or held_back
            command = {STIM_NAME: 0.0, MOTOR_NAME: motor}
        self._last_motor_Nm = command[MOTOR_NAME]
        if not saturated:
            self.e0 = e0_next                    # (conditional integration: no wind-up while saturated)
        self._est = (velocity, a, mu, float(self.mode), s, self.e0, torque)
        return command

    def estimates(self) -> tuple:
        return self._est

    def warnings(self) -> list[str]:
        return []


def _check_model(subject: Subject, settings: dict) -> None:
    missing = [what for what, ok in (("fatigue model (a fatigue section)", subject.fatigue is not None),
                                     ("knee motor (a motor section)", subject.motor is not None)) if not ok]
    if missing:
        raise InputError(f"subject {subject.id} has no {' and no '.join(missing)}, which the switching controller "
                         f"needs (it switches on the estimated fatigue, eq. 5.7-5.10)")
    if settings["to_fes_at"] <= settings["to_motor_below"]:
        raise InputError(f"switching: to_fes_at = {settings['to_fes_at']:g} must be above to_motor_below = "
                         f"{settings['to_motor_below']:g} (the band between them keeps the switching from chattering)")


def build(subject: Subject, dt_s: float, settings: dict, reference_rad=None) -> SwitchingController:
    """Return the switching controller for a subject file's fitted parameters."""
    _check_model(subject, settings)
    return SwitchingController(subject, dt_s, settings)


BUILDERS = {"switching": build}
