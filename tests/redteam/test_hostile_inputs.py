"""Hostile and careless input, table-driven: every case is refused with a message, nothing stimulated, nothing lost.

Each case starts from a copy of the lab of :mod:`redteam_lab`, breaks one thing (a path trick, a
YAML bomb, a special file, a damaged session file, an unwritable folder...), runs one ``fesrun``
command in this process and asserts:

* the exit code (2: bad input, nothing stimulated);
* the first line of the message (``error: ...``, matched by a regular expression) and no traceback;
* that the simulated stimulator was never started;
* that every file that was there before is still there, byte for byte (sha256).

The cases that need a process of their own (signals, two runs at once, a disk filling up) are in
``test_hostile_processes.py``.
"""

from __future__ import annotations

import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import h5py
import pytest
from typer.testing import CliRunner

from fesrun.cli import app
from fesrun.rig.sim import SimStimulator

from redteam_lab import (BILLION_LAUGHS, DEEP_500, DEEP_10000, RECURSIVE_ALIAS, checksums, lost_or_changed,
                         make_read_only, make_template, session_file, undo_read_only)


@dataclass
class Case:
    """One hostile input: what to break (``setup(lab)``), the command, and what must come of it."""

    name: str
    args: Callable[[Path], list]
    first_line: str                     # regular expression for the message after "error: "
    setup: Callable[[Path], None] | None = None
    exit_code: int = 2


def write(path: Path, text: str | bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return path


def replace_in(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, (path, old)
    path.write_text(text.replace(old, new))


def set_attr(name: str, value) -> Callable[[Path], None]:
    def setup(lab: Path) -> None:
        with h5py.File(session_file(lab), "r+") as f:
            f.attrs[name] = value
    return setup


def fifo(rel: str) -> Callable[[Path], None]:
    def setup(lab: Path) -> None:
        (lab / rel).parent.mkdir(parents=True, exist_ok=True)
        os.mkfifo(lab / rel)
    return setup


def subject_text(change: Callable[[str], str]) -> Callable[[Path], None]:
    def setup(lab: Path) -> None:
        path = lab / "subjects" / "P1.yaml"
        path.write_text(change(path.read_text()))
    return setup


def plant(text: str) -> Callable[[Path], None]:
    return lambda lab: write(lab / "plant.yaml", text)


def p1_plant(change: Callable[[str], str]) -> Callable[[Path], None]:
    def setup(lab: Path) -> None:
        write(lab / "plant.yaml", change((lab / "subjects" / "P1.yaml").read_text()))
    return setup


def no_complete_step(lab: Path) -> None:
    with h5py.File(session_file(lab), "r+") as f:
        for group in f["steps"].values():
            group.attrs["status"] = "aborted"


def truncated_session(lab: Path) -> None:
    path = session_file(lab)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])


def garbage_session(lab: Path) -> None:
    session_file(lab).write_bytes(os.urandom(4096))


def session_in_other_folder(lab: Path) -> None:
    target = lab / "elsewhere" / session_file(lab).name
    target.parent.mkdir()
    shutil.copy(session_file(lab), target)


STATS = ["report", "stats", "--compare", "fc,pd", "--metric", "rms_deg", "--table", "t.csv"]


def stats_table(lab: Path) -> None:
    write(lab / "t.csv", "subject,condition,rms_deg\n" + "".join(
        f"S{i},{c},{1 + i * 0.1 + (c == 'fc')}\n" for i in range(6) for c in ("fc", "pd")))


def _first_complete_step(f: h5py.File) -> h5py.Group:
    return next(g for g in f["steps"].values() if g.attrs["status"] == "complete")


def nan_force(lab: Path) -> None:
    with h5py.File(session_file(lab), "r+") as f:
        force = _first_complete_step(f)["force_N"]
        force[...] = float("nan")


def step_as_dataset(lab: Path) -> None:
    with h5py.File(session_file(lab), "r+") as f:
        name = _first_complete_step(f).name
        del f[name]
        f[name] = [1.0, 2.0]


def short_column(lab: Path) -> None:
    with h5py.File(session_file(lab), "r+") as f:
        force = _first_complete_step(f)["force_N"]
        force.resize((force.shape[0] - 10,))


