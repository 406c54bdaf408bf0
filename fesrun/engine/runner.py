"""The sampled loop: executes step plans on a rig, paces time, enforces safety, streams samples.

One sample of the loop, in this order:

1. move or free the arm if the plan's lock angle changed;
2. read the sensors (the state at the start of the interval);
3. command the current for the interval -- through the rig's clamp, always;
4. record the sample (the store's writer thread takes it to disk, off this path);
5. wait for the next sample time (the simulator integrates, a real rig sleeps).

Any exception, Ctrl-C or SIGTERM stops stimulation *first*, then the session is marked aborted and
its samples are kept. A realtime run that misses its deadline ``max_late_samples`` times in a row
stops the same way.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from contextlib import contextmanager
from typing import Callable, Iterator

from dataclasses import dataclass

import numpy as np

from ..control.base import ESTIMATE_UNITS, Controller, Reference
from ..errors import DeadlineError, DeviceError
from ..models import current_for_stimulation, normalized_stimulation
from ..protocol.plans import StepPlan
from ..protocol.schema import Step
from ..io.records import CLAMP_CODES, StepRecord
from ..rig.interfaces import Calibration, Rig
from ..io.store import SessionStore

ProgressFn = Callable[[Step, float, float], None]   # (step, seconds done in step, step duration s)


class Runner:
    """Run plans on a rig and record them into a session store.

    Parameters
    ----------
    rig : Rig
        Its ``stimulator`` is the clamped one.
    store : SessionStore
    channel : int
        Stimulator channel of the quadriceps.
    pulse_width_us : float
        Pulse width of every command, us.
    sample_rate_Hz : float
        Rate of the loop, Hz.
    progress : callable, optional
        Called about 10 times a second of wall time with ``(step, done_s, total_s)``.
    max_late_samples : int
        Consecutive samples later than one sample interval that stop a realtime run.
    """

    def __init__(self, rig: Rig, store: SessionStore, channel: int, pulse_width_us: float, sample_rate_Hz: float,
                 progress: ProgressFn | None = None, max_late_samples: int = 5):
        self.rig = rig
        self.store = store
        self.channel = channel
        self.pulse_width_us = pulse_width_us
        self.dt_s = 1.0 / sample_rate_Hz
        self.progress = progress
        self.max_late_samples = max_late_samples
        self._lock_rad = math.nan

    def run_step(self, step: Step, plan: StepPlan, link: ControlLink | None = None) -> StepRecord:
        """Execute one step's plan and return its record (also streamed to the store).

        A closed-loop plan needs ``link``: its controller decides the current of every sample.
        On any exception (Ctrl-C included) the stimulator is stopped before the exception leaves.
        """
        stim = self.rig.stimulator
        attrs = {"kind": step.kind, "name": step.name, "index": step.index, "settings": step.params,
                 "phase_names": list(plan.phase_names), "notes": plan.notes, "protocol_line": step.line,
                 "sample_rate_Hz": 1.0 / self.dt_s}
        if plan.closed_loop and link is None:
            raise ValueError(f"step {step.name} is closed-loop: run_step needs the controller link")
        extra = link.columns() if plan.closed_loop else {}
        record = StepRecord(group=step.group, attrs=attrs, capacity=plan.n, extra=extra)
        self.store.begin_step(record, self.rig.calibration)
        try:
            if plan.closed_loop:
                self._closed_loop(step, plan, record, link)
            else:
                self._loop(step, plan, record)
        except BaseException:
            stim.stop()                     # first: nothing else runs before the current is off
            self._set_disturbance(0.0)
            raise
        # Between steps nothing is stimulated, whatever the next step does first.
        stim.set_pulses(self.channel, 0.0, self.pulse_width_us)
        self.store.end_step(record, "complete")
        if self.progress is not None:
            self.progress(step, plan.n * self.dt_s, plan.n * self.dt_s)
        return record

    def _loop(self, step: Step, plan: StepPlan, record: StepRecord) -> None:
        """Run a step's samples (the order within a sample is in the module docstring)."""
        rig = self.rig
        stim, sensors, clock, fixture = rig.stimulator, rig.sensors, rig.clock, rig.fixture
        dt, ch, pw = self.dt_s, self.channel, self.pulse_width_us
        # plain lists and locals: this loop runs a hundred times per second of every session
        currents, locks = plan.current_mA.tolist(), plan.lock_knee_rad.tolist()
        segments, phases = plan.segment.tolist(), plan.phase.tolist()
        append, n, duration = record.append, plan.n, plan.n * dt
        t0 = clock.now()
        end_sample = _SampleEnd(self, step, duration).__call__
        for k in range(n):
            t = t0 + k * dt
            lock = locks[k]
            if not _same_lock(lock, self._lock_rad):
                if math.isnan(lock):
                    fixture.release()
                else:
                    fixture.lock(lock)
                self._lock_rad = lock
            reading = sensors.read()
            command = currents[k]
            applied = stim.set_pulses(ch, command, pw)
            append(t, command, applied, CLAMP_CODES[stim.last_clamp], reading.encoder_counts, reading.force_N,
                   math.degrees(lock), segments[k], phases[k])
            end_sample(k, t)


    def _set_disturbance(self, torque_Nm: float) -> None:
        if self.rig.disturbance is not None:
            self.rig.disturbance.set_torque(torque_Nm)

    def _closed_loop(self, step: Step, plan: StepPlan, record: StepRecord, link: ControlLink) -> None:
        """Run a closed-loop step: each sample the controller turns the measured angle into a current.

        Per sample: read; convert to the controller's frame; ``controller.update``; convert its
        normalised stimulation to mA with the subject's fitted recruitment (eq. 4.5); command it
        through the clamp; record the sample with the reference and the controller's estimates;
        wait. The controller learns what was *applied* (after the clamp) at the next sample.
        """
        rig, ctrl = self.rig, link.controller
        stim, sensors, clock, fixture = rig.stimulator, rig.sensors, rig.clock, rig.fixture
        dt, ch, pw = self.dt_s, self.channel, self.pulse_width_us
        ref = plan.reference
        if not math.isnan(self._lock_rad):
            fixture.release()
            self._lock_rad = math.nan
        thetas, rates, accels = ref.theta_rad.tolist(), ref.theta_dot_rad_s.tolist(), ref.theta_ddot_rad_s2.tolist()
        pushes = ref.disturbance_Nm.tolist()
        segments = plan.segment.tolist()
        cols = record.columns
        est_cols = [cols[f"est_{name}"] for name in ctrl.estimate_names]
        ref_col, theta_col, u_col = cols["theta_ref_deg"], cols["theta_deg"], cols["u_command"]
        push_col = cols["disturbance_Nm"]
        append, n, duration = record.append, plan.n, plan.n * dt
        to_theta, to_mA, to_u = link.theta_rad, link.current_mA, link.stimulation
        deg = 180.0 / math.pi
        t0 = clock.now()
        reading = sensors.read()
        ctrl.reset(t0, to_theta(reading.encoder_counts))
        applied_u, push = 0.0, 0.0
        end_sample = _SampleEnd(self, step, duration).__call__
        for k in range(n):
            t = t0 + k * dt
            if pushes[k] != push:
                push = pushes[k]
                self._set_disturbance(push)
            reading = sensors.read()
            theta = to_theta(reading.encoder_counts)
            command = ctrl.update(t, theta, Reference(thetas[k], rates[k], accels[k]), applied_u)
            current = to_mA(command.stimulation)
            applied = stim.set_pulses(ch, current, pw)
            applied_u = to_u(applied)
            i = record.filled               # the extra columns of this row first, then append
            ref_col[i] = thetas[k] * deg
            theta_col[i] = theta * deg
            u_col[i] = command.stimulation
            push_col[i] = push
            for col, value in zip(est_cols, ctrl.estimates()):
                col[i] = value
            append(t, current, applied, CLAMP_CODES[stim.last_clamp], reading.encoder_counts, reading.force_N,
                   math.nan, segments[k], 0)
            end_sample(k, t)
        self._set_disturbance(0.0)


