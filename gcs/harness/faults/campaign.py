"""The fault campaign's flight: the lockstep loop with faults, its truth checks and its summary.

One :class:`Campaign` is a lockstep flight (``gcs.harness.lockstep.LockstepFlight``) with an
impaired wire on each endpoint, a :class:`~gcs.harness.faults.director.Director` that injects the
profile's faults one at a time, a :class:`~gcs.harness.faults.watch.Watch` per injection, and the
truth checks: departures from the flight volume, hard touch-downs, hits, and the throws each
fault cost.
"""

from __future__ import annotations

import secrets
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

from gcs.config import config_to_mapping, config_with
from gcs.harness.faults.autopilots import view_of
from gcs.harness.faults.director import PHASE_WAIT_MAX_S, Director, Planned
from gcs.harness.faults.judge import NEEDS_COUNTERS
from gcs.harness.faults.records import FLYING_MODES, PREFLIGHT, Injection, Snapshot
from gcs.harness.faults.watch import Watch
from gcs.harness.faults.wires import Wires, counters_of
from gcs.harness.lockstep import MAVLINK_DOWN, MAVLINK_UP, MOCAP_DOWN, MOCAP_UP, LockstepFlight
from gcs.harness.tally import result_dict
from gcs.loop import percentiles
from gcs.mission.controller import Controller, Mode
from sim_bridge import faults as F
from sim_bridge import impair
from sim_bridge.config import SitlConfig

AFTERMATH_S = 3.0
"""A departure that begins with no fault open, within this [s] of the last observation's close, is that
fault's: an observation closes once the flight has been back to normal for the profile's settle_s, and a
vehicle handed back in a bad state can leave the volume after that (PX4, a 1 s uplink loss: the
re-take-off left it 0.6 s after the close)."""


def _scrubbed(mapping: dict) -> dict:
    """The config for the summary, without key file paths (the key's whereabouts are nobody's business)."""
    out = {}
    for k, v in mapping.items():
        out[k] = _scrubbed(v) if isinstance(v, dict) else ("(set)" if k == "signing_key_file" and v else v)
    return out


def _new_since(items, last) -> list:
    """Items of a sequence after ``last`` (by identity; all of them if ``last`` is gone or None)."""
    out = []
    for x in reversed(items):
        if x is last:
            break
        out.append(x)
    out.reverse()
    return out


