"""`gcs sitl --lockstep --faults PROFILE`: the fault campaign.

The controller and the simulator fly in one process on the virtual clock (as
``gcs sitl --lockstep``), with an :class:`~sim_bridge.impair.ImpairedTransport`
on the receiving side of each of the four endpoints, so each link can be
impaired in each direction. A :class:`Director` injects the profile's faults
one at a time, at seeded random moments of seeded random phases (on the
ground, taking off, hovering, mid-interception, recovering), and a
:class:`Watch` per injection compares what it sees (controller transitions
and events, link and client counters, the simulated autopilot, the true
vehicle state) with the fault's stated reaction. Faults "for good" last
until the vehicle is down and disarmed; then the campaign repairs them and
the controller starts a new flight, as after any landing.

Judged from the simulator's truth: departures from the flight volume (true
position against ``arena.volume_min_m`` / ``volume_max_m``, with the
profile's margin; below the volume's floor only while on the ground, taking
off from it, landing or in FAILSAFE), hard touch-downs, and hits. Throws lost
to a fault: a throw not hit while the fault was active at some time from
``attribution_before_release_s`` before its release to its end, or released
while the fault's reaction was still under way; among them, those whose
fault had ended before the release are the ones the target says must not
exist (no hit lost to a fault that ended before the interception began).
"""

from __future__ import annotations

import collections
import dataclasses
import math
import secrets
import tempfile
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.config import config_to_mapping, config_with
from gcs.log import FlightLogWriter
from gcs.io.natnet_client import NatNetClient, client_config_from
from gcs.io.transport import MemoryNetwork
from gcs.loop import FlightLoop, percentiles
from gcs.mission.controller import Controller, Mode
from sim_bridge import faults as F
from sim_bridge import impair
from sim_bridge.autopilot import Mode as ApMode
from sim_bridge.config import SitlConfig

PREFLIGHT = (Mode.WAIT, Mode.PRESTREAM, Mode.OFFBOARD, Mode.ARM)
FLYING_MODES = (Mode.TAKEOFF, Mode.HOVER, Mode.INTERCEPT, Mode.RECOVER)
PHASE_DELAY_MAX_S = {"ground": 1.5, "takeoff": 2.0, "hover": 2.5, "intercept": 0.4, "recover": 0.5}
"""An injection waits a uniform [0, this] into its phase (halved each time the phase ends first)."""
PHASE_WAIT_MAX_S = 60.0
"""A planned injection whose phase has not come for this long is planned again."""


# =========================================================================== the four wires


@dataclass
class Wires:
    """The impaired receiving side of each endpoint: (link, direction) -> wrapper."""

    mocap_down: impair.ImpairedTransport  # the GCS's NatNet client reads frames
    mocap_up: impair.ImpairedTransport  # the sim's NatNet server reads requests
    mavlink_down: impair.ImpairedTransport  # the GCS's MAVLink link reads telemetry
    mavlink_up: impair.ImpairedTransport  # the sim's vehicle reads setpoints and commands

    def get(self, link: str, direction: str) -> impair.ImpairedTransport:
        return {("mocap", F.DOWN): self.mocap_down, ("mocap", F.UP): self.mocap_up,
                ("mavlink", F.DOWN): self.mavlink_down, ("mavlink", F.UP): self.mavlink_up}[(link, direction)]

    def all(self) -> tuple[impair.ImpairedTransport, ...]:
        return self.mocap_down, self.mocap_up, self.mavlink_down, self.mavlink_up


# =========================================================================== observations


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
    ap_mode: ApMode
    ap_failsafes: int
    booting: bool
    position: np.ndarray
    on_floor: bool
    departed: bool
    normal: bool
    """Flying as usual: a flying mode, the autopilot armed in offboard, not in FAILSAFE."""


def counters_of(loop: FlightLoop, world, wires: Wires) -> dict[str, int]:
    """The counters a reaction may be judged by (flattened; 'gcs.*' the controller side, 'sim.*' the simulator)."""
    out: dict[str, int] = {}
    for k, v in dataclasses.asdict(loop.natnet.counters).items():
        out[f"gcs.natnet.{k}"] = v
    for k, v in dataclasses.asdict(loop.link.state.counters).items():
        out[f"gcs.mavlink.{k}"] = v
    for k, v in dataclasses.asdict(world.link.counters).items():
        out[f"sim.mavlink.{k}"] = v
    for k, v in dataclasses.asdict(world.mocap.counters).items():
        out[f"sim.natnet.{k}"] = v
    out["gcs.loop.clock_steps"] = loop.stats.clock_steps
    out["gcs.loop.rejected_vehicle_poses"] = loop.stats.rejected_vehicle_poses
    out["gcs.loop.rejected_ball_samples"] = loop.stats.rejected_ball_samples
    for w in wires.all():
        for k, v in dataclasses.asdict(w.counters).items():
            out[f"wire.{w.name}.{k}"] = v
    return out


#: For 'counted' reactions: the receiver's counters that must grow by (at least) one per faulty datagram.
COUNTERS = {
    ("mocap", F.DOWN): ("gcs.natnet.garbage_dropped",),
    ("mocap", F.UP): ("sim.natnet.garbage_dropped",),
    ("mavlink", F.DOWN): ("gcs.mavlink.garbage", "gcs.mavlink.bad_crc", "gcs.mavlink.truncated",
                          "gcs.mavlink.unknown"),
    ("mavlink", F.UP): ("sim.mavlink.garbage_dropped", "sim.mavlink.truncated_dropped",
                        "sim.mavlink.oversized_dropped"),
}


# =========================================================================== one injection

COUNTING = (F.COUNTED.key, F.NONFINITE_BODY.key, F.REFUSED.key, F.OTHER_SYSTEM_IGNORED.key,
            F.OVERSIZED_SKIPPED.key, F.OVERSIZED_JUNK.key, F.SIGNING_REJECTS.key)