THRESHOLD_DEAD_BAND_MA = 0.5


@dataclass
class ControlLink:
    """How a controller meets the rig: its frame, its recruitment, and the columns it adds.

    Attributes
    ----------
    controller : Controller
    calibration : Calibration
        The rig's encoder calibration (counts to the anatomical angle).
    theta_eq_rad : float
        The controller's subject file's ``theta_eq``: ``theta = pi/2 - phi - theta_eq`` (eq. 4.6).
    threshold_mA, saturation_mA : float
        The subject file's fitted recruitment, for eq. 4.5 and its inverse.
    """

    controller: Controller
    calibration: Calibration
    theta_eq_rad: float
    threshold_mA: float
    saturation_mA: float

    def theta_rad(self, encoder_counts: int) -> float:
        """Return the controller-frame shank angle in rad for an encoder reading."""
        return 0.5 * math.pi - self.calibration.knee_rad(encoder_counts) - self.theta_eq_rad

    def current_mA(self, u: float) -> float:
        """Return the current for normalised stimulation ``u`` (eq. 4.5; 0 mA for u = 0, ERRATA).

        A NaN stays NaN, so that the clamp stops the trial instead of quietly sending 0 mA.
        """
        if u != u:
            return math.nan
        current = float(current_for_stimulation(u, self.threshold_mA, self.saturation_mA))
        # A current within half a mA of threshold gives no force (it rounds to the threshold at the
        # stimulator's whole-mA steps) but is felt: send nothing instead (e.g. an NMPC at rest).
        return 0.0 if current - self.threshold_mA < THRESHOLD_DEAD_BAND_MA else current

    def stimulation(self, current_mA: float) -> float:
        """Return the normalised stimulation of an applied current (eq. 2.7 as ERRATA corrects it)."""
        return float(normalized_stimulation(current_mA, self.threshold_mA, self.saturation_mA))

    def columns(self) -> dict:
        """Return the closed-loop step's extra record columns (see :data:`fesrun.io.records.COLUMNS`)."""
        cols = {
            "theta_ref_deg": (np.float64, "deg", "reference: shank angle above the subject's rest (controller frame)"),
            "theta_deg": (np.float64, "deg", "measured shank angle in the controller's frame"),
            "u_command": (np.float64, "", "normalised stimulation the controller asked for (eq. 4.5)"),
            "disturbance_Nm": (np.float64, "N m", "torque the rig applied to the shank (simulated taps), extension +"),
        }
        for name in self.controller.estimate_names:
            cols[f"est_{name}"] = (np.float64, ESTIMATE_UNITS.get(name, ""), f"controller estimate: {name}")
        return cols


