"""The ScienceMode2 codec against the captured exchanges of the facts page, and round trips that force its special bytes.

The captured frames are the device's own bytes (shared/hardware/rehastim2-sciencemode2.md,
"Captured exchanges"), not this codec's output: they pin the framing, the stuffing, the CRC and
the byte order independently of the code under test.
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fesrun.devices import sciencemode2 as sm2

CAPTURED = [
    # packet number, command, data, bytes on the wire
    (0, sm2.Command.INIT_ACK, "00", "f0 81 7f 81 56 00 02 00 0f"),
    (1, sm2.Command.GET_STIMULATION_MODE, "", "f0 81 76 81 57 01 0a 0f"),
    (2, sm2.Command.INIT_CHANNEL_LIST_MODE, "00 01 00 00 00 40 01", "f0 81 17 81 5c 02 1e 00 01 00 00 00 40 01 0f"),
    (3, sm2.Command.START_CHANNEL_LIST_MODE, "00 01 5e 05", "f0 81 e0 81 53 03 20 00 01 5e 05 0f"),
    (4, sm2.Command.WATCHDOG, "", "f0 81 1d 81 57 04 04 0f"),
]


def hexbytes(text: str) -> bytes:
    return bytes.fromhex(text.replace(" ", ""))


@pytest.mark.parametrize("number, command, data, wire", CAPTURED, ids=[c[1].name for c in CAPTURED])
def test_captured_frames_are_encoded_byte_for_byte(number, command, data, wire):
    assert sm2.encode_frame(sm2.Packet(number, command, hexbytes(data))) == hexbytes(wire)


def test_captured_frames_are_parsed_whatever_the_chunks_and_the_noise_between_them():
    stream = b"\x00\x55" + b"".join(hexbytes(w) + b"\x0f\x81" for *_, w in CAPTURED)
    expected = [sm2.Packet(n, c, hexbytes(d)) for n, c, d, _ in CAPTURED]
    for size in (1, 2, 3, 7, len(stream)):
        parser = sm2.FrameParser()
        got = [p for i in range(0, len(stream), size) for p in parser.feed(stream[i:i + size])]
        assert got == expected, size


def test_the_captured_messages_mean_what_the_facts_page_says():
    settings_ = sm2.ChannelListSettings.decode(hexbytes("00 01 00 00 00 40 01"))
    assert settings_.active_channels == (1,) and settings_.low_frequency_channels == ()
    assert settings_.main_interval_ms == 1.0 + 0.5 * 0x40 and settings_.inter_pulse_ms == 1.5
    assert settings_.encode() == hexbytes("00 01 00 00 00 40 01")
    (pulses,) = sm2.decode_pulses(hexbytes("00 01 5e 05"))
    assert pulses == sm2.ChannelPulses(pulse_width_us=350, current_mA=5, mode=sm2.PulseMode.SINGLE)
    assert sm2.encode_pulses([pulses]) == hexbytes("00 01 5e 05")
    assert sm2.ack_result(hexbytes("00")) == sm2.Result.OK
    assert sm2.ack_result(hexbytes("f8")) == sm2.Result.BUSY == -8
    assert sm2.ack_data(sm2.Result.WRONG_MODE) == hexbytes("fd")


def test_crc8_is_the_page_s_polynomial():
    # the CRC of the classic check string for CRC-8 (poly 0x07, init 0, no reflection) is 0xF4
    assert sm2.crc8(b"123456789") == 0xF4
    assert sm2.crc8(b"") == 0


SPECIAL = st.sampled_from([sm2.START, sm2.STOP, sm2.ESCAPE, sm2.ESCAPE ^ sm2.ESCAPE_XOR, 0x5A, 0xA5])
PAYLOAD_BYTE = st.one_of(SPECIAL, st.integers(0, 255))


@settings(max_examples=300, deadline=None)
@given(number=PAYLOAD_BYTE, command=PAYLOAD_BYTE, data=st.lists(PAYLOAD_BYTE, max_size=60).map(bytes),
       chunk=st.integers(1, 9))
def test_any_packet_survives_the_wire(number, command, data, chunk):
    """Special bytes in the packet number, command and data are stuffed and come back, in any chunking."""
    packet = sm2.Packet(number, command, data)
    wire = sm2.encode_frame(packet)
    assert wire[0] == sm2.START and wire[-1] == sm2.STOP
    assert sm2.START not in wire[5:-1] and sm2.STOP not in wire[5:-1]      # stuffed: never raw in the payload
    parser = sm2.FrameParser()
    got = [p for i in range(0, len(wire), chunk) for p in parser.feed(wire[i:i + chunk])]
    assert got == [packet]


def _with_escaped_header_byte(position: int, value: int) -> bytes:
    """A frame whose escaped CRC (position 2) or length (position 4) is ``value`` (0xF0 or 0x0F)."""
    if position == 4:                                   # a stuffed payload of (value ^ 0x55) bytes
        return sm2.encode_frame(sm2.Packet(1, 2, b"\x01" * ((value ^ sm2.ESCAPE_XOR) - 2)))
    for last in range(256):
        frame = sm2.encode_frame(sm2.Packet(7, 32, bytes((0, 1, 0x5E, last))))
        if frame[2] == value:
            return frame
    raise AssertionError("no such frame")


@pytest.mark.parametrize("position", [2, 4], ids=["crc", "length"])
@pytest.mark.parametrize("value", [sm2.START, sm2.STOP], ids=["0xF0", "0x0F"])
def test_an_escaped_crc_or_length_that_looks_like_a_start_or_stop_byte_is_read_by_position(position, value):
    frame = _with_escaped_header_byte(position, value)
    assert frame[position] == value
    (packet,) = sm2.FrameParser().feed(frame)
    assert isinstance(packet, sm2.Packet) and sm2.encode_frame(packet) == frame


def test_a_second_start_byte_drops_what_came_before_it():
    whole = hexbytes(CAPTURED[4][3])
    cut = hexbytes(CAPTURED[3][3])[:7]                  # a frame cut off in its payload
    got = sm2.FrameParser().feed(cut + whole)
    assert isinstance(got[0], sm2.BadFrame) and "resynchronised" in got[0].reason
    assert got[1:] == [sm2.Packet(4, sm2.Command.WATCHDOG, b"")]


@pytest.mark.parametrize("damage, reason", [
    (lambda f: f[:2] + bytes((f[2] ^ 0x01,)) + f[3:], "CRC"),
    (lambda f: f[:-1] + b"\x55", "not 0x0F"),
    (lambda f: f[:1] + b"\x82" + f[2:], "not 0x81"),
])
def test_a_damaged_frame_is_reported_not_passed_on(damage, reason):
    frame = damage(hexbytes(CAPTURED[3][3]))
    got = sm2.FrameParser().feed(frame + hexbytes(CAPTURED[4][3]))
    assert isinstance(got[0], sm2.BadFrame) and reason in got[0].reason, got
    assert got[-1] == sm2.Packet(4, sm2.Command.WATCHDOG, b"")


@pytest.mark.parametrize("bad", [
    lambda: sm2.ChannelPulses(pulse_width_us=501, current_mA=10).encode(),
    lambda: sm2.ChannelPulses(pulse_width_us=300, current_mA=131).encode(),
    lambda: sm2.ChannelListSettings(active_channels=(9,), main_interval_ms=30).encode(),
    lambda: sm2.ChannelListSettings(active_channels=(1,), main_interval_ms=7.5).encode(),
    lambda: sm2.ChannelListSettings(active_channels=(1,), main_interval_ms=28.25).encode(),
    lambda: sm2.decode_pulses(b"\x03\x00\x10\x05"),
    lambda: sm2.ack_data(-129),
    lambda: sm2.encode_frame(sm2.Packet(256, 1)),
])
def test_values_outside_the_protocol_are_refused(bad):
    with pytest.raises(sm2.ProtocolError):
        bad()
