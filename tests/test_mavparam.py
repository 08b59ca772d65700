"""PARAM_VALUE's float field: PX4's bytewise integers, ArduPilot's C cast, read from the wire bytes."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as m2

from gcs.io.mavlink.parameters import (ParamEncoding, ParamValueError, decode_param, encode_param,
                                       encoding_for_autopilot, param_field_bytes, param_id_bytes)

BYTEWISE, C_CAST = ParamEncoding.BYTEWISE, ParamEncoding.C_CAST
INT_TYPES = {m2.MAV_PARAM_TYPE_UINT8: (0, 255), m2.MAV_PARAM_TYPE_INT8: (-128, 127),
             m2.MAV_PARAM_TYPE_UINT16: (0, 65535), m2.MAV_PARAM_TYPE_INT16: (-32768, 32767),
             m2.MAV_PARAM_TYPE_UINT32: (0, 2**32 - 1), m2.MAV_PARAM_TYPE_INT32: (-2**31, 2**31 - 1)}


def is_signalling_nan_pattern(v: int, ptype: int) -> bool:
    """IEEE 754 binary32: exponent all ones, mantissa not zero, quiet bit (22) clear."""
    fmt = {m2.MAV_PARAM_TYPE_UINT32: "<I", m2.MAV_PARAM_TYPE_INT32: "<i"}.get(ptype)
    if fmt is None:
        return False  # 8 and 16 bits leave the exponent byte zero
    bits = struct.unpack("<I", struct.pack(fmt, v))[0]
    return (bits >> 23) & 0xFF == 0xFF and bits & 0x7FFFFF != 0 and not bits & (1 << 22)


def frame(value: float, ptype: int, name: bytes = b"X") -> object:
    """A PARAM_VALUE through pymavlink's MAVLink 2 encoder and decoder."""
    buf = m2.MAVLink_param_value_message(name, value, ptype, 1, 0).pack(m2.MAVLink(None, 1, 1))
    return m2.MAVLink(None).parse_char(bytes(buf))


def test_golden_bytes_of_px4_and_ardupilot_integers():
    # PX4: the int32 4 is the bytes 04 00 00 00, read as a float 5.6e-45; ArduPilot: the float 4.0.
    f = encode_param(4, m2.MAV_PARAM_TYPE_INT32, BYTEWISE)
    assert struct.pack("<f", f) == b"\x04\x00\x00\x00"
    assert struct.pack("<f", encode_param(4, m2.MAV_PARAM_TYPE_INT32, C_CAST)) == struct.pack("<f", 4.0)
    assert struct.pack("<f", encode_param(-2, m2.MAV_PARAM_TYPE_INT16, BYTEWISE)) == b"\xfe\xff\x00\x00"
    assert decode_param(b"\x04\x00\x00\x00", m2.MAV_PARAM_TYPE_INT32, BYTEWISE) == 4
    assert decode_param(b"\xff\x00\x00\x00", m2.MAV_PARAM_TYPE_UINT8, BYTEWISE) == 255
    assert decode_param(struct.pack("<f", 4.0), m2.MAV_PARAM_TYPE_INT32, C_CAST) == 4
    assert decode_param(struct.pack("<f", 0.5), m2.MAV_PARAM_TYPE_REAL32, BYTEWISE) == 0.5


def test_the_field_bytes_come_from_the_frame_even_for_nan_patterns():
    # 0x7F800001 is a signalling NaN as a float: through a Python float it would come back quieted.
    raw = struct.pack("<i", 0x7F800001)
    buf = bytearray(m2.MAVLink_param_value_message(b"SNAN", 0.0, m2.MAV_PARAM_TYPE_INT32, 1, 0)
                    .pack(m2.MAVLink(None, 1, 1)))
    buf[10:14] = raw  # the float field, first in the payload
    crc = m2.x25crc(bytes(buf[1:-2]))
    crc.accumulate(struct.pack("B", m2.MAVLink_param_value_message.crc_extra))
    buf[-2:] = struct.pack("<H", crc.crc)
    msg = m2.MAVLink(None).parse_char(bytes(buf))
    assert param_field_bytes(msg) == raw
    assert decode_param(param_field_bytes(msg), m2.MAV_PARAM_TYPE_INT32, BYTEWISE) == 0x7F800001


