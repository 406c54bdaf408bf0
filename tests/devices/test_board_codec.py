"""The board protocol's framing against published COBS and CRC-16 vectors, and round trips of every message."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fesrun.devices import board

# COBS examples as published with the algorithm (Cheshire & Baker 1999; the Wikipedia article's table)
COBS_VECTORS = [
    ("00", "01 01"),
    ("00 00", "01 01 01"),
    ("00 11 00", "01 02 11 01"),
    ("11 22 00 33", "03 11 22 02 33"),
    ("11 22 33 44", "05 11 22 33 44"),
    ("11 00 00 00", "02 11 01 01 01"),
]


def hexbytes(text: str) -> bytes:
    return bytes.fromhex(text.replace(" ", ""))


@pytest.mark.parametrize("raw, encoded", COBS_VECTORS)
def test_cobs_matches_the_published_examples(raw, encoded):
    assert board.cobs_encode(hexbytes(raw)) == hexbytes(encoded)
    assert board.cobs_decode(hexbytes(encoded)) == hexbytes(raw)


def test_cobs_of_long_runs_without_zeros():
    for n in (253, 254, 255, 508):
        data = bytes((i % 255) + 1 for i in range(n))
        encoded = board.cobs_encode(data)
        assert 0 not in encoded and board.cobs_decode(encoded) == data


def test_crc16_is_ccitt_false():
    assert board.crc16(b"123456789") == 0x29B1      # the catalogued check value of CRC-16/CCITT-FALSE
    assert board.crc16(b"") == 0xFFFF


@settings(max_examples=300, deadline=None)
@given(kind=st.integers(0, 255), seq=st.integers(0, 0xFFFF),
       payload=st.lists(st.sampled_from([0, 0, 0, 1, 0xFF, 0x7F]) | st.integers(0, 255), max_size=240).map(bytes),
       chunk=st.integers(1, 11))
def test_any_packet_survives_the_wire(kind, seq, payload, chunk):
    packet = board.BoardPacket(kind, seq, payload)
    wire = board.encode_packet(packet)
    assert wire[-1] == 0 and 0 not in wire[:-1]
    parser = board.BoardParser()
    got = [p for i in range(0, len(wire), chunk) for p in parser.feed(wire[i:i + chunk])]
    assert got == [packet]


def test_a_damaged_frame_is_dropped_and_the_next_one_read():
    first = board.encode_packet(board.BoardPacket(board.Kind.SAMPLE, 7, board.Sample(1, 2, 3).payload()))
    second = board.encode_packet(board.BoardPacket(board.Kind.SAMPLE, 8, board.Sample(2, 3, 4).payload()))
    damaged = first[:3] + bytes((first[3] ^ 0x40,)) + first[4:]
    got = board.BoardParser().feed(b"\x13\x37\x00" + damaged + second)     # noise, a damaged frame, a good one
    assert [type(g).__name__ for g in got] == ["BadBoardFrame", "BadBoardFrame", "BoardPacket"]
    assert got[-1].seq == 8 and board.Sample.parse(got[-1].payload) == board.Sample(2, 3, 4)


@pytest.mark.parametrize("message", [
    board.Hello(board.PROTOCOL_VERSION, 3, 4096, board.Feature.MOTOR),
    board.Sample(4_000_000_000, -123_456, 2**31 - 1, board.Status.EMERGENCY_STOP | board.Status.MOTOR_ENABLED, -1500),
    board.Ack(65535, -2),
])
def test_every_message_round_trips(message):
    assert type(message).parse(message.payload()) == message


def test_messages_of_the_wrong_size_are_refused():
    with pytest.raises(board.BoardError, match="SAMPLE carries 15 bytes, not 14"):
        board.Sample.parse(bytes(14))
    assert board.parse_motor_command(board.motor_command_payload(-800, True)) == (-800, True)
