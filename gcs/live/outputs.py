"""The live view and the recording of one flight, as one flight-log sink (see :mod:`gcs.live.options`).

:class:`LiveOutputs` holds one Foxglove context with its sinks (the WebSocket server, the MCAP
recording, or both), the channels on it, and the :class:`~gcs.live.publisher.RecordPublisher`
whose worker thread turns records into messages. It is itself a sink (``write`` queues,
``close`` drains and finishes); :meth:`LiveOutputs.wrap` puts it after the JSON-lines log when
``--log`` is asked for too. The server listens before the constructor returns.

Timestamps: a message's log time is the record's ``t_s`` (the loop's clock; virtual in lockstep)
plus an offset fixed at the first record so that it reads as wall time, as the .tlog does; the
MCAP's ``gcs`` metadata record holds that offset (``epoch_offset_ns``) and the record counts.
"""

from __future__ import annotations

import os
import time
from typing import Any, BinaryIO, Mapping

import foxglove

from gcs.live.channels import FlightChannels
from gcs.live.publisher import DEFAULT_CAPACITY, RecordPublisher
from gcs.live.recording import McapRecording
from gcs.live.server import parse_address, start_live_server, ws_url
from gcs.live.tee import RecordSink, TeeSink
from gcs.live.views import FlightViewer, SceneSettings


def log_time_ns(t_s: float, epoch_offset_ns: int) -> int:
    """A record's flight time [s] as a message's log time [ns]."""
    return round(t_s * 1e9) + epoch_offset_ns


class LiveOutputs:
    """The live view and/or the recording of one flight, fed from the loop's records."""

    def __init__(self, settings: SceneSettings, live_address: str | None,
                 mcap: str | os.PathLike[str] | BinaryIO | None, capacity: int = DEFAULT_CAPACITY,
                 epoch_offset_ns: int | None = None) -> None:
        """``epoch_offset_ns`` None: fixed at the first record (wall time)."""
        self.context = foxglove.Context()
        self.server: foxglove.WebSocketServer | None = None
        self.url: str | None = None
        if live_address is not None:
            host, port = parse_address(live_address)
            self.server = start_live_server(self.context, host, port)
            self.url = ws_url(self.server, host)
        try:
            self.recording = McapRecording(mcap, self.context) if mcap is not None else None
        except Exception:
            self._stop_server()
            raise
        self.channels = FlightChannels(self.context, settings)
        self.viewer = FlightViewer(settings)
        self.epoch_offset_ns = epoch_offset_ns
        self._last_t_s = float("nan")
        self._closed = False
        self.publisher = RecordPublisher(self._handle, capacity)
        self.write = self.publisher.write
        """Queue one record (the tick's thread): :meth:`RecordPublisher.write`."""

    @classmethod
    def open(cls, cfg: Any, live_address: str | None, mcap: str | os.PathLike[str] | BinaryIO | None,
             capacity: int = DEFAULT_CAPACITY) -> "LiveOutputs":
        """For a ``gcs.config.Config``. Raises LiveServerError / RecordingError with a sentence."""
        return cls(SceneSettings.from_config(cfg), live_address, mcap, capacity)

    def wrap(self, flight_log: RecordSink | None) -> RecordSink:
        """The sink for ``FlightLoop(flight_log=...)``: the JSON log (if any) first, then this."""
        return self if flight_log is None else TeeSink(flight_log, self)

    def _handle(self, record: Mapping[str, Any]) -> None:
        """Worker thread: one record to messages on every sink."""
        view = self.viewer.view(record)
        if self.epoch_offset_ns is None:
            self.epoch_offset_ns = time.time_ns() - round(view.t_s * 1e9)
        self.channels.publish(view, log_time_ns(view.t_s, self.epoch_offset_ns))
        self._last_t_s = view.t_s
        if self.recording is not None:
            self.recording.check(view.t_s)

    def close(self) -> None:
        """After the flight: publish what is queued, finish the recording, stop the server."""
        if self._closed:
            return
        self._closed = True
        p = self.publisher
        p.close()
        try:
            if self.recording is not None:
                self.recording.write_metadata("gcs", {
                    "epoch_offset_ns": str(self.epoch_offset_ns or 0), "records_written": str(p.written),
                    "records_handled": str(p.handled), "records_dropped": str(p.dropped)})
                self.recording.close(self._last_t_s)
        finally:
            self.channels.close()
            self._stop_server()

    def _stop_server(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None

    def report(self, prog: str) -> None:
        """One line on stdout after the flight: what was published, dropped, recorded."""
        p = self.publisher
        parts = [f"{p.handled} of {p.written} records published, {p.dropped} dropped (queue of {p.capacity})"]
        if p.failure is not None:
            parts.append(f"stopped on an error: {p.failure}")
        if self.recording is not None:
            r = self.recording
            parts.append(f"MCAP {r.name} " + (f"stopped at {r.stopped_at_s:.2f} s: {r.failure}"
                                              if r.failure is not None else "written"))
        print(f"{prog}: live view: " + "; ".join(parts), flush=True)
