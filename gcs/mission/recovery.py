"""After an interception: stop, come to rest where the vehicle's quickest stop ends, then hover.

RECOVER watches for throws as hover does (a throw released while the vehicle slows down is taken).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from gcs.mission.boundary import TickInput, TickOutput, VehicleEstimate
from gcs.mission.modes import Mode
from gcs.planning import stopping_point

if TYPE_CHECKING:
    from gcs.mission.controller import Controller

AT_REST_SPEED_MPS = 0.3
"""RECOVER ends, and HOVER returns to the hover point, once the vehicle is slower than this."""


@dataclass
class RecoveryState:
    """Where RECOVER comes to rest (mutable, inside the controller only)."""

    rest_point: np.ndarray | None = None
    """The goal of RECOVER [m] (None: the hover point)."""


class Recovery:
    """Stopping after an interception (or a FAILSAFE in the air) and the RECOVER mode."""

    def __init__(self, ctl: Controller) -> None:
        self.ctl = ctl
        self.state = RecoveryState()

    def stop_intercept(self, inp: TickInput, reason: str) -> TickOutput:
        """End the interception: come to rest where the vehicle's quickest stop ends (in the planning
        volume), then hover. Not at the rest point of the last interception plan: a best effort's
        weak axis may rest metres away, and recovering to it flew a replay of the fault campaign at
        4 m/s into a wall (docs/design.md, controller decisions: coming to rest after an interception)."""
        ctl = self.ctl
        if inp.vehicle is not None:
            self.state.rest_point = self.quickest_rest(inp.vehicle)
        ctl.interception.give_up(inp.t_s)
        ctl.modes.enter(Mode.RECOVER, inp.t_s, reason)
        return self.recover(inp)

    def quickest_rest(self, v: VehicleEstimate) -> np.ndarray:
        """Where the vehicle's quickest stop from its state ends, inside the planning volume [m]."""
        ctl = self.ctl
        vol = ctl.plan_volume_at(v)
        return np.clip(stopping_point(v.position, v.velocity, ctl.hover_law.a0(v), ctl.limits), vol.lo, vol.hi)

    def recover(self, inp: TickInput) -> TickOutput:
        """RECOVER: to the rest point (watching for throws), then HOVER once at rest."""
        ctl = self.ctl
        s = self.state
        goal = s.rest_point if s.rest_point is not None else ctl.hover_point
        out = ctl.interception.watch(
            inp, lambda why: ctl.hover_law.go_to(inp, goal, Mode.RECOVER, why, use_volume=False),
            "coming to rest after interception")
        v = inp.vehicle
        assert v is not None
        if out.mode is Mode.RECOVER and float(np.linalg.norm(v.velocity)) < AT_REST_SPEED_MPS:
            s.rest_point = None
            ctl.modes.enter(Mode.HOVER, inp.t_s, "at rest; returning to the hover point")
        return out
