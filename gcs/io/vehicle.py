"""The vehicle seam: what the flight loop, ``gcs fly`` and its preflight need of a vehicle link, and
what a MAVLink link needs to know of the autopilot behind it.

:class:`VehicleLink` names the calls; :class:`gcs.io.mavlink.MavlinkLink` is the implementation. The
mission layer sees only the generic flags of :class:`gcs.io.mavlink.VehicleLinkState` (armed, in the
setpoint mode, alive), never an autopilot's mode numbers.

:class:`AutopilotDialect` holds what differs between autopilots that speak the same MAVLink common
messages: how HEARTBEAT.custom_mode encodes the mode (and its names), which mode flies external
body-rate setpoints and how to ask for it, the SET_ATTITUDE_TARGET type mask, which telemetry to ask
for and when, how parameters travel in PARAM_VALUE's float, which STATUSTEXTs give an arming
refusal's reasons, and which preflight rule table applies. One module per autopilot fills it in
(``gcs.io.px4``, ``gcs.io.ardupilot``); the link takes one at construction, or an
:class:`AutoDialect` that lets the vehicle's first HEARTBEAT choose among several.
"""

from __future__ import annotations

import enum
import types
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Iterable, Mapping, Protocol, runtime_checkable

if TYPE_CHECKING:
    import numpy as np

    from gcs.io.mavlink.link import LinkCounters, VehicleLinkState
    from gcs.io.mavlink.messages import SentAttitudeTarget


class ParamEncoding(enum.Enum):
    """How an autopilot puts an integer parameter into PARAM_VALUE's float field (the codec is
    :mod:`gcs.io.mavlink.parameters`)."""

    BYTEWISE = "bytewise"
    """The integer's four bytes copied into the float (PX4: MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)."""
    C_CAST = "c-cast"
    """The number converted to a float, 4 as 4.0 (ArduPilot: MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)."""


