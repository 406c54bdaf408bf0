"""The RehaStim2's ScienceMode2 protocol as pure functions: frames, byte stuffing, CRC-8, and its messages.

Everything here is bytes in, values out (no port, no clock), so that the driver, the emulator and
the tests share one definition of the wire format. The facts come from Hasomed's "ScienceMode2
Description and Protocol" v1.24 as summarised in ``shared/hardware/rehastim2-sciencemode2.md``
(section numbers below are that document's).

A frame (§2.2)::

    0xF0 | 0x81 | CRC ^ 0x55 | 0x81 | LEN ^ 0x55 | stuffed(packet_number, command, data...) | 0x0F

* a payload byte equal to 0xF0, 0x0F or 0x81 is sent as ``0x81, byte ^ 0x55``; the checksum and
  the length are *always* sent escaped (hence the fixed 0x81 before each);
* CRC-8, polynomial 0x07, initial value 0, no reflection, over the **stuffed** payload; LEN is the
  stuffed payload's length;
* 16-bit fields most significant byte first (350 us -> ``01 5E``).

:class:`FrameParser` reads frames by position, never by searching for 0x0F (an escaped CRC or
length can be 0x0F or 0xF0: raw 0x5A or 0xA5), and drops what came before a second start byte, as
the device does.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

START, STOP, ESCAPE, ESCAPE_XOR = 0xF0, 0x0F, 0x81, 0x55
_SPECIAL = frozenset((START, STOP, ESCAPE))
CRC8_POLYNOMIAL = 0x07


class Command(IntEnum):
    """Command numbers (§3, §4)."""

    INIT = 1
    INIT_ACK = 2
    UNKNOWN_COMMAND = 3
    WATCHDOG = 4
    GET_STIMULATION_MODE = 10
    GET_STIMULATION_MODE_ACK = 11
    INIT_CHANNEL_LIST_MODE = 30
    INIT_CHANNEL_LIST_MODE_ACK = 31
    START_CHANNEL_LIST_MODE = 32
    START_CHANNEL_LIST_MODE_ACK = 33
    STOP_CHANNEL_LIST_MODE = 34
    STOP_CHANNEL_LIST_MODE_ACK = 35
    SINGLE_PULSE = 36
    SINGLE_PULSE_ACK = 37
    STIMULATION_ERROR = 38


class Result(IntEnum):
    """Acknowledgement results (a signed byte); -4, -6 and -7 concern the MOTOmed trainer."""

    OK = 0
    TRANSFER_ERROR = -1          # checksum or length
    PARAMETER_ERROR = -2
    WRONG_MODE = -3
    MOTOMED_ERROR_4 = -4
    INCOMPATIBLE_VERSION = -5
    MOTOMED_ERROR_6 = -6
    MOTOMED_ERROR_7 = -7
    BUSY = -8                    # the previous command is still being processed


class StimulationError(IntEnum):
    """What a StimulationError message reports; stimulation has stopped, the device is back in start mode."""

    EMERGENCY_SWITCH = -1        # pressed, or not connected
    ELECTRODE_ERROR = -2
    MODULE_ERROR = -3


class Mode(IntEnum):
    """The device's stimulation mode (GetStimulationModeAck)."""

    START = 0
    INITIALISED = 1
    STARTED = 2


class PulseMode(IntEnum):
    """Pulses per channel and period in channel list mode."""

    SINGLE = 0
    DOUBLET = 1
    TRIPLET = 2


# Limits of the protocol (§4, Limits).
MAX_CURRENT_mA = 130
MAX_PULSE_WIDTH_us = 500
MIN_PULSE_WIDTH_us = 20          # the device raises a shorter pulse to this
CURRENT_RESOLUTION_mA = 2        # the device resolves the current in 2 mA steps
MIN_MAIN_INTERVAL_ms = 8.0       # firmware minimum of the main interval
WATCHDOG_TIMEOUT_s = 1.2         # no valid packet for this long: stimulation stops, modes reset
MAX_RESPONSE_s = 0.1             # the device answers within this (typically < 20 ms)
INIT_REPEAT_s = 0.5              # the device repeats Init until it is acknowledged
N_CHANNELS = 8


class ProtocolError(ValueError):
    """Bytes or values that are not a valid ScienceMode2 message."""


# --- framing --------------------------------------------------------------------------------------

