"""fesrun's sensor/motor board protocol as pure functions: COBS frames with a CRC-16, and their messages.

The board a lab builds for its leg-extension machine (a microcontroller reading the knee encoder
and the load cell, and, on a hybrid rig, driving the knee motor's current) speaks this protocol;
``docs/board-protocol.md`` is its specification for the firmware author and
``docs/board/fesrun_board.c`` a reference of the framing in C, tested against this module.

A frame::

    COBS( type | seq (u16) | payload | CRC-16 (u16) ) | 0x00

* all integers little-endian (what microcontrollers store natively);
* CRC-16/CCITT-FALSE (polynomial 0x1021, initial value 0xFFFF, no reflection, no final XOR) over
  type, seq and payload;
* COBS (consistent overhead byte stuffing) removes every 0x00 from the frame, so 0x00 delimits
  frames and a receiver resynchronises at the next one whatever it lost;
* ``seq`` counts each sender's own packets (wrapping at 65536): a gap in the board's samples is a
  lost frame, a repeat a duplicated one.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag

DELIMITER = 0x00
PROTOCOL_VERSION = 1
MAX_FRAME = 254                 # bytes of a packet before COBS: one COBS block, no long-frame corner cases


class BoardError(ValueError):
    """Bytes or values that are not a valid board message."""


class Kind(IntEnum):
    """Packet types: board -> host below 0x80, host -> board from 0x80."""

    HELLO = 0x01                # board: protocol version, firmware version, counts per revolution, features
    SAMPLE = 0x02               # board: one sample of the sensors (and the motor)
    ACK = 0x03                  # board: the result of a host command
    HELLO_REQUEST = 0x81        # host: say HELLO
    START_STREAM = 0x82         # host: stream SAMPLEs at a rate
    STOP_STREAM = 0x83          # host: stop streaming (and switch the motor off)
    MOTOR_COMMAND = 0x84        # host: motor current (mA), enabled


class Status(IntFlag):
    """A SAMPLE's status flags."""

    EMERGENCY_STOP = 0x01       # the rig's emergency switch is pressed: the host stops everything
    ENCODER_FAULT = 0x02
    LOAD_CELL_FAULT = 0x04
    MOTOR_FAULT = 0x08
    MOTOR_ENABLED = 0x10


class Feature(IntFlag):
    """What a board has (HELLO)."""

    MOTOR = 0x01
    EMULATED = 0x80             # no hardware: an emulator; fesrun marks every session on it SIMULATED


# --- framing --------------------------------------------------------------------------------------

