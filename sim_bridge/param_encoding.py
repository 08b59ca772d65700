"""How the simulated PX4 puts a parameter value in PARAM_VALUE and reads one from PARAM_SET.

Both messages carry the value in one float field, ``param_value``, the first
field of their payload on the wire (MAVLink orders a payload's fields by size).
PX4 encodes bytewise (it says MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE in
AUTOPILOT_VERSION): a REAL32 is the float itself, an INT32's four
little-endian bytes are copied into the field, so 4 travels as the float
5.6e-45. The simulator's parameters are INT32 and REAL32 only.

Written for the simulator from the MAVLink parameter protocol, apart from the
controller's decoder (``gcs.io.mavparam``): the two meet on the wire, where a
mistake in one shows. The value is read from the message's own bytes, not
from pymavlink's decoded float: a float32 NaN pattern that goes through a
Python float may come back with another payload. For the same reason no INT32
whose bytes are a signalling NaN can be sent (pymavlink packs the field from a
Python float); the simulator's ranges hold none.
"""

from __future__ import annotations

import math
import struct

from pymavlink.dialects.v20 import common as mavlink2

MAV_PARAM_TYPE_INT32 = mavlink2.MAV_PARAM_TYPE_INT32
MAV_PARAM_TYPE_REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32
PARAM_ID_BYTES = 16
"""param_id is char[16]; a 16-character name has no NUL."""

_FIELD = struct.Struct("<f")
_INT32 = struct.Struct("<i")
_V2_MAGIC, _V2_HEADER_BYTES = 0xFD, 10
_V1_MAGIC, _V1_HEADER_BYTES = 0xFE, 6
_FLOAT32_EXPONENT, _FLOAT32_QUIET_BIT = 0x7F800000, 0x00400000


class ParamEncodingError(ValueError):
    """A value the field cannot carry, or a field that holds no valid value of the type."""


def _check_type(param_type: int) -> None:
    if param_type not in (MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32):
        raise ParamEncodingError(f"MAV_PARAM_TYPE {param_type}: the simulator has INT32 and REAL32 parameters only")


def field_float(value: int | float, param_type: int) -> float:
    """The float to hand pymavlink as ``param_value`` for a value of ``param_type``."""
    _check_type(param_type)
    if param_type == MAV_PARAM_TYPE_REAL32:
        v = float(value)
        if not math.isfinite(v):
            raise ParamEncodingError(f"a REAL32 value must be finite, got {value!r}")
        return v
    if isinstance(value, bool) or not isinstance(value, int) or not -2**31 <= value < 2**31:
        raise ParamEncodingError(f"an INT32 value must be an int in [-2^31, 2^31), got {value!r}")
    raw = _INT32.pack(value)
    bits = int.from_bytes(raw, "little")
    if bits & _FLOAT32_EXPONENT == _FLOAT32_EXPONENT and bits & 0x007FFFFF and not bits & _FLOAT32_QUIET_BIT:
        raise ParamEncodingError(f"INT32 {value}: its bytes are a signalling NaN, which a float field loses")
    return _FIELD.unpack(raw)[0]


def value_from_field(field: bytes, param_type: int) -> int | float:
    """The value in ``param_value``'s four wire bytes (see :func:`field_of`)."""
    _check_type(param_type)
    if len(field) != 4:
        raise ParamEncodingError(f"param_value is 4 bytes, got {len(field)}")
    if param_type == MAV_PARAM_TYPE_INT32:
        return _INT32.unpack(field)[0]
    v = _FIELD.unpack(field)[0]
    if not math.isfinite(v):
        raise ParamEncodingError("REAL32 value is not finite")
    return v


def field_of(msg: mavlink2.MAVLink_message) -> bytes:
    """The four wire bytes of ``param_value`` in a received PARAM_SET or PARAM_VALUE.

    They open the payload, after the 10-byte MAVLink 2 header (6 bytes in
    MAVLink 1). MAVLink 2 drops a payload's trailing zero bytes, so a short
    payload is zero-padded back."""
    frame = bytes(msg.get_msgbuf())
    if frame[:1] == bytes([_V2_MAGIC]):
        header = _V2_HEADER_BYTES
    elif frame[:1] == bytes([_V1_MAGIC]):
        header = _V1_HEADER_BYTES
    else:
        raise ParamEncodingError("not a MAVLink frame")
    return frame[header:header + frame[1]][:4].ljust(4, b"\0")


def param_id(name: str) -> bytes:
    """A parameter name as ``param_id``: 1 to 16 printable ASCII characters."""
    if not (isinstance(name, str) and 1 <= len(name) <= PARAM_ID_BYTES and name.isascii() and name.isprintable()):
        raise ValueError(f"a parameter name is 1 to {PARAM_ID_BYTES} printable ASCII characters, got {name!r}")
    return name.encode("ascii")


__all__ = ["MAV_PARAM_TYPE_INT32", "MAV_PARAM_TYPE_REAL32", "PARAM_ID_BYTES", "ParamEncodingError", "field_float",
           "field_of", "param_id", "value_from_field"]
