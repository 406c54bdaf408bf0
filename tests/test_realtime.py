"""The process-level measures for a wall-clock loop (fesrun.engine.realtime), in a short realtime session."""

from __future__ import annotations

import gc
import os
import sys

from fesrun.engine import realtime
from fesrun.experiments.identify import prepare_identify, run_identify
from fesrun.io.store import open_session

SHORT = """\
name: short
sample_rate_Hz: 100
steps:
  - threshold_ramp: {knee_deg: 60, first_mA: 20, last_mA: 40, count: 3, train_s: 1.0, rest_s: 0.2, average_last_s: 0.5}
"""


def locked_kB() -> int:
    for line in open("/proc/self/status"):
        if line.startswith("VmLck:"):
            return int(line.split()[1])
    raise AssertionError("no VmLck in /proc/self/status")


def test_memory_is_locked_only_while_a_wall_clock_session_runs(tmp_path):
    """A realtime session locks the process's memory while its steps run, says so in the session file, and
    unlocks it at the end; the switch interval and the collector are as before afterwards."""
    protocol = tmp_path / "short.yaml"
    protocol.write_text(SHORT)
    seen = []
    switch = sys.getswitchinterval()
    prepared = prepare_identify("P1", protocol_path=protocol, subjects_dir=tmp_path / "subjects",
                                results_dir=tmp_path / "results", seed=1)
    outcome = run_identify(prepared, realtime=True,
                           progress=lambda step, done, total: seen.append((locked_kB(), sys.getswitchinterval())))
    attrs = open_session(outcome.results_path).attrs
    allowed = os.geteuid() == 0
    if allowed:
        assert attrs["memory_lock"] == "locked"
        assert seen and all(kB > 0 for kB, _ in seen)
    else:
        assert attrs["memory_lock"].startswith("not locked (")
    assert all(interval == realtime.SWITCH_INTERVAL_S for _, interval in seen)
    assert locked_kB() == 0 and sys.getswitchinterval() == switch and not gc.get_freeze_count()


def test_a_session_as_fast_as_it_goes_does_not_lock(tmp_path):
    protocol = tmp_path / "short.yaml"
    protocol.write_text(SHORT)
    seen = []
    prepared = prepare_identify("P1", protocol_path=protocol, subjects_dir=tmp_path / "subjects",
                                results_dir=tmp_path / "results", seed=1)
    outcome = run_identify(prepared, progress=lambda step, done, total: seen.append(locked_kB()))
    assert open_session(outcome.results_path).attrs["memory_lock"] == "not asked"
    assert seen and not any(seen)


def test_a_refused_lock_is_said_and_the_run_goes_on(monkeypatch):
    class NoLock:
        def mlockall(self, flags):
            return -1

        def munlockall(self):
            raise AssertionError("nothing to unlock")
    monkeypatch.setattr(realtime.ctypes, "CDLL", lambda *a, **k: NoLock())
    with realtime.locked_memory(True) as memory:
        assert memory.startswith("not locked (") and "ulimit -l" in memory
