"""Compare an identified subject with the plant that produced its data (simulated sessions only).

Used by ``fesrun demo`` to show how close the identification came, and by the tests. The
comparisons are the ones a researcher would ask of a simulation study: each parameter against its
true value, the curves over the ranges that matter, and the model's prediction of free-leg
responses against the plant's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..models import current_for_stimulation, normalized_stimulation, simulate
from ..models.knee import (anatomical_angle, relaxed_torque, rest_angle, shank_angle, static_stimulation_for_angle,
                          torque_length)
from ..protocol.steps.sinusoid import sinusoid_shape
from ..models.subject import PARAM_UNITS, Subject


@dataclass
class Comparison:
    """How an identified subject compares with its plant.

    Attributes
    ----------
    rows : list of (group, name, unit, identified, true)
    torque_length_error : float
        Largest torque-length error over 0-90 deg, as a fraction of the plant's peak torque there.
    static_torque_error_Nm : float
        Largest error of the relaxed leg's static torque (passive + gravity) over 5-75 deg, N m.
    pendulum_rms_deg, sinusoid_rms_deg : float
        RMS difference of the predicted and the plant's knee angle, deg, for a drop from 5 deg and
        for 5 periods of an 8 s sinusoidal stimulation aimed at 10-70 deg.
    """

    rows: list = field(default_factory=list)
    torque_length_error: float = math.nan
    static_torque_error_Nm: float = math.nan
    pendulum_rms_deg: float = math.nan
    sinusoid_rms_deg: float = math.nan

    def relative_error(self, name: str) -> float:
        for _, n, _, ident, true in self.rows:
            if n == name:
                return abs(ident - true) / abs(true) if true != 0 else abs(ident - true)
        raise KeyError(name)


# How close an identification on a simulated rig must come to its plant (the identification issue's
# tolerances; tests/identify/test_recovery.py and benchmarks/serial_rig.py hold fits to them).
RELATIVE_TOLERANCE = {"Ta": 0.05, "T_f": 0.05, "T_r": 0.05, "alpha": 0.10}
RECRUITMENT_TOLERANCE_mA = 1.0
TORQUE_LENGTH_TOLERANCE = 0.03          # of the plant's peak over 0-90 deg
STATIC_TORQUE_TOLERANCE_Nm = 0.5
PREDICTION_TOLERANCE_deg = 2.0          # pendulum and sinusoid responses, RMS


def recovery_failures(identified: Subject, plant: Subject) -> list[str]:
    """Return how ``identified`` misses its plant by the tolerances above (empty: recovered)."""
    c = compare(identified, plant)
    failures = []
    for name, tol in RELATIVE_TOLERANCE.items():
        err = c.relative_error(name)
        if not err <= tol:
            failures.append(f"{name}: relative error {err:.3%} > {tol:.0%}")
    mu_true, mu_fit = plant.fatigue.mu_min, identified.fatigue.mu_min
    if not abs(mu_fit - mu_true) <= max(0.05 * mu_true, 0.005):
        failures.append(f"mu_min: {mu_fit:.4g} vs {mu_true:.4g}")
    for name in ("threshold_mA", "saturation_mA"):
        fitted, true = getattr(identified.stimulation, name), getattr(plant.stimulation, name)
        if not abs(fitted - true) <= RECRUITMENT_TOLERANCE_mA:
            failures.append(f"{name}: {fitted:.2f} vs {true:.2f} mA")
    # the torque-length curve recomputed here from both knees, not taken from compare()'s figure
    phi = np.radians(np.linspace(0.0, 90.0, 91))
    tl_err = np.max(np.abs(torque_length(phi, identified.knee) - torque_length(phi, plant.knee)))
    if not tl_err <= TORQUE_LENGTH_TOLERANCE * np.max(torque_length(phi, plant.knee)):
        failures.append(f"torque-length error {tl_err:.2f} N m")
    if not c.static_torque_error_Nm <= STATIC_TORQUE_TOLERANCE_Nm:
        failures.append(f"static torque error {c.static_torque_error_Nm:.3f} N m")
    if not c.pendulum_rms_deg <= PREDICTION_TOLERANCE_deg:
        failures.append(f"pendulum prediction {c.pendulum_rms_deg:.2f} deg RMS")
    if not c.sinusoid_rms_deg <= PREDICTION_TOLERANCE_deg:
        failures.append(f"sinusoid prediction {c.sinusoid_rms_deg:.2f} deg RMS")
    return failures


def predict_angle(s: Subject, t_s, current_mA, phi0_rad: float, mu0: float = 1.0) -> np.ndarray:
    """Return the anatomical angle (rad) subject ``s`` predicts for a current input, from rest at ``phi0_rad``."""
    st = s.stimulation
    u = normalized_stimulation(current_mA, st.threshold_mA, st.saturation_mA)
    x0 = (shank_angle(phi0_rad, s.knee.theta_eq), 0.0, 0.0, mu0)
    return anatomical_angle(simulate(s.leg_params(), t_s, u, x0)[:, 0], s.knee.theta_eq)


def compare(identified: Subject, plant: Subject) -> Comparison:
    """Return the :class:`Comparison` of ``identified`` against ``plant``."""
    ki, kp = identified.knee, plant.knee
    c = Comparison()
    pairs = [("pendulum", "alpha", ki.alpha, kp.alpha), ("pendulum", "d2", ki.d2, kp.d2),
             ("passive", "mgl", ki.mgl, kp.mgl),
             ("torque_length", "c0", ki.c0, kp.c0), ("torque_length", "c1", ki.c1, kp.c1),
             ("torque_length", "c2", ki.c2, kp.c2), ("torque_velocity", "c3", ki.c3, kp.c3),
             ("activation", "Ta", identified.Ta, plant.Ta),
             ("recruitment", "threshold_mA", identified.stimulation.threshold_mA, plant.stimulation.threshold_mA),
             ("recruitment", "saturation_mA", identified.stimulation.saturation_mA, plant.stimulation.saturation_mA)]
    if identified.fatigue is not None and plant.fatigue is not None:
        fi, fp = identified.fatigue, plant.fatigue
        pairs += [("fatigue", "T_f", fi.T_f, fp.T_f), ("fatigue", "T_r", fi.T_r, fp.T_r),
                  ("fatigue", "mu_min", fi.mu_min, fp.mu_min)]
    c.rows = [(g, n, PARAM_UNITS.get(n, ""), float(a), float(b)) for g, n, a, b in pairs]

    phi = np.radians(np.linspace(0.0, 90.0, 181))
    true_tl = torque_length(phi, kp)
    c.torque_length_error = float(np.max(np.abs(torque_length(phi, ki) - true_tl)) / np.max(true_tl))
    phi = np.radians(np.linspace(5.0, 75.0, 141))
    c.static_torque_error_Nm = float(np.max(np.abs(relaxed_torque(phi, ki) - relaxed_torque(phi, kp))))

    t = np.arange(0.0, 10.0, 0.01)
    zero = np.zeros_like(t)
    release = math.radians(5.0)
    c.pendulum_rms_deg = _rms_deg(predict_angle(identified, t, zero, release), predict_angle(plant, t, zero, release))

    period, periods = 8.0, 5
    t = np.arange(0.0, period * periods, 0.01)
    u_low = float(np.clip(static_stimulation_for_angle(math.radians(70.0), kp), 0.0, 1.0))
    u_high = float(np.clip(static_stimulation_for_angle(math.radians(10.0), kp), 0.0, 1.0))
    u = u_low + (u_high - u_low) * sinusoid_shape(t, period)
    current = current_for_stimulation(u, plant.stimulation.threshold_mA, plant.stimulation.saturation_mA)
    rest = rest_angle(plant.knee)
    c.sinusoid_rms_deg = _rms_deg(predict_angle(identified, t, current, rest), predict_angle(plant, t, current, rest))
    return c


def _rms_deg(a, b) -> float:
    return float(np.degrees(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2))))
