"""``fesrun report``: collecting metrics, pairing by subject and leg, the paired test, tables and exports."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fesrun.cli import app
from fesrun.protocol.schema import builtin_protocol
from fesrun.analysis.report import collect_sessions, pair, read_table
from fesrun.rig.sim import SimPlant
from fesrun.io.store import open_session
from fesrun.io.subjects import find_virtual_subject, load_subject, save_subject
from fesrun.experiments.trial import prepare_trial, run_trial

TABLES = Path(__file__).parent / "data" / "tables"
runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def flat(text: str) -> str:
    return " ".join(text.split())


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_the_source_table_3_2_gives_the_published_conclusion():
    result = invoke("report", "stats", "--table", TABLES / "table_3_2.csv", "--compare", "FC,PD",
                    "--metric", "ssrms_deg", "--json")
    assert result.exit_code == 0, result.output
    d = json.loads(result.stdout)
    assert d["test"] == "wilcoxon"                      # PD is not normal per the source: its test
    assert d["statistic"] == {"name": "W", "value": 0} and d["n"] == 6 and d["critical_value"] == 0
    assert d["p"] == pytest.approx(0.03125) and d["significant"] is True
    assert d["wilcoxon"]["W"] == 0 and d["wilcoxon"]["p"] == d["p"] and d["t_test"] is None
    # FC's mean and SD as printed (3.82, 0.758); PD's printed mean 6.73 does not follow from its rows,
    # which give 6.44 (the SD, 1.68 printed, is 1.70 from the rows)
    assert d["mean"]["FC"] == pytest.approx(3.82, abs=0.006) and d["sd"]["FC"] == pytest.approx(0.758, abs=0.001)
    pd_rows = [5.25, 5.25, 8.49, 5.08, 8.92, 5.65]
    assert d["mean"]["PD"] == pytest.approx(np.mean(pd_rows)) and d["sd"]["PD"] == pytest.approx(np.std(pd_rows, ddof=1))
    text = invoke("report", "stats", "--table", TABLES / "table_3_2.csv", "--compare", "FC,PD", "--metric", "ssrms_deg")
    assert "W = 0, p = 0.03125 (exact), n = 6" in flat(text.output) and "significant" in text.output


def test_the_source_table_3_5_is_not_significant():
    d = json.loads(invoke("report", "stats", "--table", TABLES / "table_3_5.csv", "--compare", "FC,PD",
                          "--metric", "final_fitness", "--json", "--test", "wilcoxon").stdout)
    assert d["statistic"] == {"name": "W", "value": 9} and d["n"] == 6 and d["significant"] is False
    assert d["p"] == pytest.approx(0.84375)
    assert d["mean"]["PD"] == pytest.approx(0.646, abs=0.001)          # ERRATA: printed 0.605


def test_repeated_trials_are_averaged_per_subject_and_leg(tmp_path):
    table = write(tmp_path, "t.csv", "# five trials per leg in the source; here two or three\n"
                  "subject,leg,condition,ssrms_deg\n"
                  "1,RL,A,1.0\n1,RL,A,3.0\n1,RL,B,5.0\n1,LL,A,2.0\n1,LL,B,4.0\n1,LL,B,6.0\n1,LL,B,8.0\n"
                  "2,RL,A,1.5\n2,RL,B,2.5\n3,RL,A,9.0\n")
    paired = pair(read_table(table), ("A", "B"), "ssrms_deg")
    assert paired.units == [("1", "LL"), ("1", "RL"), ("2", "RL")]
    assert paired.values.tolist() == [[2.0, 6.0], [2.0, 5.0], [1.5, 2.5]]
    assert paired.trials.tolist() == [[1, 3], [2, 1], [1, 1]]
    assert any("subject 3 RL has only A" in note for note in paired.notes)


@pytest.mark.parametrize("text, args, message", [
    ("subject,cond,x\n1,A,2\n", ("--compare", "A,B", "--metric", "x"), "missing column(s) condition"),
    ("subject,condition\n1,A\n", ("--compare", "A,B", "--metric", "x"), "no metric columns"),
    ("subject,condition,x\n1,A,2\n1,B,3\n", ("--compare", "A,C", "--metric", "x"), "unknown condition 'C'"),
    ("subject,condition,x\n1,A,2\n1,B,3\n", ("--compare", "A,B", "--metric", "y"), "unknown metric 'y'"),
    ("subject,condition,x\n1,A,2\n1,B,3\n", ("--compare", "A,B", "--metric", "x"), "1 pair(s) of A and B"),
    ("subject,condition,x\n1,A,2\n1,B,oops\n", ("--compare", "A,B", "--metric", "x"), ":3: x = 'oops' is not a number"),
    ("subject,condition,x\n1,A,2\n", ("--compare", "A", "--metric", "x"), "needs two different conditions"),
    ("subject,condition,x\n1,A,2\n", ("--compare", "A,B", "--metric", "x", "--test", "z"), "--test 'z'"),
])
def test_bad_tables_exit_2(tmp_path, text, args, message):
    table = write(tmp_path, "bad.csv", text)
    result = invoke("report", "stats", "--table", table, *args)
    assert result.exit_code == 2, result.output
    assert message in flat(result.output) and "Traceback" not in result.output


def test_missing_table_and_results_folder_exit_2(tmp_path):
    assert invoke("report", "stats", "--table", tmp_path / "none.csv", "--compare", "A,B", "--metric", "x").exit_code == 2
    result = invoke("report", "stats", "--results", tmp_path / "none", "--compare", "A,B", "--metric", "x")
    assert result.exit_code == 2 and "no such folder" in flat(result.output)


@pytest.fixture(scope="module")
def trials(tmp_path_factory):
    """Short regulation trials: subjects S1, S2 (fitted-like models of P1 and P2), two legs each, nmpc and pd.

    The left leg is another leg: its plant's muscle is 8 % weaker and its quadriceps' threshold 2 mA
    higher, and every trial has its own sensor-noise seed.
    """
    root = tmp_path_factory.mktemp("report")
    protocol = root / "short.yaml"
    protocol.write_text(builtin_protocol("regulation-40").read_text().replace("duration_s: 30", "duration_s: 12")
                        .replace("ssrms_s: [10, 30]", "ssrms_s: [10, 12]"), encoding="utf-8")
    seed = 0
    for sid, plant_name in (("S1", "P1"), ("S2", "P2")):
        plant = load_subject(find_virtual_subject(plant_name))
        knee = replace(plant.knee, theta_eq=math.pi / 2 - SimPlant(plant).rest_angle(), c0=0.9 * plant.knee.c0)
        save_subject(replace(plant, id=sid, knee=knee), root / "subjects" / f"{sid}.yaml")
        k, stim = plant.knee, plant.stimulation
        left = replace(plant, knee=replace(k, c0=0.92 * k.c0, c1=0.92 * k.c1, c2=0.92 * k.c2),
                       stimulation=replace(stim, threshold_mA=stim.threshold_mA + 2.0))
        save_subject(left, root / "plants" / f"{sid}-LL.yaml")
        plants = {"RL": find_virtual_subject(plant_name), "LL": root / "plants" / f"{sid}-LL.yaml"}
        for leg in ("RL", "LL"):
            for controller in ("nmpc", "pd"):
                seed += 1
                prepared = prepare_trial(controller, sid, protocol, plant_path=plants[leg], seed=seed,
                                         subjects_dir=root / "subjects", results_dir=root / "results", leg=leg)
                run_trial(prepared)
    return root


def test_stats_over_results_files(trials):
    rows, notes = collect_sessions(trials / "results")
    assert len(rows) == 8 and not notes
    assert {(r.subject, r.leg, r.condition) for r in rows} == {(s, leg, c) for s in ("S1", "S2")
                                                               for leg in ("RL", "LL") for c in ("nmpc", "pd")}
    result = invoke("report", "stats", "--results", trials / "results", "--compare", "nmpc,pd", "--metric",
                    "ssrms_deg", "--json", "--csv", trials / "out.csv")
    assert result.exit_code == 0, result.output
    d = json.loads(result.stdout)
    w = d["wilcoxon"]
    assert w["n"] == 4 and w["W"] == 0                 # the NMPC beats PD on every leg
    assert w["p"] == pytest.approx(0.125)              # exact two-sided, n = 4: 2/16
    # the top level is the test used, with its own statistic, recomputed here from the four pairs
    from scipy import stats as st
    nmpc, pd_ = [u["nmpc"] for u in d["units"]], [u["pd"] for u in d["units"]]
    both_normal = st.shapiro(nmpc).pvalue > 0.05 and st.shapiro(pd_).pvalue > 0.05   # section 3.5's rule
    assert d["test"] == ("t" if both_normal else "wilcoxon")
    diffs = [a - b for a, b in zip(nmpc, pd_)]
    assert [u["difference"] for u in d["units"]] == pytest.approx(diffs)
    if d["test"] == "t":
        ref = st.ttest_rel(nmpc, pd_)
        assert d["statistic"]["name"] == "t" and d["statistic"]["value"] == pytest.approx(ref.statistic)
        assert d["p"] == pytest.approx(ref.pvalue) and d["t_test"]["df"] == 3
    else:
        assert d["statistic"] == {"name": "W", "value": 0} and d["p"] == pytest.approx(0.125)
    assert all(x < 0 for x in diffs)
    # the values are the files' own metrics
    by_unit = {(u["subject"], u["leg"]): u for u in d["units"]}
    for r in rows:
        assert by_unit[(r.subject, r.leg)][r.condition] == pytest.approx(r.metrics["ssrms_deg"])
    with open(trials / "out.csv", newline="") as f:
        table = list(csv.reader(f))
    assert table[0][:4] == ["subject", "leg", "nmpc_ssrms_deg", "pd_ssrms_deg"] and table[-2][0] == "mean"


def test_export_to_mat_and_csv_holds_the_columns(trials):
    from scipy.io import loadmat
    result = invoke("report", "export", "S1", "--format", "mat", "--results", trials / "results")
    assert result.exit_code == 0, result.output
    mats = sorted((trials / "results" / "S1" / "export").glob("*.mat"))
    assert len(mats) == 4
    session = open_session(trials / "results" / "S1" / (mats[0].stem + ".h5"))
    m = loadmat(mats[0], simplify_cells=True)
    step = m["s01_regulation"]
    for name, column in session.steps["01_regulation"].columns.items():
        assert np.allclose(np.ravel(step[name]), column, equal_nan=True), name
    assert step["units"]["theta_deg"] == "deg"
    assert json.loads(m["session_attrs"])["controller"] in ("nmpc", "pd")
    result = invoke("report", "export", "S1", "--format", "csv", "--results", trials / "results",
                    "--session", mats[0].stem)
    assert result.exit_code == 0, result.output
    with open(trials / "results" / "S1" / "export" / f"{mats[0].stem}_01_regulation.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0][0] == "t_s [s]" and len(rows) == 1 + session.steps["01_regulation"].columns["t_s"].size
    assert invoke("report", "export", "S1", "--format", "xls", "--results", trials / "results").exit_code == 2
    assert invoke("report", "export", "S9", "--results", trials / "results").exit_code == 2