"""Reactions judged by a receiver's counter growing by at least the faulty datagrams."""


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

    def record(self) -> dict:
        """JSON-ready (the detail's private keys hold live objects and are left out)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "detail"}
        d["detail"] = {k: v for k, v in self.detail.items() if not k.startswith("_")}
        return d


class Watch:
    """Follows one injection tick by tick and decides, when it closes, whether its stated reaction was seen."""

    def __init__(self, inj: Injection, cfg: SitlConfig, profile: F.FaultProfile, base: dict[str, int],
                 snap: Snapshot) -> None:
        self.inj = inj
        self.cfg = cfg
        self.profile = profile
        self.base = base
        self.tick_s = 1.0 / cfg.controller.rate_hz
        self.adverse: list[tuple[float, str]] = []
        self.failsafe_at: float | None = None
        self.resumed_at: float | None = None
        self.vehicle_failsafe_at: float | None = None
        self.retaken_at: float | None = None
        self.land_mode_at: float | None = None
        self.down_at: float | None = None
        self.normal_since: float | None = snap.t if snap.normal else None
        self.normal_after_end: float | None = None
        self.events: list[tuple[float, str]] = []
        self.first_counted_at: float | None = None
        self.prev = snap
        self.start_normal = snap.normal
        self.obeyed = 0
        self.obeyed_at: float | None = None
        self.renumbered_at: float | None = None
        self.commands_refused = 0
        self.denied_at: float | None = None

    # ------------------------------------------------------------------ per tick

    def on_tick(self, s: Snapshot, counters: dict[str, int] | None) -> None:
        inj, p = self.inj, self.prev
        for t, src, dst, reason in s.new_transitions:
            if dst == Mode.FAILSAFE.value:
                if self.failsafe_at is None:
                    self.failsafe_at = t
                self.adverse.append((t, f"FAILSAFE ({reason})"))
            elif src == Mode.FAILSAFE.value and self.failsafe_at is not None and self.resumed_at is None:
                self.resumed_at = t
            if dst == Mode.WAIT.value and src != Mode.FAILSAFE.value:
                self.adverse.append((t, f"{src} -> wait ({reason})"))
            if dst == Mode.OFFBOARD.value and src in [m.value for m in FLYING_MODES]:
                self.adverse.append((t, f"{src} -> offboard ({reason})"))
        for t, e in s.new_events:
            self.events.append((t, e))
        for _, _, text in s.new_texts:
            if "refused" in text and not text.startswith("Setpoint"):
                self.commands_refused += 1
            if "denied" in text.lower():
                self.denied_at = s.t if self.denied_at is None else self.denied_at
        if p.ap_mode is ApMode.OFFBOARD and s.ap_mode is not ApMode.OFFBOARD and p.ap_armed:
            if self.vehicle_failsafe_at is None:
                self.vehicle_failsafe_at = s.t
            self.adverse.append((s.t, f"vehicle left offboard for {s.ap_mode.name}"))
        if s.ap_mode is ApMode.LAND and self.land_mode_at is None:
            self.land_mode_at = s.t
        if p.ap_armed and not s.ap_armed:
            self.adverse.append((s.t, "vehicle disarmed"))
        if self.vehicle_failsafe_at is not None and self.retaken_at is None and s.ap_mode is ApMode.OFFBOARD \
                and s.ap_armed:
            self.retaken_at = s.t
        if s.on_floor and not s.ap_armed and self.down_at is None:
            self.down_at = s.t
        if s.departed:
            inj.departed = True
        if s.normal:
            if self.normal_since is None:
                self.normal_since = s.t
            if inj.end_s is not None and self.normal_after_end is None and s.t >= inj.end_s:
                self.normal_after_end = s.t
        else:
            self.normal_since = None
        if counters is not None and self.first_counted_at is None and self._counted_enough(counters):
            self.first_counted_at = s.t
        self.prev = s

    def _expected(self) -> tuple[tuple[str, ...], int]:
        """(counters, how much they must grow) for the counting reactions."""
        inj = self.inj
        f = F.CATALOGUE[inj.fault]
        d = inj.detail
        if inj.reaction == F.REFUSED.key:
            return ("sim.mavlink.setpoints_refused",), d.get("setpoints_rewritten", 0)
        if inj.reaction == F.SIGNING_REJECTS.key:
            if inj.direction == F.UP:
                return ("sim.mavlink.signature_rejected",), d.get("injected", 0)
            return ("gcs.mavlink.signature_rejected", "gcs.mavlink.other_system"), d.get("injected", 0)
        if inj.fault == "spoof_heartbeat":
            return ("gcs.mavlink.other_system",), d.get("injected", 0)
        if inj.reaction == F.OVERSIZED_SKIPPED.key:
            if inj.direction == F.DOWN:
                return ("gcs.natnet.datagrams_with_skipped_bytes",), d.get("injected", 0)
            return ("sim.natnet.skipped_bytes",), d.get("injected", 0)  # bytes: at least one per datagram
        if inj.reaction == F.NONFINITE_BODY.key:
            return ("gcs.natnet.nonfinite_bodies_dropped",), d.get("bodies_rewritten", 0)
        if inj.fault.endswith("non_finite"):
            return ("gcs.mavlink.non_finite",), d.get("rewritten", 0)
        return COUNTERS[(f.link, inj.direction)], d.get("injected", 0)

    def _counted_enough(self, c: dict[str, int]) -> bool:
        if self.inj.reaction not in COUNTING:
            return False
        if self.inj.end_s is None:
            return False
        names, need = self._expected()
        got = sum(c[n] - self.base[n] for n in names)
        self.inj.detail["counted"] = got
        ok = need > 0 and got >= need
        if self.inj.reaction == F.REFUSED.key:
            cmds = self.inj.detail.get("commands_rewritten", 0)
            self.inj.detail["commands_refused"] = self.commands_refused
            ok = (need + cmds) > 0 and got >= need and self.commands_refused >= cmds
        return ok

    # ------------------------------------------------------------------ closing

    def ready_to_close(self, t: float) -> bool:
        inj = self.inj
        if inj.end_s is None:
            return False
        settled = self.normal_since is not None and t - self.normal_since >= self.profile.settle_s
        grace = self._grace()
        if t < inj.end_s + grace:
            return False
        if settled:
            return True
        return t - inj.end_s >= self.profile.observe_s

    def _grace(self) -> float:
        """How long after its end a fault may still cause something: the timeout of the link it hit
        (mocap: the stale track; MAVLink: the vehicle's offboard loss), plus two ticks."""
        c = self.cfg
        link = F.CATALOGUE[self.inj.fault].link
        timeout = {"mocap": self._stale_s(), "mavlink": c.sim.autopilot.com_of_loss_t_s}.get(link, 0.0)
        return timeout + 2 * self.tick_s

    def _stale_s(self) -> float:
        """How long the controller flies on without a vehicle track before its FAILSAFE: in the air
        natnet.prediction_bridge_s (a gap is flown on prediction), else natnet.stale_timeout_s."""
        n = self.cfg.natnet
        return n.airborne_stale_s if self.inj.phase in F.FLYING else n.stale_timeout_s

    def close(self, t: float) -> None:
        inj = self.inj
        inj.closed_s = t
        ok, seen, ttr = self._judge()
        inj.met, inj.seen, inj.time_to_react_s = ok, seen, ttr
        if inj.departed:
            inj.met = False
            inj.seen += "; LEFT THE FLIGHT VOLUME"
        if inj.hard_touchdown:
            inj.met = False
            inj.seen += "; HARD TOUCH-DOWN"

    def _adverse_text(self) -> str:
        return "; ".join(f"{w} at +{t - self.inj.start_s:.3f} s" for t, w in self.adverse[:3])

    def _back_to_normal(self) -> tuple[bool, str]:
        if self.normal_since is not None and self.normal_after_end is not None:
            return True, f"flying normally again {self.normal_after_end - self.inj.end_s:.2f} s after the end"
        return False, "did not get back to normal flight within the observation"

    def _judge(self) -> tuple[bool, str, float | None]:
        inj, c = self.inj, self.cfg
        r = inj.reaction
        s0, end = inj.start_s, inj.end_s
        tick = self.tick_s
        stale = self._stale_s()
        if r == F.FAILSAFE_RESUME.key and end is not None and end - s0 < stale - tick:
            r = inj.reaction = F.RIDES_THROUGH.key  # shorter than the bridge in the air: flown on prediction
        if r == F.RIDES_THROUGH.key or r == F.BALL_LOST_RIDES.key:
            if self.adverse:
                return False, "did not ride through: " + self._adverse_text(), None
            ok, txt = self._back_to_normal()
            return ok, "rode through" + ("" if ok else "; " + txt), None
        if r in COUNTING:
            names, need = self._expected()
            got = inj.detail.get("counted", 0)
            if self.adverse:
                return False, f"counted {got}/{need}, but: " + self._adverse_text(), None
            if self.first_counted_at is None:
                return False, f"counted only {got} of {need} ({', '.join(names)})", None
            if r == F.SIGNING_REJECTS.key and self.obeyed:
                return False, f"counted {got}, but {self.obeyed} spoofed setpoint(s) reached the autopilot", None
            extra = ""
            if r == F.REFUSED.key:
                extra = f", {inj.detail.get('commands_refused', 0)} command(s) refused"
            return True, f"counted {got} >= {need} ({', '.join(n.split('.', 1)[1] for n in names)}){extra}", \
                max(self.first_counted_at - end, 0.0)
        if r == F.CLOCK_REBASED.key:
            steps = [t for t, e in self.events if e.startswith("host clock stepped")]
            if not steps:
                return False, "no clock step logged", None
            others = [a for a in self.adverse]
            if others:
                return False, "clock step logged, but: " + self._adverse_text(), steps[0] - s0
            return True, f"re-based and logged ({inj.detail.get('step_s', 0):+.3f} s)", steps[0] - s0
        if r == F.RENUMBER_ACCEPTED.key:
            if self.renumbered_at is None:
                return False, "no frame accepted after the renumbering", None
            limit = 2.0 / c.sim.mocap.rate_hz + 2 * tick
            if self.adverse:
                return False, "renumbering accepted, but: " + self._adverse_text(), self.renumbered_at - s0
            ok = self.renumbered_at - s0 <= limit
            return ok, f"next frame accepted after {self.renumbered_at - s0:.3f} s" + (
                "" if ok else f" (> {limit:.3f} s)"), self.renumbered_at - s0
        if r == F.FAILSAFE_RESUME.key:
            if self.failsafe_at is None:
                return False, "no FAILSAFE", None
            ttr = self.failsafe_at - s0
            limit = stale + 2 * tick
            if ttr > limit:
                return False, f"FAILSAFE late: {ttr:.3f} s > {limit:.3f} s", ttr
            if self.vehicle_failsafe_at is not None:
                return False, f"FAILSAFE after {ttr:.3f} s, but the vehicle left offboard", ttr
            if self.resumed_at is None:
                return False, f"FAILSAFE after {ttr:.3f} s, never resumed", ttr
            late = self.resumed_at - end
            rlimit = 1.0 / c.sim.mocap.rate_hz + c.sim.mocap.latency_s + 2 * tick
            if late > rlimit:
                return False, f"FAILSAFE after {ttr:.3f} s, resumed late ({late:.3f} s after the end)", ttr
            ok, txt = self._back_to_normal()
            return ok, f"FAILSAFE after {ttr:.3f} s, resumed {late:.3f} s after the end; {txt}", ttr
        if r in (F.FAILSAFE_LAND.key, F.SERVER_TIMEOUT_LAND.key):
            if self.failsafe_at is None:
                return False, "no FAILSAFE", None
            ttr = self.failsafe_at - s0
            if r == F.FAILSAFE_LAND.key:
                lo, hi = 0.0, stale + 2 * tick
            else:
                timeout = 5.0  # MocapServerConfig.client_timeout_s (the sim's Motive)
                lo, hi = timeout - 1.0 - tick, timeout + stale + 2 * tick + 1.0 / c.sim.mocap.rate_hz
            if not lo <= ttr <= hi:
                return False, f"FAILSAFE after {ttr:.3f} s, outside [{lo:.3f}, {hi:.3f}] s", ttr
            if self.down_at is None:
                return False, f"FAILSAFE after {ttr:.3f} s, but the vehicle never got down and disarmed", ttr
            land = "" if self.land_mode_at is None else f", LAND after {self.land_mode_at - self.failsafe_at:.2f} s"
            ok, txt = self._back_to_normal()
            return ok, (f"FAILSAFE after {ttr:.3f} s{land}, down and disarmed after {self.down_at - s0:.1f} s; "
                        f"new flight: {txt}"), ttr
        if r == F.HEARTBEAT_FAILSAFE_LAND.key:
            if self.failsafe_at is None:
                return False, "no FAILSAFE", None
            ttr = self.failsafe_at - s0
            hb = c.mavlink.heartbeat_timeout_s
            lo, hi = hb - 1.0 - tick, hb + 2 * tick
            if not lo <= ttr <= hi:
                return False, f"FAILSAFE after {ttr:.3f} s, outside [{lo:.3f}, {hi:.3f}] s", ttr
            if self.down_at is None:
                return False, f"FAILSAFE after {ttr:.3f} s, but the vehicle never got down and disarmed", ttr
            ok, txt = self._back_to_normal()
            return ok, f"FAILSAFE after {ttr:.3f} s, down and disarmed after {self.down_at - s0:.1f} s; " \
                       f"new flight: {txt}", ttr
        if r in (F.VEHICLE_FAILSAFE_RETAKE.key, F.VEHICLE_FAILSAFE_LANDS.key):
            if self.vehicle_failsafe_at is None:
                return False, "the vehicle never left offboard", None
            ttr = self.vehicle_failsafe_at - s0
            limit = c.sim.autopilot.com_of_loss_t_s + 2 * tick
            if ttr > limit:
                return False, f"vehicle failsafe late: {ttr:.3f} s > {limit:.3f} s", ttr
            if r == F.VEHICLE_FAILSAFE_LANDS.key:
                if self.down_at is None:
                    return False, f"vehicle failsafe after {ttr:.3f} s, never down and disarmed", ttr
                how = f"down and disarmed after {self.down_at - s0:.1f} s"
            elif self.retaken_at is not None:
                how = f"offboard taken back {self.retaken_at - end:.2f} s after the end"
            elif self.down_at is not None:
                how = f"touched down and disarmed before offboard came back ({self.down_at - s0:.1f} s)"
            else:
                return False, f"vehicle failsafe after {ttr:.3f} s, neither taken back nor down", ttr
            ok, txt = self._back_to_normal()
            return ok, f"vehicle failsafe after {ttr:.3f} s, {how}; {txt}", ttr
        if r == F.DENIED_IN_AIR.key:
            if self.adverse:
                return False, "not denied: " + self._adverse_text(), None
            if self.denied_at is None:
                return False, "no DENIED reply seen", None
            return True, "DENIED (not landed)", self.denied_at - s0
        if r == F.OBEYED_UNSIGNED.key:
            if self.adverse:
                return False, f"obeyed {self.obeyed} spoofed setpoints and: " + self._adverse_text(), None
            if not self.obeyed:
                return False, "no spoofed setpoint reached the autopilot", None
            ok, txt = self._back_to_normal()
            return ok, f"obeyed {self.obeyed} spoofed setpoint(s), each until our next; rode through", \
                (self.obeyed_at - s0) if self.obeyed_at is not None else None
        if r == F.REBOOT_RESTART.key:
            restarts = [t for t, e in self.events if e.startswith("vehicle restarted")]
            boot_end = s0 + inj.detail.get("boot_s", 0.0)
            if not restarts:
                return False, "the GCS did not see the restart", None
            ok, txt = self._back_to_normal()
            return ok, f"restart seen {restarts[0] - boot_end:.3f} s after the boot; {txt}", restarts[0] - boot_end
        return False, f"no check for reaction {r}", None


# =========================================================================== the director


@dataclass
class Planned:
    entry: int
    fault: str
    direction: str
    phase: str
    delay_s: float
    since_s: float


class Director:
    """Chooses the next fault, its direction, phase and moment (seeded), and starts and stops it."""

    def __init__(self, profile: F.FaultProfile, cfg: SitlConfig, wires: Wires, rng: np.random.Generator) -> None:
        self.profile = profile
        self.cfg = cfg
        self.wires = wires
        self.rng = rng
        self.entries = profile.faults
        w = np.array([e.weight for e in self.entries], dtype=float)
        self.share = w / w.sum()
        self.counts = [0] * len(self.entries)
        self.turn = [0] * len(self.entries)
        self.signed = _signing_on(cfg)
        self.planned: Planned | None = None
        self.quiet_until = float(rng.uniform(*profile.gap_s)) + 1.0
        self.clock_offset_s = 0.0
        """Added to the GCS's tick time (host clock steps)."""
        self.want_landing = False
        self.phase_counts = dict.fromkeys(F.PHASES, 0)
        self._phase = "ground"
        self._phase_since = 0.0
        self._phase_delay_max = dict(PHASE_DELAY_MAX_S)
        self._frame_offset = 0
        self._spoof_gcs = impair.spoof_encoder(F.SPOOF_GCS_SYSTEM)
        self._spoof_cmd = impair.spoof_encoder(F.SPOOF_COMMAND_SYSTEM)
        self._spoof_vehicle = impair.spoof_encoder(F.SPOOF_VEHICLE_SYSTEM, 1)
        self.nan_log: list = []

    # ------------------------------------------------------------------ phases

    def phase_of(self, mode: Mode, on_floor: bool, from_ground: bool) -> str | None:
        if mode in PREFLIGHT and on_floor:
            return "ground"
        if mode is Mode.TAKEOFF and from_ground:
            return "takeoff"
        return {Mode.HOVER: "hover", Mode.INTERCEPT: "intercept", Mode.RECOVER: "recover"}.get(mode)

    def note_phase(self, t: float, phase: str | None) -> None:
        if phase != self._phase:
            if self.planned is not None and self._phase == self.planned.phase:
                # the phase ended before the delay passed: next time wait less
                self._phase_delay_max[self._phase] *= 0.5
                self.planned.delay_s = float(self.rng.uniform(0.0, self._phase_delay_max[self._phase]))
            self._phase = phase
            self._phase_since = t

    # ------------------------------------------------------------------ planning

    def _next_entry(self, phase: str | None) -> int | None:
        """The entry furthest behind its share among those injectable at ``phase`` (None: any)."""
        n = sum(self.counts) + 1
        best, best_deficit = None, -math.inf
        for i, e in enumerate(self.entries):
            if not self._usable(e) or (phase is not None and phase not in e.allowed_phases):
                continue
            deficit = self.share[i] * n - self.counts[i]
            if deficit > best_deficit + 1e-12:
                best, best_deficit = i, deficit
        return best

    def _usable(self, e: F.FaultEntry) -> bool:
        f = F.CATALOGUE[e.fault]
        return any(self._has_reaction(f, d) for d in e.directions)

    def _has_reaction(self, f: F.Fault, d: str) -> bool:
        try:
            f.reaction(d, self.signed)
            return True
        except KeyError:
            return False

    def plan(self, t: float, on_ground: bool) -> None:
        """Choose the next injection (seeded). Phase: the current one, which comes soonest, unless it
        is ahead of the least used one; else the least used (waited for). On the ground: ground and
        take-off; flying: hover, intercept, recover. Fault: the one furthest behind its share among
        those allowed at the phase; one that only the ground allows, once a whole injection behind,
        asks for a landing (the operator lands, a new flight starts)."""
        flying = ("hover", "intercept", "recover")
        cands = ("ground", "takeoff") if on_ground else flying
        pc = self.phase_counts
        slack = max(2.0, 0.05 * sum(pc.values()))
        order = sorted(cands, key=lambda p: (pc[p], cands.index(p)))
        if self._phase in cands and pc[self._phase] <= pc[order[0]] + slack:
            order.insert(0, self._phase)
        i = phase = None
        behind = self._next_entry(None)
        if behind is None:
            raise RuntimeError("fault profile: no fault can be injected with this flight config "
                               "(signing-only faults without signing?)")
        e = self.entries[behind]
        n = sum(self.counts) + 1
        if not on_ground and not set(e.allowed_phases) & set(flying) and self.share[behind] * n - self.counts[behind] >= 1.0:
            i, phase = behind, e.allowed_phases[0]
        else:
            for phase in order:
                i = self._next_entry(phase)
                if i is not None:
                    break
        if i is None:  # nothing for these phases (e.g. a ground-only profile while flying)
            i, phase = behind, e.allowed_phases[0]
        e = self.entries[i]
        f = F.CATALOGUE[e.fault]
        dirs = [d for d in e.directions if self._has_reaction(f, d)]
        direction = dirs[self.turn[i] % len(dirs)]
        self.turn[i] += 1
        self.planned = Planned(i, e.fault, direction, phase,
                               float(self.rng.uniform(0.0, self._phase_delay_max[phase])), t)
        self.want_landing = phase in ("ground", "takeoff") and not on_ground

    def due(self, t: float) -> bool:
        p = self.planned
        if p is None or self._phase != p.phase:
            return False
        return t - self._phase_since >= p.delay_s

    # ------------------------------------------------------------------ starting and stopping

    def start(self, t: float, world, index: int) -> Injection:
        """Start the planned injection now."""
        p = self.planned
        assert p is not None
        self.planned = None
        self.want_landing = False
        self._phase_delay_max = dict(PHASE_DELAY_MAX_S)
        self.counts[p.entry] += 1
        self.phase_counts[p.phase] += 1
        f = F.CATALOGUE[p.fault]
        reaction = f.reaction(p.direction, self.signed)
        inj = Injection(index, p.fault, p.direction, p.phase, reaction.key, t)
        rng = self.rng
        if f.duration_s is None:
            duration = None
        else:
            duration = float(rng.uniform(*f.duration_s))
        inj.detail["duration_s"] = duration
        name = p.fault
        if f.link in ("mocap", "mavlink"):
            wire = self.wires.get(f.link, p.direction)
            self._start_wire_fault(inj, name, f.link, p.direction, wire, t, duration, world)
        elif name == "vehicle_reboot":
            boot = float(rng.uniform(*F.BOOT_S))
            inj.detail["boot_s"] = boot
            world.reboot_vehicle(boot)
            inj.end_s = t
        elif name in ("clock_step_forward", "clock_step_back"):
            lo, hi = F.CLOCK_STEP_FORWARD_S if name.endswith("forward") else F.CLOCK_STEP_BACK_S
            step = float(np.exp(rng.uniform(math.log(lo), math.log(hi))))
            step = step if name.endswith("forward") else -step
            self.clock_offset_s += step
            inj.detail["step_s"] = step
            inj.end_s = t
        return inj

    def _start_wire_fault(self, inj: Injection, name: str, link: str, direction: str,
                          wire: impair.ImpairedTransport, t: float, duration: float | None, world) -> None:
        rng = self.rng
        imp = impair.Impairment()
        version = tuple(self.cfg.sim.mocap.natnet_version)
        base_counters = dataclasses.asdict(wire.counters)
        inj.detail["_wire"] = wire
        inj.detail["_wire_base"] = base_counters
        kind = name.split("_", 1)[1] if name.startswith(("mocap_", "mavlink_")) else name
        if kind.startswith("loss"):
            imp.loss = True
        elif kind == "burst_loss":
            imp.burst_loss = F.BURST_LOSS_FRACTION
        elif kind == "delay_jitter":
            imp.delay_max_s = F.DELAY_MAX_S
        elif kind == "reorder":
            imp.reorder = F.IMPAIR_PROBABILITY
        elif kind == "duplicates":
            imp.duplicate = F.IMPAIR_PROBABILITY
        elif kind in ("garbage", "truncated", "oversized"):
            d = duration or 0.0
            made = 0
            for k in range(F.INJECTED_PER_WINDOW):
                at = t + d * k / max(F.INJECTED_PER_WINDOW - 1, 1)
                sample = wire.recent[-1] if wire.recent else b"\x00\x00\x00\x00"
                if kind == "garbage":
                    data = impair.garbage(rng)
                elif kind == "truncated":
                    data = impair.truncated(sample, rng)
                else:
                    data = impair.oversized(sample, rng)
                wire.inject(data, at)
                made += 1
            inj.detail["injected"] = made
        elif kind == "non_finite":
            self.nan_log = []
            if link == "mocap":
                imp.rewrite = impair.natnet_non_finite(version, rng, self.nan_log)
            else:
                imp.rewrite = impair.mavlink_non_finite(rng, self.nan_log)
            imp.rewrite_probability = F.IMPAIR_PROBABILITY
        elif name in ("ball_untracked", "ball_absent"):
            bodies = dict(world.mocap.config.bodies)
            if "ball" not in bodies:
                raise ValueError(f"fault {name} acts on the ball rigid body, but this flight streams the ball as a "
                                 f"marker (sim.mocap.ball_as: marker): fly it with ball_as rigid_body")
            ball_id = bodies["ball"]
            imp.rewrite = impair.natnet_hide_body(version, ball_id, absent=name == "ball_absent")
        elif name in ("mocap_frames_jump", "mocap_frames_restart"):
            before = self._frame_offset
            if name == "mocap_frames_jump":
                self._frame_offset += int(rng.integers(*F.FRAME_JUMP))
            else:
                # Motive restarted: its next frame is numbered 1-100, whatever came before
                self._frame_offset = int(rng.integers(*F.FRAME_RESTART_AT)) - (_server_frame_number(world) + 1)
            wire.persistent_rewrite = impair.natnet_renumber(self._frame_offset)
            inj.detail["frame_delta"] = self._frame_offset - before
        elif name == "spoof_disarm" or name == "spoof_disarm_forced":
            wire.inject(impair.spoof_disarm(self._spoof_cmd, self.cfg.sim.link.system_id,
                                            force=name.endswith("forced")), t, src=("127.0.0.1", 14999))
            inj.detail["injected"] = 1
        elif name == "spoof_setpoint":
            n = int(round((duration or 0.0) * F.SPOOF_SETPOINT_RATE_HZ))
            # the other station's clock is not ours: each of its setpoints lands anywhere in its period
            for k in range(n):
                at = t + (k + float(rng.uniform(0.0, 1.0))) / F.SPOOF_SETPOINT_RATE_HZ
                wire.inject(impair.spoof_setpoint(self._spoof_gcs, self.cfg.sim.link.system_id,
                                                  int(at * 1000), 0.0), at, src=("127.0.0.1", 14998))
            inj.detail["injected"] = n
        elif name == "spoof_heartbeat":
            n = int(round((duration or 0.0) * F.SPOOF_HEARTBEAT_RATE_HZ))
            for k in range(n):
                wire.inject(impair.spoof_heartbeat(self._spoof_vehicle), t + k / F.SPOOF_HEARTBEAT_RATE_HZ,
                            src=("127.0.0.1", 14997))
            inj.detail["injected"] = n
        else:
            raise AssertionError(f"no injection for {name}")
        wire.impairment = imp
        if duration is not None and duration == 0.0:
            wire.clear()
            inj.end_s = t

    def stop(self, inj: Injection, t: float) -> None:
        """End a windowed or for-good fault: the wire goes back to normal (what it holds still arrives)."""
        wire = inj.detail.get("_wire")
        if wire is not None:
            wire.clear()
            base = inj.detail["_wire_base"]
            now = dataclasses.asdict(wire.counters)
            inj.detail["wire"] = {k: now[k] - base[k] for k in now if now[k] != base[k]}
            inj.detail["rewritten"] = inj.detail["wire"].get("rewritten", 0)
        if inj.fault.endswith("non_finite"):
            types = collections.Counter(x[0] for x in self.nan_log) if inj.fault.startswith("mavlink") else None
            if types is not None:
                inj.detail["setpoints_rewritten"] = types.get("SET_ATTITUDE_TARGET", 0)
                inj.detail["commands_rewritten"] = types.get("COMMAND_LONG", 0)
                inj.detail["fields"] = sorted({f"{a}.{b}" for a, b, _ in self.nan_log})
            else:
                inj.detail["fields"] = sorted({a for a, _ in self.nan_log})
                inj.detail["bodies_rewritten"] = sum(1 for a, _ in self.nan_log if a.startswith("body"))
        inj.end_s = t


def _scrubbed(mapping: dict) -> dict:
    """The config for the summary, without key file paths (the key's whereabouts are nobody's business)."""
    out = {}
    for k, v in mapping.items():
        out[k] = _scrubbed(v) if isinstance(v, dict) else ("(set)" if k == "signing_key_file" and v else v)
    return out


def _server_frame_number(world) -> int:
    """The number of the NatNet server's last frame (before the campaign's renumbering): it numbers
    the frames it withholds (lost on the wire) too."""
    c = world.mocap.counters
    return int(c.frames_sent + c.frames_withheld)


def _signing_on(cfg: SitlConfig) -> bool:
    """Whether this flight runs MAVLink signing on both ends (the spoofs' stated reactions differ)."""
    return bool(cfg.mavlink.signing_key_file and cfg.sim.link.signing_key_file)


# =========================================================================== the run


def _new_since(items, last) -> list:
    """Items of a sequence after ``last`` (by identity; all of them if ``last`` is gone or None)."""
    out = []
    for x in reversed(items):
        if x is last:
            break
        out.append(x)
    out.reverse()
    return out


NEEDS_COUNTERS = COUNTING + (F.RENUMBER_ACCEPTED.key,)


class Campaign:
    """The lockstep loop with faults: world, GCS loop, director, watches, truth checks."""

    def __init__(self, cfg: SitlConfig, profile: F.FaultProfile, profile_name: str, throws: int, seed: int,
                 flight_log=None, quiet: bool = True) -> None:
        from gcs.io.mavlink import MavlinkLink
        from sim_bridge.vehicle_link import parse_address
        from sim_bridge.world import World

        self.cfg, self.profile, self.profile_name = cfg, profile, profile_name
        self.throws, self.seed, self.quiet = throws, seed, quiet
        ss = np.random.SeedSequence([seed, 0xFA17])
        r_dir, r_md, r_mu, r_vd, r_vu = (np.random.default_rng(x) for x in ss.spawn(5))
        net = MemoryNetwork()
        sm, sl = cfg.sim.mocap, cfg.sim.link
        if sm.transport != "unicast":
            raise ValueError("the fault campaign impairs the unicast NatNet path: set sim.mocap.transport: unicast")
        self.world: Any = None
        clock = self._world_time
        mocap_up = impair.ImpairedTransport(net.endpoint((sm.server_ip, sm.command_port)), clock, r_mu, "mocap_up")
        mav_up = impair.ImpairedTransport(net.endpoint(parse_address(sl.bind_address)), clock, r_vu, "mavlink_up")
        self.world = World(cfg, mavlink_transport=mav_up, mocap_transport=mocap_up, max_throws=throws, seed=seed,
                           results_file="")
        mav_down = impair.ImpairedTransport(net.endpoint(parse_address(sl.gcs_address)), clock, r_vd,
                                            "mavlink_down")
        mocap_down = impair.ImpairedTransport(net.endpoint(("127.0.0.1", 0)), clock, r_md, "mocap_down")
        self.wires = Wires(mocap_down, mocap_up, mav_down, mav_up)
        self.link = MavlinkLink.from_config(cfg, transport=mav_down, owns_transport=True)
        self.natnet = NatNetClient(client_config_from(cfg.natnet, server_host=sm.server_ip,
                                                      command_port=self.world.mocap_address[1]),
                                   transport=mocap_down)
        self.loop = FlightLoop(cfg, self.natnet, self.link, Controller(cfg, throws=0), flight_log=flight_log)
        self.director = Director(profile, cfg, self.wires, r_dir)
        self.injections: list[Injection] = []
        self.watch: Watch | None = None
        self.results: list[dict] = []
        self.decisions: dict[int, str] = {}
        self.retired_controllers: list[Controller] = []
        self.crashes: list[dict] = []
        self.departures: list[dict] = []
        self.touchdowns: list[float] = []
        self.hard_touchdowns: list[dict] = []
        self.flights = 0
        """Take-offs from the ground (a new flight after each landing)."""
        self.operator_landings = 0
        self.world.on_result = self._on_result
        self._last_tr = None
        self._last_ev = None
        self._last_text = None
        self._prev_mode = Mode.WAIT
        self._from_ground = False
        self._lo = np.asarray(cfg.arena.volume_min_m) - profile.volume_margin_m
        self._hi = np.asarray(cfg.arena.volume_max_m) + profile.volume_margin_m
        self._spoof_seen = None
        self.t = 0.0
        self.t0_wall = time.monotonic()

    def _world_time(self) -> float:
        return self.world.t_s if self.world is not None else 0.0

    # ------------------------------------------------------------------ bookkeeping

    def _on_result(self, r) -> None:
        d = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(r).items()}
        d["ended_s"] = self.world.t_s
        self.results.append(d)
        if not self.quiet:
            k = len(self.results)
            hits = sum(x["hit"] for x in self.results)
            print(f"throw {k:4d}/{self.throws}: {'HIT ' if d['hit'] else 'miss'} {d['distance_m'] * 100:6.1f} cm  "
                  f"hits so far {hits}/{k}; faults injected {len(self.injections)}  "
                  f"[{time.monotonic() - self.t0_wall:.0f} s]", flush=True)

    def _controller(self) -> Controller:
        return self.loop.controller

    def _snapshot(self, t: float) -> Snapshot:
        w, ctrl = self.world, self._controller()
        tr = ctrl.transitions
        new_tr = _new_since(tr, self._last_tr)
        if tr:
            self._last_tr = tr[-1]
        ev = self.loop.stats.events
        new_ev = _new_since(ev, self._last_ev)
        if ev:
            self._last_ev = ev[-1]
        tx = w.link.texts_sent
        new_tx = _new_since(tx, self._last_text)
        if tx:
            self._last_text = tx[-1]
        s = w.vehicle
        mode = ctrl.mode
        ap = w.autopilot
        booting = w.vehicle_booting
        p = s.position_m
        out_h = bool(np.any(p[:2] < self._lo[:2]) or np.any(p[:2] > self._hi[:2]) or p[2] > self._hi[2])
        below = p[2] < self._lo[2]
        landing = (s.on_floor or not ap.armed or booting or ap.mode in (ApMode.LAND, ApMode.RETURN)
                   or mode in PREFLIGHT or mode in (Mode.LAND, Mode.DONE, Mode.FAILSAFE)
                   or (mode is Mode.TAKEOFF and self._from_ground))
        departed = out_h or (below and not landing)
        normal = (mode in FLYING_MODES and ap.armed and ap.mode is ApMode.OFFBOARD and not booting)
        return Snapshot(t, mode, new_tr, new_ev, new_tx, ap.armed, ap.mode, ap.failsafes, booting, p.copy(), s.on_floor,
                        departed, normal)

    def _depth_outside(self, p: np.ndarray) -> float:
        """How far [m] the true position is outside the flight volume (its margin included), at the worst
        face: a departure record keeps its deepest sample, not only its first (a recovery once recorded
        8 mm out at its first sample flew 0.22 m past the wall)."""
        return float(max(0.0, np.max(self._lo - p), np.max(p - self._hi)))

    def _note_decisions(self, events: list) -> None:
        w = self.world
        for _, e in events:
            if e.startswith("throw") and (" accepted" in e or " refused" in e) and w.phase == "flight" \
                    and w.throw is not None:
                self.decisions.setdefault(w.throw.index, "accepted" if " accepted" in e else "refused")

    # ------------------------------------------------------------------ the loop

    def step_world_to(self, t: float) -> None:
        w = self.world
        inj = self.watch.inj if self.watch is not None else None
        probe = inj is not None and inj.fault == "spoof_setpoint" and inj.end_s is None
        while w.t_s < t - 0.5 * w.dt_s:
            before = w.vehicle
            w.step()
            after = w.vehicle
            if after.on_floor and not before.on_floor:
                speed = float(-before.velocity_mps[2])
                self.touchdowns.append(speed)
                if speed > self.profile.hard_touchdown_mps:
                    rec = dict(t=w.t_s, speed_mps=speed, fault=inj.index if inj is not None else None)
                    self.hard_touchdowns.append(rec)
                    if inj is not None:
                        inj.hard_touchdown = True
            if probe:
                sp = w.autopilot.setpoint
                if sp is not None and sp is not self._spoof_seen and sp.throttle == 0.0 \
                        and all(x == 0.0 for x in sp.rates_flu_radps):
                    self._spoof_seen = sp
                    self.watch.obeyed += 1
                    if self.watch.obeyed_at is None:
                        self.watch.obeyed_at = w.t_s

    def run(self, timeout_s: float) -> None:
        """Fly until the throws are done (or the flight time runs out, or something crashed)."""
        while self.t < timeout_s and len(self.results) < self.throws and self.tick(inject=True):
            pass
        # the throws are done: no new fault, but the open one is watched to its end
        end = self.t + self.profile.observe_s + self.profile.down_timeout_s
        while self.watch is not None and not self.crashes and self.t < end and self.tick(inject=False):
            pass
        self._finish_open()

    def tick(self, inject: bool) -> bool:
        """One controller tick of the campaign (the world stepped to it first); False after a crash.
        ``inject``: let the director plan and start faults (tests start their own with :meth:`inject`)."""
        dt = 1.0 / self.cfg.controller.rate_hz
        d = self.director
        self.t += dt
        t = self.t
        try:
            self.step_world_to(t)
            self.loop.tick(t + d.clock_offset_s)
        except Exception as exc:  # a crash is a finding: record it with its fault, stop the campaign
            inj = self.watch.inj if self.watch is not None else None
            self.crashes.append(dict(t=t, error=f"{type(exc).__name__}: {exc}",
                                     traceback=traceback.format_exc(limit=8),
                                     fault=inj.index if inj is not None else None))
            if inj is not None:
                inj.crash = self.crashes[-1]["error"]
            return False
        snap = self._snapshot(t)
        self._note_decisions(snap.new_events)
        self._track_flight(snap)
        if snap.departed:
            inj = self.watch.inj if self.watch is not None else None
            depth = self._depth_outside(snap.position)
            if not self.departures or t - self.departures[-1]["last_s"] > 0.5:
                self.departures.append(dict(t=t, last_s=t, position_m=snap.position.tolist(), depth_m=depth,
                                            worst_position_m=snap.position.tolist(),
                                            fault=inj.index if inj is not None else None))
            else:
                rec = self.departures[-1]
                rec["last_s"] = t
                if depth > rec["depth_m"]:
                    rec["depth_m"], rec["worst_position_m"] = depth, snap.position.tolist()
        self._direct(snap, inject)
        return True

    def inject(self, fault: str, direction: str, phase: str = "hover", timeout_s: float = 120.0) -> Injection:
        """Inject one fault at the next ``phase`` (delay 0), fly until its observation closes, return it."""
        d = self.director
        entry = next(i for i, e in enumerate(d.entries) if e.fault == fault)
        n = len(self.injections)
        d.planned = Planned(entry, fault, direction, phase, 0.0, self.t)
        d.want_landing = phase in ("ground", "takeoff") and not self.world.vehicle.on_floor
        end = self.t + timeout_s
        while self.t < end and (len(self.injections) == n or self.watch is not None):
            if not self.tick(inject=False):
                break
        if len(self.injections) == n:
            raise TimeoutError(f"{fault} was never injected (phase {phase} did not come)")
        if self.watch is not None:
            self._finish_open()
        return self.injections[n]

    def _track_flight(self, snap: Snapshot) -> None:
        ctrl = self._controller()
        for _, src, dst, _ in snap.new_transitions:
            if dst == Mode.TAKEOFF.value and src == Mode.ARM.value and snap.on_floor:
                self._from_ground = True
                self.flights += 1
            elif src == Mode.TAKEOFF.value or dst == Mode.FAILSAFE.value:
                self._from_ground = False
        d = self.director
        if d.want_landing and snap.mode is Mode.HOVER and self.world.phase == "idle" and not ctrl.stop_requested:
            ctrl.request_land()
            self.operator_landings += 1
        if snap.mode is Mode.DONE and snap.on_floor and not snap.ap_armed:
            # the operator starts a new flight
            self.retired_controllers.append(ctrl)
            self.loop.controller = Controller(self.cfg, throws=0)
            self._last_tr = None

    def _direct(self, snap: Snapshot, inject: bool = True) -> None:
        d, t, w = self.director, snap.t, self.world
        d.note_phase(t, d.phase_of(snap.mode, snap.on_floor, self._from_ground))
        watch = self.watch
        if watch is not None:
            inj = watch.inj
            counters = counters_of(self.loop, w, self.wires) if inj.reaction in NEEDS_COUNTERS else None
            if inj.reaction == F.RENUMBER_ACCEPTED.key and counters is not None and watch.renumbered_at is None \
                    and counters["gcs.natnet.frames_received"] > watch.base["gcs.natnet.frames_received"]:
                watch.renumbered_at = t
            watch.on_tick(snap, counters)
            if inj.end_s is None:
                self._maybe_stop(inj, watch, t)
            if watch.ready_to_close(t):
                watch.close(t)
                self.watch = None
                d.quiet_until = t + float(d.rng.uniform(*self.profile.gap_s))
            return
        if inject:
            if t < d.quiet_until:
                return
            on_ground = snap.on_floor and snap.mode in PREFLIGHT + (Mode.DONE, Mode.LAND)
            if d.planned is None or t - d.planned.since_s > PHASE_WAIT_MAX_S:
                d.plan(t, on_ground)
        if d.due(t):
            base = counters_of(self.loop, w, self.wires)
            inj = d.start(t, w, len(self.injections))
            self.injections.append(inj)
            self.watch = Watch(inj, self.cfg, self.profile, base, snap)
            self._spoof_seen = None

    def _maybe_stop(self, inj: Injection, watch: Watch, t: float) -> None:
        dur = inj.detail.get("duration_s")
        if dur is not None:
            if t >= inj.start_s + dur - 1e-9:
                self.director.stop(inj, t)
            return
        # for good: repaired once the vehicle is down and disarmed (or after down_timeout_s)
        p = self.profile
        if (watch.down_at is not None and t >= watch.down_at + p.repair_after_s) or t - inj.start_s > p.down_timeout_s:
            self.director.stop(inj, t)

    def _finish_open(self) -> None:
        if self.watch is not None:
            inj = self.watch.inj
            if inj.end_s is None:
                self.director.stop(inj, self.t)
            self.watch.close(self.t)
            inj.seen = "(campaign ended during the observation) " + inj.seen
            self.watch = None

    def close(self) -> None:
        """Close every endpoint (the link owns its transport; the others were opened here)."""
        self.link.close()
        self.natnet.close()
        self.world.close()
        for w in (self.wires.mocap_down, self.wires.mocap_up, self.wires.mavlink_up):
            w.close()

    # ------------------------------------------------------------------ figures

    def attribute_throws(self) -> dict:
        """Which throws that were not hit each fault cost (see the module docstring)."""
        X = self.profile.attribution_before_release_s
        lost_to, after_end, in_reaction, baseline = [], [], [], []
        for r in self.results:
            if r["hit"]:
                continue
            rel, end = r["release_time_s"], r["ended_s"]
            active = [i for i in self.injections
                      if i.start_s <= end and (i.end_s if i.end_s is not None else self.t) >= rel - X]
            if active:
                inj = max(active, key=lambda i: i.start_s)
                inj.throws_lost.append(r["throw_index"])
                lost_to.append(r["throw_index"])
                if inj.end_s is not None and inj.end_s < rel:
                    after_end.append(dict(throw=r["throw_index"], fault=inj.index, name=inj.fault,
                                          ended_before_release_s=rel - inj.end_s))
                continue
            reacting = [i for i in self.injections if i.end_s is not None and i.end_s < rel
                        and (i.closed_s if i.closed_s is not None else self.t) >= rel]
            if reacting:
                inj = reacting[-1]
                inj.throws_lost.append(r["throw_index"])
                in_reaction.append(dict(throw=r["throw_index"], fault=inj.index, name=inj.fault))
                continue
            baseline.append(r["throw_index"])
        return dict(lost_to_faults=len(lost_to) + len(in_reaction), lost_after_fault_ended=after_end,
                    lost_during_reaction_after_end=in_reaction, misses_without_fault=baseline)

    def summary(self) -> dict:
        attribution = self.attribute_throws()
        per: dict[str, dict] = {}
        for inj in self.injections:
            key = f"{inj.fault}/{inj.direction}"
            f = F.CATALOGUE[inj.fault]
            e = per.setdefault(key, dict(fault=inj.fault, direction=inj.direction, link=f.link,
                                         stated_reaction=f.reaction(inj.direction, self.director.signed).text,
                                         injected=0, met=0, not_met=0, time_to_react_worst_s=None,
                                         left_volume=False, departures=0, hard_touchdowns=0, throws_lost=0,
                                         phases={}, seen=[], not_met_seen=[]))
            e["injected"] += 1
            e["met" if inj.met else "not_met"] += 1
            if inj.time_to_react_s is not None:
                w = e["time_to_react_worst_s"]
                e["time_to_react_worst_s"] = inj.time_to_react_s if w is None else max(w, inj.time_to_react_s)
            e["departures"] += int(inj.departed)
            e["left_volume"] = e["left_volume"] or inj.departed
            e["hard_touchdowns"] += int(inj.hard_touchdown)
            e["throws_lost"] += len(inj.throws_lost)
            e["phases"][inj.phase] = e["phases"].get(inj.phase, 0) + 1
            bucket = e["seen"] if inj.met else e["not_met_seen"]
            if len(bucket) < 3:
                bucket.append(f"#{inj.index} ({inj.phase}): {inj.seen}")
        res = self.results
        ctrls = self.retired_controllers + [self._controller()]
        n_inj = len(self.injections)
        met = sum(1 for i in self.injections if i.met)
        return dict(
            mode="lockstep-faults", profile=self.profile_name, seed=self.seed, throws=len(res),
            hits=sum(r["hit"] for r in res),
            attempted=sum(1 for v in self.decisions.values() if v == "accepted"),
            injected=n_inj, reactions_met=met, reactions_not_met=n_inj - met,
            crashes=dict(software=len(self.crashes), hard_touchdowns=len(self.hard_touchdowns)),
            departures=len(self.departures),
            throws_lost_to_faults=attribution["lost_to_faults"],
            hits_lost_after_fault_ended=len(attribution["lost_after_fault_ended"])
            + len(attribution["lost_during_reaction_after_end"]),
            attribution=attribution,
            faults=dict(sorted(per.items())),
            flights=self.flights, operator_landings=self.operator_landings,
            touchdown_speed_max_mps=max(self.touchdowns) if self.touchdowns else None,
            flight_time_s=self.t,
            rules=dict(volume_margin_m=self.profile.volume_margin_m,
                       attribution_before_release_s=self.profile.attribution_before_release_s,
                       hard_touchdown_mps=self.profile.hard_touchdown_mps, signing=self.director.signed),
            crash_records=self.crashes, departure_records=self.departures,
            hard_touchdown_records=self.hard_touchdowns,
            injections=[i.record() for i in self.injections],
            results=res, decisions={str(k): v for k, v in sorted(self.decisions.items())},
            tick_latency_ms=percentiles(self.loop.stats.latency_ms),
            replan_ms=percentiles(self.loop.stats.replan_ms),
            controller=dict(attempted=sum(c.stats["attempted"] for c in ctrls),
                            declined=sum(c.stats["declined"] for c in ctrls)),
            loop=dict(ticks=self.loop.stats.ticks, clock_steps=self.loop.stats.clock_steps,
                      rejected_vehicle_poses=self.loop.stats.rejected_vehicle_poses,
                      rejected_ball_samples=self.loop.stats.rejected_ball_samples),
            counters=counters_of(self.loop, self.world, self.wires),
            sim_config=_scrubbed(config_to_mapping(self.cfg.sim)),
        )


