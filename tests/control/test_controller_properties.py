"""Properties every controller must have, whatever it is fed: stimulation in [0, 1], a motor torque within the
subject file's limit, never NaN.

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

from fesrun.actuators import KNEE_MOTOR, QUADRICEPS
from fesrun.control.base import ESTIMATE_UNITS, Command, Controller, Reference
from fesrun.control.registry import CONTROLLERS
from fesrun.models import FatigueParams
from fesrun.errors import InputError
from fesrun.models.subject import MotorModel

NAMES = ["pd", "pid", "fc", "nmpc", "switching", "dca"]
PARTICIPANTS = ["P1", "P2", "P3", "SCI1", "SCI2"]
DRAWS = 300                          # parameter sets per controller
# (but the NMPC, whose every build solves its terminal-weight table: 80 sets cover its settings' ranges
# in a quarter of the time)
DRAWS_OF = {"nmpc": 80, "dca": 60}
STEPS = 40                           # updates per parameter set
NEED_ACTIVATION = {"fc", "nmpc", "dca"}     # controllers whose models have an activation state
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
    muscle = k.exp_tanh
    if muscle is not None:                       # section 5.1's curves (SCI2), off by up to 30 % too
        knee = replace(knee, exp_tanh=replace(muscle, **{n: getattr(muscle, n) * float(rng.uniform(0.7, 1.3))
                                                         for n in ("c1", "c2", "c3", "c4", "c5")}))
    Ta = 0.0 if muscle is not None and rng.random() < 0.5 else float(rng.uniform(0.02, 0.5))
    motor = MotorModel(torque_constant_Nm_per_A=float(rng.uniform(0.5, 10.0)), max_current_A=float(rng.uniform(0.5, 10.0)),
                       max_torque_Nm=float(rng.uniform(1.0, 60.0)))
    subject = replace(base, knee=knee, Ta=Ta, fatigue=fatigue, stimulation=stim, motor=motor)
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


def random_applied(rng: np.random.Generator, last: dict) -> dict:
    """What the rig applied: usually the last command; sometimes nonsense (a rig that reports nonsense must
    not break the estimates)."""
    out = {}
    for name, value in last.items():
        r = rng.random()
        out[name] = (float(rng.choice(WILD)) if r < 0.05 else
                     float(rng.uniform(-1.0, 2.0)) * (1.0 if name == QUADRICEPS.name else 50.0) if r < 0.2 else value)
    return out


def check_command(cmd, controller, subject) -> dict:
    """The command names exactly the controller's actuators; the stimulation is a number in [0, 1], a motor's
    torque a number within the subject file's limit."""
    assert isinstance(cmd, Command) and set(cmd) == set(controller.actuators), cmd
    u = cmd[QUADRICEPS.name]
    assert isinstance(u, float) and not math.isnan(u) and 0.0 <= u <= 1.0, u
    if KNEE_MOTOR.name in cmd:
        torque = cmd[KNEE_MOTOR.name]
        assert isinstance(torque, float) and abs(torque) <= subject.motor.torque_limit_Nm + 1e-9, (torque, subject.motor)
    return dict(cmd)


@pytest.mark.parametrize("name", NAMES)
def test_stimulation_always_in_unit_box(name):
    spec = CONTROLLERS[name]
    rng = np.random.default_rng(1000 + NAMES.index(name))
    dt = 0.01
    for _ in range(DRAWS_OF.get(name, DRAWS)):
        subject = random_subject(rng)
        if not subject.Ta and name in NEED_ACTIVATION:     # (a model without activation dynamics: refused, exit 2)
            with pytest.raises(InputError, match="activation"):
                spec.build(subject, dt, random_settings(spec.keys, rng))
            continue
        settings = random_settings(spec.keys, rng)
        if name == "switching":               # (a band the wrong way round is refused: tests/control/test_switching.py)
            low, high = sorted((settings["to_motor_below"], settings["to_fes_at"]))
            settings["to_motor_below"], settings["to_fes_at"] = low, max(high, low + 0.01)
        c = spec.build(subject, dt, settings)
        assert isinstance(c, Controller)
        assert set(c.estimate_names) <= set(ESTIMATE_UNITS)
        t = float(rng.uniform(0.0, 100.0))
        c.reset(t, random_angle(rng))
        last = {name: 0.0 for name in c.actuators}
        for _ in range(STEPS):
            last = check_command(c.update(t, random_angle(rng), random_reference(rng), random_applied(rng, last)), c,
                                 subject)
            assert len(c.estimates()) == len(c.estimate_names)
            t += dt * float(rng.choice([1.0, 1.0, 1.0, 0.0, 2.0, 30.0]))     # on time, repeated, late, very late


@pytest.mark.parametrize("name", NAMES)
def test_recovers_after_bad_samples(name):
    """Wild samples in a smooth run: the command stays in the box and, once they stop, is finite again and not stuck at 0."""
    spec = CONTROLLERS[name]
    subject = identified_frame(virtual("SCI1" if name in ("switching", "dca") else "P1"))
    c = spec.build(subject, 0.01, {k.name: k.default for k in spec.keys})
    c.reset(0.0, 0.0)
    last = {name: 0.0 for name in c.actuators}
    for k in range(300):
        t = 0.01 * k
        theta = WILD[k % len(WILD)] if 100 <= k < 100 + 3 * len(WILD) and k % 3 == 0 else 0.0
        last = check_command(c.update(t, theta, Reference(0.5), last), c, subject)
    # the shank is held 0.5 rad below the reference: it still asks for stimulation (or motor torque)
    assert last[QUADRICEPS.name] > 0.0 or last.get(KNEE_MOTOR.name, 0.0) > 0.0
