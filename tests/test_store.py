"""Tests of fesrun.io.store: round trip, streaming, a writer killed with SIGKILL, stale sessions."""

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

import h5py
import numpy as np
import pytest

from fesrun.io import store as store_mod
from fesrun.io.records import COLUMNS, DERIVED, StepRecord
from fesrun.rig.interfaces import Calibration
from fesrun.io.store import (STALE_REASON, SessionStore, decode_attr, encode_attr, list_sessions,
                          mark_stale_sessions, open_session)

ROOT = Path(__file__).resolve().parents[1]
CAL = Calibration(counts_per_rev=4096, zero_counts=100, lever_m=0.3)
DEAD_PID = 2**22 + 1   # above Linux's largest pid_max: never a live process


def wait_for(condition, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError("timed out")
        time.sleep(0.005)


def row(i):
    return (0.001 * i, 0.5 * i, 0.25 * i, i % 4, 3 * i, 0.1 * i, np.nan if i % 2 else 10.0, i % 9, i % 3)


def fill(record, start, stop):
    for i in range(start, stop):
        record.append(*row(i))


def expected(n):
    i = np.arange(n)
    return {"t_s": 0.001 * i, "command_mA": (0.5 * i).astype(np.float32), "encoder_counts": 3 * i,
            "force_N": 0.1 * i, "segment": i % 9}


def test_attr_encoding_round_trips():
    for value in ["plain", "json:looks encoded", 3, 2.5, True, None, [1, "a"], {"a": {"b": [1.5, None]}}]:
        assert decode_attr(encode_attr(value)) == value
    assert decode_attr(encode_attr({"x": np.float32(1.5), "y": np.arange(3)})) == {"x": 1.5, "y": [0, 1, 2]}
    with pytest.raises(TypeError):
        encode_attr(object())


def test_round_trip(tmp_path):
    attrs = {"protocol": {"name": "identify", "steps": [1, 2]}, "note": "json:not json", "rate_Hz": 1000,
             "ratio": 0.5, "dry": False, "nothing": None}
    store = SessionStore.create(tmp_path, "P1", "identify", attrs, flush_interval_s=0.05)
    assert store.path.parent == tmp_path / "P1" and store.path.name.endswith("_identify.h5")
    assert store.stale_marked == []
    record = StepRecord("01_ramp", {"kind": "threshold_ramp", "phase_names": ["rest", "ramp"]}, capacity=500)
    store.begin_step(record, CAL)
    fill(record, 0, 1500)   # grows the record past its capacity while streaming
    wait_for(lambda: store.rows_flushed(record) == 1500)
    fill(record, 1500, 3000)
    store.end_step(record, "complete")
    store.write_fit("knee", {"alpha": 1.0, "names": ["a", "b"], "cov": np.eye(2)})
    store.write_fit("knee", {"alpha": 2.0, "cov": np.eye(3)})   # replaces
    store.set_attrs(summary={"steps": 1})
    store.finish("complete")
    assert store.error is None

    s = open_session(store.path)
    assert s.attrs["status"] == "complete" and s.attrs["end_time"] and s.attrs["abort_reason"] == ""
    assert datetime.fromisoformat(s.attrs["start_time"]).tzinfo == timezone.utc
    assert s.attrs["format"] == "fesrun-session-1" and s.attrs["subject_id"] == "P1"
    assert s.attrs["pid"] == os.getpid() and s.attrs["hostname"] == socket.gethostname()
    for key, value in attrs.items():
        assert s.attrs[key] == value
    assert s.attrs["summary"] == {"steps": 1}
    step = s.steps["01_ramp"]
    assert step.attrs == {"kind": "threshold_ramp", "phase_names": ["rest", "ramp"], "status": "complete",
                          "n_samples": 3000}
    assert list(step.columns) == [*COLUMNS, *DERIVED]
    for name, values in expected(3000).items():
        np.testing.assert_array_equal(step.columns[name], values)
    assert step.columns["t_s"].dtype == np.float64 and step.columns["clamp"].dtype == np.int8
    counts = step.columns["encoder_counts"]
    np.testing.assert_allclose(step.columns["knee_deg"], np.degrees((counts - 100) * 2 * np.pi / 4096))
    np.testing.assert_allclose(step.columns["torque_Nm"], step.columns["force_N"] * 0.3)
    assert step.units["torque_Nm"] == "N m" and step.units["clamp"] == ""
    with h5py.File(store.path, "r") as f:
        for name, spec in {**COLUMNS, **DERIVED}.items():
            assert f["steps/01_ramp"][name].attrs["units"] == spec[1]
            assert f["steps/01_ramp"][name].attrs["description"] == spec[2]
    assert list(s.fits) == ["knee"] and s.fits["knee"]["alpha"] == 2.0
    np.testing.assert_array_equal(s.fits["knee"]["cov"], np.eye(3))


def test_streams_while_rows_keep_coming(tmp_path):
    store = SessionStore.create(tmp_path, "P1", "trial", {}, flush_interval_s=0.05)
    record = StepRecord("01_sinusoid", {}, capacity=10_000)
    store.begin_step(record, CAL)
    seen = []
    for batch in range(10):
        fill(record, 200 * batch, 200 * (batch + 1))
        time.sleep(0.02)
        seen.append(store.rows_flushed(record))
    assert seen == sorted(seen) and len(set(seen)) > 1   # flushed as the rows came, not all at the end
    wait_for(lambda: store.rows_flushed(record) == 2000)   # on disk without end_step
    store.finish("complete")   # writes the rest of a step still streaming
    step = open_session(store.path).steps["01_sinusoid"]
    assert step.attrs["status"] == "complete" and step.attrs["n_samples"] == 2000
    np.testing.assert_array_equal(step.columns["t_s"], expected(2000)["t_s"])


def test_the_writer_keeps_out_of_the_loops_samples(tmp_path, monkeypatch):
    """With a wall-clock loop's next sample always near (loop_due_s), the writer makes no h5py call;
    it writes in the loop's idle time, and when the loop stops sampling."""
    monkeypatch.setattr(store_mod, "LOOP_BUSY_s", 0.2)     # (longer than a stall of this test's own thread)
    appends = []                                            # when the writer changed a dataset
    resize = h5py.Dataset.resize
    monkeypatch.setattr(h5py.Dataset, "resize", lambda ds, *a, **k: (appends.append(time.monotonic()),
                                                                     resize(ds, *a, **k))[1])
    store = SessionStore.create(tmp_path, "P1", "trial", {}, flush_interval_s=0.02)
    record = StepRecord("01_sinusoid", {}, capacity=10_000)
    store.begin_step(record, CAL)
    fill(record, 0, 500)
    until = time.monotonic() + 0.3                 # 15 flush intervals with a sample always about to start
    while time.monotonic() < until:
        store.loop_due_s = time.monotonic() + 0.5 * store_mod.QUIET_BEFORE_s
        time.sleep(0.0005)
    assert store.rows_flushed(record) == 0 and not appends
    # samples due every 10 ms, the loop idle between them: the writer catches up there
    deadline = time.monotonic() + 5.0
    while store.rows_flushed(record) < 500 and time.monotonic() < deadline:
        store.loop_due_s = time.monotonic() + 0.01
        time.sleep(0.01)
    assert store.rows_flushed(record) == 500 and appends
    fill(record, 500, 700)
    store.loop_due_s = time.monotonic()            # the last sample: then the loop stops (a prompt, a fit)
    wait_for(lambda: store.rows_flushed(record) == 700, timeout_s=1.0)
    store.finish("complete")


def test_sigkill_keeps_flushed_rows(tmp_path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    child = subprocess.Popen([sys.executable, str(ROOT / "tests" / "store_child.py"), str(tmp_path), "0.1"],
                             stdout=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    watchdog = threading.Timer(20.0, child.kill)   # never hang the suite on a stuck child
    watchdog.start()
    try:
        path = Path(child.stdout.readline().split(" ", 1)[1].strip())
        flushed = 0
        while flushed < 1000:
            line = child.stdout.readline()
            assert line.startswith("flushed "), f"child said {line!r}"
            flushed = int(line.split()[1])
        assert mark_stale_sessions(path.parent) == []   # its writer is alive
        if os.environ.get("HDF5_USE_FILE_LOCKING", "").upper() != "FALSE":
            with pytest.raises(OSError, match="lock"):
                h5py.File(path, "r")                     # HDF5's flock keeps readers out meanwhile
        os.kill(child.pid, signal.SIGKILL)
        child.wait()   # reaped: a zombie would still count as alive
    finally:
        watchdog.cancel()
        if child.poll() is None:
            child.kill()
        child.stdout.close()
    assert child.returncode == -signal.SIGKILL

    with h5py.File(path, "r") as f:   # plain open: no h5clear, lock gone with the process
        assert f.attrs["status"] == "running"
        group = f["steps/01_stream"]
        n = group["t_s"].shape[0]
        assert n >= flushed
        assert {group[name].shape[0] for name in group} == {n}
        t = group["t_s"][()]
        i = np.arange(n)
        np.testing.assert_array_equal(t, 0.001 * i)
        assert np.all(np.diff(t) > 0)
        np.testing.assert_array_equal(group["encoder_counts"][()], i)
        np.testing.assert_allclose(group["knee_deg"][()], np.degrees(i * 2 * np.pi / 4096))

    assert mark_stale_sessions(path.parent) == [path]
    assert mark_stale_sessions(path.parent) == []
    s = open_session(path)
    assert s.attrs["status"] == "aborted" and s.attrs["abort_reason"] == STALE_REASON and s.attrs["end_time"]
    assert s.attrs["plan"] == {"rate_Hz": 2000}
    assert s.steps["01_stream"].attrs["status"] == "aborted" and s.steps["01_stream"].attrs["n_samples"] == n


def _running_file(path, hostname, pid):
    with h5py.File(path, "w") as f:
        f.attrs.update({"status": "running", "hostname": hostname, "pid": pid, "end_time": ""})


def test_mark_stale_sessions_rules(tmp_path):
    assert mark_stale_sessions(tmp_path / "nobody") == []
    subject = tmp_path / "P1"
    done = SessionStore.create(tmp_path, "P1", "identify", {})
    done.finish("complete")
    live = SessionStore.create(tmp_path, "P1", "trial", {})   # running, written by this (live) process
    _running_file(subject / "alive.h5", socket.gethostname(), os.getpid())
    _running_file(subject / "elsewhere.h5", "another-host", DEAD_PID)
    _running_file(subject / "dead.h5", socket.gethostname(), DEAD_PID)
    (subject / "garbage.h5").write_bytes(b"not hdf5")
    assert mark_stale_sessions(subject) == [subject / "dead.h5"]
    with h5py.File(subject / "dead.h5", "r") as f:
        assert f.attrs["status"] == "aborted" and f.attrs["end_time"]
    for name, status in [("alive.h5", "running"), ("elsewhere.h5", "running"), (done.path.name, "complete")]:
        assert open_session(subject / name).attrs["status"] == status
    live.finish("complete")
    _running_file(subject / "dead2.h5", socket.gethostname(), DEAD_PID)
    again = SessionStore.create(tmp_path, "P1", "trial", {})
    assert again.stale_marked == [subject / "dead2.h5"]
    again.finish("complete")


class BrokenCalibration(Calibration):
    def knee_rad(self, counts):
        raise RuntimeError("broken calibration")


def test_writer_error_is_kept_and_finish_closes(tmp_path):
    store = SessionStore.create(tmp_path, "P1", "trial", {}, flush_interval_s=0.02)
    record = StepRecord("01_step", {}, capacity=100)
    store.begin_step(record, BrokenCalibration())
    fill(record, 0, 10)
    wait_for(lambda: store.error is not None)
    assert isinstance(store.error, RuntimeError) and not store._thread.is_alive()
    store.finish("complete")
    s = open_session(store.path)   # closed: opens (a still-open file would be locked to others only)
    assert s.attrs["status"] == "aborted" and "broken calibration" in s.attrs["abort_reason"]
    assert s.steps["01_step"].attrs["status"] == "aborted" and s.steps["01_step"].attrs["n_samples"] == 0


def test_finish_is_idempotent_and_context_manager(tmp_path):
    store = SessionStore.create(tmp_path, "P1", "trial", {})
    store.finish("complete")
    end_time = open_session(store.path).attrs["end_time"]
    store.finish("aborted", "again")   # no-op
    assert open_session(store.path).attrs["status"] == "complete"
    assert open_session(store.path).attrs["end_time"] == end_time
    with pytest.raises(RuntimeError, match="finished"):
        store.set_attrs(x=1)

    with pytest.raises(ValueError):
        with SessionStore.create(tmp_path, "P1", "trial", {}) as failing:
            record = StepRecord("01_step", {}, capacity=100)
            failing.begin_step(record, CAL)
            fill(record, 0, 50)
            raise ValueError("stop now")
    s = open_session(failing.path)
    assert s.attrs["status"] == "aborted" and s.attrs["abort_reason"] == repr(ValueError("stop now"))
    assert s.steps["01_step"].attrs == {"status": "aborted", "n_samples": 50}
    with SessionStore.create(tmp_path, "P1", "trial", {}) as ok:
        pass
    assert open_session(ok.path).attrs["status"] == "complete"


def test_file_names_and_listing(tmp_path, monkeypatch):
    moment = datetime(2026, 1, 2, 3, 4, 5, tzinfo=timezone.utc)
    monkeypatch.setattr(store_mod, "_utc_now", lambda: moment)
    paths = []
    for _ in range(3):
        s = SessionStore.create(tmp_path, "P1", "identify", {})
        s.finish("complete")
        paths.append(s.path)
    assert [p.name for p in paths] == ["2026-01-02T03-04-05_identify.h5", "2026-01-02T03-04-05_identify-2.h5",
                                       "2026-01-02T03-04-05_identify-3.h5"]
    (tmp_path / "P1" / "2026-01-02T03-04-05_identify-10.h5").touch()
    (tmp_path / "P1" / "2026-01-01T00-00-00_trial.h5").touch()
    assert [p.name for p in list_sessions(tmp_path, "P1")] == [
        "2026-01-01T00-00-00_trial.h5", *[p.name for p in paths], "2026-01-02T03-04-05_identify-10.h5"]
    assert open_session(paths[0]).attrs["start_time"] == "2026-01-02T03:04:05.000+00:00"


def test_rejects_reserved_attrs_and_bad_names(tmp_path):
    with pytest.raises(ValueError, match="status"):
        SessionStore.create(tmp_path, "P1", "trial", {"status": "complete"})
    for bad in ("../P1", "P1\n", "P1/x", ""):
        with pytest.raises(ValueError, match="subject id"):
            SessionStore.create(tmp_path, bad, "trial", {})
    with pytest.raises(ValueError, match="session kind"):
        SessionStore.create(tmp_path, "P1", "trial/../../x", {})
    assert not (tmp_path / "P1").exists()
