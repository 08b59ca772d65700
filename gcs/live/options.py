"""``--live [HOST:PORT]`` and ``--mcap FILE`` for ``gcs fly`` and ``gcs sitl`` (no foxglove-sdk needed to parse).

:func:`open_live` builds what was asked for before the flight (the server listening, the file
made) and returns an object whose ``wrap(flight_log)`` is the sink to give the loop; closing that
sink publishes what is queued, finishes the recording and stops the server. Without either
option it returns :data:`NO_LIVE`, which leaves the sink as it is. A setup that fails (the port in
use, the file not writable, foxglove-sdk missing) ends the command with one sentence, exit code 2.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from typing import Any

from gcs.live.errors import LiveSetupError
from gcs.live.views import DEFAULT_SCENE_RATE_HZ

DEFAULT_LIVE_ADDRESS = "127.0.0.1:8765"
"""Foxglove's own default."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--live", nargs="?", const=DEFAULT_LIVE_ADDRESS, default=None, metavar="HOST:PORT",
                   help=f"serve the flight to Foxglove over a WebSocket while it flies (default "
                        f"{DEFAULT_LIVE_ADDRESS}; needs the [live] extra)")
    p.add_argument("--mcap", metavar="FILE",
                   help="record the live view's channels to this MCAP file (needs the [live] extra)")
    add_scene_rate_argument(p)


def add_scene_rate_argument(p: argparse.ArgumentParser) -> None:
    """``--scene-hz``: the rate of the ball's and the plan's scene (``/ball``, ``/plan``)."""
    p.add_argument("--scene-hz", type=scene_rate_hz, default=DEFAULT_SCENE_RATE_HZ, metavar="HZ",
                   help=f"draw the ball and the plan this often [Hz of flight time] in the live view and the "
                        f"recording, the time series and the vehicle at every tick (default "
                        f"{DEFAULT_SCENE_RATE_HZ:g}; 0: every tick)")


def scene_rate_hz(text: str) -> float:
    """``--scene-hz``'s value: a finite rate >= 0 [Hz]."""
    try:
        hz = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 <= hz < float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r}: a rate >= 0 [Hz] (0: every tick)")
    return hz


class _NoLive:
    """Neither option: the loop's sink is left as it is."""

    url = None

    @staticmethod
    def wrap(flight_log: Any) -> Any:
        return flight_log

    def report(self, prog: str) -> None:
        pass


NO_LIVE = _NoLive()


def open_live(cfg: Any, args: argparse.Namespace, prog: str) -> Any:
    """The live outputs ``args.live`` / ``args.mcap`` ask for (:data:`NO_LIVE` for neither), set up and
    said on stdout; SystemExit(2) with the reason on stderr when they cannot be."""
    if args.live is None and args.mcap is None:
        return NO_LIVE
    if importlib.util.find_spec("foxglove") is None:  # the live view's process would fail on its import
        print(f"{prog}: --live and --mcap need foxglove-sdk: pip install -e '.[live]'", file=sys.stderr)
        raise SystemExit(2)
    from gcs.live.outputs import LiveOutputs
    try:
        live = LiveOutputs.open(cfg, args.live, args.mcap, args.scene_hz)
    except LiveSetupError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    if live.url is not None:
        print(f"{prog}: live view at {live.url} (Foxglove: Open connection, Foxglove WebSocket)", flush=True)
    if args.mcap is not None:
        print(f"{prog}: recording to {args.mcap}", flush=True)
    return live
