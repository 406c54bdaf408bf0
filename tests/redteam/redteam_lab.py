"""A lab folder for the hostile-input tests: subject files, a recorded session, and ways to break them.

``make_template(root)`` builds once per test session what every case starts from:

* ``subjects/P1.yaml`` -- a complete subject (virtual participant P1's model, as if identified);
* ``subjects/P2.yaml`` -- another subject, whose file a trick must never reach;
* ``results/P1/<time>_identify.h5`` -- a recorded identification of P1 (a short protocol);
* ``protocols/tiny.yaml`` -- that protocol; ``protocols/trial.yaml`` a 2 s PD trial.

Each case copies it, breaks one thing, runs one command and checks that nothing that was there
was lost or changed (:func:`checksums`).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import stat
import subprocess
from pathlib import Path

from fesrun.experiments.identify import prepare_identify, run_identify
from fesrun.io.locks import LOCK_FOLDER
from fesrun.io.subjects import find_virtual_subject

TINY = (Path(__file__).resolve().parents[1] / "data" / "protocols" / "tiny.yaml").read_text()  # (test_cli's too)

TRIAL = """\
name: short-regulation
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
steps:
  - closed_loop: {name: regulation, duration_s: 2, set_points: [[0, 0], [0.5, 20]], transient_s: [0.5, 1],
                  ssrms_s: [1, 2]}
"""

# YAML bombs and oddities, as text
BILLION_LAUGHS = "".join(
    [f"l0: &l0 [{', '.join(['lol'] * 9)}]\n"]
    + [f"l{i}: &l{i} [{', '.join([f'*l{i - 1}'] * 9)}]\n" for i in range(1, 10)])
RECURSIVE_ALIAS = "id: P1\nknee: &k {alpha: 1, more: *k}\n"
DEEP_500 = "id: P1\nknee: " + "[" * 500 + "]" * 500 + "\n"
DEEP_10000 = "id: P1\nknee: " + "[" * 10000 + "]" * 10000 + "\n"


def _identified_template(root: Path) -> None:
    (root / "protocols").mkdir(parents=True)
    (root / "protocols" / "tiny.yaml").write_text(TINY)
    (root / "protocols" / "trial.yaml").write_text(TRIAL)
    prepared = prepare_identify("P1", protocol_path=root / "protocols" / "tiny.yaml",
                                plant_path=find_virtual_subject("P1"), seed=3,
                                subjects_dir=root / "scratch", results_dir=root / "results")
    run_identify(prepared)
    shutil.rmtree(root / "scratch")
    subjects = root / "subjects"
    subjects.mkdir()
    p1 = find_virtual_subject("P1").read_text()
    (subjects / "P1.yaml").write_text(p1)
    (subjects / "P2.yaml").write_text(p1.replace("id: P1", "id: P2"))


def make_template(root: Path) -> Path:
    """Build the lab every case starts from (see the module docstring) in ``root``; return it."""
    _identified_template(root)
    return root


def session_file(lab: Path) -> Path:
    """The recorded identification of P1 in ``lab``."""
    (path,) = (lab / "results" / "P1").glob("*_identify.h5")
    return path


def checksums(lab: Path) -> dict[str, str]:
    """sha256 of every regular file under ``lab`` (but the subjects' lock files, which are not data)."""
    out = {}
    for path in sorted(lab.rglob("*")):
        rel = path.relative_to(lab)
        if LOCK_FOLDER in rel.parts or path.is_symlink() or not stat.S_ISREG(path.lstat().st_mode):
            continue
        out[rel.as_posix()] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def lost_or_changed(before: dict[str, str], after: dict[str, str], may_change: tuple = ()) -> list[str]:
    """The files of ``before`` that are missing or different in ``after`` (but those in ``may_change``)."""
    return [name for name, digest in before.items()
            if name not in may_change and after.get(name) != digest]


def make_read_only(folder: Path) -> bool:
    """Make ``folder`` truly unwritable for this process (root too, with ``chattr +i``); False if it can't be."""
    folder.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        folder.chmod(0o555)
    elif subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode != 0:
        return False
    try:
        (folder / ".probe").write_text("x")
    except OSError:
        return True
    (folder / ".probe").unlink()
    undo_read_only(folder)
    return False


def undo_read_only(folder: Path) -> None:
    """Undo :func:`make_read_only` (so that pytest can remove the folder)."""
    if os.geteuid() == 0:
        subprocess.run(["chattr", "-i", str(folder)], capture_output=True)
    else:
        folder.chmod(0o755)
