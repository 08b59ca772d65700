"""The one error ``--live`` and ``--mcap`` raise before a flight (importable without foxglove-sdk)."""

from __future__ import annotations


class LiveSetupError(Exception):
    """The live view or the recording cannot be set up; the text says why, for the command line."""
