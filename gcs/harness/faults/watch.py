"""The watch of one injection: what happened tick by tick, and when the observation may close.

It notes what any reaction may be judged by (controller transitions and events, the simulated
autopilot's mode and replies, the true vehicle state, the receivers' counters); the fault's
kind judges it when it closes (``kinds.FaultKind.judge``).
"""

from __future__ import annotations

from gcs.harness.faults.autopilots import view_of
from gcs.harness.faults.judge import COUNTING
from gcs.harness.faults.kinds import KINDS
from gcs.harness.faults.records import FLYING_MODES, Injection, Snapshot
from gcs.mission.controller import Mode
from sim_bridge import faults as F
from sim_bridge.config import SitlConfig


class Watch:
    """Follows one injection tick by tick and decides, when it closes, whether its stated reaction was seen."""

    def __init__(self, inj: Injection, cfg: SitlConfig, profile: F.FaultProfile, base: dict[str, int],
                 snap: Snapshot) -> None:
        self.inj = inj
        self.kind = KINDS[inj.fault]
        self.cfg = cfg
        self.autopilot = view_of(cfg)
        """What the judges read of the simulated autopilot (PX4's or ArduPilot's reactions)."""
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
        self.spoof_seen: object = None
        """The last spoofed setpoint the autopilot was seen to hold (counted once)."""
        self.renumbered_at: float | None = None
        self.commands_refused = 0
        self.denied_at: float | None = None
        """When the vehicle refused the spoofed command (its COMMAND_ACK, read by the kind)."""

    # ------------------------------------------------------------------ per tick

    def on_tick(self, s: Snapshot, counters: dict[str, int] | None) -> None:
        inj, p = self.inj, self.prev
        self.kind.on_tick(self, counters, s.t)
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
        if p.ap_flies_setpoints and not s.ap_flies_setpoints and p.ap_armed:
            if self.vehicle_failsafe_at is None:
                self.vehicle_failsafe_at = s.t
            self.adverse.append((s.t, self._left_setpoints_text(p, s)))
        if s.ap_land_mode and self.land_mode_at is None:
            self.land_mode_at = s.t
        if p.ap_armed and not s.ap_armed:
            self.adverse.append((s.t, "vehicle disarmed"))
        if self.vehicle_failsafe_at is not None and self.retaken_at is None and s.ap_flies_setpoints \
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

    def _left_setpoints_text(self, p: Snapshot, s: Snapshot) -> str:
        """What the vehicle did when it stopped flying our setpoints: left their mode, or (ArduPilot's
        guided timeout) stayed in it on a reaction of its own."""
        if s.ap_mode != p.ap_mode:
            return f"vehicle left {p.ap_mode} for {s.ap_mode}"
        return f"vehicle stopped flying our setpoints in {s.ap_mode} (its own uplink-loss reaction)"

    def _counted_enough(self, c: dict[str, int]) -> bool:
        if self.inj.reaction not in COUNTING:
            return False
        if self.inj.end_s is None:
            return False
        names, need = self.kind.expected_count(self.inj)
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
        if t < inj.end_s + self._grace():
            return False
        if settled:
            return True
        return t - inj.end_s >= self.profile.observe_s

    def _grace(self) -> float:
        """How long after its end a fault may still cause something: the timeout of the link it hit
        (mocap: the stale track; MAVLink: the autopilot's uplink-loss timeout), plus two ticks."""
        link = F.CATALOGUE[self.inj.fault].link
        timeout = {"mocap": self.stale_s(), "mavlink": self.autopilot.uplink_timeout_s(self.cfg)}.get(link, 0.0)
        return timeout + 2 * self.tick_s

    def stale_s(self) -> float:
        """How long the controller flies on without a vehicle track before its FAILSAFE: in the air
        natnet.prediction_bridge_s (a gap is flown on prediction), else natnet.stale_timeout_s."""
        n = self.cfg.natnet
        return n.airborne_stale_s if self.inj.phase in F.FLYING else n.stale_timeout_s

    def close(self, t: float) -> None:
        """Judge the injection (its kind's judgement) and close the observation at t."""
        inj = self.inj
        inj.closed_s = t
        v = self.kind.judge(self)
        inj.met, inj.seen, inj.time_to_react_s = v.met, v.seen, v.time_to_react_s
        if inj.departed:
            inj.not_met("LEFT THE FLIGHT VOLUME")
        if inj.hard_touchdown:
            inj.not_met("HARD TOUCH-DOWN")

    def adverse_text(self) -> str:
        return "; ".join(f"{w} at +{t - self.inj.start_s:.3f} s" for t, w in self.adverse[:3])

    def back_to_normal(self) -> tuple[bool, str]:
        if self.normal_since is not None and self.normal_after_end is not None:
            return True, f"flying normally again {self.normal_after_end - self.inj.end_s:.2f} s after the end"
        return False, "did not get back to normal flight within the observation"
