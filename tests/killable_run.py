"""Run the ``fesrun`` CLI with the simulated stimulator and the session store traced (signal tests).

Usage: ``python tests/killable_run.py EVENTS_FILE fesrun-arguments...``

Appends one line per event to EVENTS_FILE, flushed at once, so the parent can see the order of what
happened after it signalled this process:

* ``start`` -- the device's pulse train was armed;
* ``stop`` -- the device's ``stop()`` was called;
* ``set_pulses_after_stop <mA>`` -- a command reached the device after a ``stop()``;
* ``finish <status> <reason>`` -- the session store's ``finish`` was called.
"""

import sys

from fesrun.cli import main
from fesrun.rig.sim import SimStimulator
from fesrun.io.store import SessionStore


def trace(events_path: str) -> None:
    log = open(events_path, "a", buffering=1, encoding="utf-8")
    state = {"stopped": False}
    start, set_pulses, stop, finish = (SimStimulator.start, SimStimulator.set_pulses, SimStimulator.stop,
                                       SessionStore.finish)

    def traced_start(self, frequency_Hz, pulse_width_us):
        state["stopped"] = False
        log.write("start\n")
        return start(self, frequency_Hz, pulse_width_us)

    def traced_set_pulses(self, channel, current_mA, pulse_width_us):
        if state["stopped"]:
            log.write(f"set_pulses_after_stop {current_mA}\n")
        return set_pulses(self, channel, current_mA, pulse_width_us)

    def traced_stop(self):
        state["stopped"] = True
        log.write("stop\n")
        return stop(self)

    def traced_finish(self, status, reason=""):
        log.write(f"finish {status} {reason}\n")
        return finish(self, status, reason)

    SimStimulator.start, SimStimulator.set_pulses, SimStimulator.stop = traced_start, traced_set_pulses, traced_stop
    SessionStore.finish = traced_finish


if __name__ == "__main__":
    trace(sys.argv[1])
    sys.argv = ["fesrun"] + sys.argv[2:]
    main()
