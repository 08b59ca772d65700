"""What crosses the controller's boundary: the tick's input and output, the vehicle estimate it is
given, the command law it leaves, the actions it asks for and the record it keeps of each throw.

Frozen dataclasses and closed enums, no behaviour: the loop and the harness build and read these,
the mission modules (modes, interception, recovery, hover law) make them.
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from gcs.mission.throw import BallView, ThrowStatus
from gcs.mission.timing import TimingChoice
from gcs.planning import InterceptionPlan
from gcs.planning.chain import ChainPlan

if TYPE_CHECKING:
    from gcs.mission.modes import Mode


class Action(enum.Enum):
    """A MAVLink request the controller asks the loop to make (it performs none itself)."""

    ARM = "arm"
    DISARM = "disarm"
    OFFBOARD = "offboard"
    LAND = "land"


@dataclass(frozen=True)
class VehicleEstimate:
    """What the controller needs of the vehicle, at ``t_s`` (arena frame, z up)."""

    t_s: float
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    R: np.ndarray  # FLU body in arena


@dataclass(frozen=True)
class TickInput:
    """Everything one tick sees. ``vehicle`` is predicted to the command-effect time."""

    t_s: float
    vehicle: VehicleEstimate | None
    vehicle_fresh: bool
    link_alive: bool
    armed: bool
    offboard: bool
    ball: BallView | None = None  # what the ball estimator says now (the throw lifecycle reads it)
    vehicle_age_s: float | None = None
    """Time since the last vehicle pose's frame [s] (None: none yet). ``vehicle_fresh`` is the loop's
    natnet.stale_timeout_s rule; in the air the controller flies on up to natnet.prediction_bridge_s
    of silence on the dead-reckoned state."""
    other_balls: tuple[BallView, ...] = ()
    """Several balls in flight at once (ball_markers.max_balls, a list in natnet.ball_body): what each
    further ball estimator says, slot 1 on (``ball`` is slot 0); each has its own throw lifecycle."""


@dataclass(frozen=True)
class TickOutput:
    """The command (when ``send``) and why."""

    t_s: float
    mode: Mode
    reason: str
    send: bool
    thrust_mps2: float
    body_rates_flu_radps: tuple[float, float, float]
    actions: tuple[Action, ...] = ()
    plan: InterceptionPlan | None = None
    t_hat_s: float | None = None
    target_m: tuple[float, float, float] | None = None
    timing: TimingChoice | None = None
    event: str = ""  # one-off happenings worth a log line (throw accepted / refused / abandoned)
    throw: ThrowStatus | None = None  # the throw lifecycle after this tick
    scan_step: int = 0  # > 0: this tick ran that step of an interception-time scan (detection or re-choice)
    finish: str = ""
    """INTERCEPT: "pass_through" (the paper's plan through the point at t_hat), or the mission.finish
    arrival ("arrive_hold", "arrive_along") this tick flew; "" in other modes."""
    on_arrival: bool = False
    """Set by the loop: the command fields are what it sent when the frame arrived (the previous tick's
    law on this frame's attitude, ``controller.command_first``), not this tick's own command."""
    throws: tuple[ThrowStatus, ...] = ()
    """Several balls: the lifecycle of every ball estimator after this tick, in flight or not (``throw``
    is the one the controller judges or intercepts); () with one ball source."""
    chain: ChainPlan | None = None
    """Several balls: the chained plan this tick flew (``plan`` is its first leg), else None."""
    chain_choice: bool = False
    """This tick chose a chain (``gcs.mission.chain_choice.choose_chain``) for a ball newly detected."""


def with_event(out: TickOutput, event: str, timing: TimingChoice | None = None) -> TickOutput:
    """``out`` with its event replaced by ``event`` (and its timing by ``timing``, when given)."""
    return dataclasses.replace(out, event=event, timing=timing if timing is not None else out.timing)


class LawKind(enum.Enum):
    """How a :class:`CommandLaw` makes its command (see there)."""

    PLAN = "plan"
    LINEAR = "linear"
    LEVEL = "level"
    FIXED = "fixed"


@dataclass(frozen=True)
class CommandLaw:
    """How a tick's command follows from the attitude and the time, until the next tick replaces it.

    ``kind``: PLAN (acceleration and jerk read from ``plan`` at ``t - t0_s + lookahead``, less the
    fed-forward ``offset``), LINEAR (the hover law's acceleration ``acc + jerk (t - t0_s)`` and its
    jerk), LEVEL (thrust ``thrust``, attitude levelled, no yaw rate) or FIXED (``thrust`` and
    ``rates`` as they are). ``t0_s`` is the command-effect time of the tick that made it [s].
    """

    kind: LawKind
    t0_s: float = 0.0
    plan: InterceptionPlan | None = None
    acc: tuple[float, float, float] = (0.0, 0.0, 0.0)
    jerk: tuple[float, float, float] = (0.0, 0.0, 0.0)
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    thrust: float = 0.0
    rates: tuple[float, float, float] = (0.0, 0.0, 0.0)


FIXED_ZERO = CommandLaw(LawKind.FIXED)
"""Minimum thrust, zero rates: the idle setpoint."""


@dataclass(frozen=True)
class ThrowRecord:
    """What the controller did with one throw (for summaries; hits are the simulator's to count)."""

    throw_id: int
    detected_s: float                  #: tick at which the scan started
    decision: str                      #: "accepted", "refused" or "lost" (the throw ended during the scan)
    reason: str
    feasible: bool                     #: the scan found a flyable plan at detection
    reachable: bool                    #: some candidate passed the split search
    t_hat_s: float | None
    scan_steps: int                    #: ticks the scan took (the last judgement's)
    ended: str = ""                    #: the lifecycle's end reason, once known
    judgements: int = 1                #: scans that judged the throw (a refusal is judged again while time is left)
    decided_s: float | None = None     #: tick of the last judgement [s]
    first_reason: str = ""             #: the first judgement's verdict (a later one may differ)
    mode_at_detection: str = ""        #: the mission mode the throw was first seen in (take-off, hover, recover)
    dropped: str = ""                  #: several balls: why it was left out of the chain flown (once it was)
