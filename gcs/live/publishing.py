"""The channels of one flight on their sinks, fed one record at a time.

:class:`Publisher` is what the live-view process runs (:mod:`gcs.live.worker`) and what
``gcs export`` runs on a flight log: a Foxglove context with the WebSocket server and/or the MCAP
recording as its sinks, the channels on it, and the viewer that turns each record into a view.
"""

from __future__ import annotations

import os
import time
from typing import Any, BinaryIO, Mapping

import foxglove

from gcs.live.channels import FlightChannels
from gcs.live.recording import McapRecording
from gcs.live.server import parse_address, start_live_server, ws_url
from gcs.live.views import FlightViewer, SceneSettings


def log_time_ns(t_s: float, epoch_offset_ns: int) -> int:
    """A record's flight time [s] as a message's log time [ns]."""
    return round(t_s * 1e9) + epoch_offset_ns


class Publisher:
    """Records of one flight to Foxglove messages on the server and/or the recording.

    ``epoch_offset_ns`` None: fixed at the first record so that log times read as wall time (as the
    .tlog's do); the MCAP's ``gcs`` metadata record holds it and the record counts."""

    def __init__(self, settings: SceneSettings, live_address: str | None = None,
                 mcap: str | os.PathLike[str] | BinaryIO | None = None, epoch_offset_ns: int | None = None) -> None:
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
        self.handled = 0
        self.last_t_s = float("nan")

    def handle(self, record: Mapping[str, Any]) -> None:
        """One record to messages on every sink (a failed recording write is reported once, here)."""
        view = self.viewer.view(record)
        if self.epoch_offset_ns is None:
            self.epoch_offset_ns = time.time_ns() - round(view.t_s * 1e9)
        self.channels.publish(view, log_time_ns(view.t_s, self.epoch_offset_ns))
        self.handled += 1
        self.last_t_s = view.t_s
        if self.recording is not None:
            self.recording.check(view.t_s)

    def close(self, written: int, dropped: int) -> None:
        """Finish the recording (its metadata: the offset and the counts ``written`` by the loop, of
        them ``dropped``) and stop the server."""
        try:
            if self.recording is not None:
                self.recording.write_metadata("gcs", {
                    "epoch_offset_ns": str(self.epoch_offset_ns or 0), "records_written": str(written),
                    "records_handled": str(self.handled), "records_dropped": str(dropped)})
                self.recording.close(self.last_t_s)
        finally:
            self.channels.close()
            self._stop_server()

    def _stop_server(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None
