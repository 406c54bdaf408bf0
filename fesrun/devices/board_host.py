"""The host side of fesrun's board protocol: the rig's sensors (and, on a hybrid rig, its motor) over serial.

:class:`BoardSensors` implements :class:`fesrun.rig.interfaces.Sensors`: :meth:`BoardSensors.read`
never waits; it takes every SAMPLE that arrived and returns the newest as a
:class:`~fesrun.rig.interfaces.Reading` (the load cell in N through the rig file's calibration).
It stops the run (:class:`fesrun.errors.DeviceError`) when the board's data can't be trusted:

* **stale** -- no new sample for ``stale_s`` (the stream stopped, the cable came out);
* **frozen** -- samples keep coming but the board's clock does not advance;
* **lost** -- more than ``max_lost`` samples missing in a row (a gap in ``seq``);
* the board's own **status**: the emergency switch, an encoder, load-cell or motor fault.

On a hybrid rig it is also the knee motor's drive (:meth:`BoardSensors.set_current_mA`, behind
:class:`fesrun.rig.motor.SafeMotor`): a MOTOR_COMMAND never waits; its ACK is checked by the
next :meth:`~BoardSensors.read`, and a refusal or an ACK missing for ``ack_s`` stops the run. The
board itself switches the motor off 100 ms after its last command (docs/board-protocol.md), so a
host that stops commanding -- a prompt, a crash -- leaves no torque on. :meth:`BoardSensors.stop`
disables the drive and waits for the board to confirm it.

Every gap and duplicate is counted in :attr:`BoardSensors.counts` for the session file.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

from ..errors import DeviceError
from ..rig.interfaces import Reading
from . import board
from .board import BoardPacket, Kind, Status

BAUD = 921600
HELLO_s = 1.0                   # waiting for HELLO and for a command's ACK


@dataclass
class BoardSensors:
    """The board on ``url`` streaming at ``rate_Hz``; ``load_cell`` maps raw units to N (``N_per_unit``, ``offset``)."""

    url: str
    rate_Hz: int = 100
    counts_per_rev: int | None = None           # the rig file's; checked against the board's HELLO
    N_per_unit: float = 1.0
    offset: float = 0.0
    stale_s: float = 0.05
    max_lost: int = 5
    frozen_samples: int = 5
    now: Callable[[], float] = time.monotonic  # the session clock, for Reading.t_s
    clock: Callable[[], float] = time.monotonic
    hello: board.Hello | None = None
    counts: dict = field(default_factory=lambda: {"lost": 0, "duplicate": 0, "bad_frames": 0})
    _port: object = None
    _parser: board.BoardParser = field(default_factory=board.BoardParser)
    _seq: int = 0
    _last: board.Sample | None = None
    _last_seq: int | None = None
    _last_arrival_s: float = 0.0
    _same_time: int = 0
    ack_s: float = 0.1
    _motor_pending: dict = field(default_factory=dict)     # MOTOR_COMMAND seq -> when it was sent (clock)
    _motor_on: bool = False

    def open(self) -> None:
        """Open the port, ask HELLO (check the encoder's resolution), start the stream."""
        import serial
        try:
            self._port = serial.serial_for_url(self.url, baudrate=BAUD, timeout=0, write_timeout=0.05)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceError(f"can't open the sensor board's port {self.url}: {exc}") from None
        self._send(Kind.HELLO_REQUEST)
        packet = self._wait(lambda p: p.kind == Kind.HELLO, "its HELLO (is it connected and flashed?)")
        self.hello = board.Hello.parse(packet.payload)
        if self.hello.protocol_version != board.PROTOCOL_VERSION:
            raise DeviceError(f"the sensor board speaks protocol {self.hello.protocol_version}, fesrun "
                              f"{board.PROTOCOL_VERSION}")
        if self.counts_per_rev is not None and self.hello.counts_per_rev != self.counts_per_rev:
            raise DeviceError(f"the sensor board's encoder has {self.hello.counts_per_rev} counts per revolution, "
                              f"the rig file says {self.counts_per_rev}")
        self._command(Kind.START_STREAM, board.start_stream_payload(self.rate_Hz))
        first = self._wait(lambda p: p.kind == Kind.SAMPLE, "a first sample")
        self._take(board.Sample.parse(first.payload), first.seq, self.clock())

    @property
    def emulated(self) -> bool:
        """True when the board said it is an emulator (its HELLO's EMULATED feature): no person is on the rig."""
        return self.hello is not None and bool(self.hello.features & board.Feature.EMULATED)

    @property
    def has_motor(self) -> bool:
        """True when the board's HELLO says it drives a motor."""
        return self.hello is not None and bool(self.hello.features & board.Feature.MOTOR)

    def set_current_mA(self, current_mA: int) -> int:
        """Command the motor's current (mA, signed; the drive enabled) without waiting; return it as applied."""
        current = max(-32767, min(32767, int(current_mA)))
        seq = self._send(Kind.MOTOR_COMMAND, board.motor_command_payload(current, True))
        self._motor_pending[seq] = self.clock()
        self._motor_on = True
        return current

    def stop(self) -> None:
        """Disable the motor and wait (up to 3 tries of ``ack_s``) for the board's ACK; raise if none comes."""
        if self._port is None or not self._motor_on:
            return
        for _ in range(3):
            seq = self._send(Kind.MOTOR_COMMAND, board.motor_command_payload(0, False))
            try:
                self._wait(lambda p: p.kind == Kind.ACK and board.Ack.parse(p.payload).acked_seq == seq,
                           "the acknowledgement of the motor's stop", self.ack_s)
            except DeviceError:
                continue
            self._motor_on = False
            self._motor_pending.clear()
            return
        raise DeviceError("the sensor board did not confirm the motor's stop (3 tries): the motor may still be "
                          "driven until the board's own 100 ms timeout")

    def close(self) -> None:
        """Stop the stream (the board switches its motor off with it) and close the port."""
        if self._port is None:
            return
        try:
            self._send(Kind.STOP_STREAM)
        except DeviceError:
            pass
        finally:
            self._port.close()
            self._port = None

    def read(self) -> Reading:
        """The newest sample, without waiting; raise DeviceError if the data can't be trusted (module docstring)."""
        now = self.clock()
        for packet in self._packets():
            if packet.kind == Kind.SAMPLE:
                self._take(board.Sample.parse(packet.payload), packet.seq, now)
            elif packet.kind == Kind.ACK:
                ack = board.Ack.parse(packet.payload)
                if self._motor_pending.pop(ack.acked_seq, None) is not None and ack.result != 0:
                    why = {-1: "it does not know the command", -2: "a bad value",
                           -3: "not possible now: its emergency switch is pressed, or it has no motor"}
                    raise DeviceError(f"the sensor board refused a motor command ({why.get(ack.result, 'result')} "
                                      f"{ack.result})")
        if self._motor_pending and now - min(self._motor_pending.values()) > self.ack_s:
            raise DeviceError(f"the sensor board did not acknowledge a motor command within {1e3 * self.ack_s:.0f} ms")
        if self._last is None or now - self._last_arrival_s > self.stale_s:
            raise DeviceError(f"no sensor sample for {1e3 * (now - self._last_arrival_s):.0f} ms (more than "
                              f"{1e3 * self.stale_s:.0f} ms): the board's stream stopped or its cable is out")
        status = self._last.status
        for flag, what in ((Status.EMERGENCY_STOP, "the emergency switch is pressed"),
                           (Status.ENCODER_FAULT, "the board reports an encoder fault"),
                           (Status.LOAD_CELL_FAULT, "the board reports a load-cell fault"),
                           (Status.MOTOR_FAULT, "the board reports a motor fault")):
            if status & flag:
                raise DeviceError(what)
        return Reading(self.now(), self._last.encoder_counts, (self._last.load_cell_raw - self.offset) * self.N_per_unit)

    def _take(self, sample: board.Sample, seq: int, now: float) -> None:
        if self._last_seq is not None:
            step = (seq - self._last_seq) & 0xFFFF
            if step == 0:
                self.counts["duplicate"] += 1
                return
            if step > 0x8000:                   # from before the last one: a late duplicate
                self.counts["duplicate"] += 1
                return
            if step > 1:
                self.counts["lost"] += step - 1
                if step - 1 > self.max_lost:
                    raise DeviceError(f"{step - 1} sensor samples lost in a row (more than {self.max_lost})")
        if self._last is not None and sample.time_us == self._last.time_us:
            self._same_time += 1
            if self._same_time >= self.frozen_samples:
                raise DeviceError(f"the sensor board's clock stood still for {self._same_time} samples: its data "
                                  f"are frozen")
        else:
            self._same_time = 0
        self._last, self._last_seq, self._last_arrival_s = sample, seq, now

    # -- the link -------------------------------------------------------------------------------

    def _send(self, kind: Kind, payload: bytes = b"") -> int:
        seq, self._seq = self._seq, (self._seq + 1) & 0xFFFF
        try:
            self._port.write(board.encode_packet(BoardPacket(int(kind), seq, payload)))
        except Exception as exc:                # (pyserial: SerialException, SerialTimeoutException, OSError)
            raise DeviceError(f"writing to the sensor board failed: {exc}") from None
        return seq

    def _packets(self) -> list[BoardPacket]:
        try:
            chunk = self._port.read(self._port.in_waiting or 1)
        except Exception as exc:
            raise DeviceError(f"reading from the sensor board failed: {exc}") from None
        out = []
        for item in self._parser.feed(chunk):
            if isinstance(item, board.BadBoardFrame):
                self.counts["bad_frames"] += 1
            else:
                out.append(item)
        return out

    def _wait(self, wanted, what: str, timeout_s: float = HELLO_s) -> BoardPacket:
        """Wait up to ``timeout_s`` for a packet ``wanted(p)`` accepts (opening and stopping only)."""
        deadline = self.clock() + timeout_s
        while self.clock() < deadline:
            for packet in self._packets():
                if wanted(packet):
                    return packet
                if packet.kind == Kind.SAMPLE and self._last is not None:
                    # (kept unchecked, so that the stream's next read counts from here, not a false gap)
                    self._last, self._last_seq = board.Sample.parse(packet.payload), packet.seq
                    self._last_arrival_s = self.clock()
            time.sleep(0.001)
        raise DeviceError(f"the sensor board on {self.url} did not send {what} within {timeout_s:g} s")

    def _command(self, kind: Kind, payload: bytes) -> None:
        """Send a command and wait (opening only, never in the loop) for its ACK; raise on a refusal."""
        seq = self._send(kind, payload)
        ack = board.Ack.parse(self._wait(lambda p: p.kind == Kind.ACK and board.Ack.parse(p.payload).acked_seq == seq,
                                         f"the acknowledgement of {kind.name}").payload)
        if ack.result != 0:
            raise DeviceError(f"the sensor board refused {kind.name} (result {ack.result})")
