"""Whole identification sessions (prepare_identify / run_identify, the CLI) failing in every way.

Whatever stops a run -- an exception in a step, Ctrl-C, SIGTERM, a failed fit, a deadline -- the
stimulator's device is stopped before anything else, nothing is sent to it afterwards, the session
file is closed readable with ``status = "aborted"`` and its reason, and every sample up to the
failure is in it. A process killed with SIGKILL leaves a readable file with the samples of its last
flush, and the next run for that subject marks it aborted. Bad input stimulates nothing and creates
no results file.

The simulated devices and the store are wrapped at class level (:class:`Trace`) to record the order
of calls and to inject one failure.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from fesrun.rig import factory as rig_factory
from fesrun.rig import sim as rig_sim
from fesrun.cli import app
from fesrun.errors import DeviceError, FitError, InputError, RunAborted
from fesrun.identify.procedure import Identification
from fesrun.rig.sim import SimClock, SimPlant, SimSensors, SimStimulator
from fesrun.experiments.identify import prepare_identify, run_identify
from fesrun.io.store import STALE_REASON, SessionStore, list_sessions, open_session

HERE = Path(__file__).resolve().parent
RATE_HZ = 100

# 10 s ramp (1000 samples) then 10 s of holds at 5 angles (1000 samples): 20 s of protocol time.
SHORT = """\
name: short
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
steps:
  - threshold_ramp: {knee_deg: 60, first_mA: 20, last_mA: 80, count: 4, train_s: 1, rest_s: 1,
                     average_last_s: 0.5, lead_s: 2}
  - push_pull: {knee_deg: [0, 20, 40, 60, 80], settle_s: 1, hold_s: 1}
