"""``fesrun trial`` and ``fesrun controller`` through typer's CliRunner.

Bad input exits 2 with a clear message before anything is stimulated (no results file); good input
runs and ``--json`` prints the metrics the issue names. The subject here is the plant file with
its parameters perturbed and ``theta_eq`` at its rest, standing in for an identified subject.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fesrun.cli import app
from fesrun.models.leg import LegParams, rhs
from fesrun.protocol.schema import builtin_protocol
from fesrun.rig.sim import SimPlant
from fesrun.io.store import open_session
from fesrun.io.subjects import find_virtual_subject, load_subject, save_subject

runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def flat(text: str) -> str:
    return " ".join(text.split())


@pytest.fixture()
def folders(tmp_path):
    """A subjects folder with a fitted-like P1 (10 % off the plant, theta = 0 at rest) and a results folder."""
    plant = load_subject(find_virtual_subject("P1"))
    k = plant.knee
    knee = replace(k, theta_eq=math.pi / 2 - SimPlant(plant).rest_angle(), c0=0.9 * k.c0, c1=1.1 * k.c1,
                   d2=1.1 * k.d2)
    subject = replace(plant, knee=knee, Ta=1.1 * plant.Ta)
    save_subject(subject, tmp_path / "subjects" / "P1.yaml")
    return tmp_path / "subjects", tmp_path / "results"


def run(folders, *args):
    subjects, results = folders
    if args[0] == "controller":                  # shows only: no results folder
        return invoke(*args, "--subjects", subjects)
    return invoke(*args, "--subjects", subjects, "--results", results)


def assert_refused(result, folders, contains: str):
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    assert contains in flat(result.output), result.output
    assert not folders[1].exists() or not any(folders[1].rglob("*.h5")), "nothing may run on bad input"


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


REGULATION = builtin_protocol("regulation-40").read_text(encoding="utf-8")


def test_bad_input_is_refused_before_anything_runs(folders, tmp_path):
    cases = [
        (("trial", "bogus", "P1"), "unknown controller 'bogus'"),
        (("trial", "nmpc", "P9"), "no subject file; identify the participant first"),
        (("trial", "nmpc", "P1", "--set", "horizon=1"), "nmpc has no setting 'horizon'"),
        (("trial", "nmpc", "P1", "--set", "iterations=0"), "iterations = 0 is outside [1, 200]"),
        (("trial", "nmpc", "P1", "--set", "formulation=grampc"), "is not one of fatigue, chapter4"),
        (("trial", "pd", "P1", "--set", "kp"), "expected KEY=VALUE"),
        (("trial", "nmpc", "P1", "--protocol", builtin_protocol("demo")), "is an identification step"),
    ]
    for args, message in cases:
        assert_refused(run(folders, *args), folders, message)
    bad_section = write(tmp_path, "bad.yaml", REGULATION + "controller:\n  nmpc: {horizon_s: 0.5, q: 3}\n")
    result = run(folders, "trial", "nmpc", "P1", "--protocol", bad_section)
    assert_refused(result, folders, f"{bad_section}:")
    assert "unknown key controller.nmpc.q" in flat(result.output)
    unknown = write(tmp_path, "unknown.yaml", REGULATION + "controller:\n  mpc: {}\n")
    assert_refused(run(folders, "trial", "pd", "P1", "--protocol", unknown), folders, "controller.mpc: unknown controller")
    no_ref = write(tmp_path, "noref.yaml", REGULATION.replace("set_points: [[0, 0], [5, 40]]", ""))
    assert_refused(run(folders, "trial", "pd", "P1", "--protocol", no_ref), folders, "needs exactly one reference")
    backwards = write(tmp_path, "back.yaml", REGULATION.replace("[[0, 0], [5, 40]]", "[[5, 40], [2, 0]]"))
    assert_refused(run(folders, "trial", "pd", "P1", "--protocol", backwards), folders, "times must increase")
    other_train = write(tmp_path, "train.yaml", REGULATION.replace("pulse_width_us: 400", "pulse_width_us: 300"))
    assert_refused(run(folders, "trial", "pd", "P1", "--protocol", other_train), folders,
                   "its parameters hold only for that pulse train")
    # a trial protocol given to identify
    assert_refused(run(folders, "identify", "P1", "--protocol", builtin_protocol("regulation-40")), folders,
                   "closed_loop is a trial step")


def test_nmpc_needs_a_fatigue_model_for_its_default_formulation(folders):
    path = folders[0] / "P1.yaml"
    subject = replace(load_subject(path), fatigue=None)
    save_subject(subject, path)
    assert_refused(run(folders, "trial", "nmpc", "P1"), folders, "--set formulation=chapter4")


def test_trial_json_holds_the_metrics(folders):
    result = run(folders, "trial", "nmpc", "P1", "--json", "--seed", "5")
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    for key in ("rms_deg", "ssrms_deg", "rms_current_mA", "results_file", "transient_rms_deg", "final_fitness"):
        assert key in data
    assert set(data["solve_ms"]) >= {"median", "p99", "max"}
    assert Path(data["results_file"]).is_file()
    assert data["ssrms_deg"] < 1.0 and data["settings"]["formulation"] == "fatigue"
    # the human-readable form prints the table and the session file
    text = run(folders, "trial", "pd", "P1", "--seed", "5")
    assert text.exit_code == 0, text.output
    assert "steady-state RMS error" in flat(text.output) and "session file" in text.output


def test_subject_file_gains_and_set_override_the_defaults(folders):
    path = folders[0] / "P1.yaml"
    save_subject(replace(load_subject(path), control={"pd": {"kp": 2.5}}), path)
    shown = json.loads(run(folders, "controller", "show", "pd", "P1", "--json", "--set", "kd=0.7").stdout)
    assert shown["settings"]["kp"] == 2.5 and shown["settings_source"]["kp"] == "subject file"
    assert shown["settings"]["kd"] == 0.7 and shown["settings_source"]["kd"] == "--set"
    save_subject(replace(load_subject(path), control={"pd": {"kpp": 2.5}}), path)
    assert_refused(run(folders, "trial", "pd", "P1"), folders, "unknown key control.pd.kpp")


def test_controller_show_nmpc_gives_a_consistent_linearisation(folders):
    result = run(folders, "controller", "show", "nmpc", "P1", "--at-deg", "40", "--json",
                 "--set", "formulation=chapter4")
    assert result.exit_code == 0, result.output
    lin = json.loads(result.stdout)["linearization"]
    A, B, Q, R, P = (np.array(lin[k]) for k in ("A", "B", "Q", "R", "P"))
    # P solves eq. 4.12
    residual = P @ A + A.T @ P - P @ B @ np.linalg.solve(R, B.T) @ P + Q
    assert np.abs(residual).max() < 1e-8 * np.abs(P).max()
    # x_des is an equilibrium of the subject's own model, and A is its Jacobian there (eq. 4.13),
    # checked by finite differences of fesrun.models.leg.rhs (fitness fixed at 1)
    subject = load_subject(folders[0] / "P1.yaml")
    params = LegParams(subject.knee, subject.Ta, None)
    x = np.array(lin["x_des"] + [1.0])
    u = lin["u_des"]
    assert np.abs(rhs(0, x, u, params)[:3]).max() < 1e-9
    assert x[0] == pytest.approx(math.radians(40))
    eps = 1e-6
    for j in range(3):
        dx = np.zeros(4)
        dx[j] = eps
        column = (rhs(0, x + dx, u, params) - rhs(0, x - dx, u, params))[:3] / (2 * eps)
        assert column == pytest.approx(A[:, j], rel=1e-5, abs=1e-6)
    # the LQR of the linearisation is stable
    assert all(re < 0 for re, _ in lin["poles"])
    text = run(folders, "controller", "show", "nmpc", "P1")
    assert text.exit_code == 0 and "closed-loop poles" in flat(text.output) and "P =" in text.output


def test_controller_settings_lists_every_controller():
    result = invoke("controller", "settings")
    assert result.exit_code == 0
    for name in ("pd", "pid", "fc", "nmpc", "formulation", "offset_free", "kp"):
        assert name in result.output


def test_ctrl_c_mid_trial_stops_stimulation_and_keeps_the_samples(folders, monkeypatch):
    from fesrun.control import pid

    calls = {"n": 0}
    original = pid.PIDController.update

    def interrupted(self, *args):
        calls["n"] += 1
        if calls["n"] == 800:
            raise KeyboardInterrupt
        return original(self, *args)

    monkeypatch.setattr(pid.PIDController, "update", interrupted)
    result = run(folders, "trial", "pd", "P1", "--seed", "1")
    assert result.exit_code == 1, result.output
    assert "stopped by Ctrl-C; stimulation is off" in flat(result.output)
    files = list(folders[1].rglob("*_trial-pd.h5"))
    assert len(files) == 1
    session = open_session(files[0])
    assert session.attrs["status"] == "aborted"
    step = session.steps["01_regulation"]
    assert step.columns["t_s"].size == 799 and step.columns["applied_mA"].max() > 0


def test_a_realtime_nmpc_trial_keeps_its_deadlines(folders, tmp_path):
    """Nothing slow (compilation, the first Riccati solution) may fall into the paced loop."""
    short = write(tmp_path, "short.yaml", REGULATION.replace("duration_s: 30", "duration_s: 1.5")
                  .replace("[[0, 0], [5, 40]]", "[[0, 0], [0.5, 40]]").replace("transient_s: [5, 10]", "")
                  .replace("ssrms_s: [10, 30]", ""))
    result = run(folders, "trial", "nmpc", "P1", "--protocol", short, "--realtime", "--json")
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    # the whole per-sample work of the controller (estimators, equilibrium, terminal weight, solve)
    assert out["control_ms"]["max"] < 10.0, out["control_ms"]
    assert out["deadlines"]["missed"] == 0, out["deadlines"]
    # recomputed from the file's own columns: every sample started on time, no update took 10 ms
    (path,) = folders[1].rglob("*_trial-nmpc.h5")
    step = open_session(path).steps["01_regulation"]
    assert np.all(step.columns["late_ms"] == 0.0)
    assert float(np.max(step.columns["control_ms"])) == pytest.approx(out["control_ms"]["max"], rel=1e-6)
    assert step.columns["control_ms"].size == 150


def test_a_controller_that_drives_an_actuator_the_rig_lacks_is_refused(folders):
    """A controller declares what it drives; a rig file without a knee motor: exit 2, nothing runs."""
    rig = Path(__file__).resolve().parents[1] / "rigs" / "rehastim2.yaml"
    result = run(folders, "trial", "dca", "P1", "--seed", "1", "--rig", str(rig))
    assert_refused(result, folders, f"the dca controller drives knee_motor, which {rig} doesn't have (it has: "
                                    f"quadriceps)")
