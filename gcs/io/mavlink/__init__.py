"""The MAVLink adapter at the edge of the GCS, one module per concern:

- :mod:`~gcs.io.mavlink.link`: :class:`MavlinkLink` (poll, heartbeats, commands, setpoints, signing
  diagnosis, tlog) and its snapshot :class:`VehicleLinkState`, counters and settings;
- :mod:`~gcs.io.mavlink.wire`: the byte pipes (datagram transport, pymavlink URL) and the parser;
- :mod:`~gcs.io.mavlink.messages`: the typed telemetry records, their decoding, the setpoint packer;
- :mod:`~gcs.io.mavlink.parameters`: the PARAM protocol (value codec, PARAM_VALUE, read_parameters,
  write_parameter);
- :mod:`~gcs.io.mavlink.autopilots`: the dialects the link speaks and the one ``mavlink.autopilot`` names.

The autopilot behind the link is described by a :class:`gcs.io.vehicle.AutopilotDialect`
(:mod:`gcs.io.px4`, :mod:`gcs.io.ardupilot`); what the loop needs of the link is
:class:`gcs.io.vehicle.VehicleLink`.
"""

from gcs.io.mavlink.link import (RESTART_BACKSTEP_MS, SIGNING_DIAGNOSIS_S, LinkCounters, LinkSettings,
                                 MavlinkLink, TlogSink, VehicleLinkState)
from gcs.io.mavlink.messages import (FORCE_ARM_DISARM_MAGIC, TYPE_MASK_BODY_RATES_THRUST,
                                     AttitudeQuaternionTelemetry, AttitudeTargetTelemetry, AttitudeTelemetry,
                                     CommandAck, Heartbeat, LocalPositionNed, SentAttitudeTarget, StatusText,
                                     pack_v2)
from gcs.io.mavlink.parameters import ParameterReadout, ParameterValue, read_parameters, write_parameter

__all__ = ["RESTART_BACKSTEP_MS", "SIGNING_DIAGNOSIS_S", "LinkCounters", "LinkSettings", "MavlinkLink", "TlogSink",
           "VehicleLinkState", "FORCE_ARM_DISARM_MAGIC", "TYPE_MASK_BODY_RATES_THRUST", "AttitudeQuaternionTelemetry",
           "AttitudeTargetTelemetry", "AttitudeTelemetry", "CommandAck", "Heartbeat", "LocalPositionNed",
           "SentAttitudeTarget", "StatusText", "pack_v2", "ParameterReadout", "ParameterValue", "read_parameters",
           "write_parameter"]
