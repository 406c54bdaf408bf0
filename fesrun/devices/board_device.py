"""A sensor/motor board as docs/board-protocol.md specifies it: a state machine for the emulator.

Like :mod:`fesrun.devices.rehastim2_device`: no port and no clock of its own. :meth:`receive`
answers the host's packets at a time ``now_s``; :meth:`tick` streams SAMPLEs at the rate asked,
reading the sensors through ``read_sensors(now_s) -> (encoder_counts, load_cell_raw)`` (the
emulator connects a plant simulation there), and switches the motor off when its commands stop.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Callable

from . import board
from .board import Ack, BoardPacket, Kind, Sample, Status

MOTOR_TIMEOUT_s = 0.1           # no MOTOR_COMMAND for this long while enabled: the motor goes off
FIRMWARE_VERSION = 1


@dataclass
class BoardDevice:
    """The board's state (see the module docstring). Times are seconds on the caller's clock."""

    read_sensors: Callable[[float], tuple[int, int]] = lambda now_s: (0, 0)
    counts_per_rev: int = 4096
    has_motor: bool = False
    emulated: bool = True                       # a model of a board is an emulator: HELLO says so
    rate_Hz: int = 0                            # 0: not streaming
    motor_current_mA: int = 0
    motor_enabled: bool = False
    emergency_stop: bool = False
    log: list = field(default_factory=list)     # (time_s, event)
    _seq: int = 0
    _next_sample_s: float = 0.0
    _last_motor_s: float = 0.0
    _t0_s: float | None = None

    def receive(self, item: BoardPacket | board.BadBoardFrame, now_s: float) -> list[BoardPacket]:
        """Answer one host packet (a damaged frame is dropped without an answer)."""
        if isinstance(item, board.BadBoardFrame):
            return []
        if item.kind == Kind.HELLO_REQUEST:
            features = (board.Feature.MOTOR if self.has_motor else board.Feature(0)) | \
                (board.Feature.EMULATED if self.emulated else board.Feature(0))
            hello = board.Hello(board.PROTOCOL_VERSION, FIRMWARE_VERSION, self.counts_per_rev, features)
            return [self._own(Kind.HELLO, hello.payload())]
        result = 0
        if item.kind == Kind.START_STREAM:
            rate = struct.unpack("<H", item.payload)[0] if len(item.payload) == 2 else None
            if rate is None or not 1 <= rate <= 2000:
                result = -2
            else:
                self.rate_Hz, self._next_sample_s = rate, now_s
                self._t0_s = now_s if self._t0_s is None else self._t0_s
                self.log.append((now_s, f"streaming at {rate} Hz"))
        elif item.kind == Kind.STOP_STREAM:
            self.rate_Hz = 0
            self._motor_off(now_s, "STOP_STREAM")
        elif item.kind == Kind.MOTOR_COMMAND:
            try:
                current, enabled = board.parse_motor_command(item.payload)
            except board.BoardError:
                result = -2
            else:
                if not self.has_motor:
                    result = -3
                elif enabled and self.emergency_stop:
                    result = -3
                elif enabled:
                    self.motor_current_mA, self.motor_enabled = current, True
                    self._last_motor_s = now_s
                else:
                    self._motor_off(now_s, "disabled by the host")
        else:
            result = -1
        return [self._own(Kind.ACK, Ack(item.seq, result).payload())]

    def tick(self, now_s: float) -> list[BoardPacket]:
        """The samples due by ``now_s`` (at most one per call: a late tick is a late sample, not a burst)."""
        if self.motor_enabled and now_s - self._last_motor_s > MOTOR_TIMEOUT_s:
            self._motor_off(now_s, "no motor command for 100 ms")
        if self.emergency_stop and self.motor_enabled:
            self._motor_off(now_s, "emergency switch")
        if not self.rate_Hz or now_s < self._next_sample_s:
            return []
        period = 1.0 / self.rate_Hz
        self._next_sample_s = max(self._next_sample_s + period, now_s - period)
        encoder, load = self.read_sensors(now_s)
        status = (Status.EMERGENCY_STOP if self.emergency_stop else Status(0)) | \
            (Status.MOTOR_ENABLED if self.motor_enabled else Status(0))
        time_us = int(round((now_s - (self._t0_s or 0.0)) * 1e6)) & 0xFFFFFFFF
        sample = Sample(time_us, int(encoder), int(load), status, self.motor_current_mA if self.motor_enabled else 0)
        return [self._own(Kind.SAMPLE, sample.payload())]

    def _motor_off(self, now_s: float, why: str) -> None:
        if self.motor_enabled:
            self.log.append((now_s, f"motor off: {why}"))
        self.motor_current_mA, self.motor_enabled = 0, False

    def _own(self, kind: Kind, payload: bytes) -> BoardPacket:
        packet = BoardPacket(int(kind), self._seq, payload)
        self._seq = (self._seq + 1) & 0xFFFF
        return packet