"""
N1, N2 = 1000, 1000
STEP1, STEP2 = "01_threshold_ramp", "02_push_pull"

# The ramp never reaches P1's threshold (23.2 mA): the recruitment fit fails after step 1.
NO_THRESHOLD = SHORT.replace("first_mA: 20, last_mA: 80", "first_mA: 1, last_mA: 10")


@pytest.fixture
def dirs(tmp_path):
    (tmp_path / "short.yaml").write_text(SHORT, encoding="utf-8")
    (tmp_path / "no_threshold.yaml").write_text(NO_THRESHOLD, encoding="utf-8")
    return tmp_path, tmp_path / "results", tmp_path / "subjects"


def prepare(dirs, protocol="short.yaml", subject="P1", **kw):
    tmp, results, subjects = dirs
    return prepare_identify(subject, tmp / protocol, seed=1, subjects_dir=subjects, results_dir=results, **kw)


def run(prepared, **kw):
    """run_identify, but a KeyboardInterrupt escaping it fails the test instead of ending pytest."""
    try:
        return run_identify(prepared, **kw)
    except KeyboardInterrupt as exc:
        pytest.fail(f"KeyboardInterrupt escaped run_identify: {exc!r}")


def session_files(results, subject="P1"):
    return list_sessions(results, subject)


class Trace:
    """Record, in order, what reaches the simulated devices and the store; inject one failure.

    ``inject(site, at, exc)`` raises ``exc`` on call number ``at`` (1-based, counted over the whole
    session) of ``site``: ``"read"`` (sensors), ``"send"`` (the raw stimulator's ``set_pulses``),
    ``"advance"`` (the plant's integration). ``late_from(at)`` makes the clock report every wait from
    call ``at`` on as one second late. The failure itself is recorded as ``("failed", site)``.
    """

    def __init__(self, monkeypatch):
        self.events: list[tuple] = []
        self.calls = Counter()
        self.fail = None
        self.late_at = None
        self.rigs = []
        self.stores = []
        trace = self
        read, advance, set_pulses = SimSensors.read, SimPlant.advance_to, SimStimulator.set_pulses
        start, stop, wait_until = SimStimulator.start, SimStimulator.stop, SimClock.wait_until
        finish, set_attrs, create = SessionStore.finish, SessionStore.set_attrs, SessionStore.create.__func__
        make_sim_rig = rig_sim.make_sim_rig

        def traced_read(self):
            trace._tick("read")
            return read(self)

        def traced_advance(self, t_s):
            trace._tick("advance")
            return advance(self, t_s)

        def traced_set_pulses(self, channel, current_mA, pulse_width_us):
            trace._tick("send")
            applied = set_pulses(self, channel, current_mA, pulse_width_us)
            trace.events.append(("set_pulses", current_mA, applied))
            return applied

        def traced_start(self, frequency_Hz, pulse_width_us):
            trace.events.append(("start",))
            return start(self, frequency_Hz, pulse_width_us)

        def traced_stop(self):
            trace.events.append(("stop",))
            return stop(self)

        def traced_wait_until(self, t_s):
            lateness = wait_until(self, t_s)
            trace.calls["wait"] += 1
            if trace.late_at is not None and trace.calls["wait"] >= trace.late_at:
                if trace.calls["wait"] == trace.late_at + 4:     # the 5th late sample in a row
                    trace.events.append(("failed", "late"))
                return 1.0
            return lateness

        def traced_finish(self, status, reason=""):
            trace.events.append(("finish", status, reason))
            return finish(self, status, reason)

        def traced_set_attrs(self, **attrs):
            trace.events.append(("set_attrs", tuple(sorted(attrs))))
            return set_attrs(self, **attrs)

        def traced_create(cls, *args, **kwargs):
            store = create(cls, *args, **kwargs)
            trace.stores.append(store)
            return store

        def traced_make_sim_rig(*args, **kwargs):
            rig = make_sim_rig(*args, **kwargs)
            trace.rigs.append(rig)
            return rig

        monkeypatch.setattr(SimSensors, "read", traced_read)
        monkeypatch.setattr(SimPlant, "advance_to", traced_advance)
        monkeypatch.setattr(SimStimulator, "set_pulses", traced_set_pulses)
        monkeypatch.setattr(SimStimulator, "start", traced_start)
        monkeypatch.setattr(SimStimulator, "stop", traced_stop)
        monkeypatch.setattr(SimClock, "wait_until", traced_wait_until)
        monkeypatch.setattr(SessionStore, "finish", traced_finish)
        monkeypatch.setattr(SessionStore, "set_attrs", traced_set_attrs)
        monkeypatch.setattr(SessionStore, "create", classmethod(traced_create))
        monkeypatch.setattr(rig_sim, "make_sim_rig", traced_make_sim_rig)

    def inject(self, site, at, exc):
        self.fail = (site, at, exc)

    def late_from(self, at):
        self.late_at = at

    def _tick(self, site):
        self.calls[site] += 1
        if self.fail is not None and self.fail[0] == site and self.calls[site] == self.fail[1]:
            self.events.append(("failed", site))
            raise self.fail[2]

    # -- queries ---------------------------------------------------------------------------------
    @property
    def rig(self):
        assert len(self.rigs) == 1
        return self.rigs[0]

    def index(self, event):
        found = [i for i, e in enumerate(self.events) if e[0] == event]
        assert found, f"no {event!r} in {self.events[-5:]}"
        return found[0]

    def applied(self):
        """Currents the device applied, in order."""
        return [e[2] for e in self.events if e[0] == "set_pulses"]

    def close_stores(self):
        for store in self.stores:
            if not store._closed:
                finish = SessionStore.finish
                finish(store, "aborted", "left open by fesrun; closed by the test")


@pytest.fixture
def trace(monkeypatch):
    t = Trace(monkeypatch)
    yield t
    t.close_stores()


def assert_stopped_first(trace, after):
    """After event index ``after``: the device is stopped first, nothing is sent, the store finishes last."""
    rest = trace.events[after + 1:]
    assert rest, "nothing happened after the failure"
    assert rest[0] == ("stop",), f"the first thing after the failure was {rest[0]}, not the device's stop()"
    assert not [e for e in rest if e[0] == "set_pulses"], "a command reached the device after the failure"
    finishes = [i for i, e in enumerate(rest) if e[0] == "finish"]
    assert len(finishes) == 1 and rest[finishes[0]][1] == "aborted"
    device = trace.rig.stimulator._device
    assert not device.running and device.stop_calls >= 1
    assert trace.rig.plant.current_mA == 0.0 and trace.rig.plant.u == 0.0
    assert trace.rig.stimulator.stopped


def read_plain(path):
    """Root attrs and step columns of a session file, read with plain h5py (no fesrun reader)."""
    with h5py.File(path, "r") as f:
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        steps = {name: ({k: (v.decode() if isinstance(v, bytes) else v) for k, v in g.attrs.items()},
                        {c: g[c][()] for c in g})
                 for name, g in f["steps"].items()}
    return attrs, steps


# --- an exception in the middle of a step ------------------------------------------------------------

FAILURES = [
    # id, site, call number, exception, what run_identify raises, abort reason, rows of step 2 kept
    pytest.param("read", N1 + 301, RuntimeError("encoder cable unplugged"), RuntimeError,
                 "RuntimeError: encoder cable unplugged", 300, id="sensor-RuntimeError"),
    pytest.param("read", N1 + 301, DeviceError("load cell timed out"), RunAborted,
                 "load cell timed out", 300, id="sensor-DeviceError"),
    pytest.param("send", N1 + 1 + 301, DeviceError("stimulator link lost"), RunAborted,
                 "stimulator link lost", 300, id="stimulator-DeviceError"),
    pytest.param("advance", N1 + 301, RuntimeError("plant diverged"), RuntimeError,
                 "RuntimeError: plant diverged", 301, id="plant-RuntimeError"),
    pytest.param("read", N1 + 301, KeyboardInterrupt(), RunAborted, "stopped by Ctrl-C", 300, id="Ctrl-C"),
    pytest.param("late", N1 + 301, None, RunAborted, "the loop was late", 305, id="deadline"),
]


@pytest.mark.parametrize("site, at, exc, raises, reason, rows", FAILURES)
def test_an_error_mid_step_stops_stimulation_first_and_keeps_the_samples(dirs, trace, site, at, exc, raises,
                                                                        reason, rows):
    _, results, subjects = dirs
    prepared = prepare(dirs)
    if site == "late":
        trace.late_from(at)
    else:
        trace.inject(site, at, exc)

    with pytest.raises(raises) as info:
        run(prepared)

    (path,) = session_files(results)
    assert type(info.value) is raises
    if raises is RuntimeError:
        assert info.value is exc                          # a bug shows as itself
    else:
        assert info.value.results_path == str(path)
        assert str(info.value).startswith(reason)
        assert f"stimulation is off and the samples are kept in {path}" in str(info.value)
        assert isinstance(info.value.__cause__, type(exc) if exc is not None else Exception)

    # the device was stopped before anything else, before the store's finish, and sent nothing after
    failed = trace.events.index(("failed", site))
    assert_stopped_first(trace, failed)
    assert trace.index("start") < failed

    # the file: plain h5py opens it, aborted with the reason, every sample up to the failure
    attrs, steps = read_plain(path)
    assert attrs["status"] == "aborted"
    assert attrs["abort_reason"].startswith(reason)
    assert attrs["end_time"]
    assert set(steps) == {STEP1, STEP2}
    step1_attrs, step1 = steps[STEP1]
    step2_attrs, step2 = steps[STEP2]
    assert step1_attrs["status"] == "complete" and step1_attrs["n_samples"] == N1
    assert step2_attrs["status"] == "aborted" and step2_attrs["n_samples"] == rows
    assert {len(column) for column in step1.values()} == {N1}
    assert {len(column) for column in step2.values()} == {rows}
    t = np.concatenate([step1["t_s"], step2["t_s"]])
    np.testing.assert_allclose(t, np.arange(N1 + rows) / RATE_HZ, rtol=0, atol=1e-9)
    # what the device applied, sample by sample (and the 0 mA between the steps) is what the file holds
    assert trace.applied() == step1["applied_mA"].tolist() + [0.0] + step2["applied_mA"].tolist()
    assert step1["applied_mA"].max() == 80.0
    # the fesrun reader agrees; the subject file was not written
    data = open_session(path)
    assert data.attrs["status"] == "aborted" and data.steps[STEP2].columns["t_s"].size == rows
    assert set(data.attrs["clamp_counts"]["stimulator"]) == {"ceiling", "slew", "negative"}
    assert not (subjects / "P1.yaml").exists()


@pytest.mark.parametrize("at", [1, 150, N1 // 2 + 5], ids=["first-sample", "lead", "mid-train"])
def test_an_error_in_the_first_step_keeps_its_samples(dirs, trace, at):
    _, results, _ = dirs
    trace.inject("read", at, DeviceError("encoder lost"))
    with pytest.raises(RunAborted, match="^encoder lost"):
        run(prepare(dirs))
    assert_stopped_first(trace, trace.events.index(("failed", "read")))
    (path,) = session_files(results)
    attrs, steps = read_plain(path)
    assert attrs["status"] == "aborted" and set(steps) == {STEP1}
    step_attrs, columns = steps[STEP1]
    assert step_attrs["status"] == "aborted" and step_attrs["n_samples"] == at - 1
    np.testing.assert_allclose(columns["t_s"], np.arange(at - 1) / RATE_HZ, rtol=0, atol=1e-9)
    assert trace.applied() == columns["applied_mA"].tolist()


# --- Ctrl-C and SIGTERM inside the process ----------------------------------------------------------

def test_ctrl_c_in_the_loop_becomes_run_aborted(dirs, trace):
    _, results, subjects = dirs
    trace.inject("read", N1 // 2, KeyboardInterrupt())
    with pytest.raises(RunAborted) as info:
        run(prepare(dirs))
    (path,) = session_files(results)
    assert str(info.value).startswith("stopped by Ctrl-C; stimulation is off")
    assert info.value.results_path == str(path)
    assert isinstance(info.value.__cause__, KeyboardInterrupt)
    assert_stopped_first(trace, trace.events.index(("failed", "read")))
    data = open_session(path)
    assert data.attrs["status"] == "aborted" and data.attrs["abort_reason"] == "stopped by Ctrl-C"
    assert data.steps[STEP1].columns["t_s"].size == N1 // 2 - 1
    assert not (subjects / "P1.yaml").exists()


def test_a_second_ctrl_c_during_the_stop_does_not_cut_it_short(dirs, trace, monkeypatch):
    """Ctrl-C pressed again (or SIGTERM) while stimulation is being stopped: the stop completes."""
    import os
    import signal
    from fesrun.rig.sim import SimStimulator
    _, results, _ = dirs
    stop, completed = SimStimulator.stop, []

    def interrupted_stop(self):
        os.kill(os.getpid(), signal.SIGINT)         # the handler runs at once, inside the stop
        os.kill(os.getpid(), signal.SIGTERM)
        stop(self)
        completed.append(True)
    monkeypatch.setattr(SimStimulator, "stop", interrupted_stop)
    trace.inject("read", N1 // 2, KeyboardInterrupt())
    with pytest.raises(RunAborted, match="^stopped by Ctrl-C; stimulation is off"):
        run(prepare(dirs))
    assert completed, "the device's stop was cut short"
    assert not trace.rig.stimulator._device.running
    (path,) = session_files(results)
    assert open_session(path).attrs["status"] == "aborted"


def test_sigterm_in_the_loop_becomes_run_aborted_and_the_handler_is_restored(dirs, trace, monkeypatch):
    _, results, _ = dirs
    before = signal.getsignal(signal.SIGTERM)
    read = SimSensors.read
    count = {"n": 0}

    def read_then_terminate(self):
        count["n"] += 1
        if count["n"] == 300:
            if signal.getsignal(signal.SIGTERM) is before:     # else SIGTERM would end pytest itself
                raise AssertionError("run_identify did not install its SIGTERM handler")
            trace.events.append(("failed", "sigterm"))
            os.kill(os.getpid(), signal.SIGTERM)     # the handler raises at the next bytecode
        return read(self)

    monkeypatch.setattr(SimSensors, "read", read_then_terminate)
    with pytest.raises(RunAborted, match="^stopped by SIGTERM"):
        run(prepare(dirs))
    assert signal.getsignal(signal.SIGTERM) is before
    assert_stopped_first(trace, trace.events.index(("failed", "sigterm")))
    (path,) = session_files(results)
    data = open_session(path)
    assert data.attrs["status"] == "aborted"
    assert 290 <= data.steps[STEP1].columns["t_s"].size <= 300


# --- a failed fit ------------------------------------------------------------------------------------

def test_a_failed_fit_aborts_with_stimulation_off(dirs, trace):
    _, results, subjects = dirs
    with pytest.raises(RunAborted, match=r"^no train produced a significant torque") as info:
        run(prepare(dirs, "no_threshold.yaml"))
    (path,) = session_files(results)
    assert info.value.results_path == str(path)
    assert isinstance(info.value.__cause__, FitError)
    # the step ended at 0 mA, then the fit failed: the device is stopped before the store finishes
    sends = [i for i, e in enumerate(trace.events) if e[0] == "set_pulses"]
    assert trace.events[sends[-1]][1:] == (0.0, 0.0)
    assert_stopped_first(trace, sends[-1])
    data = open_session(path)
    assert data.attrs["status"] == "aborted" and data.attrs["abort_reason"].startswith("no train produced")
    assert list(data.steps) == [STEP1]                  # the next step never started
    assert data.steps[STEP1].attrs["status"] == "complete" and data.steps[STEP1].columns["t_s"].size == N1
    assert data.fits == {}
    assert 0 < data.steps[STEP1].columns["applied_mA"].max() <= 10.0
    assert not (subjects / "P1.yaml").exists()


# --- errors after the last step (fits, the subject file) ----------------------------------------

def test_a_rig_that_fails_its_check_stimulates_nothing_and_creates_no_file(dirs, trace, monkeypatch):
    _, results, _ = dirs

    def failing_check(rig):
        raise DeviceError("the rig's stimulator (X) does not implement Stimulator")

    monkeypatch.setattr(rig_factory, "check_rig", failing_check)
    with pytest.raises(DeviceError, match="does not implement"):
        run(prepare(dirs))
    assert session_files(results) == [] and trace.stores == []
    assert not [e for e in trace.events if e[0] in ("start", "set_pulses")]


def test_a_fit_failing_after_the_last_step_aborts_the_session(dirs, trace, monkeypatch):
    # Identification.rest_angle_rad raises this FitError when building the subject after the last step
    _, results, subjects = dirs

    def no_rest_angle(self, *args, **kwargs):
        trace.events.append(("failed", "subject"))
        raise FitError("the identified passive torque has no rest angle between -17 and 149 deg")

    monkeypatch.setattr(Identification, "subject", no_rest_angle)
    with pytest.raises(RunAborted, match="^the identified passive torque has no rest angle") as info:
        run(prepare(dirs))
    (path,) = session_files(results)
    assert info.value.results_path == str(path)
    failed = trace.events.index(("failed", "subject"))
    assert ("stop",) in trace.events[:failed]            # stimulation ended with the protocol...
    assert not [e for e in trace.events[failed:] if e[0] == "set_pulses"]
    finishes = [e for e in trace.events if e[0] == "finish"]
    assert finishes == [("finish", "aborted", "the identified passive torque has no rest angle "
                                              "between -17 and 149 deg")]
    assert trace.rig.plant.current_mA == 0.0 and not trace.rig.stimulator._device.running
    data = open_session(path)                            # ...and the file is closed, aborted, complete steps
    assert data.attrs["status"] == "aborted"
    assert [s.attrs["status"] for s in data.steps.values()] == ["complete", "complete"]
    assert [s.columns["t_s"].size for s in data.steps.values()] == [N1, N2]
    assert not (subjects / "P1.yaml").exists()


# --- bad input never stimulates ----------------------------------------------------------------------

BAD_INPUTS = [
    pytest.param(SHORT.replace("max_mA: 80", "max_mA: 100").replace("last_mA: 80", "last_mA: 100"), None, None,
                 "limited to 80 mA", id="above-participant-max"),
    pytest.param(SHORT, "ceiling_mA: 50\n", None, "rig ceiling 50", id="above-rig-ceiling"),
    pytest.param(SHORT, None, "id: P1\nstimulation: {max_mA: 40}\n", "participant 40", id="above-subject-file-max"),
    pytest.param(SHORT.replace("channel: 1", "channel: 2"), None, None, "channel", id="wrong-channel"),
    pytest.param(SHORT.replace("lead_s: 2", "lead_s: 2.005"), None, None, "whole number of samples",
                 id="bad-protocol"),
]


@pytest.mark.parametrize("protocol, rig, subject, message", BAD_INPUTS)
def test_bad_input_never_stimulates_and_creates_no_results_file(dirs, trace, protocol, rig, subject, message):
    tmp, results, subjects = dirs
    (tmp / "bad.yaml").write_text(protocol, encoding="utf-8")
    rig_path = None
    if rig is not None:
        rig_path = tmp / "rig.yaml"
        rig_path.write_text(rig, encoding="utf-8")
    if subject is not None:
        subjects.mkdir()
        (subjects / "P1.yaml").write_text(subject, encoding="utf-8")

    with pytest.raises(InputError, match=message) as info:
        prepare(dirs, "bad.yaml", rig_path=rig_path)
    assert info.value.exit_code == 2

    args = ["identify", "P1", "--protocol", str(tmp / "bad.yaml"), "--seed", "1", "--results", str(results),
            "--subjects", str(subjects)] + (["--rig", str(rig_path)] if rig_path else [])
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2, result.output
    assert "error:" in result.output

    assert not results.exists() or not any(results.rglob("*.h5"))
    assert trace.events == [] and trace.rigs == [] and trace.stores == []


@pytest.mark.parametrize("option", ["subjects", "results"])
def test_a_folder_option_that_is_a_file_is_bad_input(dirs, trace, option):
    tmp, results, subjects = dirs
    not_a_folder = tmp / f"{option}.txt"
    not_a_folder.write_text("not a folder\n", encoding="utf-8")
    folders = {"subjects_dir": subjects, "results_dir": results, f"{option}_dir": not_a_folder}
    with pytest.raises(InputError):
        prepare_identify("P1", tmp / "short.yaml", seed=1, **folders)
    assert not results.exists() and trace.events == [] and trace.stores == []


# --- the process killed: SIGKILL and SIGTERM --------------------------------------------------------

def start_realtime(tmp, results, subjects, prefix):
    out = open(tmp / "child_output.txt", "w", encoding="utf-8")
    args = prefix + ["identify", "P1", "--protocol", str(tmp / "short.yaml"), "--realtime", "--seed", "1",
                     "--results", str(results), "--subjects", str(subjects)]
    proc = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, cwd=tmp)
    out.close()
    return proc


def wait_then_signal(proc, results, sig, after_s=3.0, timeout_s=30.0):
    """Wait for the session file, then ``after_s`` more seconds of wall time, then send ``sig``."""
    deadline = time.monotonic() + timeout_s
    while not session_files(results):
        assert proc.poll() is None, f"the run ended early with code {proc.returncode}"
        assert time.monotonic() < deadline, "no session file appeared"
        time.sleep(0.02)
    (path,) = session_files(results)
    time.sleep(after_s)
    assert proc.poll() is None, f"the run ended before the signal with code {proc.returncode}"
    os.kill(proc.pid, sig)
    return path, proc.wait(timeout=20)


def test_sigkill_leaves_a_readable_file_and_the_next_run_marks_it_aborted(dirs):
    tmp, results, subjects = dirs
    proc = start_realtime(tmp, results, subjects, [sys.executable, "-m", "fesrun"])
    try:
        path, code = wait_then_signal(proc, results, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert code == -signal.SIGKILL

    # plain h5py opens the killed file; it still says running; the flushed samples are there
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "running"
        assert int(f.attrs["pid"]) == proc.pid
        t = f["steps"][STEP1]["t_s"][()]
        applied = f["steps"][STEP1]["applied_mA"][()]
    assert t.size >= 150, f"only {t.size} samples flushed in ~3 s of a realtime run"
    assert np.all(np.diff(t) > 0)
    np.testing.assert_allclose(t, np.arange(t.size) / RATE_HZ, rtol=0, atol=1e-9)
    assert np.all(applied <= 80.0)

    # a second, quick run for the same subject marks it aborted and says so
    result = CliRunner().invoke(app, ["identify", "P1", "--protocol", str(tmp / "short.yaml"), "--seed", "2",
                                      "--results", str(results), "--subjects", str(subjects)])
    assert result.exit_code == 0, result.output
    flat = "".join(result.output.split())
    assert "anearliersessionthatdidnotfinishwasmarkedaborted" in flat
    assert path.name in flat
    killed = open_session(path)
    assert killed.attrs["status"] == "aborted"
    assert killed.attrs["abort_reason"] == STALE_REASON
    assert killed.attrs["end_time"]
    assert killed.steps[STEP1].attrs["status"] == "aborted"
    assert killed.steps[STEP1].attrs["n_samples"] == t.size
    np.testing.assert_array_equal(killed.steps[STEP1].columns["t_s"], t)
    sessions = session_files(results)
    assert len(sessions) == 2 and open_session(sessions[-1]).attrs["status"] == "complete"
    assert (subjects / "P1.yaml").is_file()


def test_sigterm_stops_the_device_and_marks_the_file_aborted(dirs):
    tmp, results, subjects = dirs
    events_path = tmp / "events.txt"
    proc = start_realtime(tmp, results, subjects, [sys.executable, str(HERE / "killable_run.py"), str(events_path)])
    try:
        path, code = wait_then_signal(proc, results, signal.SIGTERM)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    output = (tmp / "child_output.txt").read_text(encoding="utf-8")
    assert code == 1, output
    flat = "".join(output.split())
    assert "error:stoppedbySIGTERM;stimulationisoffandthesamplesarekeptin" in flat

    # the device was stopped before the store finished, and nothing was sent after
    events = events_path.read_text(encoding="utf-8").splitlines()
    assert events[0] == "start"
    stop = events.index("stop")
    finishes = [i for i, e in enumerate(events) if e.startswith("finish ")]
    assert len(finishes) == 1 and stop < finishes[0]
    assert events[finishes[0]] == "finish aborted stopped by SIGTERM"
    assert not [e for e in events if e.startswith("set_pulses_after_stop")]

    # the file is closed, aborted, and holds the samples up to the signal
    attrs, steps = read_plain(path)
    assert attrs["status"] == "aborted"
    assert attrs["abort_reason"] == "stopped by SIGTERM"
    assert attrs["end_time"]
    step_attrs, columns = steps[STEP1]
    assert step_attrs["status"] == "aborted"
    n = step_attrs["n_samples"]
    assert n >= 250 and {len(c) for c in columns.values()} == {n}
    np.testing.assert_allclose(columns["t_s"], np.arange(n) / RATE_HZ, rtol=0, atol=1e-9)
    assert np.all(columns["applied_mA"] <= 80.0)
    assert not (subjects / "P1.yaml").exists()
