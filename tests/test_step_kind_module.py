"""A step kind is one module: a kind written only in this test runs through every part of fesrun.

The kind (``hold_test``: the arm locked at an angle, one train at a fixed current; its fit is the
train's mean torque) is registered with one entry in the registry and nothing else changes:
``fesrun protocol kinds`` and ``protocol check`` know it, ``fesrun identify`` runs and fits it,
the session file holds its samples and fit, ``fesrun refit`` fits it again from the file, and
``fesrun report figures`` draws its figure.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from matplotlib.image import imread
from typer.testing import CliRunner

from fesrun.analysis.plotting import DPI, WIDTH_IN
from fesrun.cli import app
from fesrun.identify.result import FitResult
from fesrun.io.store import list_sessions, open_session
from fesrun.io.subjects import find_virtual_subject
from fesrun.protocol.kinds import KNEE_RANGE, StepFigure, StepKind, duration_key, fail
from fesrun.protocol.registry import STEP_KINDS
from fesrun.settings import Key

HEIGHT_IN = 3.0


def compile_plan(p, b, ctx, dry):
    lock = math.radians(p["knee_deg"])
    b.add(1.0, "settle", 0.0, lock)
    b.add(p["hold_s"], "train", p["current_mA"], lock, 0)
    return {"lock_deg": p["knee_deg"]}


def check(doc, where, p):
    if p["hold_s"] < 0.5:
        fail(doc, where, "hold_s", f"hold_s = {p['hold_s']:g} is too short to average (at least 0.5 s)")


def fit(ident, step):
    train = step.mask("train")
    torque = step.torque_Nm[train]
    mean = float(np.mean(torque))
    result = FitResult("hold_torque", {"hold_torque_Nm": mean}, float(np.std(torque)), "N m", "mean of the train")
    return [ident.accept(result, step)]


def figure(fig, session, step):
    ax = fig.add_subplot()
    ax.plot(step.columns["t_s"], step.columns["torque_Nm"])
    ax.set_xlabel("time (s)")
    return True


HOLD = StepKind(
    name="hold_test", source="a test", summary="arm locked, one train at a fixed current (defined in a test)",
    keys=(Key("knee_deg", "number", default=40.0, help="locked knee angle, deg", **KNEE_RANGE),
          Key("current_mA", "number", default=40.0, lo=0.0, hi=130.0, help="train current, mA"),
          duration_key("hold_s", 2.0, "length of the train, s")),
    phases=("settle", "train"), compile=compile_plan, check=check, provides=frozenset({"hold"}), fit=fit,
    figures=(StepFigure("hold-test", HEIGHT_IN, figure),))

PROTOCOL = """\
name: hold-test
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
steps:
  - hold_test: {knee_deg: 50, current_mA: 45, hold_s: 3}
  - rest: {duration_s: 1}
"""


@pytest.fixture
def registered(monkeypatch):
    monkeypatch.setitem(STEP_KINDS, HOLD.name, HOLD)      # the one entry a new kind needs


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def test_a_kind_defined_in_a_test_runs_through_check_run_store_refit_and_figures(registered, tmp_path):
    protocol = tmp_path / "hold.yaml"
    protocol.write_text(PROTOCOL)
    kinds = invoke("protocol", "kinds", "hold_test")
    assert kinds.exit_code == 0 and "hold_s" in kinds.output, kinds.output
    checked = invoke("protocol", "check", protocol)
    assert checked.exit_code == 0, checked.output
    assert "hold_test" in checked.output and "a test" in checked.output
    bad = tmp_path / "bad.yaml"
    bad.write_text(PROTOCOL.replace("hold_s: 3", "hold_s: 0.2"))
    refused = invoke("protocol", "check", bad)
    assert refused.exit_code == 2 and "bad.yaml:5" in refused.output and "too short" in refused.output

    subjects, results = tmp_path / "subjects", tmp_path / "results"
    run = invoke("identify", "H1", "--protocol", protocol, "--plant", find_virtual_subject("P1"), "--seed", 4,
                 "--subjects", subjects, "--results", results)
    assert run.exit_code == 0, run.output
    (path,) = list_sessions(results, "H1")
    session = open_session(path)
    step = session.steps["01_hold_test"]
    assert step.attrs["kind"] == "hold_test" and step.attrs["status"] == "complete"
    assert list(step.attrs["phase_names"]) == ["settle", "train"] and step.attrs["notes"]["lock_deg"] == 50
    # the plan ran on the rig: 1 s settle + 3 s train at 45 mA (the clamp's slew ramp aside), arm at 50 deg
    cols = step.columns
    train = cols["phase"] == 1
    assert cols["t_s"].size == 400 and train.sum() == 300
    assert np.all(cols["command_mA"][train] == 45.0) and np.all(cols["applied_mA"][train][5:] == 45.0)
    assert np.all(cols["lock_knee_deg"] == pytest.approx(50.0))
    # its fit is in the file, and equals the mean train torque recomputed from the raw load-cell force
    lever = session.attrs["calibration"]["lever_m"]
    expected = float(np.mean(cols["force_N"][train] * lever))
    fitted = session.fits["pass1_hold_torque"]["params"]["hold_torque_Nm"]
    assert fitted == pytest.approx(expected, rel=1e-9)
    assert fitted > 5.0                          # 45 mA at 50 deg: the quadriceps pulls

    (tmp_path / "refit").mkdir()                 # refit writes into the person's file, which must exist
    (tmp_path / "refit" / "H1.yaml").write_text("id: H1\nstimulation: {max_mA: 80}\n")
    again = invoke("refit", path, "--subjects", tmp_path / "refit")
    assert again.exit_code == 0, again.output
    # the refit fits the recorded samples again, to the same value (the table shows 4 significant digits)
    row = next(line for line in again.output.splitlines() if "hold_torque_Nm" in line)
    assert f"{fitted:.4g}" in row.split()

    figures = invoke("report", "figures", "H1", "--results", results)
    assert figures.exit_code == 0, figures.output
    png = results / "H1" / "figures" / f"{path.stem}_hold-test.png"
    assert png.is_file() and png.with_suffix(".pdf").is_file()
    assert imread(png).shape[:2] == (round(HEIGHT_IN * DPI), round(WIDTH_IN * DPI))


def test_without_its_registry_entry_the_kind_is_unknown(tmp_path):
    protocol = tmp_path / "hold.yaml"
    protocol.write_text(PROTOCOL)
    result = invoke("protocol", "check", protocol)
    assert result.exit_code == 2 and "unknown step kind 'hold_test'" in result.output