def crc8(data: bytes) -> int:
    """CRC-8 of ``data``: polynomial 0x07, initial value 0, no reflection, no final XOR."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8_POLYNOMIAL) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def stuff(payload: bytes) -> bytes:
    """Escape every 0xF0, 0x0F and 0x81 of ``payload`` as ``0x81, byte ^ 0x55``."""
    out = bytearray()
    for byte in payload:
        if byte in _SPECIAL:
            out += bytes((ESCAPE, byte ^ ESCAPE_XOR))
        else:
            out.append(byte)
    return bytes(out)


def unstuff(stuffed: bytes) -> bytes:
    """Undo :func:`stuff`; raise :class:`ProtocolError` for an escape at the end or a raw special byte."""
    out, escaped = bytearray(), False
    for byte in stuffed:
        if escaped:
            out.append(byte ^ ESCAPE_XOR)
            escaped = False
        elif byte == ESCAPE:
            escaped = True
        elif byte in _SPECIAL:
            raise ProtocolError(f"a raw 0x{byte:02X} inside a stuffed payload")
        else:
            out.append(byte)
    if escaped:
        raise ProtocolError("the stuffed payload ends in an escape byte")
    return bytes(out)


@dataclass(frozen=True)
class Packet:
    """One frame's contents: its packet number (0-255), command number and data bytes."""

    number: int
    command: int
    data: bytes = b""


def encode_frame(packet: Packet) -> bytes:
    """Return the bytes of ``packet`` on the wire (§2.2)."""
    if not 0 <= packet.number <= 255 or not 0 <= packet.command <= 255:
        raise ProtocolError(f"packet number {packet.number} or command {packet.command} is not a byte")
    stuffed = stuff(bytes((packet.number, packet.command)) + bytes(packet.data))
    if len(stuffed) > 255:
        raise ProtocolError(f"a stuffed payload of {len(stuffed)} bytes does not fit the length byte")
    return bytes((START, ESCAPE, crc8(stuffed) ^ ESCAPE_XOR, ESCAPE, len(stuffed) ^ ESCAPE_XOR)) + stuffed + \
        bytes((STOP,))


@dataclass(frozen=True)
class BadFrame:
    """A frame the parser dropped, and why (the device would answer a transfer error)."""

    reason: str
    raw: bytes


@dataclass
class FrameParser:
    """Read frames from a byte stream by position (see the module docstring).

    :meth:`feed` takes any chunk of bytes and returns what completed in it, in order: a
    :class:`Packet` per valid frame, a :class:`BadFrame` per frame dropped for a wrong header, CRC,
    length or end byte. Bytes before a start byte are ignored; a start byte inside a frame begins a
    new frame (what came before it is dropped, as the device does) -- except at the positions of
    the escaped CRC and length, which are read as they come.
    """

    _frame: bytearray = field(default_factory=bytearray)

    def feed(self, chunk: bytes) -> list[Packet | BadFrame]:
        out: list[Packet | BadFrame] = []
        for byte in chunk:
            frame = self._frame
            # bytes 2 and 4 are the escaped CRC and length: any value, 0xF0 included (raw 0xA5)
            if byte == START and len(frame) not in (2, 4):
                if frame:
                    out.append(BadFrame("a start byte inside a frame: resynchronised", bytes(frame)))
                self._frame = bytearray((START,))
                continue
            if not frame:
                continue                                    # noise between frames
            frame.append(byte)
            n = len(frame)
            if n in (2, 4) and byte != ESCAPE:
                out.append(BadFrame(f"byte {n} of the header is 0x{byte:02X}, not 0x81", bytes(frame)))
                self._frame = bytearray()
            elif n >= 5 and n == 5 + (frame[4] ^ ESCAPE_XOR) + 1:
                out.append(_finish(bytes(frame)))
                self._frame = bytearray()
        return out


def _finish(frame: bytes) -> Packet | BadFrame:
    """Check and decode a whole frame (header, stuffed payload, end byte)."""
    crc, length = frame[2] ^ ESCAPE_XOR, frame[4] ^ ESCAPE_XOR
    stuffed, end = frame[5:5 + length], frame[-1]
    if end != STOP:
        return BadFrame(f"the frame ends in 0x{end:02X}, not 0x0F", frame)
    if crc8(stuffed) != crc:
        return BadFrame(f"CRC 0x{crc8(stuffed):02X} of the payload, 0x{crc:02X} sent", frame)
    try:
        payload = unstuff(stuffed)
    except ProtocolError as exc:
        return BadFrame(str(exc), frame)
    if len(payload) < 2:
        return BadFrame("a payload without packet number and command", frame)
    return Packet(payload[0], payload[1], payload[2:])


# --- the messages' data ---------------------------------------------------------------------------

def _signed(byte: int) -> int:
    return byte - 256 if byte > 127 else byte


def _unsigned(value: int) -> int:
    if not -128 <= value <= 127:
        raise ProtocolError(f"{value} is not a signed byte")
    return value & 0xFF


def _u16(value: int) -> bytes:
    if not 0 <= value <= 0xFFFF:
        raise ProtocolError(f"{value} does not fit 16 bits")
    return bytes((value >> 8, value & 0xFF))


def ack_data(result: int) -> bytes:
    """The data of an acknowledgement: its result as a signed byte."""
    return bytes((_unsigned(int(result)),))


def ack_result(data: bytes) -> int:
    """The result of an acknowledgement's data (0 OK, negative an error, see :class:`Result`)."""
    if len(data) < 1:
        raise ProtocolError("an acknowledgement without its result")
    return _signed(data[0])


