"""Rig files (``--rig FILE``): a rig description by its ``kind``, validated with ``file:line`` errors.

A rig file names its kind and that kind's settings (:data:`fesrun.rig.factory.RIG_KINDS`)::

    kind: sim
    load_cell_noise_N: 0.5
    current_resolution_mA: 1

Without a file, the simulated rig with its defaults.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import RigConfigError
from ..rig.config import SimRigConfig
from ..rig.factory import RIG_KINDS
from ..rig.kinds import RigDescription
from ..settings import Key
from .yamlio import check_mapping, load_document


def load_rig_description(path: str | Path | None) -> RigDescription:
    """Return the rig description in ``path``, or the simulated rig's defaults when ``path`` is None.

    Raises
    ------
    RigConfigError
        ``file:line: what is wrong`` (an unknown kind, a setting that kind doesn't have...).
    """
    if path is None:
        return SimRigConfig()
    doc = load_document(path, RigConfigError)
    kind_key = Key("kind", "str", default="sim", choices=tuple(RIG_KINDS),
                   help="the kind of rig: " + "; ".join(f"{k.name}: {k.summary}" for k in RIG_KINDS.values()))
    if not isinstance(doc.data, dict):
        doc.fail((), "a rig file must be a mapping of names to values")
    kind_name = check_mapping(doc, (), {"kind": doc.data.get("kind", "sim")}, [kind_key])["kind"]
    kind = RIG_KINDS[kind_name]
    values = check_mapping(doc, (), doc.data, [kind_key, *kind.keys])
    values.pop("kind")
    return kind.make(doc, values)