def with_fresh_signing_key(cfg: SitlConfig, folder: Path) -> SitlConfig:
    """``cfg`` with signing on at both ends, with a new random key in a private file in ``folder``."""
    key = folder / "signing.key"
    key.touch(mode=0o600)
    key.write_text(secrets.token_hex(32) + "\n")
    return config_with(cfg, mavlink__signing_key_file=str(key), sim__link__signing_key_file=str(key))


def run_fault_campaign(cfg: SitlConfig, profile: F.FaultProfile, profile_name: str, throws: int, seed: int,
                       timeout_s: float, log_path: str | None = None, quiet: bool = True) -> dict:
    """Fly ``throws`` throws in lockstep with the profile's faults injected; the JSON summary."""
    with tempfile.TemporaryDirectory(prefix="gcs-faults-") as tmp:
        if profile.signing:
            cfg = with_fresh_signing_key(cfg, Path(tmp))
        flight_log = FlightLogWriter.from_config(log_path, cfg.log) if log_path else None
        camp = Campaign(cfg, profile, profile_name, throws, seed, flight_log=flight_log, quiet=quiet)
        try:
            camp.run(timeout_s)
        finally:
            if flight_log is not None:
                flight_log.close()
            camp.close()
        summary = camp.summary()
    if profile.signing:  # the key file is gone with the temporary directory; its path means nothing
        summary["rules"]["signing_key"] = "a fresh random key for this run"
    return summary


