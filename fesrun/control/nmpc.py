r"""Gradient-projection NMPC of the knee (chapter 4), with the fatigue model and an offset-free correction.

Each sample (100 Hz by default):

1. the activation and fitness estimates advance with the stimulation that was applied (eq. 2.6, 3.6);
2. the velocity comes from the encoder: by the disturbance observer (offset-free, default) or by a
   filtered difference (the source's "discrete time derivative");
3. the set point's equilibrium is solved from the model, :math:`f(x_{des}, u_{des}) = 0` (eq. 4.17),
   with the current fitness and the estimated disturbance torque;
4. the terminal weight P is the Riccati solution at that equilibrium (eq. 4.12-4.16), recomputed
   when the set point moves;
5. the gradient-projection solver (:mod:`fesrun.control.gradproj`) improves the warm-started input
   trajectory within a fixed iteration budget, and its first value is applied.

Formulations (setting ``formulation``):

* ``fatigue`` (default) -- the prediction model has the fitness as a state (eq. 3.6, as chapter 6
  does), so the NMPC knows how weak the muscle it drives has become;
* ``chapter4`` -- the source's eq. 4.6: three states, a fresh muscle.

``offset_free: true`` (default) adds the disturbance observer (:mod:`fesrun.control.observer`):
without it a fitted model that is wrong by a few N m holds the knee a few degrees off the set
point for as long as the error lasts.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..models.knee import KneeParams
from ..models.subject import Subject
from ..settings import Key
from .base import Command, Reference, clip_unit, plausible_angle, plausible_reference
from .estimators import MuscleEstimator, VelocityFilter
from .gradproj import ADAPTIVE, EXPLICIT, GradientProjectionSolver, SolverOptions
from .knee_ocp import (KNEE3, KNEE4, MU_CONST, TAU_D, Equilibrium, closed_loop_poles, equilibrium,
                       jacobians_at, parameter_vector, terminal_weight)
from .observer import DisturbanceObserver

FATIGUE, CHAPTER4 = "fatigue", "chapter4"
RELINEARIZE_RAD = math.radians(2.0)     # a set point this far from the last linearisation gets a new P

KEYS = {"nmpc": [
    Key("formulation", "str", default=FATIGUE, choices=(FATIGUE, CHAPTER4),
        help="prediction model: 'fatigue' (eq. 4.6 + fitness state eq. 3.6) or 'chapter4' (eq. 4.6 as published)"),
    Key("offset_free", "bool", default=True,
        help="estimate a constant disturbance torque and regulate to the equilibrium that includes it "
             "(removes the steady-state offset a model error leaves)"),
    Key("horizon_s", "number", default=0.5, lo=0.02, hi=5.0, help="prediction horizon, s (source: 0.5)"),
    Key("grid_points", "int", default=51, lo=3, hi=1001, help="grid points on the horizon, ends included"),
    Key("iterations", "int", default=2, lo=1, hi=200, help="gradient iterations per sample (real-time budget)"),
    Key("line_search", "str", default=ADAPTIVE, choices=(ADAPTIVE, EXPLICIT),
        help="'adaptive' (three-point parabolic, the source's) or 'explicit' (Barzilai-Borwein)"),
    Key("q_theta", "number", default=10.0, lo=0.0, help="weight of the angle error, 1/rad^2 (eq. 4.18)"),
    Key("q_theta_dot", "number", default=5.0, lo=0.0, help="weight of the rate error, s^2/rad^2 (eq. 4.18)"),
    Key("q_activation", "number", default=1.0, lo=0.0, help="weight of the activation error (eq. 4.18)"),
    Key("q_fitness", "number", default=0.0, lo=0.0, help="weight of the fitness error (fatigue formulation)"),
    Key("r", "number", default=1.0, lo=0.0, lo_open=True, help="weight of the stimulation error (eq. 4.18)"),
    Key("terminal_weight", "str", default="riccati", choices=("riccati", "none"),
        help="terminal cost P: the Riccati solution at the set point (eq. 4.12) or none"),
    Key("observer_bandwidth_rad_s", "number", default=10.0, lo=0.5, hi=200.0,
        help="disturbance observer bandwidth, rad/s (offset_free)"),
    Key("velocity_cutoff_Hz", "number", default=10.0, lo=0.1, hi=200.0,
        help="corner of the velocity filter, Hz (when offset_free is false)"),
]}


@dataclass(frozen=True)
class Linearization:
    """What the NMPC uses at one set point (``fesrun controller show nmpc``).

    Attributes
    ----------
    equilibrium : Equilibrium
    x_des : ndarray
        Desired state (theta rad, theta_dot rad/s, activation[, fitness]).
    u_des : float
    A, B : ndarray
        Jacobians of the prediction model at (x_des, u_des) (eq. 4.13).
    Q, R, P : ndarray
        Weights (eq. 4.8); P from eq. 4.12.
    poles : ndarray
        Eigenvalues of A - B R^-1 B^T P.
    state_names : tuple of str
    """

    equilibrium: Equilibrium
    x_des: np.ndarray
    u_des: float
    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    P: np.ndarray
    poles: np.ndarray
    state_names: tuple


def weights(settings: dict) -> tuple[np.ndarray, np.ndarray]:
    """Return Q and R of eq. 4.8 from the settings (Q is 4 x 4 for the fatigue formulation)."""
    q = [settings["q_theta"], settings["q_theta_dot"], settings["q_activation"]]
    if settings["formulation"] == FATIGUE:
        q.append(settings["q_fitness"])
    return np.diag(q), np.array([[settings["r"]]])


def linearize(subject: Subject, settings: dict, theta_rad: float, fitness: float = 1.0,
              tau_d_Nm: float = 0.0) -> Linearization:
    """Return the equilibrium, Jacobians and weights the NMPC uses at set point ``theta_rad``."""
    model = KNEE4 if settings["formulation"] == FATIGUE else KNEE3
    mu = fitness if settings["formulation"] == FATIGUE else 1.0
    eq = equilibrium(subject.knee, theta_rad, mu, tau_d_Nm)
    p = parameter_vector(subject, tau_d_Nm, mu)
    x_des = np.array([theta_rad, 0.0, eq.activation] + ([mu] if model is KNEE4 else []))
    A, B = jacobians_at(model, x_des, eq.u, p)
    Q, R = weights(settings)
    P = terminal_weight(A, B, Q, R) if settings["terminal_weight"] == "riccati" else np.zeros_like(Q)
    poles = closed_loop_poles(A, B, R, P)
    names = ("theta", "theta_dot", "activation", "fitness")[:model.nx]
    return Linearization(eq, x_des, eq.u, A, B, Q, R, P, poles, names)


class NMPCController:
    """The knee NMPC (see module docstring).

    Parameters
    ----------
    subject : Subject
        Fitted parameters (knee, Ta, recruitment; fatigue for the fatigue formulation).
    dt_s : float
        Sample interval in s.
    settings : dict
        Validated settings (:data:`KEYS`).
    """

    name = "nmpc"

    def __init__(self, subject: Subject, dt_s: float, settings: dict):
        self.subject = subject
        self.knee: KneeParams = subject.knee
        self.dt_s = dt_s
        self.settings = dict(settings)
        self.with_fatigue = settings["formulation"] == FATIGUE
        self.offset_free = bool(settings["offset_free"])
        self.model = KNEE4 if self.with_fatigue else KNEE3
        options = SolverOptions(horizon_s=settings["horizon_s"], n_grid=settings["grid_points"],
                                max_iterations=settings["iterations"], line_search=settings["line_search"])
        Q, R = weights(settings)
        self.solver = GradientProjectionSolver(self.model, options, np.zeros(1), np.ones(1), Q, R, np.zeros_like(Q))
        # The fitness is always estimated (and recorded); only the fatigue formulation predicts with it.
        self.muscle = MuscleEstimator(dt_s, subject.Ta, subject.fatigue)
        self.observer = DisturbanceObserver(self.knee, dt_s, settings["observer_bandwidth_rad_s"])
        self.velocity = VelocityFilter(dt_s, settings["velocity_cutoff_Hz"])
        self.p = parameter_vector(subject)
        self._x0 = np.zeros(self.model.nx)
        self._x_des = np.zeros(self.model.nx)
        self._lin_theta = math.nan
        self.estimate_names = ("velocity_rad_s", "activation", "fitness", "disturbance_Nm", "u_des",
                               "solve_ms", "iterations", "cost")
        self._est = (0.0,) * len(self.estimate_names)
        self.infeasible_set_points: list[float] = []
        self.terminal_weight_failures = 0
        # Compile the solver and the Jacobians now (a few seconds, once per process), not in the
        # first samples of a trial, where a realtime loop would miss its deadlines.
        self.solver.solve(self._x0, self.p, self._x_des, 0.0)
        self._terminal_weight(0.0, 1.0, 0.0)
        self.solver.reset(0.0)
        self.terminal_weight_failures = 0

    def reset(self, t_s: float, theta_rad: float) -> None:
        self.muscle.reset()
        self.observer.reset(theta_rad)
        self.velocity.reset(theta_rad)
        self.solver.reset(0.0)
        self._lin_theta = math.nan
        self.infeasible_set_points = []

    def _terminal_weight(self, theta_ref: float, fitness: float, tau_d: float) -> None:
        """Set P of eq. 4.12 at the set point; where the Riccati equation has no solution, no terminal cost."""
        try:
            P = linearize(self.subject, self.settings, theta_ref, fitness, tau_d).P
            self.solver.P = np.ascontiguousarray(P)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError):
            # (A, B) not stabilisable there, e.g. a set point the model can't hold: the horizon's
            # cost alone still gives a sensible, bounded input
            self.solver.P = np.zeros_like(self.solver.Q)
            self.terminal_weight_failures += 1
        self._lin_theta = theta_ref

    def update(self, t_s: float, theta_rad: float, reference: Reference, applied_u: float) -> Command:
        if not 0.0 <= applied_u <= 1.0:          # NaN included: what the rig applied can't be outside the box
            applied_u = 0.0 if not applied_u > 0.0 else 1.0
        a, mu = self.muscle.advance(applied_u)
        if not (plausible_angle(theta_rad) and plausible_reference(reference)):
            # an encoder glitch or a broken reference: stimulate nothing this sample, keep the observer's state
            self._est = (self.observer.velocity, a, mu, self.observer.disturbance_Nm, 0.0, 0.0, 0.0, 0.0)
            return Command(0.0)
        if self.offset_free:
            velocity, tau_d = self.observer.update(theta_rad, a, mu)
        else:
            velocity, tau_d = self.velocity.update(theta_rad), 0.0
        theta_ref = reference.theta_rad
        mu_model = mu if self.with_fatigue else 1.0      # chapter 4's model: a fresh muscle
        eq = equilibrium(self.knee, theta_ref, mu_model, tau_d)
        if not eq.feasible and eq.required > 1.0 and theta_ref not in self.infeasible_set_points:
            self.infeasible_set_points.append(theta_ref)
        if not abs(theta_ref - self._lin_theta) <= RELINEARIZE_RAD:
            self._terminal_weight(theta_ref, mu_model, tau_d)
        p = self.p
        p[TAU_D] = tau_d
        p[MU_CONST] = 1.0
        x0, x_des = self._x0, self._x_des
        x0[0], x0[1], x0[2] = theta_rad, velocity, a
        x_des[0], x_des[1], x_des[2] = theta_ref, 0.0, eq.activation
        if self.with_fatigue:
            x0[3] = x_des[3] = mu
        start = time.perf_counter()
        stats = self.solver.solve(x0, p, x_des, eq.u)
        u = float(self.solver.U[0, 0])
        self.solver.shift(self.dt_s)
        solve_ms = (time.perf_counter() - start) * 1e3
        self._est = (velocity, a, mu, tau_d, eq.u, solve_ms, float(stats.iterations), stats.cost)
        return Command(clip_unit(u))

    def estimates(self) -> tuple:
        return self._est


def build(subject: Subject, dt_s: float, settings: dict) -> NMPCController:
    """Return the NMPC for a subject file's fitted parameters."""
    return NMPCController(subject, dt_s, settings)


BUILDERS = {"nmpc": build}

