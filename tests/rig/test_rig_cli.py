"""`fesrun rig check` and `fesrun rig emulate` from the command line, as a researcher runs them."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from typer.testing import CliRunner

from fesrun.cli import app
from fesrun.io.store import open_session
from fesrun.io.subjects import find_virtual_subject, load_subject
from fesrun.rig.emulated_lab import EmulatedLab

REPO = Path(__file__).resolve().parents[2]
PROTOCOL = ("name: fault\nsample_rate_Hz: 100\nstimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, "
            "max_mA: 80}\nsteps:\n  - closed_loop: {name: regulation, duration_s: 6, set_points: [[0, 20]], "
            "transient_s: [0, 1], ssrms_s: [1, 6]}\n")


def fesrun(*args, **kwargs):
    return subprocess.Popen([sys.executable, "-m", "fesrun", *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "COLUMNS": "200"}, **kwargs)


def test_rig_check_on_the_command_line_handshakes_reads_and_sends_no_stimulation(tmp_path):
    with EmulatedLab(load_subject(find_virtual_subject("P1"))) as lab:
        (tmp_path / "rig.yaml").write_text(lab.rig_file())
        result = CliRunner().invoke(app, ["rig", "check", str(tmp_path / "rig.yaml"), "--seconds", "0.5"])
        with lab.stimulator.lock:
            log = list(lab.stimulator.device.log)
    assert result.exit_code == 0, result.output
    assert "ok" in result.output and "stimulator in start mode" in result.output and "samples in 0.5 s" in result.output
    assert any(what.startswith("InitAck") for _, what in log)                  # the handshake
    assert not any(what.startswith(("InitChannelListMode", "stimulating", "single pulse")) for _, what in log), log


def test_rig_emulate_injects_its_fault_into_a_trial_run_from_another_process(tmp_path, p1_subjects):
    """`rig emulate --fault emergency-switch` in one process, `fesrun trial` in another: the trial stops."""
    subjects = p1_subjects
    (tmp_path / "fault.yaml").write_text(PROTOCOL)
    rig_file = tmp_path / "rig.yaml"
    emulator = fesrun("rig", "emulate", "--plant", str(find_virtual_subject("P1")), "--rig-file", str(rig_file),
                      "--fault", "emergency-switch", "--fault-after", "1", "--seconds", "60")
    try:
        deadline = time.monotonic() + 30
        while not rig_file.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert rig_file.exists(), emulator.stderr.read() if emulator.poll() is not None else "no rig file"
        trial = fesrun("trial", "pd", "P1", "--rig", str(rig_file), "--protocol", str(tmp_path / "fault.yaml"),
                       "--subjects", str(subjects), "--results", str(tmp_path / "results"))
        out, err = trial.communicate(timeout=60)
    finally:
        emulator.terminate()
        emulated_out, _ = emulator.communicate(timeout=10)
    assert trial.returncode == 1, out + err
    assert "emergency switch" in err and "stimulation is off" in err
    assert "fault injected: emergency-switch" in emulated_out
    sessions = list((tmp_path / "results" / "P1").glob("*.h5"))
    session = open_session(sessions[0])
    assert session.attrs["status"] == "aborted" and "emergency switch" in session.attrs["abort_reason"]
    assert session.attrs["simulated"] and session.attrs["emulated"]


def test_rig_emulate_refuses_an_unknown_fault():
    result = CliRunner().invoke(app, ["rig", "emulate", "--plant", str(find_virtual_subject("P1")),
                                      "--fault", "gremlins", "--seconds", "0.1"])
    assert result.exit_code == 2 and "gremlins" in result.output and "electrode-error" in result.output


def test_sigterm_or_ctrl_c_to_a_trial_on_a_serial_rig_stops_stimulation_and_the_device_confirms_it(tmp_path,
                                                                                                 p1_subjects):
    """A `fesrun trial` process on the emulated rig is sent SIGTERM, then another SIGINT, while it stimulates:
    the device receives StopChannelListMode and stops before the process ends; the session says why."""
    import signal
    (tmp_path / "fault.yaml").write_text(PROTOCOL)
    for sig, words in ((signal.SIGTERM, "SIGTERM"), (signal.SIGINT, "Ctrl-C")):
        results = tmp_path / f"results-{sig.name}"
        with EmulatedLab(load_subject(find_virtual_subject("P1"))) as lab:
            (tmp_path / "rig.yaml").write_text(lab.rig_file())
            trial = fesrun("trial", "pd", "P1", "--rig", str(tmp_path / "rig.yaml"), "--protocol",
                           str(tmp_path / "fault.yaml"), "--subjects", str(p1_subjects), "--results", str(results))
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:
                with lab.stimulator.lock:
                    if lab.stimulator.device.stimulating:
                        break
                time.sleep(0.01)
            time.sleep(0.3)
            trial.send_signal(sig)
            out, err = trial.communicate(timeout=30)
            with lab.stimulator.lock:
                log, still_on = list(lab.stimulator.device.log), lab.stimulator.device.stimulating
        assert trial.returncode == 1, out + err
        assert not still_on
        assert any(what == "StopChannelListMode received" for _, what in log), log       # the host's own stop
        session = open_session(next((results / "P1").glob("*.h5")))
        assert session.attrs["status"] == "aborted" and words in session.attrs["abort_reason"]
