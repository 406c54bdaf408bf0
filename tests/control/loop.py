"""A small closed loop for controller tests: a simulated true leg, a controller on a *model* of it.

The plant is :class:`fesrun.rig.sim.SimPlant` (the true parameters, RK4 at 1 ms); the controller
sees only what a rig gives: the anatomical angle quantised to encoder counts (4096 per rev),
converted to the controller's frame with the *model's* ``theta_eq``, and its stimulation goes out
as a current computed with the *model's* threshold and saturation (so a recruitment mismatch acts
on the plant as it would on a person).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from fesrun.actuators import QUADRICEPS
from fesrun.control.base import Controller, Reference
from fesrun.models import FatigueParams, current_for_stimulation
from fesrun.models.knee import rest_angle, shank_angle
from fesrun.rig.sim import SimPlant
from fesrun.io.subjects import find_virtual_subject, load_subject
from fesrun.models.subject import Subject

COUNTS_PER_REV = 4096
KNEE_SCALED = ("alpha", "beta", "d1", "d2", "d3", "d5", "c0", "c1", "c2", "c3")
# Table 3.1's activation time constant 2/w of the leg each virtual participant stands for (ERRATA
# eq. 3.4): an identification that is off by -11 % (P1: 0.16 s vs 0.18 s), +25 % and +20 %.
TABLE_3_1_TA_S = {"P1": 2.0 / 12.5, "P2": 2.0 / 6.67, "P3": 2.0 / 8.33}



@dataclass
class LoopResult:
    """Samples of one closed-loop run (angles in the model's frame, rad)."""

    t: np.ndarray
    theta: np.ndarray
    theta_ref: np.ndarray
    u: np.ndarray
    fitness: np.ndarray

    def __iter__(self):
        """Unpack as ``t, theta, theta_ref, u, fitness = run_closed_loop(...)``."""
        return iter((self.t, self.theta, self.theta_ref, self.u, self.fitness))

    def rms_error_deg(self, t0_s: float = 0.0, t1_s: float = math.inf) -> float:
        """RMS of ``theta_ref - theta`` in deg over ``t0_s <= t < t1_s``."""
        m = (self.t >= t0_s) & (self.t < t1_s)
        return math.degrees(float(np.sqrt(np.mean((self.theta_ref[m] - self.theta[m]) ** 2))))


def run_closed_loop(controller: Controller, plant_subject: Subject, model_subject: Subject,
                    reference_fn: Callable[[float], Reference], duration_s: float,
                    dt_s: float = 0.01) -> LoopResult:
    """Run ``controller`` (built on ``model_subject``) on a simulated ``plant_subject``.

    Each sample: read the encoder, convert to the model frame, ``update``, convert ``u`` to mA
    with the model's recruitment (``current_for_stimulation``), hold it for ``dt_s``. The applied
    ``u`` fed back is the commanded one (no clamp or slew here).

    Returns
    -------
    LoopResult
        ``t`` (s), ``theta`` and ``theta_ref`` (rad, at each sample), ``u`` (commanded for the
        interval starting there), ``fitness`` (the plant's true fitness at each sample).
    """
    plant = SimPlant(plant_subject)
    per_rad = COUNTS_PER_REV / (2.0 * math.pi)
    theta_eq = model_subject.knee.theta_eq
    threshold, saturation = model_subject.stimulation.threshold_mA, model_subject.stimulation.saturation_mA
    n = round(duration_s / dt_s)
    out = {name: np.empty(n) for name in ("t", "theta", "theta_ref", "u", "fitness")}
    applied = {QUADRICEPS.name: 0.0}
    for k in range(n):
        t = k * dt_s
        counts = round(plant.knee_rad() * per_rad)
        theta = shank_angle(counts / per_rad, theta_eq)
        if k == 0:
            controller.reset(t, theta)
        ref = reference_fn(t)
        u = controller.update(t, theta, ref, applied)[QUADRICEPS.name]
        plant.set_current(current_for_stimulation(u, threshold, saturation))
        out["t"][k], out["theta"][k], out["theta_ref"][k] = t, theta, ref.theta_rad
        out["u"][k], out["fitness"][k] = u, plant.x[3]
        plant.advance_to(t + dt_s)
        applied[QUADRICEPS.name] = u
    return LoopResult(**out)


# -- subjects ------------------------------------------------------------------------------------

def virtual(name: str) -> Subject:
    """Load a built-in virtual participant (a plant)."""
    return load_subject(find_virtual_subject(name))


def identified_frame(model: Subject) -> Subject:
    """Return ``model`` with ``theta_eq`` putting its theta = 0 at *its own* relaxed rest angle.

    As an identified subject has it (fesrun.control.base: 0 rad is the relaxed rest of the fitted
    passive model -- which, for a model that is off, is not quite where the plant rests).
    """
    phi_rest = rest_angle(model.knee)
    if phi_rest is None:
        raise ValueError(f"{model.id}: the model's relaxed leg has no rest angle")
    return replace(model, knee=replace(model.knee, theta_eq=math.pi / 2 - phi_rest))


def mismatched_model(plant: Subject, seed: int, knee_spread: float = 0.2, Ta_factor: float = 0.89,
                     fatigue_factors: tuple[float, float] = (1.25, 0.75), mu_min_add: float = 0.05,
                     threshold_mA: float = 2.0, saturation_mA: float = -3.0) -> Subject:
    """Return a model of ``plant`` whose parameters are off as an identification's would be.

    Knee parameters scaled by factors drawn in ``[1 - knee_spread, 1 + knee_spread]`` (seeded),
    ``Ta`` by ``Ta_factor`` (Table 3.1's 2/w = 0.16 s against P1's 0.18 s is 0.89), ``T_f`` and
    ``T_r`` by ``fatigue_factors``, ``mu_min`` raised by ``mu_min_add``, threshold and saturation
    shifted by the given mA; ``theta_eq`` puts theta = 0 at the model's own rest (see
    :func:`identified_frame`). Never the plant itself.
    """
    rng = np.random.default_rng(seed)
    k = plant.knee
    knee = replace(k, **{name: getattr(k, name) * float(rng.uniform(1 - knee_spread, 1 + knee_spread))
                         for name in KNEE_SCALED})
    f = plant.fatigue
    fatigue = FatigueParams(T_f=f.T_f * fatigue_factors[0], T_r=f.T_r * fatigue_factors[1],
                            mu_min=min(1.0, f.mu_min + mu_min_add))
    s = plant.stimulation
    stim = replace(s, threshold_mA=s.threshold_mA + threshold_mA,
                   saturation_mA=min(s.max_mA, s.saturation_mA + saturation_mA))
    model = replace(plant, id=f"{plant.id}-model", knee=knee, Ta=plant.Ta * Ta_factor, fatigue=fatigue,
                    stimulation=stim)
    return identified_frame(model)


def identified_model(name: str, variant: str = "A") -> tuple[Subject, Subject]:
    """Return ``(plant, model)`` for virtual participant ``name``, the model off in one of two ways.

    ``"A"``: Table 3.1's ``Ta`` for the leg (:data:`TABLE_3_1_TA_S`), ``T_f`` +25 %, ``T_r`` -25 %,
    threshold +2 mA, saturation -3 mA. ``"B"``: ``Ta`` off by 15 % the other way, ``T_f`` -25 %,
    ``T_r`` +30 %, threshold -2 mA, saturation +3 mA (at most max_mA). Knee parameters within 20 %.
    """
    plant = virtual(name)
    ta_factor = TABLE_3_1_TA_S[name] / plant.Ta
    if variant == "A":
        model = mismatched_model(plant, seed=1, Ta_factor=ta_factor)
    else:
        model = mismatched_model(plant, seed=2, Ta_factor=1.15 if ta_factor < 1 else 0.85,
                                 fatigue_factors=(0.75, 1.3), threshold_mA=-2.0, saturation_mA=3.0)
    return plant, model


# -- references ----------------------------------------------------------------------------------

def sinusoid(amplitude_rad: float = math.radians(45.0), period_s: float = 2.0) -> Callable[[float], Reference]:
    """The source's tracking reference (section 3.5): ``A/2 (1 - cos(2 pi t / T))``, 0 to ``A``."""
    w = 2.0 * math.pi / period_s
    h = 0.5 * amplitude_rad

    def ref(t: float) -> Reference:
        return Reference(h * (1.0 - math.cos(w * t)), h * w * math.sin(w * t), h * w * w * math.cos(w * t))

    return ref


def set_point(theta_rad: float) -> Callable[[float], Reference]:
    """A constant reference."""
    r = Reference(theta_rad)
    return lambda t: r


def steps(levels: list[tuple[float, float]]) -> Callable[[float], Reference]:
    """Piecewise-constant reference: ``levels`` = [(start_s, theta_rad), ...] in time order."""
    def ref(t: float) -> Reference:
        value = levels[0][1]
        for start, theta in levels:
            if t >= start:
                value = theta
        return Reference(value)

    return ref
