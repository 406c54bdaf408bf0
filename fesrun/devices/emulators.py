"""Devices on pseudo-terminals: what ``fesrun rig emulate`` runs and what the driver tests talk to.

A :class:`PtyEmulator` opens a pseudo-terminal, gives its device end's path (:attr:`port`) to the
host, and in a thread of its own reads what the host sends, hands it to a device model and writes
the answers back, on the wall clock (:func:`time.monotonic`). The device models are state machines
of the protocols: the RehaStim2's ScienceMode2 (:mod:`fesrun.devices.rehastim2_device`) and
fesrun's board protocol (:mod:`fesrun.devices.board_device`).
"""

from __future__ import annotations

import json
import os
import select
import threading
import time
import tty
from dataclasses import dataclass
from typing import Callable

from . import board
from . import sciencemode2 as sm2
from .rehastim2_device import RehaStim2Device


@dataclass(frozen=True)
class WireFormat:
    """How a device's packets are framed: a parser of the host's bytes and an encoder of its answers."""

    parser: Callable[[], object]
    encode: Callable[[object], bytes]


class JsonLines:
    """A parser of one JSON object per line (the emulated lab's scripted experimenter); damaged lines are dropped."""

    def __init__(self):
        self._buffer = b""

    def feed(self, chunk: bytes) -> list:
        self._buffer += chunk
        *lines, self._buffer = self._buffer.split(b"\n")
        out = []
        for line in lines:
            try:
                item = json.loads(line)
            except ValueError:
                continue
            if isinstance(item, dict):
                out.append(item)
        return out


SCIENCEMODE2 = WireFormat(sm2.FrameParser, sm2.encode_frame)
BOARD = WireFormat(board.BoardParser, board.encode_packet)
JSON_LINES = WireFormat(JsonLines, lambda item: (json.dumps(item) + "\n").encode())

TICK_s = 0.002                  # how often the device's own timing (Init repeats, watchdog) is applied


class PtyEmulator:
    """A device model (by default a RehaStim2) on a pseudo-terminal, until :meth:`close`.

    ``device`` has ``receive(packet_or_bad_frame, now_s) -> packets`` and ``tick(now_s) -> packets``.
    """

    def __init__(self, device=None, wire: WireFormat = SCIENCEMODE2, clock=time.monotonic):
        self.device = device if device is not None else RehaStim2Device()
        self.wire = wire
        self.clock = clock
        # the emulator works the master end; the host opens the slave end's path (:attr:`port`)
        self._master, self._slave = os.openpty()
        tty.setraw(self._master)
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        # fault injection: what becomes of each answer -- packets, or ("raw", bytes) for damaged ones
        self.outgoing = lambda packet: [packet]
        self._parser = wire.parser()
        self._stop = threading.Event()
        self.lock = threading.Lock()            # held while the device model changes (tests read it under it)
        self._thread = threading.Thread(target=self._run, name=f"emulated {type(self.device).__name__} {self.port}",
                                        daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], TICK_s)
            now = self.clock()
            out = []
            with self.lock:
                if ready:
                    try:
                        chunk = os.read(self._master, 4096)
                    except OSError:
                        return
                    for item in self._parser.feed(chunk):
                        out += self.device.receive(item, now)
                out += self.device.tick(now)
            for packet in (p for answer in out for p in self.outgoing(answer)):
                # (a fault filter may return ("raw", bytes): bytes that go on the wire as they are)
                raw = packet[1] if isinstance(packet, tuple) else self.wire.encode(packet)
                try:
                    os.write(self._master, raw)
                except OSError:
                    return

    def inject(self, event) -> None:
        """Make the device do ``event(device, now) -> packets`` (a fault: an electrode error...) and send them."""
        with self.lock:
            out = event(self.device, self.clock())
        for packet in out:
            os.write(self._master, self.wire.encode(packet))

    def send_later(self, packet, delay_s: float) -> None:
        """Put ``packet`` on the wire ``delay_s`` from now (a late answer), from a timer thread."""
        def send():
            if not self._stop.is_set():
                try:
                    os.write(self._master, self.wire.encode(packet))
                except OSError:
                    pass
        timer = threading.Timer(delay_s, send)
        timer.daemon = True
        timer.start()

    def close(self) -> None:
        """Stop the device's thread and close the pseudo-terminal."""
        self._stop.set()
        self._thread.join(timeout=1.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> PtyEmulator:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
