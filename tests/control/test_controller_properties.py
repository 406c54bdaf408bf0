"""Properties every controller must have, whatever it is fed: stimulation in [0, 1], never NaN.

Each controller in :data:`NAMES` is built from the registry for random subjects and random
settings (drawn around its defaults within its keys' ranges), then driven with random angles,
references and applied inputs, including NaN, infinities and absurd encoder values. Add a
controller by adding its name to :data:`NAMES`.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from loop import identified_frame, virtual

from fesrun.actuators import QUADRICEPS
from fesrun.control.base import ESTIMATE_UNITS, Command, Controller, Reference
from fesrun.control.registry import CONTROLLERS
from fesrun.models import FatigueParams

NAMES = ["pd", "pid", "fc", "nmpc"]
PARTICIPANTS = ["P1", "P2", "P3", "SCI1"]
DRAWS = 300                          # parameter sets per controller
# (but the NMPC, whose every build solves its terminal-weight table: 80 sets cover its settings' ranges
# in a quarter of the time)
DRAWS_OF = {"nmpc": 80}
STEPS = 40                           # updates per parameter set
WILD = [math.nan, math.inf, -math.inf, 1e300, -1e300, 1e9, -1e9, 7.0, -7.0]


def random_subject(rng: np.random.Generator):
    """A plausible identified subject: a virtual participant with every fitted value off by up to 30 %."""
    base = virtual(str(rng.choice(PARTICIPANTS)))
    k = base.knee
    knee = replace(k, **{n: getattr(k, n) * float(rng.uniform(0.7, 1.3))
                         for n in ("alpha", "beta", "d1", "d2", "d5", "c0", "c1", "c2", "c3")})
    fatigue = FatigueParams(T_f=float(rng.uniform(2.0, 150.0)), T_r=float(rng.uniform(20.0, 200.0)),
                            mu_min=float(rng.choice([0.0, 4e-10, rng.uniform(0.0, 0.5)])))
    threshold = float(rng.uniform(15.0, 40.0))
    stim = replace(base.stimulation, threshold_mA=threshold,
                   saturation_mA=float(rng.uniform(threshold + 10.0, base.stimulation.max_mA)))
    subject = replace(base, knee=knee, Ta=float(rng.uniform(0.02, 0.5)), fatigue=fatigue, stimulation=stim)
    return identified_frame(subject)


def random_settings(keys, rng: np.random.Generator) -> dict:
    """Each key's default, or (half the time) a value drawn around it within the key's range."""
    out = {}
    for key in keys:
        value = key.default
        if rng.random() < 0.5:
            if key.kind == "number" and isinstance(value, (int, float)) and value > 0:
                value = float(value * 10 ** rng.uniform(-1.0, 1.0))
            elif key.kind == "int" and isinstance(value, int) and key.name != "seed":
                value = int(max(1, round(value * 2 ** rng.uniform(-2.0, 1.0))))
            elif key.kind == "int":
                value = int(rng.integers(0, 1000))
            elif key.kind == "bool":
                value = bool(rng.integers(2))
            elif key.choices:
                value = str(rng.choice(key.choices))
            if key.kind in ("number", "int") and isinstance(value, (int, float)):
                if key.lo is not None:
                    value = max(value, key.lo + (1e-6 if key.lo_open else 0.0))
                if key.hi is not None:
                    value = min(value, key.hi)
                value = int(value) if key.kind == "int" else value
        out[key.name] = value
    return out


def random_angle(rng: np.random.Generator) -> float:
    if rng.random() < 0.1:
        return float(rng.choice(WILD))
    return float(rng.uniform(-1.5, 2.0))


def random_reference(rng: np.random.Generator) -> Reference:
    if rng.random() < 0.05:
        return Reference(float(rng.choice(WILD)), float(rng.choice(WILD)), float(rng.choice(WILD)))
    return Reference(float(rng.uniform(-0.5, 1.5)), float(rng.normal(0.0, 2.0)), float(rng.normal(0.0, 10.0)))


def random_applied(rng: np.random.Generator, last_u: float) -> dict:
    r = rng.random()
    if r < 0.05:
        return {QUADRICEPS.name: float(rng.choice(WILD))}
    if r < 0.2:
        return {QUADRICEPS.name: float(rng.uniform(-1.0, 2.0))}  # a rig that reports nonsense must not break the estimates
    return {QUADRICEPS.name: last_u}


def check_command(cmd, controller) -> float:
    """The command names exactly the controller's actuators; the stimulation is a number in [0, 1]."""
    assert isinstance(cmd, Command) and set(cmd) == set(controller.actuators) == {QUADRICEPS.name}, cmd
    u = cmd[QUADRICEPS.name]
    assert isinstance(u, float) and not math.isnan(u) and 0.0 <= u <= 1.0, u
    return u


@pytest.mark.parametrize("name", NAMES)
def test_stimulation_always_in_unit_box(name):
    spec = CONTROLLERS[name]
    rng = np.random.default_rng(1000 + NAMES.index(name))
    dt = 0.01
    for _ in range(DRAWS_OF.get(name, DRAWS)):
        subject = random_subject(rng)
        c = spec.build(subject, dt, random_settings(spec.keys, rng))
        assert isinstance(c, Controller)
        assert set(c.estimate_names) <= set(ESTIMATE_UNITS)
        t = float(rng.uniform(0.0, 100.0))
        c.reset(t, random_angle(rng))
        u = 0.0
        for _ in range(STEPS):
            u = check_command(c.update(t, random_angle(rng), random_reference(rng), random_applied(rng, u)), c)
            assert len(c.estimates()) == len(c.estimate_names)
            t += dt * float(rng.choice([1.0, 1.0, 1.0, 0.0, 2.0, 30.0]))     # on time, repeated, late, very late


@pytest.mark.parametrize("name", NAMES)
def test_recovers_after_bad_samples(name):
    """Wild samples in a smooth run: the command stays in the box and, once they stop, is finite again and not stuck at 0."""
    spec = CONTROLLERS[name]
    subject = identified_frame(virtual("P1"))
    c = spec.build(subject, 0.01, {k.name: k.default for k in spec.keys})
    c.reset(0.0, 0.0)
    u = 0.0
    for k in range(300):
        t = 0.01 * k
        theta = WILD[k % len(WILD)] if 100 <= k < 100 + 3 * len(WILD) and k % 3 == 0 else 0.0
        u = check_command(c.update(t, theta, Reference(0.5), {QUADRICEPS.name: u}), c)
    assert u > 0.0              # the shank is held 0.5 rad below the reference: it still asks for stimulation