@dataclass(frozen=True)
class ChannelListSettings:
    """InitChannelListMode's data (§4).

    Attributes
    ----------
    active_channels : tuple of int
        Channels 1-8 that stimulate.
    main_interval_ms : float
        Time between two pulse groups, ms: 1 + 0.5 k, at least 8 ms (the firmware minimum).
    low_frequency_channels : tuple of int
        Channels stimulated only every ``low_frequency_factor + 1``-th period.
    low_frequency_factor : int
        0-7.
    inter_pulse_ms : float
        Time between the pulses of a doublet or triplet, ms: 1.5 + 0.5 k.
    channel_execution : int
        How the device runs the channel list (0: 1.5 ms slots); passed as given.
    """

    active_channels: tuple[int, ...]
    main_interval_ms: float
    low_frequency_channels: tuple[int, ...] = ()
    low_frequency_factor: int = 0
    inter_pulse_ms: float = 1.5
    channel_execution: int = 0

    def encode(self) -> bytes:
        main = _interval_code(self.main_interval_ms, 1.0, "main interval")
        inter = _interval_code(self.inter_pulse_ms, 1.5, "inter-pulse interval")
        if self.main_interval_ms < MIN_MAIN_INTERVAL_ms:
            raise ProtocolError(f"main interval {self.main_interval_ms:g} ms is below the firmware's "
                                f"{MIN_MAIN_INTERVAL_ms:g} ms")
        if not 0 <= self.low_frequency_factor <= 7:
            raise ProtocolError(f"low-frequency factor {self.low_frequency_factor} is not 0-7")
        if inter > 255 or not 0 <= self.channel_execution <= 255:
            raise ProtocolError("inter-pulse interval or channel execution does not fit a byte")
        return bytes((self.low_frequency_factor, channel_mask(self.active_channels),
                      channel_mask(self.low_frequency_channels), inter)) + _u16(main) + \
            bytes((self.channel_execution,))

    @classmethod
    def decode(cls, data: bytes) -> ChannelListSettings:
        if len(data) != 7:
            raise ProtocolError(f"InitChannelListMode carries 7 bytes, not {len(data)}")
        return cls(active_channels=mask_channels(data[1]), main_interval_ms=1.0 + 0.5 * (data[4] << 8 | data[5]),
                   low_frequency_channels=mask_channels(data[2]), low_frequency_factor=data[0],
                   inter_pulse_ms=1.5 + 0.5 * data[3], channel_execution=data[6])


def _interval_code(ms: float, offset: float, what: str) -> int:
    code = (ms - offset) / 0.5
    if code < 0 or abs(code - round(code)) > 1e-9:
        raise ProtocolError(f"{what} {ms:g} ms is not {offset:g} + a multiple of 0.5 ms")
    return int(round(code))


def channel_mask(channels) -> int:
    """The bit mask of channels 1-8 (bit 0 = channel 1)."""
    mask = 0
    for channel in channels:
        if not 1 <= channel <= N_CHANNELS:
            raise ProtocolError(f"channel {channel} is not 1-{N_CHANNELS}")
        mask |= 1 << (channel - 1)
    return mask


def mask_channels(mask: int) -> tuple[int, ...]:
    """The channels 1-8 of a bit mask, in increasing order."""
    return tuple(c for c in range(1, N_CHANNELS + 1) if mask >> (c - 1) & 1)


@dataclass(frozen=True)
class ChannelPulses:
    """One active channel's pulses in StartChannelListMode: mode, pulse width (us, 0-500), current (mA, 0-130)."""

    pulse_width_us: int
    current_mA: int
    mode: PulseMode = PulseMode.SINGLE

    def encode(self) -> bytes:
        if not 0 <= self.pulse_width_us <= MAX_PULSE_WIDTH_us:
            raise ProtocolError(f"pulse width {self.pulse_width_us} us is not 0-{MAX_PULSE_WIDTH_us}")
        if not 0 <= self.current_mA <= MAX_CURRENT_mA:
            raise ProtocolError(f"current {self.current_mA} mA is not 0-{MAX_CURRENT_mA}")
        return bytes((int(self.mode),)) + _u16(int(self.pulse_width_us)) + bytes((int(self.current_mA),))


def encode_pulses(channels: list[ChannelPulses]) -> bytes:
    """StartChannelListMode's data: each active channel's pulses, in increasing channel order."""
    return b"".join(c.encode() for c in channels)


def decode_pulses(data: bytes) -> list[ChannelPulses]:
    """Undo :func:`encode_pulses`."""
    if len(data) % 4:
        raise ProtocolError(f"StartChannelListMode carries 4 bytes per channel, not {len(data)} in all")
    out = []
    for i in range(0, len(data), 4):
        mode, width, current = data[i], data[i + 1] << 8 | data[i + 2], data[i + 3]
        if mode not in PulseMode._value2member_map_:
            raise ProtocolError(f"pulse mode {mode} is not 0-2")
        out.append(ChannelPulses(width, current, PulseMode(mode)))
    return out