def test_zero_value_field_cut_by_mavlink2_truncation_is_padded_back():
    msg = frame(0.0, 0)  # param_type 0 as well: the whole payload but the id is zeros
    assert param_field_bytes(msg) == b"\0\0\0\0"


def test_seeded_round_trips_through_the_wire_for_every_type_and_both_encodings():
    rng = np.random.default_rng(9)
    for ptype, (lo, hi) in INT_TYPES.items():
        values = [lo, hi, 0] + [int(v) for v in rng.integers(lo, hi, 400, endpoint=True)]
        if hi > 2**16:  # 32-bit: the infinity, a signalling and a quiet NaN pattern
            values += [0x7F800000, 0x7F800001, 0x7FC00001]
        for v in values:
            if is_signalling_nan_pattern(v, ptype):
                with pytest.raises(ParamValueError, match="signalling-NaN"):
                    encode_param(v, ptype, BYTEWISE)
            else:
                got = decode_param(param_field_bytes(frame(encode_param(v, ptype, BYTEWISE), ptype)), ptype, BYTEWISE)
                assert got == v
            if abs(v) < 2**24:  # a float holds these exactly
                f = encode_param(v, ptype, C_CAST)
                assert decode_param(param_field_bytes(frame(f, ptype)), ptype, C_CAST) == v
    for v in rng.normal(0.0, 1e3, 200):
        f32 = struct.unpack("<f", struct.pack("<f", v))[0]
        for enc in (BYTEWISE, C_CAST):
            assert decode_param(param_field_bytes(frame(encode_param(v, 9, enc), 9)), 9, enc) == f32


@pytest.mark.parametrize("call", [
    lambda: encode_param(256, m2.MAV_PARAM_TYPE_UINT8, BYTEWISE),
    lambda: encode_param(-1, m2.MAV_PARAM_TYPE_UINT32, BYTEWISE),
    lambda: encode_param(1.5, m2.MAV_PARAM_TYPE_INT32, BYTEWISE),
    lambda: encode_param(True, m2.MAV_PARAM_TYPE_INT32, BYTEWISE),
    lambda: encode_param(math.nan, m2.MAV_PARAM_TYPE_REAL32, BYTEWISE),
    lambda: encode_param(1, m2.MAV_PARAM_TYPE_INT64, BYTEWISE),
    lambda: decode_param(struct.pack("<f", 2.5), m2.MAV_PARAM_TYPE_INT32, C_CAST),
    lambda: decode_param(struct.pack("<f", 300.0), m2.MAV_PARAM_TYPE_UINT8, C_CAST),
    lambda: decode_param(struct.pack("<f", math.inf), m2.MAV_PARAM_TYPE_REAL32, BYTEWISE),
    lambda: decode_param(b"\0\0\0", m2.MAV_PARAM_TYPE_INT32, BYTEWISE),
    lambda: decode_param(b"\0\0\0\0", 99, BYTEWISE),
])
def test_what_a_type_cannot_carry_is_an_error(call):
    with pytest.raises(ParamValueError):
        call()


def test_encoding_follows_the_autopilot_as_mavsdk_does():
    assert encoding_for_autopilot(m2.MAV_AUTOPILOT_PX4) is BYTEWISE
    assert encoding_for_autopilot(m2.MAV_AUTOPILOT_ARDUPILOTMEGA) is C_CAST
    assert encoding_for_autopilot(m2.MAV_AUTOPILOT_GENERIC) is BYTEWISE


def test_param_ids():
    assert param_id_bytes("MC_PITCHRATE_MAX") == b"MC_PITCHRATE_MAX"  # 16: fills char[16], no NUL
    for bad in ("", "X" * 17, "NAMÉ", "A\x00B", 5):
        with pytest.raises(ValueError):
            param_id_bytes(bad)  # type: ignore[arg-type]


def test_gcs_io_mavparam_keeps_the_codec_s_names():
    """The codec moved to gcs.io.mavlink.parameters; gcs.io.mavparam still gives every name it had."""
    from gcs.io import mavparam
    from gcs.io.mavlink import parameters
    assert set(mavparam.__all__) == {"ParamEncoding", "ParamValueError", "encoding_for_autopilot", "encode_param",
                                     "decode_param", "param_field_bytes", "param_id_bytes", "MAV_PARAM_TYPE_INT32",
                                     "MAV_PARAM_TYPE_REAL32", "PARAM_ID_LEN"}
    for name in mavparam.__all__:
        assert getattr(mavparam, name) is getattr(parameters, name)
