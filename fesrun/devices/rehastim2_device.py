"""The RehaStim2 as the ScienceMode2 facts describe it: a state machine that answers packets, for the emulator.

No port and no clock of its own: :meth:`RehaStim2Device.receive` takes what arrived (a packet or a
bad frame) at a time ``now_s`` and returns the packets the device sends back; :meth:`tick` returns
what it sends by itself (Init every 0.5 s until acknowledged) and applies the 1.2 s watchdog. The
emulator (:mod:`fesrun.devices.emulators`) puts it on a pseudo-terminal; the tests drive it
directly. It follows ``shared/hardware/rehastim2-sciencemode2.md`` (§ numbers are the protocol
description's); where the page is silent the choice is said in a comment.

What it stimulates is in :attr:`RehaStim2Device.outputs` (channel -> (current mA, pulse width us))
and every change is logged with its time in :attr:`RehaStim2Device.log`, so a test or the
emulator's log can show when stimulation stopped.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from . import sciencemode2 as sm2
from .sciencemode2 import Command, Mode, Packet, Result

PROTOCOL_VERSION = 1            # the version byte its Init carries (the page gives none: any byte)


@dataclass
class RehaStim2Device:
    """The device's state (see the module docstring). Times are seconds on the caller's clock."""

    version: int = PROTOCOL_VERSION
    mode: Mode = Mode.START
    acknowledged: bool = False                  # an InitAck has answered its Init
    settings: sm2.ChannelListSettings | None = None
    outputs: dict = field(default_factory=dict)  # channel -> (current_mA, pulse_width_us) while started
    log: list = field(default_factory=list)     # (time_s, event text)
    _number: int = 0                            # the device's own packet counter (Init, StimulationError)
    _last_valid_s: float | None = None
    _next_init_s: float = 0.0

    # -- what it sends by itself --------------------------------------------------------------------

    def tick(self, now_s: float) -> list[Packet]:
        """Apply the watchdog (§2.3) and repeat Init every 0.5 s until acknowledged; return what it sends."""
        out = []
        if self.acknowledged and self._last_valid_s is not None and now_s - self._last_valid_s > sm2.WATCHDOG_TIMEOUT_s:
            self._watchdog_fired(now_s)
        if not self.acknowledged and now_s >= self._next_init_s:
            out.append(self._own(Command.INIT, bytes((self.version,))))
            self._next_init_s = now_s + sm2.INIT_REPEAT_s
        return out

    def expire_watchdog(self, now_s: float) -> list[Packet]:
        """A fault to inject: the watchdog runs out now, as after 1.2 s without a valid packet (§2.3)."""
        self._watchdog_fired(now_s)
        return self.tick(now_s)                 # (its first Init)

    def _watchdog_fired(self, now_s: float) -> None:
        self._stop(now_s, "watchdog: no valid packet for 1.2 s")
        self.mode, self.settings, self.acknowledged = Mode.START, None, False
        self._next_init_s = now_s

    def fail(self, error: sm2.StimulationError, now_s: float) -> list[Packet]:
        """An electrode or module error, or the emergency switch: stimulation stops, back to start mode (§4)."""
        self._stop(now_s, f"stimulation error {error.name}")
        self.mode, self.settings = Mode.START, None
        return [self._own(Command.STIMULATION_ERROR, sm2.ack_data(int(error)))]

    # -- what it answers --------------------------------------------------------------------------

    def receive(self, item: Packet | sm2.BadFrame, now_s: float) -> list[Packet]:
        """Answer one packet (or a frame that failed its checks) received at ``now_s``."""
        if isinstance(item, sm2.BadFrame):
            # A checksum or length error (result -1, "transfer error"): the page doesn't say which
            # command would carry it for a frame that can't be read, so the device stays silent and
            # the host's resend after a missing acknowledgement recovers (defensive: say nothing wrong).
            return []
        self._last_valid_s = now_s
        command, data = item.command, item.data
        if command == Command.INIT_ACK:
            self.acknowledged = sm2.ack_result(data) == Result.OK
            self.log.append((now_s, f"InitAck {sm2.ack_result(data)}"))
            return []
        if command == Command.WATCHDOG:
            return []                                           # not acknowledged (§3)
        if not self.acknowledged:
            return []   # (silent: the page says nothing of commands before the handshake; it keeps sending Init)
        handler = {
            Command.GET_STIMULATION_MODE: self._get_mode,
            Command.INIT_CHANNEL_LIST_MODE: self._init_channel_list,
            Command.START_CHANNEL_LIST_MODE: self._start_channel_list,
            Command.STOP_CHANNEL_LIST_MODE: self._stop_channel_list,
            Command.SINGLE_PULSE: self._single_pulse,
        }.get(command)
        if handler is None:
            return [Packet(item.number, Command.UNKNOWN_COMMAND, bytes((command,)))]
        ack_command, payload = handler(data, now_s)
        return [Packet(item.number, ack_command, payload)]

    def _get_mode(self, data: bytes, now_s: float):
        return Command.GET_STIMULATION_MODE_ACK, sm2.ack_data(Result.OK) + bytes((int(self.mode),))

    def _init_channel_list(self, data: bytes, now_s: float):
        ack = Command.INIT_CHANNEL_LIST_MODE_ACK
        if self.mode != Mode.START:
            return ack, sm2.ack_data(Result.WRONG_MODE)
        try:
            settings = sm2.ChannelListSettings.decode(data)
            settings.encode()                                   # (the same checks as the host's)
        except sm2.ProtocolError:
            return ack, sm2.ack_data(Result.PARAMETER_ERROR)
        if not settings.active_channels:
            return ack, sm2.ack_data(Result.PARAMETER_ERROR)
        self.settings, self.mode = settings, Mode.INITIALISED
        self.log.append((now_s, f"InitChannelListMode channels {settings.active_channels}, "
                                f"{settings.main_interval_ms:g} ms"))
        return ack, sm2.ack_data(Result.OK)

    def _start_channel_list(self, data: bytes, now_s: float):
        ack = Command.START_CHANNEL_LIST_MODE_ACK
        if self.mode not in (Mode.INITIALISED, Mode.STARTED):
            return ack, sm2.ack_data(Result.WRONG_MODE)
        try:
            pulses = sm2.decode_pulses(data)
            sm2.encode_pulses(pulses)                           # (the same range checks)
        except sm2.ProtocolError:
            return ack, sm2.ack_data(Result.PARAMETER_ERROR)
        if len(pulses) != len(self.settings.active_channels):
            return ack, sm2.ack_data(Result.PARAMETER_ERROR)
        outputs = {}
        for channel, p in zip(self.settings.active_channels, pulses):
            current = p.current_mA - p.current_mA % sm2.CURRENT_RESOLUTION_mA   # resolved in 2 mA steps
            width = max(p.pulse_width_us, sm2.MIN_PULSE_WIDTH_us) if p.pulse_width_us else 0
            outputs[channel] = (current, width)
        if outputs != self.outputs:
            self.log.append((now_s, "stimulating " + ", ".join(f"ch{c} {i} mA {w} us" for c, (i, w) in
                                                                outputs.items())))
        self.outputs, self.mode = outputs, Mode.STARTED
        return ack, sm2.ack_data(Result.OK)

    def _stop_channel_list(self, data: bytes, now_s: float):
        self.log.append((now_s, "StopChannelListMode received"))
        self._stop(now_s, "StopChannelListMode")
        self.mode, self.settings = Mode.START, None
        return Command.STOP_CHANNEL_LIST_MODE_ACK, sm2.ack_data(Result.OK)

    def _single_pulse(self, data: bytes, now_s: float):
        ack = Command.SINGLE_PULSE_ACK
        if self.mode != Mode.START:
            return ack, sm2.ack_data(Result.WRONG_MODE)
        if (len(data) != 4 or data[0] >= sm2.N_CHANNELS or (data[1] << 8 | data[2]) > sm2.MAX_PULSE_WIDTH_us
                or data[3] > sm2.MAX_CURRENT_mA):
            return ack, sm2.ack_data(Result.PARAMETER_ERROR)
        self.log.append((now_s, f"single pulse ch{data[0] + 1} {data[3]} mA"))
        return ack, sm2.ack_data(Result.OK)

    # -- helpers --------------------------------------------------------------------------------

    def _own(self, command: Command, data: bytes) -> Packet:
        packet = Packet(self._number, command, data)
        self._number = (self._number + 1) % 256
        return packet

    def _stop(self, now_s: float, why: str) -> None:
        if self.outputs and any(current for current, _ in self.outputs.values()):
            self.log.append((now_s, f"stimulation off: {why}"))
        self.outputs = {}

    @property
    def stimulating(self) -> bool:
        """True while some channel delivers a current above 0."""
        return any(current > 0 for current, _ in self.outputs.values())
