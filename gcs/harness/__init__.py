"""The flight harness: where a flight with the simulator is assembled, stepped and judged.

One place builds a flight: :class:`~gcs.harness.lockstep.LockstepFlight` (the World and the whole
FlightLoop on one virtual clock over an in-memory network, the real codecs in between) and
:func:`~gcs.harness.realtime.run_realtime_sitl` (sim-bridge in its own process over loopback UDP).
The CLI (``gcs sitl``, ``gcs campaign``), the fault campaign (:mod:`gcs.harness.faults`), the
benchmarks and the tests fly through it; hits are always the simulator's, from true states.
"""
