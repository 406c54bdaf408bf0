"""Shared fixtures: identifications that several test modules use are run once per test session."""

from __future__ import annotations

import pytest

from fesrun.protocol.schema import builtin_protocol
from fesrun.experiments.identify import prepare_identify, run_identify
from fesrun.io.subjects import find_virtual_subject


@pytest.fixture(scope="session")
def identified(tmp_path_factory):
    """Return ``identify(name) -> IdentifyOutcome``: the built-in protocol on virtual participant ``name``, seed 11.

    Each participant is identified once per test session (subject id = the participant's name,
    in a session-wide temporary folder) and the outcome is shared.
    """
    cache: dict = {}
    root = tmp_path_factory.mktemp("identified")

    def identify(name: str):
        if name not in cache:
            prepared = prepare_identify(name, protocol_path=builtin_protocol("identify"),
                                        plant_path=find_virtual_subject(name), seed=11,
                                        subjects_dir=root / "subjects", results_dir=root / "results")
            cache[name] = run_identify(prepared)
        return cache[name]

    return identify
