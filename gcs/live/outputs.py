"""The live view and the recording of one flight, as one flight-log sink (see :mod:`gcs.live.options`).

:class:`LiveOutputs` starts the live view's own process (:mod:`gcs.live.worker`: the WebSocket
server, the MCAP recording, the views and their messages) and returns once it says the server
listens and the file is open. The loop's side is :class:`RecordSocket`: ``write`` turns the
record into bytes (:func:`gcs.live.worker.encode_record`: a pickle, some 5 us for a tick's record
and 10 us for one with the ball in flight, where JSON took 50 and 200 us) and sends it on a
non-blocking ``SOCK_SEQPACKET`` socket whose send buffer is the bounded queue: a full buffer drops
the record and counts it, nothing ever waits. The work per record happens in the other process, so
it takes no interpreter lock from the tick; ``close`` sends the stop message and waits for the process to
publish what is queued and finish the recording. :meth:`LiveOutputs.wrap` puts the sink after the
JSON-lines log when ``--log`` is asked for too.
"""

from __future__ import annotations

import atexit
import dataclasses
import json
import logging
import os
import select
import socket
import subprocess
import sys
import time
from typing import Any, Mapping

from gcs.live.errors import LiveSetupError
from gcs.live.tee import RecordSink, TeeSink
from gcs.live.views import DEFAULT_SCENE_RATE_HZ, SceneSettings
from gcs.live.worker import MAX_RECORD_BYTES, STOP_KEY, encode_record

_log = logging.getLogger(__name__)

SEND_BUFFER_BYTES = 4 * 1024 * 1024
"""The queue's size: the socket's send buffer (the kernel caps it at net.core.wmem_max) [bytes]."""
START_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 60.0


class RecordSocket:
    """Records out as datagrams (:func:`~gcs.live.worker.encode_record`) on a non-blocking socket: a full
    buffer drops, never blocks."""

    def __init__(self, sock: socket.socket, send_buffer_bytes: int = SEND_BUFFER_BYTES) -> None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, send_buffer_bytes)
        sock.setblocking(False)
        self.sock = sock
        self.buffer_bytes = sock.getsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF)
        self.written = 0
        self.dropped = 0
        """Records not sent: the buffer was full, the record too large, or the other side gone."""
        self.lost: OSError | None = None
        """Why the other side is gone (None while it reads)."""

    def write(self, record: Mapping[str, Any]) -> None:
        """Send one record (the tick's thread): its bytes, then a send that fails rather than waits."""
        self.written += 1
        if self.lost is not None:
            self.dropped += 1
            return
        data = encode_record(record)
        if len(data) > MAX_RECORD_BYTES:
            self.dropped += 1
            return
        try:
            self.sock.send(data)
        except BlockingIOError:
            self.dropped += 1
        except OSError as exc:  # the live view's process ended: said once, its records dropped from now on
            self.lost = exc
            self.dropped += 1
            _log.error("the live view's process is gone (%s): its records are dropped, the flight goes on", exc)

    def send_stop(self, timeout_s: float) -> None:
        """The stop message with the counts, after every record (this one may wait: the flight is over)."""
        if self.lost is not None:
            return
        self.sock.settimeout(timeout_s)
        try:
            self.sock.send(encode_record({STOP_KEY: {"written": self.written, "dropped": self.dropped}}))
        except OSError as exc:
            self.lost = exc


class LiveOutputs:
    """The live view and/or the recording of one flight, in a process of their own."""

    def __init__(self, settings: SceneSettings, live_address: str | None, mcap: str | os.PathLike[str] | None,
                 start_timeout_s: float = START_TIMEOUT_S) -> None:
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        cmd = [sys.executable, "-m", "gcs.live.worker", "--fd", str(theirs.fileno()),
               "--settings", json.dumps(dataclasses.asdict(settings))]
        if live_address is not None:
            cmd += ["--live", live_address]
        if mcap is not None:
            cmd += ["--mcap", os.fspath(mcap)]
        self.mcap = None if mcap is None else os.fspath(mcap)
        self.proc = subprocess.Popen(cmd, pass_fds=(theirs.fileno(),), stdout=subprocess.PIPE)  # stderr: ours
        theirs.close()
        self.done: dict | None = None
        self._closed = False
        try:
            ready = self._read_message(start_timeout_s)
        except LiveSetupError:
            self._end_process()
            ours.close()
            raise
        if "error" in ready:
            self._end_process()
            ours.close()
            raise LiveSetupError(ready["error"])
        self.url: str | None = ready["url"]
        self.records = RecordSocket(ours)
        atexit.register(self.close)  # a command that returns early still finishes the recording
        self.write = self.records.write
        """Send one record (the tick's thread): :meth:`RecordSocket.write`."""

    @classmethod
    def open(cls, cfg: Any, live_address: str | None, mcap: str | os.PathLike[str] | None,
             scene_rate_hz: float = DEFAULT_SCENE_RATE_HZ) -> "LiveOutputs":
        """For a ``gcs.config.Config``. Raises LiveSetupError with a sentence (port in use, file not made)."""
        return cls(SceneSettings.from_config(cfg, scene_rate_hz), live_address, mcap)

    def wrap(self, flight_log: RecordSink | None) -> RecordSink:
        """The sink for ``FlightLoop(flight_log=...)``: the JSON log (if any) first, then this."""
        return self if flight_log is None else TeeSink(flight_log, self)

    def close(self) -> None:
        """After the flight: the process publishes what is queued, finishes the recording, stops the server."""
        if self._closed:
            return
        self._closed = True
        self.records.send_stop(STOP_TIMEOUT_S)
        try:
            self.done = self._read_message(STOP_TIMEOUT_S)
        except LiveSetupError as exc:
            _log.error("%s", exc)
        finally:
            self.records.sock.close()
            self._end_process()

    def _read_message(self, timeout_s: float) -> dict:
        """The worker's next line (JSON), or LiveSetupError when it ends or says nothing in time."""
        assert self.proc.stdout is not None
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self.proc.stdout], [], [], left)[0]:
                raise LiveSetupError(f"the live view's process said nothing within {timeout_s:.0f} s")
            line = self.proc.stdout.readline()
            if not line:
                raise LiveSetupError(f"the live view's process ended (exit code {self.proc.wait()})")
            try:
                return json.loads(line)
            except ValueError:  # a stray line (a library's print): not ours
                sys.stdout.write(line.decode(errors="replace"))

    def _end_process(self) -> None:
        try:
            self.proc.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            _log.error("the live view's process did not end; killing it")
            self.proc.kill()
            self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()

    def report(self, prog: str) -> None:
        """One line on stdout after the flight: what was sent, dropped, published, recorded."""
        r, d = self.records, self.done or {}
        parts = [f"{d.get('handled', 0)} of {r.written} records published, {r.dropped} dropped "
                 f"(a {r.buffer_bytes // 1024} kB queue)"]
        if d.get("failure"):
            parts.append(f"stopped on an error: {d['failure']}")
        if self.mcap is not None:
            if d.get("recording_failure"):
                parts.append(f"MCAP {self.mcap} stopped at {d['recording_stopped_at_s']:.2f} s: "
                             f"{d['recording_failure']}")
            else:
                parts.append(f"MCAP {self.mcap} written")
        print(f"{prog}: live view: " + "; ".join(parts), flush=True)
