r"""PD (section 3.5, Table 3.1) and PID (section 4.3) feedback on the shank angle.

.. math:: u = k_p e + k_i \int e\,dt + k_d(\dot\theta_{ref} - \hat{\dot\theta}),\qquad e = \theta_{ref} - \theta

in the controller frame (rad), output the normalised stimulation (eq. 4.5) through
:func:`~fesrun.control.base.clip_unit`. So ``kp`` is in 1/rad, ``kd`` in s/rad and ``ki`` in
1/(rad s). Table 3.1's subject 1 gains (``kp = 1.9``, ``kd = 0.5``) are in these units: 10 deg of
error asks for u = 0.33, and holding 40 deg on the virtual participants takes u = 0.2-0.5, so PD
leaves a steady error of 6-12 deg there; on the source's sinusoid it tracks within 8-13 deg RMS,
the "several degrees" of section 3.5 (5.1-8.9 deg SSRMS on the real legs).

The velocity is the :class:`~fesrun.control.estimators.VelocityFilter` of the measured angle.
Both controllers also integrate the :class:`~fesrun.control.estimators.MuscleEstimator` from the
applied stimulation, only to report the same activation and fitness estimates as the FC
controller (Table 3.5 lists the PD trials' fatigue estimate); the control law does not use them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from ..actuators import QUADRICEPS
from ..errors import InputError
from ..models.subject import Subject
from ..settings import Key
from .base import Command, Reference, clip_unit, elapsed_intervals, plausible_angle, plausible_reference
from .estimators import MuscleEstimator, VelocityFilter

STIM = QUADRICEPS.name


def muscle_estimator(subject: Subject, dt_s: float) -> MuscleEstimator | None:
    """Return the subject's activation/fitness estimator (eq. 3.27, 3.28), or None without ``Ta``."""
    if subject.Ta is None:
        return None
    return MuscleEstimator(dt_s, subject.Ta, subject.fatigue)


class PIDController:
    r"""PID (or, with ``ki = 0``, PD) feedback on the shank angle, with conditional-integration anti-windup.

    Anti-windup is *conditional integration* (clamping): the error is not integrated in a sample
    where the unclipped output is already at or beyond a stimulation limit in the direction the
    error pushes it (above 1 with ``e > 0``, below 0 with ``e < 0``); integration resumes as soon
    as the error changes sign or the output comes back inside [0, 1]. In addition the integral is
    held within ``±integral_limit`` (rad s).

    Parameters
    ----------
    name : str
        ``"pd"`` or ``"pid"``.
    dt_s : float
        Sample interval in s.
    kp : float
        Proportional gain in 1/rad.
    ki : float
        Integral gain in 1/(rad s); 0 makes a PD controller (no integral state).
    kd : float
        Derivative gain in s/rad, on the rate error ``theta_dot_ref - theta_dot``.
    velocity_cutoff_Hz : float
        Corner of the velocity filter in Hz.
    integral_limit_rad_s : float or None
        Bound on the integral in rad s; ``None``: ``1/ki``, the integral that alone asks for
        full stimulation.
    muscle : MuscleEstimator or None
        Activation and fitness estimates to report (NaN without one).
    """

    def __init__(self, name: str, dt_s: float, kp: float, ki: float, kd: float, velocity_cutoff_Hz: float,
                 integral_limit_rad_s: float | None = None, muscle: MuscleEstimator | None = None):
        self.name = name
        self.dt_s = dt_s
        self.kp, self.ki, self.kd = kp, ki, kd
        if integral_limit_rad_s is None:
            integral_limit_rad_s = 1.0 / ki if ki > 0 else 0.0
        self.integral_limit_rad_s = integral_limit_rad_s
        self.velocity = VelocityFilter(dt_s, velocity_cutoff_Hz)
        self.muscle = muscle
        self.actuators = (STIM,)
        self.estimate_names = ("velocity_rad_s", "activation", "fitness", "error_rad") + (
            ("error_integral_rad_times_s",) if name == "pid" else ())
        self.reset(0.0, 0.0)

    def reset(self, t_s: float, theta_rad: float) -> None:
        """Start a trial at ``t_s`` with the shank at ``theta_rad``: at rest, rested muscle, empty integral."""
        self.velocity.reset(theta_rad if plausible_angle(theta_rad) else 0.0)
        if self.muscle is not None:
            self.muscle.reset()
        self.error_integral_rad_times_s = 0.0
        self.error_rad = 0.0
        self._t_last: float | None = None

    def update(self, t_s: float, theta_rad: float, reference: Reference, applied: Mapping[str, float]) -> Command:
        """Return the stimulation for the interval starting at ``t_s`` (see the module docstring)."""
        if self.muscle is not None:
            u_applied = clip_unit(applied[STIM])     # what the muscle got; NaN counts as none
            for _ in range(elapsed_intervals(t_s, self._t_last, self.dt_s)):
                self.muscle.advance(u_applied)
        self._t_last = t_s
        if not (plausible_angle(theta_rad) and plausible_reference(reference)):
            return {STIM: 0.0}                 # no usable angle: stimulate nothing, keep the state
        rate = self.velocity.update(theta_rad)
        e = reference.theta_rad - theta_rad
        self.error_rad = e
        pd = self.kp * e + self.kd * (reference.theta_dot_rad_s - rate)
        if self.ki > 0.0:
            self._integrate(e, pd)
        return {STIM: clip_unit(pd + self.ki * self.error_integral_rad_times_s)}

    def _integrate(self, e: float, pd: float) -> None:
        """Conditional integration: skip while the output is saturated in the direction ``e`` pushes."""
        u_unclipped = pd + self.ki * self.error_integral_rad_times_s
        if (u_unclipped >= 1.0 and e > 0.0) or (u_unclipped <= 0.0 and e < 0.0):
            return
        limit = self.integral_limit_rad_s
        value = self.error_integral_rad_times_s + e * self.dt_s
        if math.isfinite(value):               # a huge glitch must not poison the state
            self.error_integral_rad_times_s = min(limit, max(-limit, value))

    def estimates(self) -> tuple:
        """Velocity (rad/s), activation, fitness, error (rad)[, integral (rad s)]."""
        m = self.muscle
        act, fit = (m.activation, m.fitness) if m is not None else (math.nan, math.nan)
        out = (self.velocity.value, act, fit, self.error_rad)
        return (*out, self.error_integral_rad_times_s) if self.name == "pid" else out

    def warnings(self) -> list[str]:
        """Nothing to say after a trial."""
        return []


