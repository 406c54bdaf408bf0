"""The serial rig through its real drivers against the emulated lab (devices on pseudo-terminals, a plant behind)."""

from __future__ import annotations

import pytest

from fesrun.errors import RigConfigError
from fesrun.io.rigs import load_rig_description
from fesrun.io.subjects import find_virtual_subject, load_subject
from fesrun.rig.emulated_lab import EmulatedLab
from fesrun.rig.kinds import RigInputs
from fesrun.rig.safety import StimulationLimits
from fesrun.rig.serial import check_serial_rig, open_serial_rig


@pytest.fixture
def lab():
    with EmulatedLab(load_subject(find_virtual_subject("P1"))) as emulated:
        yield emulated


# These tests are not about a stalled stream (tests/rig/test_serial_faults.py is, at the default 50 ms) nor about
# the loop's deadline: a pause of the machine of about 100 ms (a loaded 2-core CI host) must not end their runs.
TOLERANT_STALE_MS = 250


@pytest.fixture
def rig_file(lab, tmp_path):
    path = tmp_path / "rig.yaml"
    path.write_text(lab.rig_file(stale_ms=TOLERANT_STALE_MS, late_samples_to_stop=50))
    return path


def test_rig_check_handshakes_reads_the_sensors_and_never_stimulates(lab, rig_file):
    found = check_serial_rig(load_rig_description(rig_file), seconds=0.3)
    assert found.stimulator_mode == "start" and found.samples >= 20
    assert found.board.startswith("protocol 1")
    assert found.knee_deg[0] == pytest.approx(found.knee_deg[1], abs=0.5)   # the relaxed leg, at rest
    with lab.stimulator.lock:
        device = lab.stimulator.device
        assert not [e for _, e in device.log if "stimulating" in e or "InitChannelListMode" in e], device.log


def test_a_run_on_the_serial_rig_stimulates_the_plant_behind_the_emulators(lab, rig_file):
    rig = open_serial_rig(load_rig_description(rig_file),
                          RigInputs(StimulationLimits(max_mA=60.0, slew_mA_per_s=2000.0), seed=1, realtime=True))
    try:
        rig.start(35.0, 400.0)
        before = rig.sensors.read().encoder_counts
        t = 0.0
        for _ in range(150):                            # 1.5 s at 100 Hz, 50 mA
            rig.actuators["quadriceps"].send(50.0)
            t += 0.01
            rig.clock.wait_until(t)
            reading = rig.sensors.read()
        assert reading.encoder_counts < before - 50      # the knee extended (counts fall with extension)
    finally:
        rig.close()
    with lab.stimulator.lock:
        assert not lab.stimulator.device.stimulating     # closing stopped it


@pytest.mark.parametrize("change, message", [
    (lambda t: t.replace("driver: rehastim2", "driver: rehastim9"), r"stimulator\.driver = 'rehastim9' is not one"),
    (lambda t: t.replace("N_per_unit: 0.01", "N_per_unit: 0"), r"N_per_unit = 0: every force would read 0"),
    (lambda t: t.replace("  encoder_counts_per_rev: 4096\n", ""), r"sensors\.encoder_counts_per_rev is missing"),
    (lambda t: t + "ceiling_mA: 200\n", r"ceiling_mA = 200 is outside"),
    (lambda t: t + "motor: {driver: board, torque_constant_Nm_per_A: 0, max_current_A: 8}\n",
     r"motor\.torque_constant_Nm_per_A = 0 is outside"),
    (lambda t: t + "motor: {driver: board, torque_constant_Nm_per_A: 2, max_current_A: 40}\n",
     r"motor\.max_current_A = 40 is outside"),
    (lambda t: t + "motor: {driver: board, torque_constant_Nm_per_A: 2}\n", r"motor\.max_current_A is missing"),
])
def test_a_bad_serial_rig_file_is_refused_at_its_line(lab, tmp_path, change, message):
    path = tmp_path / "rig.yaml"
    path.write_text(change(lab.rig_file()))
    with pytest.raises(RigConfigError, match=rf"{path}:\d+: .*{message}"):
        load_rig_description(path)


