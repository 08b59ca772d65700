"""The MCAP file of ``--mcap`` and ``gcs export``: foxglove-sdk's writer on a file that survives a full disk.

The writer gets a :class:`RecordingFile`, not the file itself: a write, seek or flush that fails
(ENOSPC, EIO) is kept as the recording's failure and the rest of the recording goes nowhere, so
the SDK does not log every later message as a failed write. :meth:`McapRecording.check` (after
each record) reports it once and stops the recording; what reached the disk before stays there
(an MCAP without its summary, which readers take up to the last whole chunk).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import BinaryIO

import foxglove
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from gcs.live.errors import LiveSetupError

_log = logging.getLogger(__name__)

CHUNK_BYTES = 128 * 1024
"""Uncompressed chunk size: the writer compresses a chunk on the thread that logs the message
which fills it, holding the interpreter lock, so chunks are kept small (a ~0.1-0.3 ms stall)."""


class RecordingError(LiveSetupError):
    """The MCAP file could not be made (before the flight)."""


class RecordingFile:
    """A binary file for the MCAP writer that keeps its first OSError instead of raising it; after
    it, writes go nowhere and the position is counted as if they had been made."""

    def __init__(self, f: BinaryIO) -> None:
        self._f = f
        self.failure: OSError | None = None
        self._pos = 0

    def write(self, data: bytes | bytearray) -> int:
        if self.failure is None:
            try:
                self._f.write(data)
            except OSError as exc:
                self.failure = exc
        self._pos += len(data)
        return len(data)

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        if self.failure is None:
            try:
                self._pos = self._f.seek(offset, whence)
                return self._pos
            except OSError as exc:
                self.failure = exc
        self._pos = offset if whence == os.SEEK_SET else self._pos + offset
        return self._pos

    def flush(self) -> None:
        if self.failure is None:
            try:
                self._f.flush()
            except OSError as exc:
                self.failure = exc


class McapRecording:
    """An MCAP writer on ``target`` (a path, made anew; or a binary file object) for ``context``'s channels."""

    def __init__(self, target: str | os.PathLike[str] | BinaryIO, context: foxglove.Context) -> None:
        self.name = os.fspath(target) if isinstance(target, (str, os.PathLike)) else repr(target)
        self._owned: BinaryIO | None = None
        if isinstance(target, (str, os.PathLike)):
            try:
                Path(target).parent.mkdir(parents=True, exist_ok=True)
                self._owned = f = open(target, "wb")
            except OSError as exc:
                raise RecordingError(f"--mcap {self.name}: cannot make the file: {exc}") from exc
        else:
            f = target
        self.file = RecordingFile(f)
        options = MCAPWriteOptions(compression=MCAPCompression.Zstd, chunk_size=CHUNK_BYTES, compression_threads=0)
        self._writer: foxglove.MCAPWriter | None = foxglove.open_mcap(self.file, context=context,
                                                                        writer_options=options)
        self.stopped_at_s: float | None = None
        """Flight time [s] the recording stopped on a failed write (None: it did not)."""

    @property
    def failure(self) -> OSError | None:
        return self.file.failure

    def check(self, t_s: float) -> None:
        """After a record: a failed write is reported once and ends the recording (the flight goes on)."""
        if self.file.failure is not None and self._writer is not None:
            self.stopped_at_s = t_s
            _log.error("--mcap %s: %s: recording stopped at %.2f s of flight; the flight goes on",
                       self.name, self.file.failure, t_s)
            self._end()

    def write_metadata(self, name: str, metadata: dict[str, str]) -> None:
        if self._writer is not None and self.file.failure is None:
            self._writer.write_metadata(name, metadata)

    def close(self, t_s: float = float("nan")) -> None:
        """Finish the file (summary, index); a write that fails now is reported as in :meth:`check`."""
        if self._writer is not None:
            self._end()
            if self.file.failure is not None and self.stopped_at_s is None:
                self.stopped_at_s = t_s
                _log.error("--mcap %s: %s: the recording could not be finished", self.name, self.file.failure)
        if self._owned is not None:
            try:
                self._owned.close()
            except OSError as exc:
                if self.file.failure is None:
                    self.file.failure = exc
                    _log.error("--mcap %s: %s: the recording could not be finished", self.name, exc)
            self._owned = None

    def _end(self) -> None:
        writer, self._writer = self._writer, None
        assert writer is not None
        try:
            writer.close()
        except RuntimeError:
            if self.file.failure is None:  # not the failure already reported: the SDK's own
                raise
