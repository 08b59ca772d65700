"""The Foxglove WebSocket server of ``--live``: its address, and a refusal that says why it did not start.

foxglove-sdk's server speaks the Foxglove WebSocket protocol v1 under the subprotocol name
``foxglove.sdk.v1`` (the same protocol as ``foxglove.websocket.v1``, renamed by the SDK); the
Foxglove app offers both. It runs on threads of its own; :func:`start_live_server` returns once it
listens.
"""

from __future__ import annotations

import foxglove

from gcs.live.errors import LiveSetupError

class LiveServerError(LiveSetupError):
    """The live view's server could not start (bad address, port in use)."""


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:PORT`` for IPv6) to (host, port); port 0 takes a free one."""
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise LiveServerError(f"--live {text!r}: expected HOST:PORT, e.g. 127.0.0.1:8765")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    try:
        number = int(port)
    except ValueError:
        raise LiveServerError(f"--live {text!r}: the port {port!r} is not a number") from None
    if not 0 <= number <= 65535:
        raise LiveServerError(f"--live {text!r}: the port must be in 0..65535")
    return host, number


def start_live_server(context: foxglove.Context, host: str, port: int) -> foxglove.WebSocketServer:
    """A server for ``context``'s channels on host:port, listening when this returns."""
    try:
        return foxglove.start_server(name="gcs", host=host, port=port, context=context)
    except RuntimeError as exc:  # the SDK's FoxgloveError: its text says which (bind failed: in use, ...)
        hint = " (another gcs or Foxglove bridge runs there? pick another with --live HOST:PORT)" \
            if "in use" in str(exc) else ""
        raise LiveServerError(f"--live {host}:{port}: cannot start the live view: {exc}{hint}") from exc


def ws_url(server: foxglove.WebSocketServer, host: str) -> str:
    """The address to open in Foxglove (Open connection, Foxglove WebSocket)."""
    shown = f"[{host}]" if ":" in host else host
    return f"ws://{shown}:{server.port}"
