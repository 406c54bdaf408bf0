r"""Dynamic control allocation of a hybrid knee (chapter 6): one NMPC drives the motor and the quadriceps.

The optimal control problem of eq. 6.8-6.9 on the hybrid knee of eq. 6.7
(:mod:`fesrun.control.hybrid_ocp`), solved each sample by the same gradient-projection solver as
the FES-only NMPC (:mod:`fesrun.control.gradproj`), so it shares that solver's real-time budget
and warm start. Each sample (100 Hz by default):

1. the activation and fitness estimates advance with the stimulation that was applied (eq. 6.4,
   6.6); the prediction model carries the fitness as a state, so the allocation knows how weak
   the muscle it drives has become and moves load to the motor as it tires;
2. the velocity (and, offset-free, a disturbance torque) comes from the encoder by the
   disturbance observer, which knows the motor torque that was applied;
3. the desired state and inputs of the set point share its holding torque between the rested
   muscle and the motor (``fes_share``, default 50/50; eq. 6.11 as ERRATA reads it), with the
   desired fitness 1, so the cost weighs every loss of fitness (``q_fitness``);
4. the terminal weight P, the Riccati solution at that desired equilibrium (eq. 6.10, eq. 6.12-
   6.13 with ERRATA's ``B[2, 0] = 0``), is interpolated from a table built with the controller;
5. the solver improves the warm-started input trajectory within its iteration budget; the first
   input of each is applied: a torque for the knee motor, a normalised stimulation for the quadriceps.

Q and R default to section 6.3's (``diag(200, 20, 20, 50)`` and ``diag(1, 20)``, the motor torque in
N m). The motor's torque is bounded by the subject file's ``motor`` section (the controller's
model of this person's limit); the rig's safety layer bounds it again.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping

import numpy as np

from ..actuators import KNEE_MOTOR, QUADRICEPS
from ..errors import InputError
from ..models.subject import Subject
from ..settings import Key
from .base import Command, Reference, clip_unit, plausible_angle, plausible_reference
from .estimators import MuscleEstimator, VelocityFilter
from .gradproj import GradientProjectionSolver
from .hybrid_ocp import HYBRID, MOTOR, MOTOR_SCALE, STIM, shared_equilibrium
from .knee_ocp import TAU_D, closed_loop_poles, interpolate_table, parameter_vector, terminal_weight
from .nmpc import ESTIMATOR_KEYS, SOLVER_KEYS, set_point_grid, solver_options
from .observer import DisturbanceObserver

MOTOR_NAME, STIM_NAME = KNEE_MOTOR.name, QUADRICEPS.name

KEYS = {"dca": [
    Key("fes_share", "number", default=0.5, lo=0.0, hi=1.0,
        help="share of the set point's holding torque the desired inputs give the rested muscle (the rest: the "
             "motor); section 6.3: 0.5"),
    Key("motor_takes_shortfall", "bool", default=False,
        help="the motor's desired torque takes up what the tiring muscle no longer gives at the desired activation "
             "(beyond the source; false: the source's fixed share, under which the knee sags as the muscle tires)"),
    Key("offset_free", "bool", default=True,
        help="estimate a constant disturbance torque and regulate to the equilibrium that includes it"),
    *SOLVER_KEYS,
    Key("q_theta", "number", default=200.0, lo=0.0, help="weight of the angle error, 1/rad^2 (section 6.3: 200)"),
    Key("q_theta_dot", "number", default=20.0, lo=0.0, help="weight of the rate error, s^2/rad^2 (20)"),
    Key("q_activation", "number", default=20.0, lo=0.0, help="weight of the activation error (20)"),
    Key("q_fitness", "number", default=50.0, lo=0.0, help="weight of the fitness's loss from 1 (50)"),
    Key("r_motor", "number", default=1.0, lo=0.0, lo_open=True, help="weight of the motor torque's error, 1/(N m)^2 (1)"),
    Key("r_stimulation", "number", default=20.0, lo=0.0, lo_open=True, help="weight of the stimulation's error (20)"),
    Key("terminal_weight", "str", default="riccati", choices=("riccati", "none"),
        help="terminal cost P: the Riccati solution at the desired equilibrium (eq. 6.10) or none"),
    *ESTIMATOR_KEYS,
]}


def weights(settings: dict, motor_scale_Nm: float) -> tuple[np.ndarray, np.ndarray]:
    """Return Q and R of eq. 6.9 in the solver's inputs (the motor's as a fraction of ``motor_scale_Nm``)."""
    Q = np.diag([settings["q_theta"], settings["q_theta_dot"], settings["q_activation"], settings["q_fitness"]])
    R = np.diag([settings["r_motor"] * motor_scale_Nm ** 2, settings["r_stimulation"]])
    return Q, R


def linearize(p: np.ndarray, theta_rad: float, settings: dict, motor_limit_Nm: float) -> dict:
    """Return the desired equilibrium, A, B (eq. 6.12; B in N m for the motor), Q, R, P (eq. 6.10) and poles."""
    eq = shared_equilibrium(theta_rad, p, settings["fes_share"], motor_limit_Nm)
    scale = p[MOTOR_SCALE]
    A, B = np.zeros((4, 4)), np.zeros((4, 2))
    HYBRID.jac(eq.x_des, np.array([eq.motor_Nm / scale, eq.activation]), p, A, B)
    Q, R = weights(settings, scale)
    P = terminal_weight(A, B, Q, R) if settings["terminal_weight"] == "riccati" else np.zeros((4, 4))
    poles = closed_loop_poles(A, B, R, P)
    unscaled = np.diag([1.0 / scale, 1.0])
    return {"equilibrium": eq, "A": A, "B": B @ unscaled, "Q": Q, "R": unscaled @ R @ unscaled, "P": P,
            "poles": poles}


class DCAController:
    """The gradient-projection dynamic control allocation (see module docstring).

    Parameters
    ----------
    subject : Subject
        Fitted parameters: knee, Ta, fatigue and the ``motor`` section.
    dt_s : float
    settings : dict
        Validated settings (:data:`KEYS`).
    reference_rad : ndarray, optional
        Every reference angle it will be asked to follow: the terminal weights are tabulated over them.
    """

    name = "dca"
    actuators = HYBRID.inputs

    def __init__(self, subject: Subject, dt_s: float, settings: dict, reference_rad: np.ndarray | None = None):
        self.subject, self.dt_s, self.settings = subject, dt_s, dict(settings)
        self.offset_free = bool(settings["offset_free"])
        self.motor_limit_Nm = subject.motor.torque_limit_Nm
        self.share = settings["fes_share"]
        self.shortfall = bool(settings["motor_takes_shortfall"])
        options = solver_options(settings)
        self.p = np.concatenate((parameter_vector(subject, grid_step_s=options.h_s), (self.motor_limit_Nm,)))
        Q, R = weights(settings, self.motor_limit_Nm)
        self.solver = GradientProjectionSolver(HYBRID, options, np.array([-1.0, 0.0]), np.array([1.0, 1.0]), Q, R,
                                               np.zeros((4, 4)))
        self.grid = set_point_grid(reference_rad)
        self.P = np.zeros((self.grid.size, 1, 4, 4))
        self.riccati_failures = 0
        for i, theta in enumerate(self.grid):
            try:
                self.P[i, 0] = linearize(self.p, float(theta), settings, self.motor_limit_Nm)["P"]
            except (ValueError, ArithmeticError, np.linalg.LinAlgError):
                self.riccati_failures += 1      # not stabilisable there: the horizon's cost alone
        self._fitness_grid = np.ones(1)
        self.muscle = MuscleEstimator(dt_s, subject.Ta, subject.fatigue)
        self.observer = DisturbanceObserver(subject.knee, dt_s, settings["observer_bandwidth_rad_s"])
        self.velocity = VelocityFilter(dt_s, settings["velocity_cutoff_Hz"])
        self._x0, self._x_des, self._u_des = np.zeros(4), np.zeros((1, 4)), np.zeros((1, 2))
        self.estimate_names = ("velocity_rad_s", "activation", "fitness", "disturbance_Nm", "u_des", "motor_des_Nm",
                               "solve_ms", "iterations", "cost")
        self._est = (0.0,) * len(self.estimate_names)
        self.unheld: list[float] = []
        # one whole sample now: what compiles or loads at a first call does it here, not in a trial's first sample
        self.update(0.0, 0.0, Reference(0.0), {MOTOR_NAME: 0.0, STIM_NAME: 0.0})
        self.reset(0.0, 0.0)

    def reset(self, t_s: float, theta_rad: float) -> None:
        self.muscle.reset()
        self.observer.reset(theta_rad)
        self.velocity.reset(theta_rad)
        self.solver.reset(np.zeros(2))     # no torque, no stimulation (the box's lower corner would be -limit N m)
        self.unheld = []
        self._est = (0.0,) * len(self.estimate_names)

    def update(self, t_s: float, theta_rad: float, reference: Reference, applied: Mapping[str, float]) -> Command:
        a, mu = self.muscle.advance(clip_unit(applied[STIM_NAME]))
        motor_Nm = applied[MOTOR_NAME]
        if not (plausible_angle(theta_rad) and plausible_reference(reference)):
            self._est = (self.observer.velocity, a, mu, self.observer.disturbance_Nm, 0.0, 0.0, 0.0, 0.0, 0.0)
            return {MOTOR_NAME: 0.0, STIM_NAME: 0.0}
        if self.offset_free:
            velocity, tau_d = self.observer.update(theta_rad, a, mu, motor_Nm)
        else:
            velocity, tau_d = self.velocity.update(theta_rad), 0.0
        theta_ref = reference.theta_rad
        p = self.p
        eq = shared_equilibrium(theta_ref, p, self.share, self.motor_limit_Nm, tau_d,
                                mu if self.shortfall else 1.0)
        if abs(eq.torque_Nm - eq.motor_Nm) > 1e-9 and eq.activation >= 1.0 and theta_ref not in self.unheld:
            self.unheld.append(theta_ref)
        interpolate_table(self.grid, self._fitness_grid, self.P, theta_ref, 1.0, self.solver.P)
        p[TAU_D] = tau_d
        x0, x_des, u_des = self._x0, self._x_des[0], self._u_des[0]
        x0[0], x0[1], x0[2], x0[3] = theta_rad, velocity, a, mu
        x_des[0], x_des[1], x_des[2], x_des[3] = theta_ref, 0.0, eq.activation, 1.0
        u_des[MOTOR], u_des[STIM] = eq.motor_Nm / self.motor_limit_Nm, eq.activation
        start = time.perf_counter()
        stats = self.solver.solve(x0, p, self._x_des, self._u_des)
        motor, stim = self.solver.U[0].tolist()
        if not (math.isfinite(motor) and math.isfinite(stim)):
            self.solver.reset(np.zeros(2))       # a solve that left the numbers: start the next one afresh
        self.solver.shift(self.dt_s)
        solve_ms = (time.perf_counter() - start) * 1e3
        self._est = (velocity, a, mu, tau_d, eq.activation, eq.motor_Nm, solve_ms, float(stats.iterations), stats.cost)
        torque = motor * self.motor_limit_Nm if math.isfinite(motor) else 0.0
        return {MOTOR_NAME: min(max(torque, -self.motor_limit_Nm), self.motor_limit_Nm), STIM_NAME: clip_unit(stim)}

    def estimates(self) -> tuple:
        return self._est

    def warnings(self) -> list[str]:
        return [f"the muscle's share of {math.degrees(theta):.1f} deg needs more than full activation; the motor "
                f"takes the rest" for theta in self.unheld]


def _check_model(subject: Subject) -> None:
    """The DCA predicts with activation, fatigue and the motor: refuse a subject file without one of them."""
    missing = [what for what, ok in (("fatigue model (a fatigue section)", subject.fatigue is not None),
                                     ("knee motor (a motor section)", subject.motor is not None),
                                     ("activation dynamics (activation.Ta > 0)", bool(subject.Ta)))
               if not ok]
    if missing:
        raise InputError(f"subject {subject.id} has no {' and no '.join(missing)}, which the DCA's prediction model "
                         f"(eq. 6.7) needs")


def build(subject: Subject, dt_s: float, settings: dict, reference_rad: np.ndarray | None = None) -> DCAController:
    """Return the DCA for a subject file's fitted parameters."""
    _check_model(subject)
    return DCAController(subject, dt_s, settings, reference_rad)


def describe(subject: Subject, settings: dict, theta_rad: float, subject_path) -> dict:
    """Return what the DCA uses at set point ``theta_rad`` (``fesrun controller show dca``), JSON-ready."""
    _check_model(subject)
    p = np.concatenate((parameter_vector(subject, grid_step_s=solver_options(settings).h_s),
                        (subject.motor.torque_limit_Nm,)))
    lin = linearize(p, theta_rad, settings, subject.motor.torque_limit_Nm)
    eq = lin["equilibrium"]
    return {"at_deg": math.degrees(theta_rad), "state_names": ["theta", "theta_dot", "activation", "fitness"],
            "input_names": [MOTOR_NAME + " (N m)", STIM_NAME],
            "equilibrium": {"holding_torque_Nm": eq.torque_Nm, "activation": eq.activation, "motor_Nm": eq.motor_Nm},
            "x_des": eq.x_des.tolist(), "u_des": [eq.motor_Nm, eq.activation],
            **{k: lin[k].tolist() for k in ("A", "B", "Q", "R", "P")},
            "poles": [[float(z.real), float(z.imag)] for z in lin["poles"]], "warnings": []}


BUILDERS = {"dca": build}
DESCRIBE = {"dca": describe}
