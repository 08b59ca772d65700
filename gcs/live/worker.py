"""The live view's own process: records in over a socket, Foxglove messages out (``python -m gcs.live.worker``).

Started by :class:`gcs.live.outputs.LiveOutputs`, which keeps the other end of the socket. It
says on stdout, one JSON object a line: ``{"ready": ..., "url": ...}`` once the server listens and
the recording is open (or ``{"error": SENTENCE}`` and exit code 2), then, after the stop message,
``{"done": ...}`` with what it handled. Each datagram is one record as JSON; the stop message is
``{STOP_KEY: {"written": N, "dropped": M}}`` (the loop's counts, for the MCAP's metadata). A view
that raises is logged once with its traceback; the records after it are read and not handled,
so the loop's side never fills up because of it. The process runs below the flight loop
(:func:`run_below_the_loop`): it must never take a core from it.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import socket
import sys

STOP_KEY = "gcs.live.stop"
MAX_RECORD_BYTES = 1 << 20
"""Largest record the socket carries [bytes] (a tick's record is 1-20 kB)."""
NICENESS = 10

_log = logging.getLogger("gcs.live")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m gcs.live.worker", description=__doc__.splitlines()[0])
    p.add_argument("--fd", type=int, required=True, help="the SOCK_SEQPACKET socket the records come on")
    p.add_argument("--settings", required=True, help="SceneSettings as JSON")
    p.add_argument("--live", help="HOST:PORT of the WebSocket server")
    p.add_argument("--mcap", help="the MCAP file")
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    from gcs.live.errors import LiveSetupError
    from gcs.live.publishing import Publisher
    from gcs.live.views import SceneSettings

    settings = SceneSettings(**{k: tuple(v) if isinstance(v, list) else v for k, v in json.loads(a.settings).items()})
    try:
        pub = Publisher(settings, a.live, a.mcap)
    except LiveSetupError as exc:
        say(error=str(exc))
        return 2
    say(ready=True, url=pub.url)
    sock = socket.socket(fileno=a.fd)
    counts = {"written": None, "dropped": None}
    failure: BaseException | None = None
    while True:
        data = sock.recv(MAX_RECORD_BYTES)
        if not data:  # the loop's side closed without a stop message (it ended abruptly)
            break
        record = json.loads(data)
        if STOP_KEY in record:
            counts = record[STOP_KEY]
            break
        if failure is None:
            try:
                pub.handle(record)
            except Exception as exc:  # reported once, with its traceback; the flight must not stop for it
                failure = exc
                _log.exception("the live view and the recording stopped on an error (the flight goes on)")
    written = counts["written"] if counts["written"] is not None else pub.handled
    pub.close(written, counts["dropped"] or 0)
    r = pub.recording
    try:
        say(done=True, handled=pub.handled, failure=None if failure is None else repr(failure),
            recording_failure=None if r is None or r.failure is None else str(r.failure),
            recording_stopped_at_s=None if r is None else r.stopped_at_s)
    except BrokenPipeError:  # the flight's process ended without the stop message: nobody to tell
        return 1
    return 0


def run_below_the_loop() -> None:
    """Leave a real-time policy inherited from the flight (``chrt``) for the normal one, and be nice
    (NICENESS): on a busy machine the loop gets the core first."""
    if hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    os.nice(NICENESS)


def say(**message) -> None:
    print(json.dumps(message), flush=True)


if __name__ == "__main__":
    run_below_the_loop()
    sys.exit(main())