def print_summary(s: dict) -> None:
    print(f"fault campaign {s['profile']} (seed {s['seed']}): {s['injected']} faults injected, "
          f"{s['reactions_met']} met their stated reaction, {s['reactions_not_met']} did not; "
          f"crashes {s['crashes']['software']} software + {s['crashes']['hard_touchdowns']} hard touch-downs; "
          f"departures {s['departures']}; {s['throws']} throws, {s['hits']} hits, "
          f"{s['throws_lost_to_faults']} lost to faults, {s['hits_lost_after_fault_ended']} lost after a fault "
          f"had ended; {s['flights']} flights; {s['flight_time_s']:.0f} s flown")
    for key, e in s["faults"].items():
        ttr = e["time_to_react_worst_s"]
        print(f"  {key:34s} {e['injected']:4d} injected, {e['met']:4d} met"
              + (f", worst reaction {ttr:.3f} s" if ttr is not None else "")
              + (f", LEFT THE VOLUME {e['departures']}x" if e["left_volume"] else "")
              + (f", {e['throws_lost']} throws lost" if e["throws_lost"] else "")
              + ("" if not e["not_met_seen"] else f"   NOT MET e.g. {e['not_met_seen'][0]}"))
    for d in s["departure_records"]:
        print(f"  left the volume at t {d['t']:.2f}-{d['last_s']:.2f} s, up to {100 * d['depth_m']:.1f} cm out "
              f"(at {', '.join(f'{x:.2f}' for x in d['worst_position_m'])} m; fault {d['fault']})")


