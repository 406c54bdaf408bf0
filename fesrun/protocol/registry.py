"""The protocol step kinds fesrun knows: one module each under :mod:`fesrun.protocol.steps`.

To add a kind, write its module (a :class:`fesrun.protocol.kinds.StepKind` named ``KIND``) and
add it here; protocols, runs, results files and reports then know it.
"""

from __future__ import annotations

from .kinds import StepKind
from .steps import (closed_loop, contraction, fatigue, isometric, pendulum, push_pull, rest, sinusoid,
                    threshold_ramp)

STEP_KINDS: dict[str, StepKind] = {kind.name: kind for kind in (
    threshold_ramp.KIND, push_pull.KIND, isometric.KIND, pendulum.KIND, sinusoid.KIND, fatigue.KIND,
    closed_loop.KIND, contraction.KIND, rest.KIND,
)}