def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (0x1021, init 0xFFFF, no reflection; check value 0x29B1)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def cobs_encode(data: bytes) -> bytes:
    """COBS: ``data`` without a single 0x00 (each run ends in a code byte giving the distance to the next)."""
    out, block = bytearray(), bytearray()
    for byte in data:
        if byte == 0:
            out += bytes((len(block) + 1,)) + block
            block = bytearray()
        else:
            block.append(byte)
            if len(block) == 254:
                out += b"\xff" + block
                block = bytearray()
    out += bytes((len(block) + 1,)) + block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Undo :func:`cobs_encode`; raise :class:`BoardError` for a code byte that overruns or a 0x00."""
    out, i = bytearray(), 0
    while i < len(data):
        code = data[i]
        if code == 0 or i + code > len(data):
            raise BoardError(f"a COBS code {code} at byte {i} overruns the frame")
        block = data[i + 1:i + code]
        if 0 in block:
            raise BoardError("a 0x00 inside a COBS frame")
        out += block
        i += code
        if code != 0xFF and i < len(data):
            out.append(0)
    return bytes(out)


@dataclass(frozen=True)
class BoardPacket:
    """One frame's contents: its type, its sender's sequence number and its payload."""

    kind: int
    seq: int
    payload: bytes = b""


def encode_packet(packet: BoardPacket) -> bytes:
    """The bytes of ``packet`` on the wire, delimiter included."""
    if not 0 <= packet.kind <= 255 or not 0 <= packet.seq <= 0xFFFF:
        raise BoardError(f"type {packet.kind} or seq {packet.seq} out of range")
    body = bytes((packet.kind,)) + struct.pack("<H", packet.seq) + bytes(packet.payload)
    body += struct.pack("<H", crc16(body))
    if len(body) > MAX_FRAME:
        raise BoardError(f"a packet of {len(body)} bytes is above the {MAX_FRAME}-byte limit")
    return cobs_encode(body) + bytes((DELIMITER,))


@dataclass(frozen=True)
class BadBoardFrame:
    """A frame dropped, and why."""

    reason: str
    raw: bytes


@dataclass
class BoardParser:
    """Split a byte stream at 0x00 and decode each frame; a damaged one becomes a :class:`BadBoardFrame`."""

    _buffer: bytearray = field(default_factory=bytearray)

    def feed(self, chunk: bytes) -> list[BoardPacket | BadBoardFrame]:
        out: list[BoardPacket | BadBoardFrame] = []
        for byte in chunk:
            if byte != DELIMITER:
                if len(self._buffer) <= MAX_FRAME + 2:
                    self._buffer.append(byte)
                continue
            raw, self._buffer = bytes(self._buffer), bytearray()
            if raw:
                out.append(decode_frame(raw))
        return out


def decode_frame(raw: bytes) -> BoardPacket | BadBoardFrame:
    """Decode one frame (COBS, without its delimiter)."""
    if len(raw) > MAX_FRAME + 2:
        return BadBoardFrame(f"a frame longer than {MAX_FRAME} bytes", raw)
    try:
        body = cobs_decode(raw)
    except BoardError as exc:
        return BadBoardFrame(str(exc), raw)
    if len(body) < 5:
        return BadBoardFrame(f"a frame of {len(body)} bytes (at least 5: type, seq, CRC)", raw)
    (crc,) = struct.unpack("<H", body[-2:])
    if crc16(body[:-2]) != crc:
        return BadBoardFrame(f"CRC 0x{crc16(body[:-2]):04X} of the frame, 0x{crc:04X} sent", raw)
    (seq,) = struct.unpack("<H", body[1:3])
    return BoardPacket(body[0], seq, body[3:-2])


# --- messages -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Hello:
    """What a board is: protocol version, firmware version, encoder counts per revolution, features."""

    protocol_version: int
    firmware_version: int
    counts_per_rev: int
    features: Feature = Feature(0)
    FORMAT = "<BBIB"

    def payload(self) -> bytes:
        return struct.pack(self.FORMAT, self.protocol_version, self.firmware_version, self.counts_per_rev,
                           int(self.features))

    @classmethod
    def parse(cls, payload: bytes) -> Hello:
        protocol, firmware, counts, features = _unpack(cls.FORMAT, payload, "HELLO")
        return cls(protocol, firmware, counts, Feature(features))


@dataclass(frozen=True)
class Sample:
    """One sample: the board's clock (us), encoder (counts), load cell (raw units), status, motor current (mA)."""

    time_us: int
    encoder_counts: int
    load_cell_raw: int
    status: Status = Status(0)
    motor_current_mA: int = 0
    FORMAT = "<IiiBh"

    def payload(self) -> bytes:
        return struct.pack(self.FORMAT, self.time_us, self.encoder_counts, self.load_cell_raw, int(self.status),
                           self.motor_current_mA)

    @classmethod
    def parse(cls, payload: bytes) -> Sample:
        time_us, encoder, load, status, motor = _unpack(cls.FORMAT, payload, "SAMPLE")
        return cls(time_us, encoder, load, Status(status), motor)


@dataclass(frozen=True)
class Ack:
    """A command's result: the seq of the command it answers, and 0 (done) or a negative error."""

    acked_seq: int
    result: int
    FORMAT = "<Hb"

    def payload(self) -> bytes:
        return struct.pack(self.FORMAT, self.acked_seq, self.result)

    @classmethod
    def parse(cls, payload: bytes) -> Ack:
        return cls(*_unpack(cls.FORMAT, payload, "ACK"))


def start_stream_payload(rate_Hz: int) -> bytes:
    """START_STREAM's payload: the sample rate, Hz."""
    return struct.pack("<H", rate_Hz)


def motor_command_payload(current_mA: int, enabled: bool) -> bytes:
    """MOTOR_COMMAND's payload: the motor current (mA, signed) and whether the drive is enabled."""
    return struct.pack("<hB", current_mA, int(enabled))


def parse_motor_command(payload: bytes) -> tuple[int, bool]:
    current, enabled = _unpack("<hB", payload, "MOTOR_COMMAND")
    return current, bool(enabled)


def _unpack(fmt: str, payload: bytes, what: str) -> tuple:
    if len(payload) != struct.calcsize(fmt):
        raise BoardError(f"{what} carries {struct.calcsize(fmt)} bytes, not {len(payload)}")
    try:
        return struct.unpack(fmt, payload)
    except struct.error as exc:
        raise BoardError(f"{what}: {exc}") from None