class Campaign:
    """The lockstep loop with faults: world, GCS loop, director, watches, truth checks."""

    def __init__(self, cfg: SitlConfig, profile: F.FaultProfile, profile_name: str, throws: int, seed: int,
                 log_path: str | None = None, quiet: bool = True) -> None:
        self.cfg, self.profile, self.profile_name = cfg, profile, profile_name
        self.throws, self.seed, self.quiet = throws, seed, quiet
        ss = np.random.SeedSequence([seed, 0xFA17])
        r_dir, r_md, r_mu, r_vd, r_vu = (np.random.default_rng(x) for x in ss.spawn(5))
        if cfg.sim.mocap.transport != "unicast":
            raise ValueError("the fault campaign impairs the unicast NatNet path: set sim.mocap.transport: unicast")
        rngs = {MOCAP_DOWN: r_md, MOCAP_UP: r_mu, MAVLINK_DOWN: r_vd, MAVLINK_UP: r_vu}
        self.flight: LockstepFlight | None = None
        impaired: dict[str, impair.ImpairedTransport] = {}

        def wrap(name: str, transport) -> impair.ImpairedTransport:
            impaired[name] = impair.ImpairedTransport(transport, self._world_time, rngs[name], name)
            return impaired[name]

        self.flight = LockstepFlight(cfg, throws, seed, controller_throws=0, wrap=wrap, log_path=log_path)
        self.world, self.loop = self.flight.world, self.flight.loop
        self.wires = Wires(impaired[MOCAP_DOWN], impaired[MOCAP_UP], impaired[MAVLINK_DOWN], impaired[MAVLINK_UP])
        self.director = Director(profile, cfg, self.wires, r_dir, self.world, network=self.flight.net)
        self.autopilot = view_of(cfg)
        """What the truth checks read of the simulated autopilot, whichever it is."""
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
        self._heartbeats_at_close = 0
        """The controller's count of vehicle heartbeats when the last observation closed: the next fault
        starts only after one more arrived (see :meth:`_links_settled`)."""
        self._prev_mode = Mode.WAIT
        self._from_ground = False
        self._lo = np.asarray(cfg.arena.volume_min_m) - profile.volume_margin_m
        self._hi = np.asarray(cfg.arena.volume_max_m) + profile.volume_margin_m
        self.t = 0.0
        self.t0_wall = time.monotonic()

    def _world_time(self) -> float:
        """The wires' clock: the world's (0 while the flight is being built)."""
        return self.flight.world.t_s if self.flight is not None else 0.0

    # ------------------------------------------------------------------ bookkeeping

    def _on_result(self, r) -> None:
        d = result_dict(r)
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
        view = self.autopilot
        flies, ap_landing = view.flies_setpoints(ap), view.landing(ap)
        landing = (s.on_floor or not ap.armed or booting or ap_landing
                   or mode in PREFLIGHT or mode in (Mode.LAND, Mode.DONE, Mode.FAILSAFE)
                   or (mode is Mode.TAKEOFF and self._from_ground))
        departed = out_h or (below and not landing)
        normal = (mode in FLYING_MODES and ap.armed and flies and not booting)
        return Snapshot(t, mode, new_tr, new_ev, new_tx, ap.armed, view.mode_name(ap), flies, ap_landing,
                        view.land_mode(ap), booting, p.copy(), s.on_floor, departed, normal)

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
        """Step the world to t one physics step at a time: touch-downs (and what the open fault's
        kind watches per step) are seen at the step they happen."""
        w = self.world
        inj = self.watch.inj if self.watch is not None else None
        probe = inj is not None and self.watch.kind.watches_steps and inj.end_s is None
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
                self.watch.kind.on_step(self.watch, w)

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
            self.loop.tick(t + d.stage.clock_offset_s)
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
                if inj is None:
                    inj = self._aftermath_of(t)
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

    def _aftermath_of(self, t: float) -> Injection | None:
        """The fault whose observation closed within AFTERMATH_S before t (no other opened since), judged
        again as not met: the departure beginning at t is its doing (None: no such fault)."""
        last = self.injections[-1] if self.injections else None
        if last is None or last.closed_s is None or t - last.closed_s > AFTERMATH_S:
            return None
        last.departed = True
        last.not_met(f"LEFT THE FLIGHT VOLUME {t - last.closed_s:.2f} s after its observation closed")
        return last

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
            watch.on_tick(snap, counters)
            if inj.end_s is None:
                self._maybe_stop(inj, watch, t)
            if watch.ready_to_close(t):
                watch.close(t)
                self.watch = None
                d.quiet_until = t + float(d.rng.uniform(*self.profile.gap_s))
                self._heartbeats_at_close = self.loop.link.state.heartbeats
            return
        if inject:
            if t < d.quiet_until:
                return
            on_ground = snap.on_floor and snap.mode in PREFLIGHT + (Mode.DONE, Mode.LAND)
            if d.planned is None or t - d.planned.since_s > PHASE_WAIT_MAX_S:
                d.plan(t, on_ground)
        if d.due(t) and self._links_settled():
            base = counters_of(self.loop, w, self.wires)
            inj = d.start(t, len(self.injections))
            self.injections.append(inj)
            self.watch = Watch(inj, self.cfg, self.profile, base, snap)

    def _links_settled(self) -> bool:
        """A vehicle heartbeat arrived since the last observation closed. An observation may close while
        the last heartbeat is still one period old (a downlink fault lost one near its end); a 1 s loss
        started then would outlast the 3 s heartbeat timeout and be judged for a failsafe the previous
        fault half caused. Both paths (the director's and :meth:`inject`) wait for it."""
        return self.loop.link.state.heartbeats > self._heartbeats_at_close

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
        """Close the flight: its log and every endpoint."""
        self.director.stage.close()
        self.flight.close()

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
                                         stated_reaction=self.autopilot.stated(f.reaction(inj.direction,
                                                                                          self.director.signed)),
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
            mode="lockstep-faults", profile=self.profile_name, seed=self.seed, autopilot=self.cfg.sim.autopilot.kind,
            throws=len(res),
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
        camp = Campaign(cfg, profile, profile_name, throws, seed, log_path=log_path, quiet=quiet)
        try:
            camp.run(timeout_s)
        finally:
            camp.close()
        summary = camp.summary()
    if profile.signing:  # the key file is gone with the temporary directory; its path means nothing
        summary["rules"]["signing_key"] = "a fresh random key for this run"
    return summary
