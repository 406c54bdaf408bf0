"""The host side of the RehaStim2's ScienceMode2 protocol: a stimulator driver as an explicit state machine.

States (the device's modes, seen from the host)::

    closed --open()--> start --start()--> initialised --set_pulses()--> started
                         ^                                                 |
                         +------------------- stop() ----------------------+

The transport is ``serial.serial_for_url`` (460800 baud, 8 data bits, even parity, 1 stop bit), so a
pseudo-terminal or any pyserial URL works. The control loop must never wait on the device (its
answers take up to 100 ms, typically < 20 ms): :meth:`RehaStim2.set_pulses` sends the update and
returns; acknowledgements are read by :meth:`RehaStim2.poll` (called by every ``set_pulses``)
and checked against what is outstanding. An acknowledgement lost while the device goes on
answering is superseded by the next update's; a device silent for 100 ms is asked
GetStimulationMode and sent the newest update again (§2.3); silence for another 100 ms, a negative result, a
StimulationError (electrode, emergency switch, module) or a new Init (the device's watchdog fired)
raises :class:`fesrun.errors.DeviceError`, which stops the run -- stimulation first. An answer that
comes after its command was given up on is *late*; :data:`MAX_LATE_IN_A_ROW` of them in a row (a
device answering every update later than its 100 ms: the host no longer knows what it applies
now) raise too, as do as many updates in a row answered BUSY or TRANSFER_ERROR (one of them is
only an update the next sample's replaces; a blocking command is sent again after 10 ms). Resent,
superseded, late, busy and damaged answers are counted (:attr:`counts`).

A keep-alive thread sends Watchdog whenever nothing was sent for :data:`KEEPALIVE_s` (well inside
the device's 1.2 s), whatever the protocol does: a rest, a prompt to the experimenter, a slow fit.
Every write to the port holds one lock, so the thread and the loop never interleave frames.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Callable

from ..errors import DeviceError
from . import sciencemode2 as sm2
from .sciencemode2 import Command, Mode, Packet, Result

BAUD = 460800
KEEPALIVE_s = 0.3               # the longest silence on the link (the device's watchdog: 1.2 s)
HANDSHAKE_s = 2.0               # waiting for the device's Init (it repeats it every 0.5 s)
MAX_LATE_IN_A_ROW = 10          # update answers later than the response time, in a row, that stop the run
RETRYABLE = (Result.BUSY, Result.TRANSFER_ERROR)   # the command wasn't taken; sending it again may work
FORGET_s = 1.0                  # a command given up on this long ago is forgotten (packet numbers wrap at 256)


@dataclass
class _Outstanding:
    """A command sent and not yet acknowledged."""

    packet: Packet
    sent_s: float


def main_interval_ms(frequency_Hz: float) -> float:
    """The device's main interval for ``frequency_Hz``: 1 + 0.5 k ms, the nearest to 1000 / f (§4).

    The device can't run every frequency exactly: 35 Hz becomes 28.5 ms, 35.09 Hz.
    """
    code = max(0, round((1000.0 / frequency_Hz - 1.0) / 0.5))
    interval = 1.0 + 0.5 * code
    if interval < sm2.MIN_MAIN_INTERVAL_ms:
        raise DeviceError(f"{frequency_Hz:g} Hz is above what the device runs (main interval at least "
                          f"{sm2.MIN_MAIN_INTERVAL_ms:g} ms)")
    return interval


@dataclass
class RehaStim2:
    """A RehaStim2 on ``url`` stimulating ``channels`` (1-8) in channel list mode.

    Implements :class:`fesrun.rig.interfaces.Stimulator`. ``clock`` gives seconds (monotonic).
    """

    url: str
    channels: tuple[int, ...] = (1,)
    clock: Callable[[], float] = time.monotonic
    response_timeout_s: float = sm2.MAX_RESPONSE_s
    resolution_mA: float = float(sm2.CURRENT_RESOLUTION_mA)
    mode: Mode | None = None                    # None: closed
    frequency_Hz: float = float("nan")          # the pulse frequency the device runs
    log: list = field(default_factory=list)     # (time, what), for the session file and faults
    counts: dict = field(default_factory=lambda: {"superseded": 0, "resent": 0, "late": 0, "busy": 0,
                                                  "transfer_errors": 0, "bad_frames": 0})
    _port: object = None
    _parser: sm2.FrameParser = field(default_factory=sm2.FrameParser)
    _number: int = 0
    _outstanding: dict = field(default_factory=dict)     # packet number -> _Outstanding
    _pulses: dict = field(default_factory=dict)          # channel -> (current mA, width us) last sent
    _write_lock: threading.Lock = field(default_factory=threading.Lock)
    _last_sent_s: float = 0.0
    _keepalive: threading.Thread | None = None
    _closing: threading.Event = field(default_factory=threading.Event)
    _fault: str | None = None                   # set by the keep-alive thread; raised by the loop
    _last_update_ack_s: float = float("-inf")   # when the device last acknowledged an update
    _suspect_s: float | None = None             # when a silence about updates was first noticed
    _given_up: dict = field(default_factory=dict)        # packet number -> sent time, of commands given up on
    _unconfirmed_in_a_row: int = 0

    # -- the link -------------------------------------------------------------------------------

    def open(self, handshake_s: float = HANDSHAKE_s) -> None:
        """Open the port, answer the device's Init, check it is in start mode; start the keep-alive."""
        import serial
        try:
            self._port = serial.serial_for_url(self.url, baudrate=BAUD, bytesize=serial.EIGHTBITS,
                                               parity=serial.PARITY_EVEN, stopbits=serial.STOPBITS_ONE,
                                               timeout=0, write_timeout=0.05)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceError(f"can't open the stimulator's port {self.url}: {exc}") from None
        deadline = self.clock() + handshake_s
        init = self._wait(lambda p: p.command == Command.INIT, deadline, "its Init (is it switched on?)")
        self._send(Packet(init.number, Command.INIT_ACK, sm2.ack_data(Result.OK)), expect_ack=False)
        self.mode = Mode.START
        mode = self.stimulation_mode()
        if mode != Mode.START:
            self.stop()
        self._keepalive = threading.Thread(target=self._keep_alive, name=f"rehastim2 keep-alive {self.url}",
                                           daemon=True)
        self._keepalive.start()

    def close(self) -> None:
        """Stop stimulation, then the keep-alive, then close the port (idempotent)."""
        if self._port is None:
            return
        try:
            self.stop()
        finally:
            self._closing.set()
            if self._keepalive is not None:
                self._keepalive.join(timeout=1.0)
            self._port.close()
            self._port, self.mode = None, None

    # -- the Stimulator interface ------------------------------------------------------------------

    def start(self, frequency_Hz: float, pulse_width_us: float) -> None:
        """InitChannelListMode for the channels at ``frequency_Hz``; the output stays at 0 until set_pulses."""
        self._check_open()
        if self.mode != Mode.START:
            self.stop()
        interval = main_interval_ms(frequency_Hz)
        settings = sm2.ChannelListSettings(active_channels=tuple(sorted(self.channels)), main_interval_ms=interval)
        self._command(Command.INIT_CHANNEL_LIST_MODE, settings.encode(), Command.INIT_CHANNEL_LIST_MODE_ACK)
        self.mode, self.frequency_Hz = Mode.INITIALISED, 1000.0 / interval
        self._pulses = {c: (0, int(round(pulse_width_us))) for c in self.channels}

    def set_pulses(self, channel: int, current_mA: float, pulse_width_us: float) -> float:
        """Send the channel's new pulses (StartChannelListMode: an update while started); return the current
        the device applies (its 2 mA steps, rounded down: never above the command)."""
        self._check_open()
        self.poll()
        if self.mode not in (Mode.INITIALISED, Mode.STARTED):
            raise DeviceError("the stimulator is not started (start() first)")
        if channel not in self._pulses:
            raise DeviceError(f"channel {channel} is not one of the stimulator's {self.channels}")
        step = self.resolution_mA
        current = int(min(max(current_mA, 0.0), sm2.MAX_CURRENT_mA) // step * step)
        self._pulses[channel] = (current, int(round(pulse_width_us)))
        data = sm2.encode_pulses([sm2.ChannelPulses(width, i) for _, (i, width) in sorted(self._pulses.items())])
        self._send(Packet(self._next_number(), Command.START_CHANNEL_LIST_MODE, data), expect_ack=True)
        self.mode = Mode.STARTED
        return float(current)

    def stop(self) -> None:
        """StopChannelListMode, waiting for its acknowledgement (resent once); the output is then off.

        Safe at any time and idempotent; raises :class:`DeviceError` if the device never confirms.
        """
        if self._port is None:
            return
        self._pulses = {c: (0, w) for c, (_, w) in self._pulses.items()}
        if self.mode is None:
            # It restarted (Init seen): a reset stops stimulation and it takes no command before a
            # new handshake (§2.3), so there is nothing to stop and no one to confirm it.
            return
        try:
            self._command(Command.STOP_CHANNEL_LIST_MODE, b"", Command.STOP_CHANNEL_LIST_MODE_ACK, tries=3)
        finally:
            self.mode = Mode.START

    def stimulation_mode(self) -> Mode:
        """Ask the device its mode (GetStimulationMode)."""
        ack = self._command(Command.GET_STIMULATION_MODE, b"", Command.GET_STIMULATION_MODE_ACK)
        return Mode(ack.data[1])

    # -- reading what the device says ------------------------------------------------------------

    def poll(self) -> None:
        """Read what arrived; check acknowledgements; resend what is overdue. Never waits.

        Raises
        ------
        DeviceError
            A negative acknowledgement, a StimulationError, a device reset (Init), an unknown
            command, a second missing acknowledgement, or a fault the keep-alive thread found.
        """
        if self._fault is not None:
            raise DeviceError(self._fault)
        for packet in self._read():
            self._handle(packet)
        now = self.clock()
        for number in [n for n, sent in self._given_up.items() if now - sent > FORGET_s]:
            del self._given_up[number]
        overdue = sorted((p for p in self._outstanding.values() if now - p.sent_s > self.response_timeout_s),
                         key=lambda p: p.sent_s)
        if not overdue:
            return
        if self._last_update_ack_s > overdue[0].sent_s:
            # The device answers updates (a later one was acknowledged): these answers were lost on the
            # wire. An update is superseded by the newer ones; any other command is sent again.
            for pending in overdue:
                del self._outstanding[pending.packet.number]
                self._given_up[pending.packet.number] = pending.sent_s
                self.counts["superseded"] += 1
                if pending.packet.command != Command.START_CHANNEL_LIST_MODE:
                    self._send(Packet(self._next_number(), pending.packet.command, pending.packet.data), True)
            return
        if self._suspect_s is None:
            # Silence for 100 ms (§2.3): ask its mode and send the newest state again, once.
            self._suspect_s = now
            latest = overdue[-1]
            for pending in overdue:
                del self._outstanding[pending.packet.number]
                self._given_up[pending.packet.number] = pending.sent_s
            self._send(Packet(self._next_number(), Command.GET_STIMULATION_MODE, b""), expect_ack=False)
            self._send(Packet(self._next_number(), latest.packet.command, latest.packet.data), expect_ack=True)
            self.log.append((now, f"resent command {latest.packet.command} (no acknowledgement)"))
            self.counts["resent"] += 1
        elif now - self._suspect_s > self.response_timeout_s:
            raise DeviceError(f"the stimulator did not acknowledge command {overdue[-1].packet.command} twice "
                              f"within {self.response_timeout_s * 1e3:.0f} ms: link lost?")

    def _handle(self, packet: Packet) -> None:
        command = packet.command
        if command == Command.STIMULATION_ERROR:
            error = sm2.ack_result(packet.data)
            name = sm2.StimulationError(error).name if error in (-1, -2, -3) else str(error)
            self.mode = Mode.START
            raise DeviceError(f"the stimulator stopped: {name.lower().replace('_', ' ')} "
                              f"(StimulationError {error})")
        if command == Command.INIT:
            self.mode = None
            raise DeviceError("the stimulator restarted (its watchdog fired or it was switched off and on); "
                              "stimulation has stopped")
        if command == Command.UNKNOWN_COMMAND:
            raise DeviceError(f"the stimulator did not know command {packet.data[:1].hex()}")
        pending = self._outstanding.pop(packet.number, None)
        if pending is None:
            if self._given_up.pop(packet.number, None) is not None:
                self.counts["late"] += 1        # an answer to a command already given up on
                self._unconfirmed_in_a_row += 1
                if self._unconfirmed_in_a_row >= MAX_LATE_IN_A_ROW:
                    raise DeviceError(f"the stimulator answered {self._unconfirmed_in_a_row} updates in a row later than "
                                      f"{self.response_timeout_s * 1e3:.0f} ms: it did not acknowledge them in time, "
                                      f"and what it applies now is unknown")
            return                              # (or a probe's answer: GetStimulationMode's)
        result = sm2.ack_result(packet.data)
        if result in RETRYABLE and pending.packet.command == Command.START_CHANNEL_LIST_MODE:
            # Busy, or the frame arrived damaged: this update wasn't applied, the next sample's (sent
            # anyway) carries the newest values. Only a device that never takes one stops the run.
            self.counts["busy" if result == Result.BUSY else "transfer_errors"] += 1
            self._unconfirmed_in_a_row += 1
            if self._unconfirmed_in_a_row >= MAX_LATE_IN_A_ROW:
                raise DeviceError(f"the stimulator took none of {self._unconfirmed_in_a_row} updates in a row "
                                  f"({Result(result).name}): what it applies now is unknown")
            return
        if result != Result.OK:
            name = Result(result).name if result in Result._value2member_map_ else str(result)
            raise DeviceError(f"the stimulator refused command {pending.packet.command}: {name} ({result})")
        if pending.packet.command == Command.START_CHANNEL_LIST_MODE:
            # The device holds this update's values: the older updates' answers no longer matter, and
            # the link is known to carry updates both ways.
            self._last_update_ack_s, self._suspect_s, self._unconfirmed_in_a_row = self.clock(), None, 0
            for number, older in list(self._outstanding.items()):
                if older.packet.command == Command.START_CHANNEL_LIST_MODE and older.sent_s <= pending.sent_s:
                    del self._outstanding[number]

    # -- helpers --------------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._port is None:
            raise DeviceError(f"the stimulator on {self.url} is not open")

    def _next_number(self) -> int:
        with self._write_lock:
            number = self._number
            self._number = (self._number + 1) % 256
        return number

    def _send(self, packet: Packet, expect_ack: bool) -> None:
        frame = sm2.encode_frame(packet)
        with self._write_lock:
            try:
                self._port.write(frame)
            except Exception as exc:            # (pyserial: SerialException, SerialTimeoutException, OSError)
                raise DeviceError(f"writing to the stimulator failed: {exc}") from None
            self._last_sent_s = self.clock()
        if expect_ack:
            self._outstanding[packet.number] = _Outstanding(packet, self._last_sent_s)

    def _read(self) -> list[Packet]:
        try:
            chunk = self._port.read(self._port.in_waiting or 1)
        except Exception as exc:
            raise DeviceError(f"reading from the stimulator failed: {exc}") from None
        items = self._parser.feed(chunk)
        packets = [p for p in items if isinstance(p, Packet)]
        self.counts["bad_frames"] += len(items) - len(packets)
        return packets

    def _wait(self, wanted, deadline_s: float, what: str) -> Packet:
        """Wait (handshakes and stops only, never in the loop) for a packet ``wanted(p)`` accepts."""
        while self.clock() < deadline_s:
            for packet in self._read():
                if wanted(packet):
                    return packet
                self._outstanding.pop(packet.number, None)      # (an update's late answer: superseded)
            time.sleep(0.001)
        raise DeviceError(f"the stimulator on {self.url} did not send {what} in time")

    def _command(self, command: Command, data: bytes, ack: Command, tries: int = 2) -> Packet:
        """Send a command and wait for its acknowledgement (resent on a timeout, or after 10 ms when the device
        is busy or got it damaged, up to ``tries`` times each); raise on a negative result."""
        timeouts = retries = 0
        while timeouts < tries:
            number = self._next_number()
            self._send(Packet(number, command, data), expect_ack=False)
            try:
                answer = self._wait(lambda p: p.number == number and p.command == ack,
                                    self.clock() + self.response_timeout_s, f"the acknowledgement of {command.name}")
            except DeviceError:
                timeouts += 1
                continue
            result = sm2.ack_result(answer.data)
            if result in RETRYABLE and retries < tries:
                retries += 1
                time.sleep(0.01)
                continue
            if result != Result.OK:
                name = Result(result).name if result in Result._value2member_map_ else str(result)
                raise DeviceError(f"the stimulator refused {command.name}: {name} ({result})")
            return answer
        raise DeviceError(f"the stimulator did not acknowledge {command.name} ({tries} tries)")

    def _keep_alive(self) -> None:
        """Send Watchdog whenever the link has been quiet for KEEPALIVE_s (runs until close)."""
        while not self._closing.wait(KEEPALIVE_s / 3):
            if self.clock() - self._last_sent_s >= KEEPALIVE_s:
                try:
                    self._send(Packet(self._next_number(), Command.WATCHDOG, b""), expect_ack=False)
                except DeviceError as exc:
                    self._fault = str(exc)
                    return
