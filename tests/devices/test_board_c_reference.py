"""The C reference of the board framing (docs/board/fesrun_board.c), compiled here, against the Python codec.

What a lab flashes must frame exactly as fesrun reads: random packets are encoded by both and
must match byte for byte, and each decodes the other's frames (damaged ones refused by both).
Skipped where the machine has no C compiler.
"""

from __future__ import annotations

import random
import shutil
import subprocess
from pathlib import Path

import pytest

from fesrun.devices import board

ROOT = Path(__file__).resolve().parents[2]
CC = shutil.which("cc") or shutil.which("gcc")


@pytest.fixture(scope="module")
def harness(tmp_path_factory):
    if CC is None:
        pytest.skip("no C compiler on this machine")
    exe = tmp_path_factory.mktemp("board-c") / "harness"
    subprocess.run([CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", f"-I{ROOT / 'docs' / 'board'}",
                    str(ROOT / "docs" / "board" / "fesrun_board.c"), str(Path(__file__).parent / "board_c_harness.c"),
                    "-o", str(exe)], check=True, capture_output=True)
    return exe


def ask(harness, lines: list[str]) -> list[str]:
    done = subprocess.run([str(harness)], input="\n".join(lines) + "\n", capture_output=True, text=True, check=True)
    return done.stdout.splitlines()


def random_packets(n: int) -> list[board.BoardPacket]:
    rng = random.Random(7)
    packets = []
    for _ in range(n):
        size = rng.choice([0, 1, 2, 14, 100, 200, 249])
        payload = bytes(rng.choice([0, 0, 1, 0xFF, rng.randrange(256)]) for _ in range(size))
        packets.append(board.BoardPacket(rng.randrange(256), rng.randrange(65536), payload))
    return packets


def test_the_c_reference_frames_exactly_as_the_python_codec(harness):
    packets = random_packets(400)
    answers = ask(harness, [f"E {p.kind} {p.seq} {p.payload.hex() or '-'}" for p in packets])
    assert answers == [board.encode_packet(p).hex() for p in packets]


def test_each_decodes_the_others_frames_and_refuses_the_same_damage(harness):
    packets = random_packets(200)
    frames = [board.encode_packet(p)[:-1] for p in packets]
    answers = ask(harness, [f"D {f.hex()}" for f in frames])
    assert answers == [f"{p.kind} {p.seq} {p.payload.hex() or '-'}" for p in packets]
    rng = random.Random(3)
    damaged = []
    for f in frames[:100]:
        i = rng.randrange(len(f))
        damaged.append(f[:i] + bytes(((f[i] ^ (1 << rng.randrange(8))) or 1,)) + f[i + 1:])
    answers = ask(harness, [f"D {f.hex()}" for f in damaged])
    for frame, answer in zip(damaged, answers):
        python = board.decode_frame(frame)
        assert answer.startswith("ERR") == isinstance(python, board.BadBoardFrame), (frame.hex(), answer, python)
