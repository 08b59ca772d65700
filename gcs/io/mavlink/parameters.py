"""The MAVLink parameter protocol: how a typed parameter travels in PARAM_VALUE's float field, the
decoded PARAM_VALUE, and the blocking helpers that read parameters by name and write one.

PARAM_VALUE and PARAM_SET carry every parameter in one 4-byte float field
plus a MAV_PARAM_TYPE. Autopilots disagree on integers
(:class:`gcs.io.vehicle.ParamEncoding`):

- PX4 copies the integer's bytes into the field (it reports
  MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE in AUTOPILOT_VERSION); an
  int32 of 4 arrives as the float 5.6e-45.
- ArduPilot converts the number (C cast, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST):
  4 arrives as 4.0.

The link decodes and encodes with the encoding of its autopilot dialect
(``AutopilotDialect.param_encoding``), so a link that does not yet know its
autopilot decodes nothing. :func:`encoding_for_autopilot` is MAVSDK's rule
(C cast for ArduPilot, bytewise for everything else), which the shipped
dialects agree with.
Decoding reads the field's four bytes from the frame itself
(:func:`param_field_bytes`): going through a Python float would turn the
bit patterns of signalling NaNs into quiet ones and change the integer. For
the same reason encoding refuses the integers whose bytes are such a pattern
(pymavlink packs the field from a Python float).

The link sends PARAM_REQUEST_READ (:meth:`gcs.io.mavlink.MavlinkLink.request_parameter`) and keeps
the latest :class:`ParameterValue` per name in its state. :func:`read_parameters` (``gcs fly``'s
preflight) waits for the vehicle, asks, retries what did not come, and reports what is still missing;
:func:`write_parameter` (``gcs fly --set-params``) sets one and waits for the vehicle to confirm it.
"""

from __future__ import annotations

import math
import struct
import time
import types
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Iterable, Mapping

from pymavlink.dialects.v20 import common as mav2

from gcs.io.vehicle import ParamEncoding, VehicleLink

if TYPE_CHECKING:
    from gcs.io.mavlink.link import VehicleLinkState

# --------------------------------------------------------------------------- the value codec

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
    trailing zero bytes off a payload, so a short one is padded back. Read from
    ``get_msgbuf()``: pymavlink's ``get_payload()`` of a parsed MAVLink 2 message
    starts at the MAVLink 1 header length, 4 bytes early."""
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


# --------------------------------------------------------------------------- PARAM_VALUE


@dataclass(frozen=True)
class ParameterValue:
    """A PARAM_VALUE from the vehicle, decoded; received_s on our clock [s]."""

    name: str
    value: int | float
    """As the parameter's type says: int for the integer MAV_PARAM_TYPEs, float for REAL32."""
    param_type: int
    """MAV_PARAM_TYPE."""
    index: int
    count: int
    received_s: float


def decode_param_value(m: Any, encoding: ParamEncoding, received_s: float) -> ParameterValue:
    """A pymavlink PARAM_VALUE decoded with the autopilot's encoding.

    Raises ParamValueError for a value or type the field cannot carry."""
    value = decode_param(param_field_bytes(m), int(m.param_type), encoding)
    return ParameterValue(name=str(m.param_id), value=value, param_type=int(m.param_type),
                          index=int(m.param_index), count=int(m.param_count), received_s=received_s)


# --------------------------------------------------------------------------- reading by name


@dataclass(frozen=True)
class ParameterReadout:
    """What :func:`read_parameters` got: the values, the names still missing, and whether the vehicle spoke."""

    values: Mapping[str, ParameterValue]
    missing: tuple[str, ...]
    heartbeat: bool
    attempts: int
    """Request rounds sent."""


