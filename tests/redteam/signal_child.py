"""Run the ``fesrun`` CLI and send it a signal at a chosen phase (the signal tests of test_hostile_processes).

Usage: ``python tests/redteam/signal_child.py EVENTS_FILE PHASE SIGNAL fesrun-arguments...``

PHASE is where this process signals itself, so that the signal lands exactly there:

* ``prepare`` -- while the protocol is read, before anything is opened;
* ``run`` -- during the first step, after 150 samples;
* ``fit`` -- when the first step's fit begins (stimulation is on between steps' trains);
* ``write`` -- when the subject file is about to be replaced (the session is complete); with KILL,
  inside the atomic write, its temporary file written and not yet renamed.

SIGNAL is INT, TERM or KILL. The stimulator and the store are traced into EVENTS_FILE as in
``tests/killable_run.py``.
"""

import os
import signal
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from killable_run import trace  # noqa: E402

import fesrun.experiments.identify as identify  # noqa: E402
import fesrun.io.atomic as atomic  # noqa: E402
import fesrun.identify.procedure as procedure  # noqa: E402
import fesrun.io.subjects as subjects  # noqa: E402
from fesrun.cli import main  # noqa: E402
from fesrun.rig.sim import SimSensors  # noqa: E402


def signal_self(name: str) -> None:
    os.kill(os.getpid(), getattr(signal, f"SIG{name}"))


def at_phase(phase: str, name: str) -> None:
    if phase == "prepare":
        load = identify.load_protocol

        def signalled_load(*args, **kwargs):
            signal_self(name)
            return load(*args, **kwargs)
        identify.load_protocol = signalled_load
    elif phase == "run":
        read, count = SimSensors.read, {"n": 0}

        def signalled_read(self):
            count["n"] += 1
            if count["n"] == 150:
                signal_self(name)
            return read(self)
        SimSensors.read = signalled_read
    elif phase == "fit":
        add_step = procedure.Identification.add_step

        def signalled_add_step(self, *args, **kwargs):
            signal_self(name)
            return add_step(self, *args, **kwargs)
        procedure.Identification.add_step = signalled_add_step
    elif phase == "write" and name == "KILL":
        # killed inside fesrun's own atomic write: the new text whole in its temporary file, fsynced,
        # not yet renamed over the subject file (the only os.replace of the session's end)
        def killed_replace(src, dst):
            signal_self(name)
        atomic.os.replace = killed_replace
    elif phase == "write":
        write = subjects.write_atomic

        def signalled_write(path, data, *args, **kwargs):
            if Path(path).suffix == ".yaml" and "history" not in Path(path).parts:
                signal_self(name)
            return write(path, data, *args, **kwargs)
        subjects.write_atomic = signalled_write
    else:
        raise SystemExit(f"unknown phase {phase}")


if __name__ == "__main__":
    events, phase, name = sys.argv[1:4]
    trace(events)
    at_phase(phase, name)
    sys.argv = ["fesrun", *sys.argv[4:]]
    main()
