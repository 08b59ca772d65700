"""A flight log recorded afterwards: its records, in order, as the MCAP channels ``--mcap`` writes.

The same viewer and channels as a live flight, on the caller's thread (no queue: nothing drops).
The JSON-lines log holds the loop's clock only, so the log times are the records' ``t_s`` with no
wall-time offset (``epoch_offset_ns`` 0 in the ``gcs`` metadata record).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, BinaryIO, Iterable, Mapping

import foxglove

from gcs.live.channels import FlightChannels
from gcs.live.outputs import log_time_ns
from gcs.live.recording import McapRecording
from gcs.live.views import FlightViewer, SceneSettings


@dataclass(frozen=True)
class ReplayResult:
    """What was written: records read, and the failure that cut the file short (None: complete)."""

    records: int
    failure: OSError | None


def records_to_mcap(records: Iterable[Mapping[str, Any]], settings: SceneSettings,
                    target: str | os.PathLike[str] | BinaryIO) -> ReplayResult:
    """Write ``records`` (one flight, in order) to an MCAP file at ``target``."""
    context = foxglove.Context()
    recording = McapRecording(target, context)
    channels = FlightChannels(context, settings)
    viewer = FlightViewer(settings)
    n, t_s = 0, float("nan")
    try:
        for rec in records:
            view = viewer.view(rec)
            t_s = view.t_s
            channels.publish(view, log_time_ns(t_s, 0))
            n += 1
            recording.check(t_s)
            if recording.failure is not None:
                break
        recording.write_metadata("gcs", {"epoch_offset_ns": "0", "records_written": str(n),
                                         "records_handled": str(n), "records_dropped": "0"})
    finally:
        recording.close(t_s)
        channels.close()
    return ReplayResult(n, recording.failure)