# =========================================================================== `gcs faults`: the combined table


def combined_table(summaries: list[dict]) -> str:
    """Per fault and direction, summed over campaign summaries: the README's campaign table."""
    rows: dict[str, dict] = {}
    for s in summaries:
        for key, e in s["faults"].items():
            r = rows.setdefault(key, dict(injected=0, met=0, ttr=None, departures=0, touchdowns=0, lost=0,
                                          phases=collections.Counter(), profiles=set()))
            r["injected"] += e["injected"]
            r["met"] += e["met"]
            if e["time_to_react_worst_s"] is not None:
                r["ttr"] = e["time_to_react_worst_s"] if r["ttr"] is None else max(r["ttr"], e["time_to_react_worst_s"])
            r["departures"] += e["departures"]
            r["touchdowns"] += e["hard_touchdowns"]
            r["lost"] += e["throws_lost"]
            r["phases"].update(e["phases"])
            r["profiles"].add(s["profile"])
    lines = ["| fault / direction | injected | reaction met | worst time to react [s] | left the volume | "
             "throws lost | moments (takeoff/hover/intercept/recover/ground) |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for key in sorted(rows):
        r = rows[key]
        ph = r["phases"]
        moments = "/".join(str(ph.get(p, 0)) for p in ("takeoff", "hover", "intercept", "recover", "ground"))
        ttr = "n/a" if r["ttr"] is None else f"{r['ttr']:.3f}"
        lines.append(f"| `{key}` | {r['injected']} | {r['met']} | {ttr} | {r['departures']} | {r['lost']} | "
                     f"{moments} |")
    tot = dict(injected=sum(s["injected"] for s in summaries), met=sum(s["reactions_met"] for s in summaries),
               throws=sum(s["throws"] for s in summaries), hits=sum(s["hits"] for s in summaries),
               crashes=sum(s["crashes"]["software"] + s["crashes"]["hard_touchdowns"] for s in summaries),
               departures=sum(s["departures"] for s in summaries),
               lost=sum(s["throws_lost_to_faults"] for s in summaries),
               after=sum(s["hits_lost_after_fault_ended"] for s in summaries),
               flown=sum(s["flight_time_s"] for s in summaries))
    lines.append(f"| **total** ({len(summaries)} campaigns) | {tot['injected']} | {tot['met']} | | "
                 f"{tot['departures']} | {tot['lost']} | |")
    lines.append("")
    lines.append(f"{tot['throws']} throws, {tot['hits']} hits; crashes (exceptions + hard touch-downs) "
                 f"{tot['crashes']}; departures from the flight volume {tot['departures']}; hits lost to a fault "
                 f"that had ended before the release {tot['after']}; {tot['flown']:.0f} s flown.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    import argparse
    import json

    p = argparse.ArgumentParser(prog="gcs faults", description="sum fault-campaign summaries (gcs sitl --faults "
                                                                "--json) into one Markdown table")
    p.add_argument("summaries", nargs="+", help="JSON summaries written by gcs sitl --lockstep --faults")
    a = p.parse_args(argv)
    summaries = []
    for x in a.summaries:
        try:
            s = json.loads(Path(x).read_text())
        except (OSError, ValueError) as e:
            p.error(f"{x}: cannot read a JSON summary ({e})")
        if not isinstance(s, dict) or s.get("mode") != "lockstep-faults":
            p.error(f"{x}: not a fault-campaign summary (write one with gcs sitl --lockstep --faults ... --json)")
        summaries.append(s)
    print(combined_table(summaries))
    return 0