@runtime_checkable
class VehicleLink(Protocol):
    """A vehicle as the flight loop drives it: non-blocking, time injected (``now_s`` on the caller's
    clock [s]); commands return whether they were written, answers arrive in ``state`` on a later poll."""

    @property
    def state(self) -> VehicleLinkState:
        """Everything known about the vehicle as of the last poll."""
        ...

    @property
    def counters(self) -> LinkCounters:
        """What the link saw and did since it was opened (``state.counters``)."""
        ...

    @property
    def dialect(self) -> AutopilotDialect | None:
        """The autopilot the link speaks to; None until the vehicle's first HEARTBEAT chose it (auto)."""
        ...

    def poll(self, now_s: float) -> VehicleLinkState:
        """Read and handle everything waiting; never blocks."""
        ...

    def vehicle_alive(self, now_s: float) -> bool:
        """A vehicle heartbeat arrived within the link's timeout."""
        ...

    def armed_and_offboard(self) -> tuple[bool, bool]:
        """(armed, in the setpoint mode) as the last heartbeat says, without building a snapshot."""
        ...

    def send_heartbeat(self, now_s: float) -> bool:
        """Our heartbeat when due; call every tick."""
        ...

    def send_attitude_target(self, now_s: float, thrust_mps2: float,
                             body_rates_flu_radps: Iterable[float] | np.ndarray) -> SentAttitudeTarget:
        """The body-rate (FLU [rad/s]) + mass-normalised thrust [m/s^2] setpoint; ValueError on bad input."""
        ...

    def arm(self, now_s: float | None = None) -> bool: ...

    def disarm(self, now_s: float | None = None, force: bool = False) -> bool: ...

    def land(self, now_s: float | None = None) -> bool: ...

    def set_offboard(self, now_s: float | None = None) -> bool:
        """Ask for the mode that flies our setpoints (PX4 offboard, ArduPilot GUIDED)."""
        ...

    def request_parameter(self, name: str, now_s: float | None = None) -> bool: ...

    def set_parameter(self, name: str, value: int | float, param_type: int, now_s: float | None = None) -> bool:
        """PARAM_SET in the dialect's encoding; the vehicle's PARAM_VALUE echo arrives in ``state.parameters``."""
        ...

    def request_message_interval(self, message_id: int, rate_hz: float, now_s: float | None = None) -> bool: ...

    def request_telemetry(self, now_s: float | None = None) -> int:
        """Ask for the streams the autopilot's dialect names; how many requests were written."""
        ...

    def signing_problem(self, now_s: float) -> str | None:
        """Why signing keeps the vehicle from being heard or obeyed, in one sentence; None when it does not."""
        ...

    def autopilot_problem(self) -> str | None:
        """Why the vehicle's autopilot rules it out (not the one configured, neither known one, or changed
        under us), in one sentence; None when it does not. While it holds, the link arms nothing."""
        ...

    def arming_refusal(self) -> str | None:
        """Why the autopilot refused our last arm request (its COMMAND_ACK and the reasons it sent as
        STATUSTEXT), in one sentence; None when it did not (yet)."""
        ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class AutopilotDialect:
    """How one autopilot uses the MAVLink common messages where the standard leaves it open.

    HEARTBEAT.custom_mode is read as a main mode (``main_mode_shift``, ``main_mode_bits``) and a sub
    mode (``sub_mode_bits`` 0: none); the vehicle flies our setpoints when the base mode's
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED is set and the main mode is one of ``setpoint_main_modes``."""

    name: str
    """For messages ("PX4", "ArduPilot Copter")."""
    mav_autopilot: int
    """MAV_AUTOPILOT the vehicle's HEARTBEAT carries."""
    setpoint_mode_name: str
    """What the autopilot calls the mode that flies external setpoints (for messages)."""
    main_mode_shift: int
    main_mode_bits: int
    sub_mode_shift: int
    sub_mode_bits: int
    setpoint_main_modes: frozenset[int]
    set_mode_params: tuple[float, ...]
    """MAV_CMD_DO_SET_MODE param1.. that ask for the setpoint mode (the rest are sent as 0)."""
    attitude_target_type_mask: int
    """SET_ATTITUDE_TARGET type_mask for body rates + thrust (the attitude quaternion ignored)."""
    telemetry_hz: Mapping[int, float] = field(default_factory=lambda: types.MappingProxyType({}))
    """Message id -> rate [Hz] to ask for with MAV_CMD_SET_MESSAGE_INTERVAL (empty: the autopilot's
    own streams serve)."""
    telemetry_at_link_up: bool = False
    """The link asks for ``telemetry_hz`` itself at the vehicle's first HEARTBEAT (and after a restart):
    an autopilot that streams nothing until asked."""
    key: str = ""
    """The ``mavlink.autopilot`` value that names it, which also picks the preflight rule table."""
    param_encoding: ParamEncoding = ParamEncoding.BYTEWISE
    """How its integer parameters travel in PARAM_VALUE's float field."""
    arming_refusal_prefixes: tuple[str, ...] = ()
    """STATUSTEXT beginnings that carry an arming refusal's reason."""
    mode_names: Mapping[tuple[int, int], str] = field(default_factory=lambda: types.MappingProxyType({}))
    """(main mode, sub mode) -> the autopilot's name for it; (main, 0) names a main mode whatever its sub
    mode."""

    def __post_init__(self) -> None:
        for name in ("main_mode_shift", "main_mode_bits", "sub_mode_shift", "sub_mode_bits"):
            v = getattr(self, name)
            if not 0 <= v <= 32:
                raise ValueError(f"AutopilotDialect.{name} must be in [0, 32], got {v!r}")
        if self.main_mode_bits == 0 or len(self.set_mode_params) > 7:
            raise ValueError("AutopilotDialect: a main mode needs bits; DO_SET_MODE takes at most 7 params")

    def main_mode(self, custom_mode: int) -> int:
        """The main mode in a HEARTBEAT custom_mode."""
        return (int(custom_mode) >> self.main_mode_shift) & ((1 << self.main_mode_bits) - 1)

    def sub_mode(self, custom_mode: int) -> int:
        """The sub mode in a HEARTBEAT custom_mode (0 for an autopilot without sub modes)."""
        return (int(custom_mode) >> self.sub_mode_shift) & ((1 << self.sub_mode_bits) - 1)

    def flies_setpoints(self, custom_mode_enabled: bool, custom_mode: int) -> bool:
        """Whether a HEARTBEAT's mode is the one that flies our setpoints."""
        return custom_mode_enabled and self.main_mode(custom_mode) in self.setpoint_main_modes

    def mode_name(self, custom_mode: int) -> str | None:
        """The autopilot's name for a HEARTBEAT custom_mode; None for a mode it does not document."""
        main, sub = self.main_mode(custom_mode), self.sub_mode(custom_mode)
        return self.mode_names.get((main, sub)) or self.mode_names.get((main, 0))


@dataclass(frozen=True)
class AutoDialect:
    """Speak whichever of ``candidates`` the vehicle's first HEARTBEAT names by its MAV_AUTOPILOT
    (``mavlink.autopilot: auto``); a vehicle that names none of them is refused."""

    candidates: tuple[AutopilotDialect, ...]

    def __post_init__(self) -> None:
        ids = [d.mav_autopilot for d in self.candidates]
        if not ids or len(set(ids)) != len(ids):
            raise ValueError("AutoDialect: needs candidates with distinct MAV_AUTOPILOT values")

    def for_autopilot(self, mav_autopilot: int) -> AutopilotDialect | None:
        """The candidate whose HEARTBEAT carries this MAV_AUTOPILOT, or None."""
        return next((d for d in self.candidates if d.mav_autopilot == mav_autopilot), None)

    @property
    def names(self) -> str:
        """The candidates for messages ("PX4 or ArduPilot Copter")."""
        return " or ".join(d.name for d in self.candidates)


__all__ = ["AutoDialect", "AutopilotDialect", "ParamEncoding", "VehicleLink"]
