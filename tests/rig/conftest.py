"""Fixtures of the serial-rig tests."""

from __future__ import annotations

import shutil

import pytest

from fesrun.io.subjects import find_virtual_subject


@pytest.fixture
def p1_subjects(tmp_path):
    """A subjects folder holding P1's subject file (its model, as if identified earlier)."""
    subjects = tmp_path / "subjects"
    subjects.mkdir()
    shutil.copy(find_virtual_subject("P1"), subjects / "P1.yaml")
    return subjects
