"""What the fault campaign records: one injection, one tick's view of the system, one verdict."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from gcs.mission.controller import Mode

PREFLIGHT = (Mode.WAIT, Mode.PRESTREAM, Mode.OFFBOARD, Mode.ARM)
FLYING_MODES = (Mode.TAKEOFF, Mode.HOVER, Mode.INTERCEPT, Mode.RECOVER)


@dataclass
class Injection:
    """One injected fault: when, where, what was seen, and whether that was the stated reaction."""

    index: int
    fault: str
    direction: str
    phase: str
    reaction: str
    start_s: float
    end_s: float | None = None
    """When the fault stopped (for good: when the campaign repaired it)."""
    closed_s: float | None = None
    """When the observation ended."""
    detail: dict = field(default_factory=dict)
    met: bool | None = None
    seen: str = ""
    time_to_react_s: float | None = None
    departed: bool = False
    hard_touchdown: bool = False
    crash: str | None = None
    throws_lost: list = field(default_factory=list)

    def not_met(self, why: str) -> None:
        """Judge it not met, saying why after what was seen."""
        self.met = False
        self.seen += f"; {why}"

    def record(self) -> dict:
        """JSON-ready (the detail's private keys hold live objects and are left out)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "detail"}
        d["detail"] = {k: v for k, v in self.detail.items() if not k.startswith("_")}
        return d


@dataclass
class Snapshot:
    """What one tick shows of the whole system (the Watch compares it with the stated reaction)."""

    t: float
    mode: Mode
    new_transitions: list
    new_events: list
    new_texts: list
    """STATUSTEXTs the simulated vehicle sent since the last tick: (vehicle time, severity, text)."""
    ap_armed: bool
    ap_mode: str
    """The simulated autopilot's mode, by its name (PX4's or ArduPilot's)."""
    ap_flies_setpoints: bool
    """The autopilot flies our setpoints (``AutopilotView.flies_setpoints``), not a reaction of its own."""
    ap_landing: bool
    """In the autopilot's own landing or return mode."""
    ap_land_mode: bool
    """In the autopilot's land mode."""
    booting: bool
    position: np.ndarray
    on_floor: bool
    departed: bool
    normal: bool
    """Flying as usual: a flying mode, the autopilot armed and flying our setpoints, not in FAILSAFE."""


@dataclass(frozen=True)
class Verdict:
    """A judged injection: was the stated reaction seen, what was seen, how long it took [s]."""

    met: bool
    seen: str
    time_to_react_s: float | None = None