def identify(*extra: str, subject: str = "P1") -> Callable[[Path], list]:
    return lambda lab: ["identify", subject, "--seed", "1", "--protocol", "protocols/tiny.yaml", "--results", "results",
                        "--subjects", "subjects", *extra]


def trial(*extra: str, subject: str = "P1") -> Callable[[Path], list]:
    return lambda lab: ["trial", "pd", subject, "--seed", "1", "--protocol", "protocols/trial.yaml", "--results",
                        "results", "--subjects", "subjects", *extra]


def refit(*extra: str, path: str | None = None) -> Callable[[Path], list]:
    return lambda lab: ["refit", path or str(session_file(lab).relative_to(lab)), "--subjects", "subjects", *extra]


ID_RULE = r"subject id .* must start with a letter or digit"
BIG = "9" * 400

CASES = [
    # -- ids: every path trick, from the command line --------------------------------------------
    Case("id-trailing-newline", identify(subject="Q1\n"), ID_RULE),
    Case("id-parent-folder", identify(subject="../P2"), ID_RULE),
    Case("id-absolute-path", identify(subject="/etc/passwd"), ID_RULE),
    Case("id-empty", identify(subject=""), ID_RULE),
    Case("id-nested-parent", identify(subject="P1/../../x"), ID_RULE),
    Case("id-too-long", identify(subject="A" * 65), ID_RULE),
    Case("id-hidden-file", identify(subject=".P1"), ID_RULE),
    Case("id-trailing-space", identify(subject="P1 "), ID_RULE),
    Case("id-nul-byte", identify(subject="P1\x00x"), ID_RULE),
    Case("id-non-ascii", identify(subject="P\u00fc1"), ID_RULE),
    Case("id-dot-dot", identify(subject=".."), ID_RULE),
    Case("trial-id-newline", trial(subject="P1\n"), ID_RULE),
    Case("figures-id-parent", lambda lab: ["report", "figures", "../P2", "--results", "results"], ID_RULE),
    Case("export-id-newline", lambda lab: ["report", "export", "P1\n", "--results", "results"], ID_RULE),
    # -- ids and contents of subject files ---------------------------------------------------------
    Case("subject-id-path-trick", trial(), r"subjects/P1\.yaml:\d+: .*subject id '\.\./\.\./x'",
         subject_text(lambda t: t.replace("id: P1", "id: ../../x"))),
    Case("subject-id-other-subject", trial(), r"subjects/P1\.yaml: its id is 'P2', not 'P1'",
         subject_text(lambda t: t.replace("id: P1", "id: P2"))),
    Case("subject-file-is-folder", trial(), r"subjects/P1\.yaml",
         lambda lab: ((lab / "subjects" / "P1.yaml").unlink(), (lab / "subjects" / "P1.yaml").mkdir())),
    Case("subject-file-is-fifo", trial(), r"subjects/P1\.yaml",
         lambda lab: ((lab / "subjects" / "P1.yaml").unlink(), os.mkfifo(lab / "subjects" / "P1.yaml"))),
    Case("subject-file-is-dev-zero", trial(), r"subjects/P1\.yaml",
         lambda lab: ((lab / "subjects" / "P1.yaml").unlink(), (lab / "subjects" / "P1.yaml").symlink_to("/dev/zero"))),
    Case("subject-billion-laughs", trial(), r"subjects/P1\.yaml:\d+: ", subject_text(lambda t: BILLION_LAUGHS)),
    Case("subject-recursive-alias", trial(), r"subjects/P1\.yaml:\d+: recursive alias",
         subject_text(lambda t: RECURSIVE_ALIAS)),
    Case("subject-500-deep", trial(), r"subjects/P1\.yaml:\d+: nested deeper than", subject_text(lambda t: DEEP_500)),
    Case("subject-truncated", trial(), r"subjects/P1\.yaml:\d+: ", subject_text(lambda t: t[: len(t) // 2])),
    Case("subject-binary-garbage", trial(), r"subjects/P1\.yaml",
         lambda lab: (lab / "subjects" / "P1.yaml").write_bytes(bytes(range(256)) * 8)),
    Case("subject-empty", trial(), r"subjects/P1\.yaml:1: the file is empty", subject_text(lambda t: "")),
    Case("subject-python-tag", trial(), r"subjects/P1\.yaml:\d+: ",
         subject_text(lambda t: t.replace("description:", "evil: !!python/object/apply:os.system ['touch PWNED']\n"
                                                          "description:"))),
    Case("subject-max-mA-1e300", trial(), r"subjects/P1\.yaml:\d+: stimulation\.max_mA = 1e\+300 is outside",
         subject_text(lambda t: t.replace("max_mA: 80", "max_mA: 1e300"))),
    Case("subject-max-mA-nan", trial(), r"subjects/P1\.yaml:\d+: stimulation\.max_mA = nan is not a finite number",
         subject_text(lambda t: t.replace("max_mA: 80", "max_mA: .nan"))),
    Case("subject-400-digit-int", trial(), r"subjects/P1\.yaml:\d+: integer 9+\.\.\. is out of range",
         subject_text(lambda t: t.replace("max_mA: 80", f"max_mA: {BIG}"))),
    Case("subject-over-size-limit", trial(), r"subjects/P1\.yaml: the file is larger than",
         subject_text(lambda t: t + "#" * (2 << 20))),
    Case("subject-Ta-1e-9", trial(), r"subjects/P1\.yaml:\d+: activation\.Ta",
         subject_text(lambda t: t.replace("Ta: 0.18", "Ta: 1e-9"))),
    Case("subject-negative-T_f", trial(), r"subjects/P1\.yaml:\d+: fatigue\.T_f = -43\.3 is outside",
         subject_text(lambda t: t.replace("T_f: 43.3", "T_f: -43.3"))),
    # -- plant files (a virtual participant) ---------------------------------------------------
    Case("plant-dev-zero", identify("--plant", "/dev/zero"), r"/dev/zero: can't read the file: not a regular file"),
    Case("plant-fifo", identify("--plant", "plant.fifo"), r"plant\.fifo: can't read the file: not a regular file",
         fifo("plant.fifo")),
    Case("plant-folder", identify("--plant", "subjects"), r"subjects: can't read the file: not a regular file"),
    Case("plant-missing", identify("--plant", "nowhere.yaml"), r"nowhere\.yaml: file not found"),
    Case("plant-Ta-1e-9", identify("--plant", "plant.yaml"), r"plant\.yaml:\d+: activation\.Ta",
         p1_plant(lambda t: t.replace("Ta: 0.18", "Ta: 1e-9"))),
    Case("plant-recursive-alias", identify("--plant", "plant.yaml"), r"plant\.yaml:\d+: recursive alias",
         plant(RECURSIVE_ALIAS)),
    Case("plant-10000-deep", identify("--plant", "plant.yaml"), r"plant\.yaml:\d+: nested deeper than",
         plant(DEEP_10000)),
    # -- protocol files --------------------------------------------------------------------------
    Case("protocol-fifo", lambda lab: ["protocol", "check", "p.fifo"], r"p\.fifo: can't read the file: not a regular",
         fifo("p.fifo")),
    Case("protocol-dev-zero", identify("--protocol", "/dev/zero"), r"/dev/zero: can't read the file"),
    Case("protocol-billion-laughs", identify("--protocol", "bomb.yaml"), r"bomb\.yaml:\d+: ",
         lambda lab: write(lab / "bomb.yaml", BILLION_LAUGHS)),
    Case("protocol-recursive-alias", lambda lab: ["protocol", "check", "loop.yaml"], r"loop\.yaml:\d+: recursive alias",
         lambda lab: write(lab / "loop.yaml", "name: x\nsteps: &s [*s]\n")),
    Case("protocol-500-deep", identify("--protocol", "deep.yaml"), r"deep\.yaml:\d+: nested deeper than",
         lambda lab: write(lab / "deep.yaml", "name: x\nsteps: " + "[" * 500 + "]" * 500 + "\n")),
    Case("protocol-400-digit-count", identify("--protocol", "big.yaml"), r"big\.yaml:\d+: integer 9+\.\.\. is out of",
         lambda lab: write(lab / "big.yaml", (lab / "protocols" / "tiny.yaml").read_text()
                           .replace("count: 4", f"count: {BIG}"))),
    Case("protocol-5000-digit-int", identify("--protocol", "big.yaml"), r"big\.yaml:\d+: integer 9+\.\.\. is out of",
         lambda lab: write(lab / "big.yaml", (lab / "protocols" / "tiny.yaml").read_text()
                           .replace("count: 4", f"count: {'9' * 5000}"))),
    Case("protocol-current-above-person", identify("--protocol", "hot.yaml"), r"hot\.yaml: the protocol asks for 95 mA",
         lambda lab: write(lab / "hot.yaml", (lab / "protocols" / "tiny.yaml").read_text()
                           .replace("max_mA: 80}", "max_mA: 100}").replace("last_mA: 80", "last_mA: 95"))),
    # -- rig files -------------------------------------------------------------------------------
    Case("rig-dev-zero", identify("--rig", "/dev/zero"), r"/dev/zero: can't read the file"),
    Case("rig-billion-laughs", identify("--rig", "rig.yaml"), r"rig\.yaml:\d+: ",
         lambda lab: write(lab / "rig.yaml", BILLION_LAUGHS)),
    # -- folders ---------------------------------------------------------------------------------
    Case("results-is-a-file", lambda lab: identify()(lab)[:-4] + ["--results", "subjects/P1.yaml", "--subjects",
                                                                 "subjects"], r"--results subjects/P1\.yaml is a file"),
    Case("subjects-is-a-file", lambda lab: ["trial", "pd", "P1", "--subjects", "protocols/tiny.yaml"],
         r"--subjects protocols/tiny\.yaml is a file"),
    Case("results-below-a-file", identify("--results", "protocols/tiny.yaml/r"), r"--results protocols/tiny\.yaml/r: "),
    Case("export-out-is-a-file", lambda lab: ["report", "export", "P1", "--results", "results", "--out",
                                              "protocols/tiny.yaml"], r"protocols/tiny\.yaml"),
    Case("stats-csv-in-missing-folder", lambda lab: ["report", "stats", "--compare", "fc,pd", "--metric", "rms_deg",
                                                     "--table", "t.csv", "--csv", "no/such/folder/out.csv"],
         r"no/such/folder/out\.csv",
         lambda lab: write(lab / "t.csv", "subject,condition,rms_deg\n" + "".join(
             f"S{i},{c},{1 + i * 0.1 + (c == 'fc')}\n" for i in range(6) for c in ("fc", "pd")))),
    Case("stats-table-fifo", lambda lab: ["report", "stats", "--compare", "fc,pd", "--metric", "rms_deg", "--table",
                                          "t.fifo"], r"t\.fifo: can't read the file: not a regular", fifo("t.fifo")),
    Case("stats-table-dev-zero", lambda lab: ["report", "stats", "--compare", "fc,pd", "--metric", "rms_deg",
                                              "--table", "/dev/zero"], r"/dev/zero: can't read the file"),
    Case("stats-table-binary", lambda lab: ["report", "stats", "--compare", "fc,pd", "--metric", "rms_deg",
                                            "--table", "t.csv"], r"t\.csv",
         lambda lab: write(lab / "t.csv", bytes(range(256)) * 64)),
    # -- command-line values ---------------------------------------------------------------------
    Case("set-1e300", trial("--set", "kp=1e300"), r"--set kp = 1e\+300 is outside"),
    Case("set-nan", trial("--set", "kp=.nan"), r"--set kp = nan is not a finite number"),
    Case("set-huge-int", trial("--set", f"kp={BIG}"), r"--set 'kp=9+': integer 9+\.\.\. is out of range"),
    Case("set-no-key", trial("--set", "=3"), r"--set '=3': expected KEY=VALUE"),
    Case("set-unknown-key", trial("--set", "kq=3"), r"--set kq: pd has no setting 'kq'"),
    # -- what a second review found ---------------------------------------------------------------
    Case("stats-csv-over-subject-file", lambda lab: STATS + ["--csv", "subjects/P1.yaml"],
         r"--csv subjects/P1\.yaml exists and is not a table `fesrun report stats` wrote", stats_table),
    Case("stats-csv-over-its-own-table", lambda lab: STATS + ["--csv", "t.csv"],
         r"--csv t\.csv exists and is not a table", stats_table),
    Case("stats-csv-over-a-symlink", lambda lab: STATS + ["--csv", "out.csv"],
         r"--csv: can't write out\.csv \(exists and is not a regular file",
         lambda lab: (stats_table(lab), (lab / "out.csv").symlink_to(lab / "subjects" / "P2.yaml"))),
    Case("stats-csv-over-a-fifo", lambda lab: STATS + ["--csv", "out.fifo"], r"--csv: can't write out\.fifo \(exists and is not a regular",
         lambda lab: (stats_table(lab), os.mkfifo(lab / "out.fifo"))),
    Case("subject-control-misspelt", trial(), r"subjects/P1\.yaml:\d+: control\.PD: unknown controller",
         subject_text(lambda t: t.replace("  pd: {kp", "  PD: {kp"))),
    Case("subject-max-mA-octal", trial(), r"subjects/P1\.yaml:\d+: 070 would be read as an octal number",
         subject_text(lambda t: t.replace("max_mA: 80", "max_mA: 070"))),
    Case("set-base-60", trial("--set", "kp=1:30"), r"--set 'kp=1:30': 1:30 would be read as a base-60 number"),
    Case("leg-too-long", trial("--leg", "R" * 100), r"--leg 'R+' must start with a letter or digit"),
    Case("leg-unicode-digits", trial("--leg", "R\u00b2"), r"--leg 'R\u00b2' must start with a letter or digit"),
    Case("identify-history-outside", identify(), r"subjects/history/P1 would be outside subjects",
         lambda lab: ((lab / "subjects" / "history").mkdir(), (lab / "elsewhere").mkdir(),
                      (lab / "subjects" / "history" / "P1").symlink_to(lab / "elsewhere"))),
    Case("identify-history-is-a-file", identify(), r"subjects/history must be a folder",
         lambda lab: write(lab / "subjects" / "history", "x")),
    Case("identify-subject-file-is-a-link", identify(), r"subjects/P1\.yaml is not a regular file",
         lambda lab: (shutil.move(lab / "subjects" / "P1.yaml", lab / "subjects" / "real.yaml"),
                      (lab / "subjects" / "P1.yaml").symlink_to("real.yaml"))),
    Case("identify-results-folder-leads-elsewhere", identify(), r"results/P1 would be outside results",
         lambda lab: (shutil.move(lab / "results" / "P1", lab / "elsewhere"),
                      (lab / "results" / "P1").symlink_to(lab / "elsewhere"))),
    Case("refit-other-pulse-train", refit(), r"subjects/P1\.yaml holds parameters of another pulse train than the "
                                             r"session's", subject_text(lambda t: t.replace("frequency_Hz: 35",
                                                                                            "frequency_Hz: 50"))),
    Case("refit-damaged-plant-record", refit(), r"record of its virtual participant is damaged; nothing was written",
         set_attr("plant", "id: P1\n")),
    Case("refit-nan-force", refit(), r"its recorded data can't be fitted", nan_force),
    Case("refit-step-is-a-dataset", refit(), r"not a readable fesrun session file \(/steps/.* is not a group\)",
         step_as_dataset),
    Case("export-column-cut-short", lambda lab: ["report", "export", "P1", "--results", "results"],
         r"not a readable fesrun session file \(/steps/.*: its columns differ in length\)", short_column),
    # -- refit: the session file is input too ----------------------------------------------------
    Case("refit-id-path-trick", refit(), r"the session's subject id '\.\./\.\./\.\./\.\./elsewhere/OUT' must start",
         set_attr("subject_id", "../../../../elsewhere/OUT")),
    Case("refit-id-other-subject", refit(), r"is a session of subject 'P2' but lies in a folder named 'P1'; say whose "
                                            r"it is with --subject P2", set_attr("subject_id", "P2")),
    Case("refit-id-newline", refit(), r"the session's subject id 'P1\\n' must start", set_attr("subject_id", "P1\n")),
    Case("refit-subject-option-mismatch", refit("--subject", "P2"), r"is a session of subject 'P1', not 'P2'"),
    Case("refit-folder-mismatch", lambda lab: ["refit", f"elsewhere/{session_file(lab).name}", "--subjects",
                                               "subjects"],
         r"elsewhere/.*is a session of subject 'P1' but lies in a folder named 'elsewhere'", session_in_other_folder),
    Case("refit-no-complete-step", refit(), r"no complete step to fit .* nothing was written", no_complete_step),
    Case("refit-truncated", refit(), r"not a readable fesrun session file", truncated_session),
    Case("refit-garbage", refit(), r"not a readable fesrun session file", garbage_session),
    Case("refit-missing-file", refit(path="results/P1/none.h5"), r"results/P1/none\.h5: no such session file"),
    Case("refit-fifo", refit(path="results/P1/x.h5"), r"results/P1/x\.h5: not a regular file",
         fifo("results/P1/x.h5")),
    Case("refit-folder", refit(path="results/P1"), r"results/P1: not a regular file"),
    Case("refit-trial-session", refit(), r"not an identification session \(kind = 'trial-pd'\)",
         set_attr("kind", "trial-pd")),
    Case("refit-damaged-calibration", refit(), r"the session's recorded settings are damaged",
         set_attr("calibration", 'json:{"nonsense": 1}')),
    Case("refit-protocol-bomb", refit(), r":\d+: ", set_attr("protocol_text", BILLION_LAUGHS)),
    # -- damaged session files for the commands that read them -------------------------------------
    Case("stats-truncated-session", lambda lab: ["report", "stats", "--compare", "fc,pd", "--metric", "rms_deg",
                                                 "--results", "results"],
         r"unknown condition 'fc'.*\(1 session file\(s\) left out; the first: .*not readable or damaged",
         lambda lab: (truncated_session(lab), shutil.copy(session_file(lab), lab / "results" / "P1" /
                                                          "2020-01-01T00-00-00_trial-pd.h5"))),
    Case("figures-truncated-session", lambda lab: ["report", "figures", "P1", "--results", "results"],
         r"no figure could be drawn from the sessions in results/P1: .*not readable", truncated_session),
    Case("export-truncated-session", lambda lab: ["report", "export", "P1", "--results", "results"],
         r"_identify\.h5: not a readable fesrun session file", truncated_session),
    Case("export-garbage-session", lambda lab: ["report", "export", "P1", "--results", "results", "--format", "csv"],
         r"_identify\.h5: not a readable fesrun session file", garbage_session),
    Case("controller-show-truncated-subject", lambda lab: ["controller", "show", "pd", "P1"], r"subjects/P1\.yaml:\d+: ",
         subject_text(lambda t: t[: len(t) // 3])),
    Case("protocol-check-subject-truncated", lambda lab: ["protocol", "check", "protocols/tiny.yaml", "--subject",
                                                          "subjects/P1.yaml"], r"subjects/P1\.yaml:\d+: knee\.d5 is missing",
         subject_text(lambda t: t[: t.index("  d5:")])),
    Case("rig-truncated", identify("--rig", "rig.yaml"), r"rig\.yaml:2: ",
         lambda lab: write(lab / "rig.yaml", "kind: sim\nceiling_mA:")),
    Case("refit-no-subject-file", refit(), r"subjects/P1\.yaml: no subject file to write into",
         lambda lab: (lab / "subjects" / "P1.yaml").unlink()),
    Case("refit-subject-file-invalid", refit(), r"subjects/P1\.yaml:\d+: .* the subject file is not valid now",
         subject_text(lambda t: t.replace("max_mA: 80", "max_mA: -1"))),
]


@pytest.fixture(scope="module")
def template(tmp_path_factory) -> Path:
    return make_template(tmp_path_factory.mktemp("redteam") / "lab")


@pytest.fixture
def lab(template, tmp_path, monkeypatch) -> Path:
    """A fresh copy of the lab as the working folder."""
    root = tmp_path / "lab"
    shutil.copytree(template, root)
    monkeypatch.chdir(root)
    return root


@pytest.fixture
def stimulation(monkeypatch) -> list:
    """Every start of the simulated stimulator's pulse train, recorded."""
    starts: list = []
    start = SimStimulator.start

    def recorded(self, *args, **kwargs):
        starts.append(args)
        return start(self, *args, **kwargs)

    monkeypatch.setattr(SimStimulator, "start", recorded)
    return starts


def run_case(lab: Path, case: Case, stimulation: list):
    if case.setup is not None:
        case.setup(lab)
    before = checksums(lab)
    args = case.args(lab)
    result = CliRunner().invoke(app, args)
    output = result.output
    assert "Traceback" not in output, output
    assert result.exit_code == case.exit_code, output
    first = output.strip().splitlines()[0] if output.strip() else ""
    assert first.startswith("error: "), output
    assert re.search(case.first_line, first[len("error: "):]), (case.first_line, first)
    if case.exit_code == 2:
        assert stimulation == [], "bad input must stimulate nothing"
    lost = lost_or_changed(before, checksums(lab))
    assert not lost, f"lost or changed: {lost}"
    return result


def test_the_corpus_is_large_enough_and_the_readme_counts_it():
    assert len(CASES) >= 60
    assert len({c.name for c in CASES}) == len(CASES)
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    (count,) = re.findall(r"is the corpus that holds this: (\d+) hostile", readme)
    assert int(count) == len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_hostile_input(lab, stimulation, case):
    run_case(lab, case, stimulation)


@pytest.mark.parametrize("command", ["identify", "trial", "refit", "export"])
def test_an_unwritable_folder_is_found_before_anything_runs(lab, stimulation, command):
    """A subjects or results folder this process can't write: exit 2 before anything starts (root included)."""
    target = lab / ("out" if command == "export" else "locked")
    if command in ("identify", "trial"):
        args = (identify if command == "identify" else trial)()(lab)[:-4] + ["--results", "locked/r", "--subjects",
                                                                              "subjects"]
        target = lab / "locked"
    elif command == "refit":
        shutil.copytree(lab / "subjects", target)
        args = refit()(lab)[:-2] + ["--subjects", "locked"]
    else:
        args = ["report", "export", "P1", "--results", "results", "--out", "out"]
    if not make_read_only(target):
        pytest.skip("this system can't make a folder read-only for this user")
    try:
        before = checksums(lab)
        result = CliRunner().invoke(app, args)
        assert "Traceback" not in result.output, result.output
        assert result.exit_code == 2, result.output
        assert re.search(r"not writable|Permission denied|Operation not permitted|Read-only", result.output), \
            result.output
        assert stimulation == []
        assert not lost_or_changed(before, checksums(lab))
    finally:
        undo_read_only(target)


def test_a_real_bug_still_shows_its_traceback_and_asks_to_be_reported(lab, monkeypatch):
    import fesrun.experiments.identify as identify_module

    def broken(*args, **kwargs):
        return 1 / 0
    monkeypatch.setattr(identify_module, "check_protocol", broken)
    result = CliRunner().invoke(app, ["protocol", "check", "protocols/tiny.yaml"])
    assert result.exit_code == 1
    assert "Traceback" in result.output and "ZeroDivisionError" in result.output
    assert "error: this is a bug in fesrun" in result.output and "please report it" in result.output


def test_an_os_error_outside_a_run_is_a_message_not_a_traceback(lab, monkeypatch):
    """A folder that can't take the figures (a file system error, not a bug): exit 2 and one line."""
    import fesrun.analysis.figures as figures

    def refused(path, data, exclusive=False):
        raise PermissionError(13, "Permission denied", str(path))
    monkeypatch.setattr(figures, "write_atomic", refused)
    result = CliRunner().invoke(app, ["report", "figures", "P1", "--results", "results"])
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    assert re.match(r"error: results/P1/figures/.*\.png: Permission denied", result.output), result.output


def test_a_damaged_session_left_running_never_blocks_the_subject(lab, stimulation):
    """A 'running' session file whose pid is not a number (damaged, or crafted): left alone, the trial runs."""
    damaged = lab / "results" / "P1" / "2020-01-01T00-00-00_identify.h5"
    shutil.copy(session_file(lab), damaged)
    import socket
    with h5py.File(damaged, "r+") as f:
        f.attrs.update(status="running", hostname=socket.gethostname(), pid="x")
    result = CliRunner().invoke(app, trial()(lab))
    assert result.exit_code == 0, result.output
    assert stimulation, "the trial ran"
    with h5py.File(damaged, "r") as f:
        assert f.attrs["status"] == "running"
