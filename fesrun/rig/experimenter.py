"""The experimenter of a real rig: who locks the arm, hangs a weight, holds and drops the leg, taps the shank.

A real leg-extension machine can't do these by itself. The serial rig's fixture
(:class:`fesrun.rig.manual.ManualFixture`) asks for them through an *experimenter*:

* :class:`TerminalExperimenter` -- a person at fesrun's terminal: the request is printed and
  answered by Enter (``a`` + Enter aborts the run);
* :class:`PortExperimenter` -- the scripted experimenter of an emulated lab
  (:mod:`fesrun.rig.emulated_lab`), on a pseudo-terminal of its own, one JSON object per line:
  the host sends ``{"id": 3, "do": "lock", "knee_deg": 60}`` and the lab answers
  ``{"done": 3}`` once its plant's arm is there; a cue (``"let_go"``, ``"tap"``) gets no answer.

Both answer without blocking (:meth:`poll`), so that the fixture keeps reading the sensors -- the
emergency switch, a lost link, the knee's limits -- while it waits.
"""

from __future__ import annotations

import select
import sys
from dataclasses import asdict, dataclass
from typing import Protocol, TextIO

from ..devices.emulators import JSON_LINES, JsonLines
from ..errors import DeviceError

DONE, ABORT = "done", "abort"


@dataclass(frozen=True)
class Request:
    """One thing the experimenter is asked to do.

    Attributes
    ----------
    do : str
        ``lock`` (the machine's arm at ``knee_deg``), ``release`` (the arm free), ``hold`` (the
        relaxed leg by hand at ``knee_deg``), ``let_go`` (drop it: a cue), ``mass`` (hang
        ``mass_kg``, 0 = none), ``taps`` (a step with taps is about to start), ``tap`` (tap now,
        about ``torque_Nm``: a cue), ``tap_end`` (a cue).
    text : str
        What the terminal says.
    """

    do: str
    text: str
    knee_deg: float | None = None
    mass_kg: float | None = None
    torque_Nm: float | None = None


class Experimenter(Protocol):
    """Whoever answers a rig's requests (see the module docstring)."""

    def ask(self, request: Request) -> None:
        """Put ``request`` to the experimenter; its answer comes through :meth:`poll`."""

    def poll(self) -> str | None:
        """Return :data:`DONE`, :data:`ABORT` or None (no answer yet); never wait."""

    def cue(self, request: Request) -> None:
        """Tell the experimenter to act now (no answer is awaited)."""

    def close(self) -> None:
        """Release the channel."""


class TerminalExperimenter:
    """A person at fesrun's terminal: requests on ``out``, answers (a line) on ``inp``."""

    def __init__(self, inp: TextIO | None = None, out: TextIO | None = None):
        self.inp = inp if inp is not None else sys.stdin
        self._out = out

    @property
    def out(self) -> TextIO:
        # sys.stderr looked up at each write: a progress display that redirects it prints above itself
        return self._out if self._out is not None else sys.stderr

    @property
    def available(self) -> bool:
        """True when there is a terminal to answer on (a run that needs one refuses to start without)."""
        try:
            return self.inp.isatty()
        except (AttributeError, ValueError):
            return False

    def ask(self, request: Request) -> None:
        self.out.write(f"\n>>> {request.text}\n    Press Enter when done (a + Enter stops the run; "
                       f"stimulation is off meanwhile).\n")
        self.out.flush()

    def poll(self) -> str | None:
        ready, _, _ = select.select([self.inp], [], [], 0)
        if not ready:
            return None
        line = self.inp.readline()
        if line == "":                          # the terminal went away: nobody can answer
            raise DeviceError("the terminal closed while fesrun waited for the experimenter")
        return ABORT if line.strip().lower() in ("a", "abort", "q", "quit", "stop") else DONE

    def cue(self, request: Request) -> None:
        self.out.write(f">>> {request.text}\n")
        self.out.flush()

    def close(self) -> None:
        return None


class PortExperimenter:
    """The emulated lab's scripted experimenter on ``url`` (JSON lines; see the module docstring)."""

    def __init__(self, url: str):
        import serial
        try:
            self._port = serial.serial_for_url(url, baudrate=115200, timeout=0, write_timeout=0.5)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceError(f"can't open the emulated experimenter's port {url}: {exc}") from None
        self.url = url
        self._id = 0
        self._waiting: int | None = None
        self._lines = JsonLines()

    available = True

    def _send(self, request: Request, ident: int | None) -> None:
        message = {k: v for k, v in asdict(request).items() if v is not None and k != "text"}
        message["id"] = ident
        try:
            self._port.write(JSON_LINES.encode(message))
        except Exception as exc:                # (pyserial's SerialException, SerialTimeoutException, OSError)
            raise DeviceError(f"writing to the emulated experimenter failed: {exc}") from None

    def ask(self, request: Request) -> None:
        self._id += 1
        self._waiting = self._id
        self._send(request, self._id)

    def cue(self, request: Request) -> None:
        self._send(request, None)

    def poll(self) -> str | None:
        try:
            chunk = self._port.read(self._port.in_waiting or 1)
        except Exception as exc:
            raise DeviceError(f"reading from the emulated experimenter failed: {exc}") from None
        for answer in self._lines.feed(chunk):  # (a damaged line is no answer)
            if answer.get("done") == self._waiting:
                self._waiting = None
                return DONE
            if answer.get("abort") == self._waiting:
                self._waiting = None
                return ABORT
        return None

    def close(self) -> None:
        self._port.close()


def make_experimenter(port: str | None) -> TerminalExperimenter | PortExperimenter:
    """The rig file's ``experimenter: {port}`` (an emulated lab's), or the person at this terminal."""
    return PortExperimenter(port) if port else TerminalExperimenter()