class _SampleEnd:
    """The end of every sample, open- or closed-loop: the writer's health, pacing, deadlines, progress.

    Raises :class:`DeviceError` if the results file's writer failed, and :class:`DeadlineError` after
    ``max_late_samples`` consecutive samples later than one sample interval.
    """

    def __init__(self, runner: Runner, step: Step, duration_s: float):
        self.runner, self.step, self.duration_s = runner, step, duration_s
        self.late_streak = 0
        self.next_report = time.monotonic()

    def __call__(self, k: int, t: float) -> None:
        r = self.runner
        dt = r.dt_s
        if r.store.error is not None:
            raise DeviceError(f"writing the results file failed: {r.store.error}")
        lateness = r.rig.clock.wait_until(t + dt)
        if lateness > dt:
            self.late_streak += 1
            if self.late_streak >= r.max_late_samples:
                raise DeadlineError(f"the loop was late by more than one sample ({dt * 1e3:.0f} ms) "
                                    f"{self.late_streak} times in a row at t = {t:.2f} s")
        else:
            self.late_streak = 0
        if r.progress is not None and time.monotonic() >= self.next_report:
            r.progress(self.step, (k + 1) * dt, self.duration_s)
            self.next_report = time.monotonic() + 0.1


def _same_lock(a: float, b: float) -> bool:
    """True when two lock angles (rad, NaN = free) ask for the same fixture state."""
    return a == b or (math.isnan(a) and math.isnan(b))


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Make SIGTERM and SIGINT raise KeyboardInterrupt in the block, so either stops stimulation first.

    SIGINT gets Python's own handler even where the process started with it ignored (a shell does
    that to background jobs): a run that stimulates must always answer Ctrl-C.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_sigterm(signum, frame):
        raise KeyboardInterrupt("SIGTERM")

    previous_term = signal.signal(signal.SIGTERM, on_sigterm)
    previous_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous_term)
        signal.signal(signal.SIGINT, previous_int)
