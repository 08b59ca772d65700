"""MAVLink 2 signing helpers: the tests' key, a key file as a user writes it, and a sink for a codec's packets."""

from __future__ import annotations

import os
from pathlib import Path

KEY = bytes(range(1, 33))
"""The shared secret the signing tests use (32 bytes)."""


class PacketSink:
    """What a pymavlink codec writes, kept packet by packet (tests use it as the codec's file)."""

    def __init__(self) -> None:
        self.packets: list[bytes] = []

    def write(self, b) -> None:
        self.packets.append(bytes(b))


def write_key(path: Path, key: bytes = KEY, mode: int = 0o600) -> str:
    """``key`` as 64 hex characters and a newline in ``path`` with permissions ``mode``; the path as text."""
    path.write_text(key.hex() + "\n")
    os.chmod(path, mode)
    return str(path)