# -- settings and builders -----------------------------------------------------------------------

# Upper bounds on the gains: with kp = 100 per rad, a 0.6 deg error already asks for full stimulation,
# so a larger gain only makes the loop switch on sensor noise (a typo such as 1e300, not a tuning).
KP_MAX, KI_MAX, KD_MAX = 100.0, 100.0, 20.0
_CUTOFF = Key("velocity_cutoff_Hz", "number", default=10.0, lo=0.0, lo_open=True, hi=500.0,
              help="corner of the velocity filter (filtered difference of the angle), Hz")
KEYS: dict[str, list[Key]] = {
    "pd": [
        Key("kp", "number", default=1.9, lo=0.0, hi=KP_MAX, help="proportional gain, normalised stimulation per rad "
            "(Table 3.1, subject 1 right leg)"),
        Key("kd", "number", default=0.5, lo=0.0, hi=KD_MAX, help="derivative gain, normalised stimulation per rad/s "
            "(Table 3.1, subject 1 right leg)"),
        _CUTOFF,
    ],
    "pid": [
        Key("kp", "number", default=3.0, lo=0.0, hi=KP_MAX, help="proportional gain, per rad (section 4.3 gives no gains: "
            "the defaults hold 40 deg on the virtual participants P1-P3 within 1 deg after 4 s, overshoot < 4 deg)"),
        Key("ki", "number", default=2.0, lo=0.0, hi=KI_MAX, help="integral gain, per rad s (section 4.3 gives no gains; "
            "see kp)"),
        Key("kd", "number", default=0.8, lo=0.0, hi=KD_MAX, help="derivative gain, per rad/s (section 4.3 gives no gains; "
            "see kp)"),
        _CUTOFF,
        Key("integral_limit", "number", default=None, lo=0.0, lo_open=True,
            help="bound on the integral of the error, rad s; default 1/ki (the integral term alone "
                 "never asks for more than full stimulation)"),
    ],
}


def _check_dt(dt_s: float) -> None:
    if not dt_s > 0:
        raise InputError(f"the sample interval must be positive, got {dt_s!r} s")


def build_pd(subject: Subject, dt_s: float, settings: dict, reference_rad=None) -> PIDController:
    """Build the ``pd`` controller of section 3.5 from validated settings."""
    _check_dt(dt_s)
    return PIDController("pd", dt_s, settings["kp"], 0.0, settings["kd"], settings["velocity_cutoff_Hz"],
                         muscle=muscle_estimator(subject, dt_s))


def build_pid(subject: Subject, dt_s: float, settings: dict, reference_rad=None) -> PIDController:
    """Build the ``pid`` controller of section 4.3 from validated settings."""
    _check_dt(dt_s)
    return PIDController("pid", dt_s, settings["kp"], settings["ki"], settings["kd"],
                         settings["velocity_cutoff_Hz"], settings["integral_limit"],
                         muscle=muscle_estimator(subject, dt_s))


BUILDERS = {"pd": build_pd, "pid": build_pid}
