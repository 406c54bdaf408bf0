"""The settings schema: what one setting of a controller, step kind, rig or file may hold.

A :class:`Key` is plain data (name, type, default, range, meaning). Controllers, step kinds and
rig kinds declare their settings with it; :mod:`fesrun.io.yamlio` checks YAML values against it
and reports ``file:line`` errors. Nothing here reads a file, so the code that declares settings
does not depend on the file layer.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Key:
    """One allowed key of a mapping.

    Attributes
    ----------
    name : str
    kind : str
        ``"number"``, ``"int"``, ``"str"``, ``"bool"``, ``"numbers"`` (a list of numbers),
        ``"number_or_name"`` (a number, or one of ``choices``), ``"mapping"``, ``"list"``.
    required : bool
    default : Any
        Used when the key is absent and not required.
    lo, hi : float or None
        Inclusive bounds of a number (each item of a list).
    lo_open : bool
        The lower bound is exclusive (``> lo``).
    plausible : (float, float) or None
        Inclusive range of a believable value, inside ``lo..hi``: outside it the value is accepted
        with a warning (a hard bound refuses; this one only asks the user to check the file).
        Reported by the readers that collect warnings (subject files, :mod:`fesrun.io.subjects`).
    choices : tuple
        Allowed strings.
    help : str
        What it means and its unit; shown by ``fesrun protocol check`` and in error messages.
    """

    name: str
    kind: str
    required: bool = False
    default: Any = None
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple = ()
    help: str = ""
    min_items: int = 1
    plausible: tuple[float, float] | None = None

    def __post_init__(self):
        # a schema's mistake, caught where it is declared: the plausible range lies inside the hard one
        if self.plausible is not None:
            p_lo, p_hi = self.plausible
            if not (p_lo <= p_hi and (self.lo is None or p_lo >= self.lo) and (self.hi is None or p_hi <= self.hi)
                    and not (self.lo_open and p_lo == self.lo)):
                raise ValueError(f"key {self.name}: plausible range {self.plausible} is not inside its bounds")
