"""The flight as Foxglove shows it: live over a WebSocket (``--live``) and recorded as MCAP (``--mcap``).

Both are flight-log sinks (``FlightLoop(..., flight_log=...)``: ``write(record)``, ``close()``), so
the loop does not know about them. A record goes through these modules:

- :mod:`gcs.live.views` (pure): a flight-log record to a :class:`~gcs.live.views.TickView` (the
  vehicle, the ball and its predicted path, the plan, the time series, the log lines);
- :mod:`gcs.live.channels`: a view to Foxglove's well-known messages on the channels it names;
- :mod:`gcs.live.publishing`: the server and/or the recording (:mod:`gcs.live.server`,
  :mod:`gcs.live.recording`) on one context, fed one record at a time;
- :mod:`gcs.live.worker`: the process that runs it during a flight, off the loop's interpreter;
- :mod:`gcs.live.outputs`: the loop's side: records as JSON on a non-blocking socket to that
  process, dropped and counted when its buffer is full; :mod:`gcs.live.options`: what ``--live``
  and ``--mcap`` build for ``gcs fly`` and ``gcs sitl``; :mod:`gcs.live.replay`: ``gcs export``.

``foxglove-sdk`` is an optional dependency (``pip install -e '.[live]'``); the loop's side
(:mod:`gcs.live.outputs`, :mod:`gcs.live.options`) and :mod:`gcs.live.views` import without it.
"""
