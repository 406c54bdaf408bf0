"""The README's layout table matches the tree: every package folder and top-level module of fesrun is
in it, and every file or folder it names exists where it says."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "fesrun"


def layout_rows() -> list[tuple[list[str], list[str]]]:
    """Return the table's rows as (paths in the first cell, file names in the second cell)."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Layout", 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 2 or not cells[0].startswith("`"):
            continue
        rows.append((re.findall(r"`([^`]+)`", cells[0]), re.findall(r"`([\w/]+\.py)`", cells[1])))
    return rows


def test_the_layout_table_names_every_folder_and_top_level_module():
    named = {path.rstrip("/") for paths, _ in layout_rows() for path in paths}
    folders = {f"fesrun/{p.name}" for p in PACKAGE.iterdir() if (p / "__init__.py").is_file()}
    modules = {f"fesrun/{p.name}" for p in PACKAGE.glob("*.py") if p.name != "__init__.py"}
    assert folders and modules
    missing = sorted((folders | modules) - named)
    assert not missing, f"the README's layout table leaves out {missing}"


def test_every_path_the_layout_table_names_exists():
    rows = layout_rows()
    assert len(rows) >= 10
    absent = []
    for paths, files in rows:
        absent += [p for p in paths if not (ROOT / p).exists()]
        folders = [ROOT / p for p in paths if (ROOT / p).is_dir() and p.startswith("fesrun/")]
        for name in files:
            # a name in the second cell lives in the row's folder (or, for `steps/`-like names, below it)
            if folders and not any((folder / name).is_file() for folder in folders):
                absent.append(f"{paths[0]}{name}")
    assert not absent, f"the README's layout table names what isn't there: {absent}"
