"""MAVLink PARAM protocol values: how a typed parameter travels in a float field.

The codec lives with the parameter protocol in :mod:`gcs.io.mavlink.parameters` (its docstring says
how PX4 and ArduPilot encode integers); this module keeps its names importable from here.
"""

from __future__ import annotations

from gcs.io.mavlink.parameters import (MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32, PARAM_ID_LEN, ParamEncoding,
                                       ParamValueError, decode_param, encode_param, encoding_for_autopilot,
                                       param_field_bytes, param_id_bytes)

__all__ = ["ParamEncoding", "ParamValueError", "encoding_for_autopilot", "encode_param", "decode_param",
           "param_field_bytes", "param_id_bytes", "MAV_PARAM_TYPE_INT32", "MAV_PARAM_TYPE_REAL32", "PARAM_ID_LEN"]
