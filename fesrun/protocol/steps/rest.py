"""A rest: no stimulation; the leg hangs free, or stays locked at an angle."""

from __future__ import annotations

import math

from ...settings import Key
from ..kinds import IDENTIFY, KNEE_RANGE, TRIAL, StepKind, duration_key
from ..plans import FREE

KEYS = (
    duration_key("duration_s", None, "length of the rest, s", required=True, hi=7200.0),
    Key("knee_deg", "number", default=None, help="hold the arm at this angle instead of freeing it, deg", **KNEE_RANGE),
)


def compile_plan(p: dict, b, ctx, dry: bool) -> dict:
    b.add(p["duration_s"], "rest", 0.0, FREE if p["knee_deg"] is None else math.radians(p["knee_deg"]))
    return {}


KIND = StepKind(name="rest", source="-", summary="no stimulation; the leg hangs free (or stays locked)", keys=KEYS,
                phases=("rest",), compile=compile_plan, experiments=frozenset({IDENTIFY, TRIAL}))
