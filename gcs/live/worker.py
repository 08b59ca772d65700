"""The live view's own process: records in over a socket, Foxglove messages out (``python -m gcs.live.worker``).

Started by :class:`gcs.live.outputs.LiveOutputs`, which keeps the other end of the socket. It
says on stdout, one JSON object a line: ``{"ready": ..., "url": ...}`` once the server listens and
the recording is open (or ``{"error": SENTENCE}`` and exit code 2), then, after the stop message,
``{"done": ...}`` with what it handled. Each datagram is one record (:func:`encode_record`); the stop
message is ``{STOP_KEY: {"written": N, "dropped": M}}`` (the loop's counts, for the MCAP's metadata).
A view that raises is logged once with its traceback; the records after it are read and not handled,
so the loop's side never fills up because of it.

The process must never take a core or a cache from the loop: it runs below it
(:func:`run_below_the_loop`), and it does not wait on the socket but reads what is queued every
DRAIN_PERIOD_S, so the loop's send wakes nobody and the process runs in a few bursts a second
rather than after every tick.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import pickle
import socket
import sys
import time
from typing import Any, Iterator, Mapping

STOP_KEY = "gcs.live.stop"
MAX_RECORD_BYTES = 1 << 20
"""Largest record the socket carries [bytes] (a tick's record is 0.3-20 kB)."""
NICENESS = 10
DRAIN_PERIOD_S = 0.02
"""The process reads the queued records this often [s]: the live view lags the flight by up to this,
and the queue holds some 4 records at 200 Hz between reads (of the socket's megabytes)."""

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
    from gcs.live.views import SceneSettings, warm_up

    settings = SceneSettings(**{k: tuple(v) if isinstance(v, list) else v for k, v in json.loads(a.settings).items()})
    try:
        pub = Publisher(settings, a.live, a.mcap)
    except LiveSetupError as exc:
        say(error=str(exc))
        return 2
    warm_up(settings)  # before the flight, not at the first throw's ball: the loop's busiest time
    say(ready=True, url=pub.url)
    sock = socket.socket(fileno=a.fd)
    counts = {"written": None, "dropped": None}
    failure: BaseException | None = None
    for record in queued_records(sock, DRAIN_PERIOD_S):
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


def encode_record(record: Mapping[str, Any]) -> bytes:
    """A record as the bytes the socket carries: a pickle, a twentieth of JSON's time on the loop's side
    (5 against 50 us for a tick's record, 10 against 200 us with the ball in flight). The socket is a
    private pair between two processes of one interpreter, so what comes out of it is trusted;
    ``marshal`` would be as fast but takes any buffer (a numpy array or scalar) silently as bytes."""
    return pickle.dumps(record, protocol=pickle.HIGHEST_PROTOCOL)


def decode_record(data: bytes) -> Any:
    """The record :func:`encode_record` sent."""
    return pickle.loads(data)


def queued_records(sock: socket.socket, period_s: float) -> Iterator[dict]:
    """The records on ``sock`` in order, read without waiting on it: what is queued, then a sleep of
    ``period_s``, again; ends when the other side has closed."""
    sock.setblocking(False)
    while True:
        try:
            while True:
                data = sock.recv(MAX_RECORD_BYTES)
                if not data:  # the loop's side closed (without a stop message: it ended abruptly)
                    return
                yield decode_record(data)
        except BlockingIOError:
            pass
        time.sleep(period_s)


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
