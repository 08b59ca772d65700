"""A flight-log sink that hands its records to a thread of its own, so the tick never waits for them.

``write`` runs on the tick's thread and only puts the record in a bounded queue (a record is a
fresh dict the loop does not touch again): a full queue drops the record and counts it, it never
blocks. The worker thread takes the records in order and calls ``handle`` on each, releasing the
interpreter lock between records so that a tick waiting for it waits for one record at most.
A ``handle`` that raises stops the publisher: the error is logged once with its traceback, later
records are counted as dropped, the flight goes on.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Any, Callable, Mapping

_log = logging.getLogger(__name__)

DEFAULT_CAPACITY = 1024
"""Records the queue holds (5 s of ticks at 200 Hz; some 2 MB)."""
_STOP = object()


class RecordPublisher:
    """Records in, ``handle(record)`` on the worker thread; ``dropped`` counts what did not fit."""

    def __init__(self, handle: Callable[[Mapping[str, Any]], None], capacity: int = DEFAULT_CAPACITY,
                 name: str = "gcs-live") -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1 record, got {capacity!r}")
        self._handle = handle
        self._queue: queue.Queue = queue.Queue(maxsize=capacity)
        self.capacity = capacity
        self.written = 0
        """Records given to write()."""
        self.dropped = 0
        """Records write() did not queue: the queue was full, or the worker had stopped on an error
        (counted on the tick's thread only; what was queued when it stopped is written - handled - dropped)."""
        self.handled = 0
        self.failure: BaseException | None = None
        """The error that stopped the worker (None while it runs)."""
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def write(self, record: Mapping[str, Any]) -> None:
        """Queue one record (tick thread): never blocks; a full queue or a stopped worker drops it."""
        self.written += 1
        if self.failure is not None or self._closed:
            self.dropped += 1
            return
        try:
            self._queue.put_nowait(record)
        except queue.Full:
            self.dropped += 1

    def close(self, timeout_s: float = 30.0) -> None:
        """Handle what is queued, then stop the worker (after the flight: this one may wait)."""
        if self._closed:
            return
        self._closed = True
        if self._thread.is_alive():
            try:
                self._queue.put(_STOP, timeout=timeout_s)
            except queue.Full:
                _log.warning("live publisher: the worker took no record for %.0f s; stopping without it", timeout_s)
                return
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                _log.warning("live publisher: %d records still queued after %.0f s; left behind",
                             self._queue.qsize(), timeout_s)

    def _run(self) -> None:
        while True:
            record = self._queue.get()
            if record is _STOP:
                return
            try:
                self._handle(record)
            except Exception as exc:  # reported once, with its traceback; the flight must not stop for it
                self.failure = exc
                _log.exception("live view and recording stopped on an error (the flight goes on)")
                return
            self.handled += 1
            time.sleep(0)  # let a waiting tick take the interpreter lock now, not after the switch interval
