"""The board's host driver against the emulated board on a pseudo-terminal, in real time, with its faults."""

from __future__ import annotations

import time
from dataclasses import replace

import pytest

from fesrun.devices import board
from fesrun.devices.board_device import BoardDevice
from fesrun.devices.board_host import BoardSensors
from fesrun.devices.emulators import BOARD, PtyEmulator
from fesrun.errors import DeviceError


def sensors_at(now_s: float) -> tuple[int, int]:
    return 1000 + int(100 * now_s) % 7, 2000


@pytest.fixture
def emulator():
    with PtyEmulator(BoardDevice(read_sensors=sensors_at, counts_per_rev=4096), wire=BOARD) as emu:
        yield emu


@pytest.fixture
def sensors(emulator):
    s = BoardSensors(emulator.port, rate_Hz=100, counts_per_rev=4096, N_per_unit=0.01, offset=1500.0)
    s.open()
    yield s
    s.close()


def read_for(sensors: BoardSensors, seconds: float):
    """Read every 10 ms for ``seconds``, as the control loop does; return the readings."""
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        out.append(sensors.read())
        time.sleep(0.01)
    return out


def test_the_board_says_hello_and_streams_calibrated_readings(emulator, sensors):
    assert sensors.hello == board.Hello(board.PROTOCOL_VERSION, 1, 4096, board.Feature.EMULATED)
    assert sensors.emulated                             # the model says it is one: sessions on it read SIMULATED
    time.sleep(0.05)
    readings = read_for(sensors, 0.3)
    assert all(r.force_N == pytest.approx((2000 - 1500.0) * 0.01) for r in readings)
    assert {r.encoder_counts for r in readings} <= set(range(1000, 1007))
    assert sensors.counts == {"lost": 0, "duplicate": 0, "bad_frames": 0}


def test_an_encoder_of_another_resolution_is_refused(emulator):
    with pytest.raises(DeviceError, match="4096 counts per revolution, the rig file says 2048"):
        BoardSensors(emulator.port, counts_per_rev=2048).open()


def test_a_stream_that_stops_is_stale(emulator, sensors):
    read_for(sensors, 0.1)
    with emulator.lock:
        emulator.device.rate_Hz = 0
    with pytest.raises(DeviceError, match="no sensor sample for"):
        read_for(sensors, 0.3)


def frozen(packet):
    if packet.kind == board.Kind.SAMPLE:
        sample = board.Sample.parse(packet.payload)
        return [replace(packet, payload=replace(sample, time_us=123).payload())]
    return [packet]


def test_samples_whose_clock_stands_still_are_frozen(emulator, sensors):
    read_for(sensors, 0.05)
    emulator.outgoing = frozen
    with pytest.raises(DeviceError, match="clock stood still"):
        read_for(sensors, 0.5)


def test_lost_duplicated_and_corrupted_frames_are_counted_and_a_long_gap_stops_the_run(emulator, sensors):
    n = {"i": 0}

    def unreliable(packet):
        n["i"] += 1
        if n["i"] % 10 == 0:
            return [packet, packet]                     # duplicated
        if n["i"] % 10 == 5:
            wire = bytearray(board.encode_packet(packet))
            wire[3] ^= 0x10
            return [("raw", bytes(wire))]               # corrupted on the wire
        return [packet]
    emulator.outgoing = unreliable
    read_for(sensors, 0.5)
    assert sensors.counts["duplicate"] >= 3 and sensors.counts["bad_frames"] >= 3
    assert sensors.counts["lost"] >= 3                  # each corrupted sample is a gap
    emulator.outgoing = lambda packet: []               # then nothing at all for a while
    with pytest.raises(DeviceError, match="no sensor sample"):
        read_for(sensors, 0.3)


def test_the_emergency_switch_stops_the_run(emulator, sensors):
    read_for(sensors, 0.05)
    with emulator.lock:
        emulator.device.emergency_stop = True
    with pytest.raises(DeviceError, match="emergency switch"):
        read_for(sensors, 0.2)
