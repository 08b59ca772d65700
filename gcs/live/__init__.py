"""The flight as Foxglove shows it: live over a WebSocket (``--live``) and recorded as MCAP (``--mcap``).

Both are flight-log sinks (``FlightLoop(..., flight_log=...)``: ``write(record)``, ``close()``), so
the loop does not know about them. A record goes through these modules:

- :mod:`gcs.live.views` (pure): a flight-log record to a :class:`~gcs.live.views.TickView` (the
  vehicle, the ball and its predicted path, the plan, the time series, the log lines);
- :mod:`gcs.live.channels`: a view to Foxglove's well-known messages on the channels it names;
- :mod:`gcs.live.publisher`: the bounded queue and the thread that do that off the tick's thread;
- :mod:`gcs.live.server` and :mod:`gcs.live.recording`: the WebSocket server and the MCAP file;
- :mod:`gcs.live.outputs`: what ``--live`` and ``--mcap`` build, for ``gcs fly`` and ``gcs sitl``.

``foxglove-sdk`` is an optional dependency (``pip install -e '.[live]'``); only
:mod:`gcs.live.views` and :mod:`gcs.live.tee` import without it.
"""
