"""Devices on pseudo-terminals: what ``fesrun rig emulate`` runs and what the driver tests talk to.

A :class:`PtyEmulator` opens a pseudo-terminal, gives its device end's path (:attr:`port`) to the
host, and in a thread of its own reads what the host sends, hands it to a device model and writes
the answers back, on the wall clock (:func:`time.monotonic`). The device model is a ScienceMode2
state machine (:class:`fesrun.devices.rehastim2_device.RehaStim2Device`).
"""

from __future__ import annotations

import os
import select
import threading
import time
import tty

from . import sciencemode2 as sm2
from .rehastim2_device import RehaStim2Device

TICK_s = 0.002                  # how often the device's own timing (Init repeats, watchdog) is applied


class PtyEmulator:
    """A RehaStim2 on a pseudo-terminal, until :meth:`close`."""

    def __init__(self, device: RehaStim2Device | None = None, clock=time.monotonic):
        self.device = device or RehaStim2Device()
        self.clock = clock
        # the emulator works the master end; the host opens the slave end's path (:attr:`port`)
        self._master, self._slave = os.openpty()
        tty.setraw(self._master)
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self.outgoing = lambda packet: [packet]     # fault injection: what becomes of each answer
        self._parser = sm2.FrameParser()
        self._stop = threading.Event()
        self.lock = threading.Lock()            # held while the device model changes (tests read it under it)
        self._thread = threading.Thread(target=self._run, name=f"emulated rehastim2 {self.port}", daemon=True)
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
                try:
                    os.write(self._master, sm2.encode_frame(packet))
                except OSError:
                    return

    def inject(self, event) -> None:
        """Make the device do ``event(device, now) -> packets`` (a fault: an electrode error...) and send them."""
        with self.lock:
            out = event(self.device, self.clock())
        for packet in out:
            os.write(self._master, sm2.encode_frame(packet))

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