def test_a_trial_on_the_emulated_lab_reads_as_simulated(lab, rig_file, tmp_path, p1_subjects):
    """Real drivers, but the board says it is an emulator: the session and the table say SIMULATED."""
    from typer.testing import CliRunner
    from fesrun.cli import app
    from fesrun.io.store import list_sessions, open_session
    subjects = p1_subjects
    protocol = tmp_path / "trial.yaml"
    protocol.write_text("name: short\nsample_rate_Hz: 100\nstimulation: {channel: 1, frequency_Hz: 35, "
                        "pulse_width_us: 400, max_mA: 80}\nsteps:\n  - closed_loop: {name: regulation, duration_s: 1.5, "
                        "set_points: [[0, 0], [0.5, 20]], transient_s: [0.5, 1], ssrms_s: [1, 1.5]}\n")
    result = CliRunner().invoke(app, ["trial", "pd", "P1", "--rig", str(rig_file), "--subjects", str(subjects),
                                      "--results", str(tmp_path / "results"), "--protocol", str(protocol)])
    assert result.exit_code == 0, result.output
    assert "SIMULATED: an emulated rig, not a person" in " ".join(result.output.split())
    (path,) = list_sessions(tmp_path / "results", "P1")
    attrs = open_session(path).attrs
    assert attrs["simulated"] is True and attrs["emulated"] is True and attrs["rig"]["kind"] == "serial"


def test_a_knee_outside_the_rigs_limits_stops_the_run(lab, tmp_path):
    """A rig file's knee limits are a safety layer: stimulating the knee past them stops it, stimulation first."""
    from fesrun.errors import DeviceError
    path = tmp_path / "rig.yaml"
    path.write_text(lab.rig_file() + "knee_limits_deg: [60, 100]\n")
    rig = open_serial_rig(load_rig_description(path),
                          RigInputs(StimulationLimits(max_mA=70.0, slew_mA_per_s=2000.0), seed=1, realtime=True))
    try:
        rig.start(35.0, 400.0)
        t = 0.0
        with pytest.raises(DeviceError, match=r"outside the rig's limits \[60, 100\] deg"):
            for _ in range(300):
                rig.actuators["quadriceps"].send(60.0)
                t += 0.01
                rig.clock.wait_until(t)
                rig.sensors.read()
    finally:
        rig.close()
    with lab.stimulator.lock:
        assert not lab.stimulator.device.stimulating


def test_the_example_rig_file_is_valid():
    from pathlib import Path
    description = load_rig_description(Path(__file__).resolve().parents[2] / "rigs" / "rehastim2.yaml")
    assert description.kind == "serial" and description.stimulator_port == "/dev/ttyUSB0"
    assert description.counts_per_rev == 4096 and description.lever_m == 0.30
    assert description.knee_limits_deg == (-5.0, 120.0) and description.current_resolution_mA == 2.0
    assert description.experimenter_port is None and description.prompt_timeout_s == 300.0
    assert description.motor is None and "knee_motor" not in description.actuators


def test_the_example_hybrid_rig_file_is_valid_and_offers_the_knee_motor():
    from pathlib import Path
    description = load_rig_description(Path(__file__).resolve().parents[2] / "rigs" / "rehastim2-motor.yaml")
    assert description.motor.torque_constant_Nm_per_A == 2.0 and description.motor.max_current_A == 8.0
    assert description.motor.max_torque_Nm == 16.0
    assert set(description.actuators) == {"quadriceps", "knee_motor"}


def test_every_sample_records_the_loops_wall_clock_period(lab, rig_file, tmp_path, p1_subjects):
    """period_ms: NaN for a step's first sample, then the wall-clock time between sample starts (sums to the step);
    wall_s: each start on the monotonic clock, within the run's own span."""
    import math
    import numpy as np
    from fesrun.experiments.trial import prepare_trial, run_trial
    from fesrun.io.store import open_session
    subjects = p1_subjects
    protocol = tmp_path / "trial.yaml"
    protocol.write_text("name: short\nsample_rate_Hz: 100\nstimulation: {channel: 1, frequency_Hz: 35, "
                        "pulse_width_us: 400, max_mA: 80}\nsteps:\n  - closed_loop: {name: regulation, duration_s: 1, "
                        "set_points: [[0, 10]], transient_s: [0, 0.5], ssrms_s: [0.5, 1]}\n")
    prepared = prepare_trial("pd", "P1", protocol, subjects_dir=subjects, results_dir=tmp_path / "results",
                             rig_path=rig_file)
    import time
    before = time.monotonic()
    outcome = run_trial(prepared)
    after = time.monotonic()
    (step,) = open_session(outcome.results_path).steps.values()
    period = step.columns["period_ms"]
    wall = step.columns["wall_s"]
    assert before < wall[0] and wall[-1] < after
    assert np.diff(wall) * 1e3 == pytest.approx(period[1:], abs=0.01)
    assert math.isnan(period[0]) and np.all(period[1:] > 0)
    # the periods add up to the step's own span on the wall clock (its t_s, the rig's wall clock)
    t = step.columns["t_s"]
    assert np.sum(period[1:]) == pytest.approx((t[-1] - t[0]) * 1e3, rel=0.05)
    assert "jitter_p99_ms" in outcome.deadlines
