"""Faults an emulated lab can be made to have: what ``fesrun rig emulate --fault`` and the fault tests inject.

Two sorts:

* :data:`EVENTS` -- one moment's fault (an electrode error, the emergency switch, a frozen or lost
  sensor stream, a silent or unplugged stimulator, its watchdog expiring, refused or corrupted
  acknowledgements from then on), ``fault(lab)``;
* :class:`LinkFaults` -- an unreliable link all along: a fraction of the stimulator's
  acknowledgements dropped, duplicated or corrupted, each delayed, and a fraction of the board's
  samples duplicated or damaged; seeded, so a run can be repeated.

They act on the emulators' outgoing filters (:attr:`fesrun.devices.emulators.PtyEmulator.outgoing`)
and on the device models' own fault entries, never on the host: the drivers must find them.
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from typing import Callable

from ..devices import board
from ..devices import sciencemode2 as sm2

UPDATE_ACK = sm2.Command.START_CHANNEL_LIST_MODE_ACK


def electrode_error(lab) -> None:
    lab.stimulator.inject(lambda device, now: device.fail(sm2.StimulationError.ELECTRODE_ERROR, now))


def emergency_switch(lab) -> None:
    with lab.board.lock:
        lab.board.device.emergency_stop = True


def frozen_sensors(lab) -> None:
    """The board keeps sending, but its clock and readings stand still."""
    def frozen(packet):
        if packet.kind == board.Kind.SAMPLE:
            sample = board.Sample.parse(packet.payload)
            return [board.BoardPacket(packet.kind, packet.seq, board.Sample(1, sample.encoder_counts,
                                                                            sample.load_cell_raw).payload())]
        return [packet]
    lab.board.outgoing = frozen


def lost_sensor_stream(lab) -> None:
    lab.board.outgoing = lambda packet: []


def silent_stimulator(lab) -> None:
    lab.stimulator.outgoing = lambda packet: []


def watchdog_expiry(lab) -> None:
    """The stimulator's watchdog runs out (as if nothing valid had come for 1.2 s): it stops and resets."""
    lab.stimulator.inject(lambda device, now: device.expire_watchdog(now))


def negative_acknowledgements(lab) -> None:
    def refuse(packet):
        if packet.command == UPDATE_ACK:
            return [sm2.Packet(packet.number, packet.command, sm2.ack_data(sm2.Result.PARAMETER_ERROR))]
        return [packet]
    lab.stimulator.outgoing = refuse


def corrupted_acknowledgements(lab) -> None:
    lab.stimulator.outgoing = lambda packet: [("raw", _corrupt(packet))] if packet.command == UPDATE_ACK else [packet]


def unplugged_stimulator(lab) -> None:
    lab.stimulator.close()                      # the cable out: the port goes away


EVENTS: dict[str, Callable] = {
    "electrode-error": electrode_error, "emergency-switch": emergency_switch, "frozen-sensors": frozen_sensors,
    "lost-sensor-stream": lost_sensor_stream, "silent-stimulator": silent_stimulator,
    "watchdog-expiry": watchdog_expiry, "negative-acks": negative_acknowledgements,
    "corrupted-acks": corrupted_acknowledgements, "unplugged-stimulator": unplugged_stimulator,
}


def _corrupt(packet: sm2.Packet) -> bytes:
    wire = bytearray(sm2.encode_frame(packet))
    wire[-2] ^= 0x01                            # the CRC no longer matches
    return bytes(wire)


@dataclass(frozen=True)
class LinkFaults:
    """An unreliable link (see the module docstring); fractions are per packet, 0 to 1."""

    drop_acks: float = 0.0
    duplicate_acks: float = 0.0
    corrupt_acks: float = 0.0
    late_acks_ms: float = 0.0
    duplicate_samples: float = 0.0
    corrupt_samples: float = 0.0
    seed: int = 0

    def apply(self, lab) -> None:
        """Put the filters on the lab's emulators."""
        rng, board_rng = random.Random(self.seed), random.Random(self.seed + 1)   # (one per emulator thread)
        late_s = self.late_acks_ms / 1e3

        def stimulator(packet):
            if packet.command != UPDATE_ACK:
                return [packet]
            draw = rng.random()
            if draw < self.drop_acks:
                return []
            draw -= self.drop_acks
            if draw < self.corrupt_acks:
                return [("raw", _corrupt(packet))]
            copies = 2 if rng.random() < self.duplicate_acks else 1
            if late_s > 0:
                for _ in range(copies):
                    lab.stimulator.send_later(packet, late_s)
                return []
            return [packet] * copies

        def sensors(packet):
            if packet.kind != board.Kind.SAMPLE:
                return [packet]
            if board_rng.random() < self.corrupt_samples:
                wire = bytearray(board.encode_packet(packet))
                wire[len(wire) // 2] ^= 0x5A
                return [("raw", bytes(wire))]
            return [packet, packet] if board_rng.random() < self.duplicate_samples else [packet]

        lab.stimulator.outgoing = stimulator
        lab.board.outgoing = sensors

    @property
    def any(self) -> bool:
        return any((self.drop_acks, self.duplicate_acks, self.corrupt_acks, self.late_acks_ms, self.duplicate_samples,
                    self.corrupt_samples))