def read_parameters(link: VehicleLink, names: Iterable[str], *, alternatives: Iterable[Iterable[str]] = (),
                    link_wait_s: float = 10.0, timeout_s: float = 1.0, attempts: int = 3,
                    clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], Any] = time.sleep,
                    poll_period_s: float = 0.01) -> ParameterReadout:
    """Read parameters by name, blocking: wait up to link_wait_s [s] for a vehicle HEARTBEAT (its
    autopilot decides how integers are encoded), then send PARAM_REQUEST_READ for each missing name,
    wait up to timeout_s [s] for the answers, and ask again for what is missing, up to attempts rounds.

    ``alternatives``: groups of names one parameter has had across firmware versions (ArduPilot 4.7's
    MAV_GCS_SYSID was SYSID_MYGCS); once one name of a group is answered the others are not waited
    for, and they count as missing only when none was. No names: just the wait for the vehicle.

    Sends our GCS heartbeat meanwhile. A name never answered is reported in ``missing``, never guessed."""
    wanted = list(dict.fromkeys(names))
    siblings: dict[str, tuple[str, ...]] = {}
    for group in alternatives:
        group = tuple(group)
        for name in group:
            siblings[name] = group
    for name in wanted:
        param_id_bytes(name)  # validates before anything is sent
    if not timeout_s > 0 or not link_wait_s >= 0 or attempts < 1:
        raise ValueError("read_parameters: timeout_s (s) must be > 0, link_wait_s (s) >= 0, attempts >= 1")

    def tick() -> VehicleLinkState:
        now = clock()
        link.send_heartbeat(now)
        return link.poll(now)

    start = clock()
    state = tick()
    while state.autopilot is None and clock() - start < link_wait_s:
        sleep(poll_period_s)
        state = tick()
    if state.autopilot is None:
        return ParameterReadout(types.MappingProxyType({}), tuple(wanted), False, 0)
    got: dict[str, ParameterValue] = {}

    def answered(name: str) -> bool:
        return any(n in got for n in siblings.get(name, (name,)))

    rounds = 0
    while rounds < attempts:
        missing = [n for n in wanted if not answered(n)]
        if not missing:
            break
        rounds += 1
        asked_s = clock()
        for name in missing:
            link.request_parameter(name, asked_s)
        while clock() - asked_s < timeout_s and not all(answered(n) for n in missing):
            sleep(poll_period_s)
            state = tick()
            for name in missing:
                p = state.parameters.get(name)
                if p is not None and p.received_s >= asked_s:  # an answer to this round, not an old value
                    got[name] = p
    return ParameterReadout(types.MappingProxyType(dict(got)), tuple(n for n in wanted if not answered(n)), True,
                            rounds)


def write_parameter(link: VehicleLink, name: str, value: int | float, param_type: int, *, timeout_s: float = 1.0,
                    attempts: int = 3, clock: Callable[[], float] = time.monotonic,
                    sleep: Callable[[float], Any] = time.sleep, poll_period_s: float = 0.01) -> ParameterValue | None:
    """Set one parameter, blocking: PARAM_SET, then wait up to timeout_s [s] for the vehicle's
    PARAM_VALUE of that name carrying the value, up to attempts times. The confirmed value, or None
    (not confirmed: the vehicle kept another value or did not answer). Raises ParamValueError for a
    value its type cannot carry, before anything is sent."""
    if not timeout_s > 0 or attempts < 1:
        raise ValueError("write_parameter: timeout_s (s) must be > 0, attempts >= 1")
    encode_param(value, param_type, ParamEncoding.C_CAST)  # the value fits its type (either encoding)
    # what the vehicle echoes: an integer as it is, a float as the float32 the field carries
    echoed = value if _format(param_type) != "<f" else struct.unpack("<f", struct.pack("<f", float(value)))[0]
    for _ in range(attempts):
        sent_s = clock()
        link.set_parameter(name, value, param_type, sent_s)
        while clock() - sent_s < timeout_s:
            sleep(poll_period_s)
            now = clock()
            link.send_heartbeat(now)
            p = link.poll(now).parameters.get(name)
            if p is not None and p.received_s >= sent_s and p.value == echoed:
                return p
    return None


__all__ = ["ParamEncoding", "ParamValueError", "encoding_for_autopilot", "encode_param", "decode_param",
           "param_field_bytes", "param_id_bytes", "MAV_PARAM_TYPE_INT32", "MAV_PARAM_TYPE_REAL32", "PARAM_ID_LEN",
           "ParameterValue", "decode_param_value", "ParameterReadout", "read_parameters", "write_parameter"]
