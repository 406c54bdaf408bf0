"""End-to-end identification on the simulator: the fitted model must recover the plant.

The plant is a virtual participant (the source's tables) or one drawn at random around it; the
rig adds realistic noise (0.5 N load cell, 4096-count encoder, 1 mA current steps). Tolerances
are the issue's: T_a, T_f, T_r, mu_min within 5 %; alpha within 10 %; threshold and saturation
within 1 mA; torque-length within 3 % of the peak over 0-90 deg; the relaxed leg's static torque
within 0.5 N m over 5-75 deg; predicted pendulum and sinusoid responses within 2 deg RMS.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fesrun.models import FatigueParams
from fesrun.models.knee import torque_length
from fesrun.protocol.schema import builtin_protocol
from fesrun.experiments.identify import prepare_identify, run_identify
from fesrun.io.subjects import find_virtual_subject, load_subject, save_subject
from fesrun.models.subject import Stimulation
from fesrun.analysis.plant_comparison import recovery_failures

VIRTUAL = ["P1", "P2", "P3", "SCI1"]


def identify(plant_path, protocol, tmp_path, seed):
    prepared = prepare_identify("S", protocol_path=protocol, plant_path=plant_path, seed=seed,
                                subjects_dir=tmp_path / "subjects", results_dir=tmp_path / "results")
    return run_identify(prepared)


def check_recovery(identified, plant):
    failures = recovery_failures(identified, plant)
    assert not failures, "; ".join(failures)


@pytest.mark.parametrize("name", VIRTUAL)
def test_virtual_participants_are_recovered_with_the_builtin_protocol(name, identified):
    plant_path = find_virtual_subject(name)
    outcome = identified(name)          # the built-in protocol, seed 11 (tests/conftest.py)
    check_recovery(outcome.subject, load_subject(plant_path))
    assert outcome.subject_path.is_file()
    written = load_subject(outcome.subject_path)          # the file holds the fit, to 7 digits
    for name in written.knee.names()[:-1]:
        assert getattr(written.knee, name) == pytest.approx(getattr(outcome.subject.knee, name), rel=1e-6, abs=1e-12)


def perturbed(plant, rng):
    """Draw a participant around ``plant``: every fitted value scaled by 0.85-1.15 (recruitment shifted)."""
    k = plant.knee
    scale = lambda: float(rng.uniform(0.85, 1.15))  # noqa: E731
    shape = lambda: float(rng.uniform(0.95, 1.05))  # noqa: E731
    strength = scale()    # one factor for the torque-length curve, so that it keeps its shape
    knee = replace(k, alpha=k.alpha * scale(), beta=k.beta * scale(), d1=k.d1 * scale(), d2=k.d2 * scale(),
                   c0=k.c0 * strength * shape(), c1=k.c1 * strength * shape(), c2=k.c2 * strength * shape(),
                   c3=k.c3 * scale())
    s = plant.stimulation
    threshold = float(np.clip(s.threshold_mA + rng.uniform(-3.0, 3.0), 21.0, 42.0))
    # keep saturation below the ramp's last amplitude (80 mA), so the plateau is seen
    saturation = float(np.clip(s.saturation_mA + rng.uniform(-6.0, 2.0), threshold + 25.0, 78.0))
    f = plant.fatigue
    fatigue = FatigueParams(T_f=f.T_f * scale(), T_r=f.T_r * scale(), mu_min=float(np.clip(f.mu_min * scale(), 0, 0.9)))
    drawn = replace(plant, id=f"{plant.id}-random", knee=knee, Ta=plant.Ta * scale(), fatigue=fatigue,
                    stimulation=Stimulation(threshold_mA=threshold, saturation_mA=saturation,
                                            frequency_Hz=s.frequency_Hz, pulse_width_us=s.pulse_width_us,
                                            max_mA=s.max_mA))
    phi = np.radians(np.linspace(0.0, 85.0, 50))     # (Table 2.1's P1 itself goes negative near 90 deg)
    assert np.all(torque_length(phi, drawn.knee) > 0), "drew a participant with negative muscle torque"
    return drawn


@pytest.mark.parametrize("name, seed", [("P1", 101), ("P2", 102), ("P3", 103), ("SCI1", 104), ("P1", 105),
                                        ("SCI1", 106)])
def test_random_participants_are_recovered_with_the_short_protocol(name, seed, tmp_path):
    rng = np.random.default_rng(seed)
    plant = perturbed(load_subject(find_virtual_subject(name)), rng)
    plant_path = save_subject(plant, tmp_path / "plant.yaml")
    outcome = identify(plant_path, builtin_protocol("demo"), tmp_path, seed=seed)
    check_recovery(outcome.subject, plant)


def test_split_fatigue_fits_are_biased_and_the_ode_fit_is_not(tmp_path):
    """ERRATA 'Fatigue identification': the source's split fits misestimate T_f and T_r."""
    plant_path = find_virtual_subject("P1")
    outcome = identify(plant_path, builtin_protocol("demo"), tmp_path, seed=5)
    true = load_subject(plant_path).fatigue
    split = outcome.alternatives["fatigue"].params
    ode = outcome.subject.fatigue
    assert abs(ode.T_f - true.T_f) / true.T_f < 0.05 and abs(ode.T_r - true.T_r) / true.T_r < 0.05
    # the split fits assume mu = 1 at the fatigue phase and no fatigue during recovery: both wrong
    assert abs(split["mu_min"] - true.mu_min) > 0.05
    assert abs(split["T_f"] - true.T_f) / true.T_f > 0.05 or abs(split["T_r"] - true.T_r) / true.T_r > 0.05


@pytest.mark.parametrize("name", ["P2", "SCI1"])
def test_recovery_holds_on_a_noisier_coarser_rig(name, tmp_path):
    """3x the load-cell noise and a RehaStim2-like 2 mA current step (hardware/rehastim2-sciencemode2.md)."""
    rig = tmp_path / "rig.yaml"
    rig.write_text("kind: sim\nload_cell_noise_N: 1.5\ncurrent_resolution_mA: 2\n")
    plant_path = find_virtual_subject(name)
    prepared = prepare_identify("S", protocol_path=builtin_protocol("demo"), plant_path=plant_path, seed=21,
                                subjects_dir=tmp_path / "subjects", results_dir=tmp_path / "results", rig_path=rig)
    outcome = run_identify(prepared)
    check_recovery(outcome.subject, load_subject(plant_path))
