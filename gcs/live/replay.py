"""A flight log recorded afterwards: its records, in order, as the MCAP channels ``--mcap`` writes.

The same :class:`~gcs.live.publishing.Publisher` as a live flight's, on the caller's thread (no
queue: nothing drops). The JSON-lines log holds the loop's clock only, so the log times are the
records' ``t_s`` with no wall-time offset (``epoch_offset_ns`` 0 in the ``gcs`` metadata record).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, BinaryIO, Iterable, Mapping

from gcs.live.publishing import Publisher
from gcs.live.views import SceneSettings


@dataclass(frozen=True)
class ReplayResult:
    """What was written: records read, and the failure that cut the file short (None: complete)."""

    records: int
    failure: OSError | None


def records_to_mcap(records: Iterable[Mapping[str, Any]], settings: SceneSettings,
                    target: str | os.PathLike[str] | BinaryIO) -> ReplayResult:
    """Write ``records`` (one flight, in order) to an MCAP file at ``target``."""
    pub = Publisher(settings, mcap=target, epoch_offset_ns=0)
    assert pub.recording is not None
    n = 0
    try:
        for rec in records:
            pub.handle(rec)
            n += 1
            if pub.recording.failure is not None:
                break
    finally:
        pub.close(n, 0)
    return ReplayResult(n, pub.recording.failure)
