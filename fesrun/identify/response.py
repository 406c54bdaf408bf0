"""Simulate a candidate model against a recorded free-leg response (Tests 4 and 5)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..models import KneeParams, LegParams, anatomical_angle, shank_angle, simulate


def knee_angle_response(leg: LegParams, t_s, u, phi0_rad: float, phi_dot0_rad_s: float = 0.0,
                        a0: float = 0.0, mu0: float = 1.0, max_step_s: float = 2e-3) -> np.ndarray:
    """Return the anatomical angle (rad) the model predicts at each sample time.

    Parameters
    ----------
    leg : LegParams
    t_s : ndarray (n,)
        Sample times, s.
    u : ndarray (n,)
        Normalised stimulation held between samples.
    phi0_rad, phi_dot0_rad_s : float
        Initial anatomical angle (rad) and its rate (rad/s).
    a0, mu0 : float
        Initial activation and fitness.
    max_step_s : float
        RK4 step, s.
    """
    theta_eq = leg.knee.theta_eq
    x0 = (shank_angle(phi0_rad, theta_eq), -phi_dot0_rad_s, a0, mu0)
    phi = anatomical_angle(simulate(leg, t_s, u, x0, max_step_s=max_step_s)[:, 0], theta_eq)
    if not np.all(np.isfinite(phi)):
        # a trial parameter set the optimiser probes can make the leg diverge: an infinite
        # error tells it to step back
        return np.full(phi.size, np.inf)
    return phi


def knee_from_groups(passive: dict, alpha: float, d2: float, torque_length: dict | None = None,
                     c3: float = 0.0, theta_eq: float = 0.0) -> KneeParams:
    """Assemble knee parameters from fitted groups (``passive`` holds ``mgl`` in N m).

    ``theta_eq`` only names the shank coordinate (it cancels in the dynamics), so any value
    gives the same anatomical-angle response.
    """
    tl = torque_length or {"c0": 0.0, "c1": 0.0, "c2": 0.0}
    return KneeParams(alpha=alpha, beta=alpha * passive["mgl"], theta_eq=theta_eq, phi0=passive["phi0"],
                      d1=passive["d1"], d2=d2, d3=passive["d3"], d4=passive["d4"], d5=passive["d5"],
                      d6=passive["d6"], c0=tl["c0"], c1=tl["c1"], c2=tl["c2"], c3=c3)


def with_knee(leg: LegParams, **changes) -> LegParams:
    """Return ``leg`` with knee parameters changed."""
    return replace(leg, knee=replace(leg.knee, **changes))
