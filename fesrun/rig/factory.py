"""One factory builds every rig, by the kind its description names.

The experiments never build a rig themselves: they prepare a description
(:func:`fesrun.io.rigs.load_rig_description`) and the inputs of the run, and :func:`open_rig`
builds it. A new kind of rig (a serial one, say) is a new entry in :data:`RIG_KINDS`, not an
edit of the experiments.
"""

from __future__ import annotations

from . import serial, sim
from .interfaces import Rig, check_rig
from .kinds import RigDescription, RigInputs, RigKind

RIG_KINDS: dict[str, RigKind] = {kind.name: kind for kind in (sim.KIND, serial.KIND)}


def open_rig(description: RigDescription, inputs: RigInputs) -> Rig:
    """Build the rig a description names, checked against the device interfaces.

    Raises
    ------
    DeviceError
        A device failed to open, or does not implement its interface.
    """
    rig = RIG_KINDS[description.kind].open(description, inputs)
    try:
        check_rig(rig)
    except BaseException:
        rig.close()
        raise
    return rig
