"""MAVLink PARAM protocol values: how a typed parameter travels in a float field.

PARAM_VALUE and PARAM_SET carry every parameter in one 4-byte float field
plus a MAV_PARAM_TYPE. Autopilots disagree on integers:

- PX4 copies the integer's bytes into the field (it reports
  MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE in AUTOPILOT_VERSION); an
  int32 of 4 arrives as the float 5.6e-45.
- ArduPilot converts the number (C cast, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST):
  4 arrives as 4.0.

MAVSDK picks by the HEARTBEAT's autopilot (C cast for ArduPilot, bytewise
for everything else); :func:`encoding_for_autopilot` does the same.
Decoding reads the field's four bytes from the frame itself
(:func:`param_field_bytes`): going through a Python float would turn the
bit patterns of signalling NaNs into quiet ones and change the integer. For
the same reason encoding refuses the integers whose bytes are such a pattern
(pymavlink packs the field from a Python float).
"""

from __future__ import annotations

import enum
import math
import struct
from typing import Any

from pymavlink.dialects.v20 import common as mav2

MAV_PARAM_TYPE_INT32 = mav2.MAV_PARAM_TYPE_INT32  # 6
MAV_PARAM_TYPE_REAL32 = mav2.MAV_PARAM_TYPE_REAL32  # 9
PARAM_ID_LEN = 16
"""param_id is char[16]: a 16-character name has no terminating NUL."""

_FORMATS = {
    mav2.MAV_PARAM_TYPE_UINT8: "<B", mav2.MAV_PARAM_TYPE_INT8: "<b",
    mav2.MAV_PARAM_TYPE_UINT16: "<H", mav2.MAV_PARAM_TYPE_INT16: "<h",
    mav2.MAV_PARAM_TYPE_UINT32: "<I", mav2.MAV_PARAM_TYPE_INT32: "<i",
    mav2.MAV_PARAM_TYPE_REAL32: "<f",
}
_MAGIC_V2 = mav2.PROTOCOL_MARKER_V2
_HEADER_LEN_V2, _HEADER_LEN_V1 = 10, 6


class ParamEncoding(enum.Enum):
    BYTEWISE = "bytewise"
    C_CAST = "c-cast"


class ParamValueError(ValueError):
    """A parameter value that its type cannot carry (or a type PARAM_VALUE cannot carry)."""


def encoding_for_autopilot(autopilot: int) -> ParamEncoding:
    """The encoding a MAV_AUTOPILOT uses (MAVSDK's rule: C cast for ArduPilot, bytewise otherwise)."""
    return ParamEncoding.C_CAST if autopilot == mav2.MAV_AUTOPILOT_ARDUPILOTMEGA else ParamEncoding.BYTEWISE


def _format(param_type: int) -> str:
    fmt = _FORMATS.get(int(param_type))
    if fmt is None:
        raise ParamValueError(f"MAV_PARAM_TYPE {param_type} does not fit PARAM_VALUE's 4-byte field")
    return fmt


def encode_param(value: int | float, param_type: int, encoding: ParamEncoding) -> float:
    """The float to put in param_value for a value of param_type."""
    fmt = _format(param_type)
    if fmt == "<f":
        v = float(value)
        if not math.isfinite(v):
            raise ParamValueError(f"parameter value must be finite, got {value!r}")
        return v
    if isinstance(value, bool) or not isinstance(value, int):
        raise ParamValueError(f"an integer parameter needs an int, got {value!r}")
    try:
        raw = struct.pack(fmt, value)
    except struct.error:
        raise ParamValueError(f"{value} does not fit MAV_PARAM_TYPE {param_type}") from None
    if encoding is ParamEncoding.C_CAST:
        return float(value)
    bits = struct.unpack("<I", raw.ljust(4, b"\0"))[0]
    if bits & 0x7F800000 == 0x7F800000 and bits & 0x007FFFFF and not bits & 0x00400000:
        # A signalling NaN pattern: a Python float (pymavlink packs one) would come back quieted.
        raise ParamValueError(f"{value} is a signalling-NaN bit pattern: the float field cannot carry it exactly")
    return struct.unpack("<f", raw.ljust(4, b"\0"))[0]


def decode_param(field: bytes, param_type: int, encoding: ParamEncoding) -> int | float:
    """The value in a param_value field (its 4 wire bytes, see :func:`param_field_bytes`)."""
    fmt = _format(param_type)
    if len(field) != 4:
        raise ParamValueError(f"param_value field must be 4 bytes, got {len(field)}")
    f = struct.unpack("<f", field)[0]
    if fmt == "<f":
        if not math.isfinite(f):
            raise ParamValueError("REAL32 parameter is not finite")
        return f
    if encoding is ParamEncoding.BYTEWISE:
        return struct.unpack(fmt, field[:struct.calcsize(fmt)])[0]
    if not math.isfinite(f) or not f.is_integer():
        raise ParamValueError(f"C-cast integer parameter is not a whole number: {f!r}")
    value = int(f)
    try:
        struct.pack(fmt, value)
    except struct.error:
        raise ParamValueError(f"{value} does not fit MAV_PARAM_TYPE {param_type}") from None
    return value


def param_field_bytes(msg: Any) -> bytes:
    """The four wire bytes of param_value in a decoded PARAM_VALUE or PARAM_SET.

    The float is the first payload field of both messages; MAVLink 2 cuts
    trailing zero bytes off a payload, so a short one is padded back."""
    buf = bytes(msg.get_msgbuf())
    header = _HEADER_LEN_V2 if buf[0] == _MAGIC_V2 else _HEADER_LEN_V1
    payload = buf[header:header + buf[1]]
    return payload[:4].ljust(4, b"\0")


def param_id_bytes(name: str) -> bytes:
    """A parameter name for param_id: ASCII, 1 to 16 characters."""
    if not isinstance(name, str) or not 1 <= len(name) <= PARAM_ID_LEN or not name.isascii() \
            or not name.isprintable():
        raise ValueError(f"parameter name must be 1 to {PARAM_ID_LEN} printable ASCII characters, got {name!r}")
    return name.encode("ascii")


__all__ = ["ParamEncoding", "ParamValueError", "encoding_for_autopilot", "encode_param", "decode_param",
           "param_field_bytes", "param_id_bytes", "MAV_PARAM_TYPE_INT32", "MAV_PARAM_TYPE_REAL32", "PARAM_ID_LEN"]
