"""One flight-log sink that writes each record to several (the JSON-lines log and the live view)."""

from __future__ import annotations

from typing import Any, Mapping, Protocol


class RecordSink(Protocol):
    """What ``FlightLoop(..., flight_log=...)`` writes to."""

    def write(self, record: Mapping[str, Any]) -> None: ...

    def close(self) -> None: ...


class TeeSink:
    """Writes every record to each sink in order, and closes them in order."""

    def __init__(self, *sinks: RecordSink) -> None:
        if not sinks:
            raise ValueError("a tee needs at least one sink")
        self.sinks = sinks

    def write(self, record: Mapping[str, Any]) -> None:
        for sink in self.sinks:
            sink.write(record)

    def close(self) -> None:
        """Close every sink, even after one failed to; then raise the first failure."""
        failures = []
        for sink in self.sinks:
            try:
                sink.close()
            except Exception as exc:
                failures.append(exc)
        if failures:
            raise failures[0]
