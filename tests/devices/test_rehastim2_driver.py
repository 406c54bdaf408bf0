"""The RehaStim2 driver against the emulated device on a pseudo-terminal, in real time.

The device model answers by the facts page (modes, results, watchdog, StimulationError); these
tests hold the driver to it: the handshake, the channel list, updates that never wait, the
keep-alive through a silent loop, and every way the device can say no.
"""

from __future__ import annotations

import time

import pytest

from fesrun.devices import sciencemode2 as sm2
from fesrun.devices.emulators import PtyEmulator
from fesrun.devices.rehastim2 import RehaStim2, main_interval_ms
from fesrun.errors import DeviceError


@pytest.fixture
def emulator():
    with PtyEmulator() as emu:
        yield emu


@pytest.fixture
def stimulator(emulator):
    driver = RehaStim2(emulator.port, channels=(1,))
    driver.open()
    yield driver
    driver.close()


def settle(seconds: float = 0.05) -> None:
    time.sleep(seconds)


def test_the_handshake_answers_the_devices_init(emulator, stimulator):
    assert stimulator.mode == sm2.Mode.START
    with emulator.lock:
        assert emulator.device.acknowledged and emulator.device.mode == sm2.Mode.START


def test_a_pulse_train_starts_at_zero_and_updates_never_wait(emulator, stimulator):
    stimulator.start(35.0, 400.0)
    assert stimulator.frequency_Hz == pytest.approx(1000 / 28.5)
    with emulator.lock:
        assert emulator.device.mode == sm2.Mode.INITIALISED and not emulator.device.stimulating
    t0 = time.monotonic()
    applied = stimulator.set_pulses(1, 31.0, 400.0)
    assert time.monotonic() - t0 < 0.005                 # sent, not waited for
    assert applied == 30.0                              # 2 mA steps, never above the command
    settle()
    stimulator.poll()
    with emulator.lock:
        assert emulator.device.outputs == {1: (30, 400)}
    stimulator.stop()
    with emulator.lock:
        assert not emulator.device.stimulating and emulator.device.mode == sm2.Mode.START


def test_the_keep_alive_holds_the_link_through_a_silent_loop(emulator, stimulator):
    stimulator.start(35.0, 400.0)
    stimulator.set_pulses(1, 20.0, 400.0)
    settle(2.0)                                         # > the device's 1.2 s watchdog, nothing from the loop
    stimulator.poll()
    with emulator.lock:
        assert emulator.device.stimulating


def test_a_device_whose_watchdog_fired_stops_the_run(emulator, stimulator):
    stimulator._closing.set()                           # no keep-alive (as if the host had hung)
    stimulator._keepalive.join()
    stimulator.start(35.0, 400.0)
    stimulator.set_pulses(1, 20.0, 400.0)
    settle(1.5)
    with emulator.lock:
        assert not emulator.device.stimulating          # the device stopped by itself
    with pytest.raises(DeviceError, match="restarted"):
        stimulator.poll()


def test_an_electrode_error_stops_the_run(emulator, stimulator):
    stimulator.start(35.0, 400.0)
    stimulator.set_pulses(1, 20.0, 400.0)
    settle()
    emulator.inject(lambda device, now: device.fail(sm2.StimulationError.ELECTRODE_ERROR, now))
    settle()
    with emulator.lock:
        assert not emulator.device.stimulating
    with pytest.raises(DeviceError, match="electrode error"):
        stimulator.set_pulses(1, 22.0, 400.0)


def test_missing_acknowledgements_are_resent_once_then_stop_the_run(emulator, stimulator):
    stimulator.start(35.0, 400.0)
    emulator.outgoing = lambda packet: []               # the device answers nothing more
    stimulator.set_pulses(1, 20.0, 400.0)
    settle(0.15)
    stimulator.poll()                                   # the first miss: asked its mode, resent
    assert any("resent" in what for _, what in stimulator.log)
    settle(0.15)
    with pytest.raises(DeviceError, match="did not acknowledge"):
        stimulator.poll()
    with pytest.raises(DeviceError, match="did not acknowledge STOP_CHANNEL_LIST_MODE"):
        stimulator.stop()                               # an unconfirmed stop is said, never assumed
    emulator.outgoing = lambda packet: [packet]
    stimulator.stop()
    with emulator.lock:
        assert not emulator.device.stimulating


def test_a_wrong_mode_answer_is_an_error(emulator, stimulator):
    with pytest.raises(DeviceError, match="not started"):
        stimulator.set_pulses(1, 20.0, 400.0)           # the driver knows it hasn't started


@pytest.mark.parametrize("frequency, interval", [(35.0, 28.5), (20.0, 50.0), (50.0, 20.0), (1.0, 1000.0)])
def test_the_main_interval_is_the_devices_nearest(frequency, interval):
    assert main_interval_ms(frequency) == interval


def test_a_frequency_above_the_devices_is_refused():
    with pytest.raises(DeviceError, match="above what the device runs"):
        main_interval_ms(200.0)


def busy_for(emulator, command, every: int):
    """Answer every ``every``-th acknowledgement of ``command`` with BUSY (-8) instead (the device's value kept)."""
    count = {"n": 0}

    def busy(packet):
        if packet.command == command:
            count["n"] += 1
            if count["n"] % every == 0:
                return [sm2.Packet(packet.number, packet.command, sm2.ack_data(sm2.Result.BUSY))]
        return [packet]
    emulator.outgoing = busy
    return count


def test_an_update_answered_busy_now_and_then_is_replaced_by_the_next_and_counted(emulator, stimulator):
    stimulator.start(35.0, 400.0)
    busy_for(emulator, sm2.Command.START_CHANNEL_LIST_MODE_ACK, every=3)
    for k in range(60):                                  # 0.6 s of 100 Hz updates
        stimulator.set_pulses(1, 20.0, 400.0)
        settle(0.01)
    stimulator.poll()
    assert stimulator.counts["busy"] >= 15
    stimulator.stop()


def test_a_device_that_takes_no_update_stops_the_run(emulator, stimulator):
    stimulator.start(35.0, 400.0)
    busy_for(emulator, sm2.Command.START_CHANNEL_LIST_MODE_ACK, every=1)
    with pytest.raises(DeviceError, match="took none of 10 updates in a row"):
        for _ in range(100):
            stimulator.set_pulses(1, 20.0, 400.0)
            settle(0.01)
    emulator.outgoing = lambda packet: [packet]
    stimulator.stop()
    with emulator.lock:
        assert not emulator.device.stimulating


def test_a_stop_answered_busy_is_sent_again_and_confirmed(emulator, stimulator):
    stimulator.start(35.0, 400.0)
    stimulator.set_pulses(1, 20.0, 400.0)
    settle()
    answered_busy = []

    def busy_once(packet):
        if packet.command == sm2.Command.STOP_CHANNEL_LIST_MODE_ACK and not answered_busy:
            answered_busy.append(packet.number)
            return [sm2.Packet(packet.number, packet.command, sm2.ack_data(sm2.Result.BUSY))]
        return [packet]
    emulator.outgoing = busy_once
    stimulator.stop()                                   # (StopChannelListMode is taken in any mode: resending is safe)
    assert len(answered_busy) == 1
    with emulator.lock:
        assert not emulator.device.stimulating and emulator.device.mode == sm2.Mode.START
