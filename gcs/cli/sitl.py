"""`gcs sitl`: fly N throws against the simulator, over loopback sockets or in lockstep.

Real time (default): starts ``sim-bridge`` as a separate process on free
loopback ports, connects to it over UDP (NatNet + MAVLink) exactly as
``gcs fly`` would, and flies until the simulator has reported N throws.
``--lockstep``: the same controller and simulator in one process on a
virtual clock over an in-memory network, as fast as the CPU allows.
Hits are counted by the simulator from true states, never by the controller.
Each throw is also checked for truth feasibility: from the true ball and
vehicle state TRUTH_REACTION_S after release (``sim_bridge.world``), does the
product's interception-time scan find a flyable plan within the full vehicle
limits and the planning volume (:class:`TruthCheck`)? That separates throws no
controller could take from throws ours did not.
Memory does not grow with the number of throws: the summary aggregates every
throw and lists the latest RESULTS_KEPT of them.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import logging
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from gcs.config import DEFAULT_CONFIG_PATH, ConfigError, config_to_mapping, config_with, config_with_settings
from gcs.io.natnet_client import NatNetClient, client_config_from
from gcs.io.signing import SigningKeyError, SigningMismatchError
from gcs.io.transport import MemoryNetwork, free_udp_port
from gcs.loop import FlightLoop, frozen_heap, percentiles, run_realtime
from gcs.mission.controller import Controller, Mode, TickOutput
from gcs.mission.timing import candidate_times, choose_interception_time
from gcs.planning import VehicleLimits, Volume, warm_up
from gcs.streaming_stats import QuantileSketch, RecentLog
from sim_bridge.ball import BallParams, propagate
from sim_bridge.config import SitlConfig, load_sitl_config
from sim_bridge.world import TRUTH_REACTION_S


HOVER_SETTLE_S = 1.0  # hover RMS counts samples once the linear hover law has held this long
RESULTS_KEPT = 1000  # per-throw results listed in the summary (the latest); the aggregates count all


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="YAML config (default: configs/default.yaml)")
    p.add_argument("--profile", help="a named profile: configs/NAME.yaml (instead of --config)")
    p.add_argument("--throws", type=int, default=5, help="number of throws to fly (default 5)")
    p.add_argument("--seed", type=int, default=None, help="thrower seed (default: config sim.thrower.seed)")
    p.add_argument("--json", dest="json_out", help="write the JSON summary here")
    p.add_argument("--plot", help="write a plot of the first attempted throw here (PNG; needs matplotlib)")
    p.add_argument("--log", help="write the per-tick flight log (JSON lines) here")
    p.add_argument("--lockstep", action="store_true", help="one process, virtual clock, as fast as possible")
    p.add_argument("--timeout", type=float, default=None,
                   help="give up after this many seconds of flight time (default: 30 + 15 per throw)")
    p.add_argument("--quiet", action="store_true", help="no per-throw lines")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="with --lockstep: override a config field (repeatable), e.g. --set mission.finish=arrive_hold")
    p.add_argument("--faults", metavar="PROFILE",
                   help="with --lockstep: inject the faults of this profile (configs/faults_*.yaml) and report "
                        "per fault whether its stated reaction was seen (no .tlog is written)")


def profile_path(name: str) -> Path:
    """configs/NAME.yaml (a named profile), with a clear error for a name that is not one."""
    path = DEFAULT_CONFIG_PATH.parent / f"{name}.yaml"
    if not path.is_file() or "/" in name or name.startswith("."):
        known = ", ".join(sorted(p.stem for p in DEFAULT_CONFIG_PATH.parent.glob("*.yaml")))
        raise SystemExit(f"gcs: no profile {name!r} (known: {known})")
    return path


def _check_args(a: argparse.Namespace) -> None:
    if a.throws < 1 or a.throws > 100000:
        raise SystemExit("gcs sitl: --throws must be between 1 and 100000")
    if a.seed is not None and not 0 <= a.seed < 2 ** 31:
        raise SystemExit("gcs sitl: --seed must be in [0, 2^31)")
    if a.timeout is not None and not (math.isfinite(a.timeout) and a.timeout > 0):
        raise SystemExit("gcs sitl: --timeout must be a positive number of seconds")
    if a.faults and not a.lockstep:
        raise SystemExit("gcs sitl: --faults needs --lockstep (faults are injected on the virtual clock)")




class TruthCheck:
    """Truth feasibility of a throw: the product's interception-time scan
    (``gcs.mission.timing.choose_interception_time``, the configured strategy) run
    once on the TRUE state at the reaction point the simulator records
    (``truth_*`` fields of its result, TRUTH_REACTION_S after release): the
    vehicle's true position, velocity and acceleration, candidates along the
    ball's true path (release drag, the world's RK4 at the physics step, from
    the recorded ball state), the full vehicle limits
    (``VehicleLimits.from_config(cfg.vehicle)``, no choice margin) and the
    planning volume (``Volume.from_config(cfg.arena).shrunk(arena.plan_margin_m)``,
    grown to hold the vehicle if it is outside). Candidate spacing, lead and
    floor height are the mission's. Feasible = a flyable plan exists.
    Called outside the controller's ticks (when a result comes in)."""

    def __init__(self, cfg: SitlConfig) -> None:
        self.cfg = cfg
        self.limits = VehicleLimits.from_config(cfg.vehicle)
        self.volume = Volume.from_config(cfg.arena).shrunk(cfg.arena.plan_margin_m)
        self.dt_s = 1.0 / cfg.sim.vehicle.physics_rate_hz
        self.offset = np.asarray(cfg.sim.vehicle.hit_offset_m, dtype=float)  # hit point from the body, level

    def __call__(self, r: dict) -> tuple[bool | None, str]:
        """(feasible, reason) for a result dict; (None, why) when the result carries no truth record."""
        if r.get("truth_time_s") is None or r.get("truth_ball_position_m") is None:
            return None, "no truth record (the throw ended before the reaction point)"
        cfg, mc = self.cfg, self.cfg.mission
        t0 = float(r["truth_time_s"])
        params = BallParams(cfg.vehicle.g_mps2, float(r["drag_per_m"]), cfg.sim.thrower.ball_radius_m)
        b0 = np.asarray(r["truth_ball_position_m"], dtype=float)
        v0 = np.asarray(r["truth_ball_velocity_mps"], dtype=float)
        dt = self.dt_s

        def predict(times: np.ndarray) -> np.ndarray:
            out = np.empty((len(times), 3))
            p, v, t = b0, v0, t0
            for i, ti in enumerate(np.asarray(times, dtype=float)):
                p, v = propagate(p, v, params, max(float(ti) - t, 0.0), dt)
                t = float(ti)
                out[i] = p
            return out - self.offset

        p = np.asarray(r["truth_vehicle_position_m"], dtype=float)
        v = np.asarray(r["truth_vehicle_velocity_mps"], dtype=float)
        a = np.asarray(r["truth_vehicle_acceleration_mps2"], dtype=float)
        times, pos = candidate_times(t0, predict, mc.floor_height_m, mc.candidate_step_s, mc.min_lead_time_s)
        if not len(times):
            return False, "no candidate time: the ball falls below the floor height first"
        choice = choose_interception_time(t0, p, v, a, times, pos, self.limits, self.volume.grown_to(p),
                                          mc.strategy)
        return choice.t_hat_s is not None, choice.reason


class _Campaign:
    """Pairs the simulator's per-throw results with the controller's throw records, counts them, keeps
    the body rates while intercepting (planned and commanded, against the limit), prints progress.

    Matching: in lockstep (one clock) a record belongs to the last throw released at or before the tick
    its scan started; in real time (two clocks) record k belongs to throw k. A throw is decided when
    the next result arrives (or at :meth:`finish`): by then every record of it exists, also one written
    after its own result. More than one record for a throw counts as extra detections.

    Bounded: results are kept for the latest RESULTS_KEPT throws, tick times and distances go into
    streaming quantiles (0.5 %); every count covers all throws."""

    def __init__(self, n: int, quiet: bool, records: Callable[[int], list] | None = None,
                 by_time: bool = True, omega_max_radps: float = math.inf,
                 truth: Callable[[dict], tuple[bool | None, str]] | None = None) -> None:
        self.n = n
        self.truth = truth  # TruthCheck (None: not checked)
        self.truth_feasible = self.hits_among_truth_feasible = 0
        self.truth_feasible_not_attempted = self.truth_feasible_refused_first_look = self.truth_unknown = 0
        self.truth_feasible_lost_to_first_look = 0  # not attempted, refused at its only judgement
        self.quiet = quiet
        self.records = records  # Controller.throw_records_after: (the records after the first k, total made)
        self.by_time = by_time
        self._taken = 0  # records the controller has made so far (read up to here)
        self._ahead: list = []  # records read but not yet matched to a result
        self._pending: dict | None = None  # the latest result, decided when the next one comes (or at finish)
        self.received = 0  # results received (results.total lags by the one pending)
        self.stray_detections = 0  # lockstep: records before the first release
        self.results: RecentLog = RecentLog(RESULTS_KEPT)
        """The latest results, each with its "decision"; results.total counts every throw."""
        self.decisions: collections.Counter = collections.Counter()
        self.hits = self.attempted = self.hits_among_attempted = 0
        self.feasible = self.feasible_not_attempted = self.extra_detections = 0
        self.closest_m = QuantileSketch()
        self.closest_attempted_m = QuantileSketch()
        self.entry_m = QuantileSketch()
        self.t0 = time.monotonic()
        # ticks that ran a step of an interception-time scan, and their peer: interception ticks without one;
        # "controller" is the controller's tick as the loop times it (wall), "loop" the whole loop tick
        # (lockstep only: wall and thread CPU time)
        self.ticks: dict[str, QuantileSketch] = {k: QuantileSketch() for k in (
            "scan_controller", "scan_loop", "scan_loop_cpu", "intercept_controller", "intercept_loop",
            "intercept_loop_cpu")}
        self.tick_max_ms: dict[str, float] = {}
        self.omega_max = omega_max_radps
        self.rates = dict(intercept_ticks=0, planned_over_ticks=0, flown_over_limit_ticks=0, best_effort_ticks=0,
                          planned_max_radps=0.0, commanded_max_radps=0.0, commanded_over_ticks=0, arrival_ticks=0)

    def _note_rates(self, out: TickOutput) -> None:
        """On interception ticks: the flown plan's peak rate up to t_hat and the roll/pitch rate
        commanded (plan plus attitude feedback, after the controller's clamp)."""
        if out.mode is not Mode.INTERCEPT or out.plan is None:
            return
        r = self.rates
        r["intercept_ticks"] += 1
        planned = float(out.plan.max_body_rate)
        commanded = math.hypot(out.body_rates_flu_radps[0], out.body_rates_flu_radps[1])
        r["planned_over_ticks"] += planned > self.omega_max + 1e-9
        r["commanded_over_ticks"] += commanded > self.omega_max + 1e-9
        r["flown_over_limit_ticks"] += "flying over the rate limit" in out.event
        r["best_effort_ticks"] += "best effort" in out.event
        r["arrival_ticks"] += out.finish not in ("", "pass_through")  # flown on the mission.finish arrival
        r["planned_max_radps"] = max(r["planned_max_radps"], planned)
        r["commanded_max_radps"] = max(r["commanded_max_radps"], commanded)

    def rate_summary(self) -> dict:
        r = dict(self.rates, omega_max_radps=self.omega_max)
        n = max(r["intercept_ticks"], 1)
        for k in ("planned_over", "commanded_over", "best_effort", "flown_over_limit", "arrival"):
            r[k + "_fraction"] = r[k + "_ticks"] / n
        return r

    def note_tick(self, out, controller_ms: float | None, loop_ms: float | None = None,
                  loop_cpu_ms: float | None = None) -> None:
        self._note_rates(out)
        kind = "scan" if out.scan_step else ("intercept" if out.mode is Mode.INTERCEPT else None)
        if kind is None or controller_ms is None:
            return
        for part, x in (("controller", controller_ms), ("loop", loop_ms), ("loop_cpu", loop_cpu_ms)):
            if x is not None:
                key = f"{kind}_{part}"
                self.ticks[key].append(x)
                self.tick_max_ms[key] = max(self.tick_max_ms.get(key, x), x)

    def _pull(self) -> None:
        """Read the controller's new records (as soon as a result comes: its log is bounded)."""
        if self.records is not None:
            new, self._taken = self.records(self._taken)
            self._ahead.extend(new)

    def _records_for(self, r: dict, next_release_s: float | None) -> list:
        self._pull()
        if not self.by_time:
            return [self._ahead.pop(0)] if self._ahead else []
        rel = r["release_time_s"]
        mine = [x for x in self._ahead if x.detected_s >= rel and (next_release_s is None or x.detected_s < next_release_s)]
        self.stray_detections += sum(1 for x in self._ahead if x.detected_s < rel)  # before the first release
        self._ahead = [x for x in self._ahead if next_release_s is not None and x.detected_s >= next_release_s]
        return mine

    @staticmethod
    def decision(recs: list) -> str:
        if not recs:
            return "not detected"
        return "accepted" if any(x.decision == "accepted" for x in recs) else recs[0].decision

    def add(self, r: dict) -> None:
        """A simulator result. The throw before it is decided now: all of its records exist by the
        time the next result comes (a scan still running when its ball landed writes "lost" a tick
        after the result)."""
        self.received += 1
        self._pull()
        if self._pending is not None:
            self._decide(self._pending, r["release_time_s"])
        self._pending = r

    def finish(self) -> None:
        """Decide the last throw (at the end of the run, every record is in)."""
        if self._pending is not None:
            self._decide(self._pending, None)
            self._pending = None

    def _decide(self, r: dict, next_release_s: float | None) -> None:
        recs = self._records_for(r, next_release_s)
        dec = self.decision(recs)
        tf, why = self.truth(r) if self.truth is not None else (None, "not checked")
        # every field of every controller record of this throw, whatever fields ThrowRecord has
        r = dict(r, decision=dec, truth_feasible=tf, truth_reason=why,
                 records=[dataclasses.asdict(x) for x in recs])
        if tf is None:
            self.truth_unknown += 1
        elif tf:
            self.truth_feasible += 1
            self.hits_among_truth_feasible += bool(r["hit"])
            self.truth_feasible_not_attempted += dec != "accepted"
            # refused at the first look: a record that was judged again, or refused at its one judgement
            first_refused = bool(recs) and (recs[0].judgements > 1 or recs[0].decision == "refused")
            self.truth_feasible_refused_first_look += first_refused
            self.truth_feasible_lost_to_first_look += (dec != "accepted" and bool(recs) and recs[0].judgements == 1
                                                       and recs[0].decision == "refused")
        self.results.append(r)
        self.decisions[dec] += 1
        self.extra_detections += max(0, len(recs) - 1)
        feasible = any(x.feasible for x in recs)
        self.feasible += feasible
        self.feasible_not_attempted += feasible and dec != "accepted"
        self.hits += bool(r["hit"])
        self.attempted += dec == "accepted"
        self.hits_among_attempted += dec == "accepted" and bool(r["hit"])
        self.closest_m.append(r["distance_m"])
        if dec == "accepted":
            self.closest_attempted_m.append(r["distance_m"])
        if r.get("entry_distance_m") is not None:
            self.entry_m.append(r["entry_distance_m"])
        if not self.quiet:
            k = self.results.total
            dist = f"closest {r['distance_m'] * 100:5.1f} cm"
            if r.get("entry_distance_m") is not None:
                dist += f" (entered {r['entry_distance_m'] * 100:.1f} cm)"
            truth = {True: "truth feasible", False: "truth infeasible", None: "truth unknown"}[tf]
            print(f"throw {k:4d}/{self.n}: {'HIT ' if r['hit'] else 'miss'} {dist}  "
                  f"({dec}, {truth}; drag {r['drag_per_m']:.3f} 1/m)   hits so far {self.hits}/{k}  "
                  f"[{time.monotonic() - self.t0:.0f} s]", flush=True)

    def tick_stats(self, key: str) -> dict:
        s = self.ticks[key]
        return dict(n=s.count, **s.percentiles((50, 90, 99)), max=self.tick_max_ms.get(key))


def _summary(camp: _Campaign, loop: FlightLoop, cfg: SitlConfig, mode: str, seed: int,
             hover_err: QuantileSketch) -> dict:
    camp.finish()
    res = list(camp.results)
    n = camp.results.total
    att = camp.attempted
    dist = [r["distance_m"] for r in res]
    exact = not camp.results.dropped  # exact percentiles while every throw is kept, else streaming (0.5 %)
    att_dist = [r["distance_m"] for r in res if r["decision"] == "accepted"]
    recs = loop.controller.throw_records
    ends: collections.Counter = collections.Counter(rec.ended or "(not ended)" for rec in recs)
    pct = (50, 90, 99)
    return dict(
        mode=mode, seed=seed, throws=n,
        detected=n - camp.decisions["not detected"], not_detected=camp.decisions["not detected"],
        feasible_at_detection=camp.feasible, attempted=att, feasible_not_attempted=camp.feasible_not_attempted,
        refused=camp.decisions["refused"], lost_during_scan=camp.decisions["lost"],
        extra_detections=camp.extra_detections, stray_detections=camp.stray_detections,
        attempted_fraction=(att / n) if n else None,
        truth_feasible=camp.truth_feasible, hits_among_truth_feasible=camp.hits_among_truth_feasible,
        truth_feasible_not_attempted=camp.truth_feasible_not_attempted,
        truth_feasible_refused_first_look=camp.truth_feasible_refused_first_look,
        truth_feasible_lost_to_first_look=camp.truth_feasible_lost_to_first_look,
        truth_unknown=camp.truth_unknown, truth_reaction_s=TRUTH_REACTION_S,
        hits=camp.hits, hits_among_attempted=camp.hits_among_attempted,
        hit_rate_among_attempted=(camp.hits_among_attempted / att) if att else None,
        closest_approach_m=dict(values=dist, **(percentiles(dist, pct) if exact else camp.closest_m.percentiles(pct))),
        closest_approach_attempted_m=(percentiles(att_dist, pct) if exact
                                      else camp.closest_attempted_m.percentiles(pct)),
        entry_distance_m=camp.entry_m.percentiles((50,)),
        detection_tick_ms=camp.tick_stats("scan_controller"),
        intercept_tick_ms=camp.tick_stats("intercept_controller"),
        detection_loop_tick_ms=camp.tick_stats("scan_loop"),
        detection_loop_tick_cpu_ms=camp.tick_stats("scan_loop_cpu"),
        intercept_loop_tick_ms=camp.tick_stats("intercept_loop"),
        intercept_loop_tick_cpu_ms=camp.tick_stats("intercept_loop_cpu"),
        tick_latency_ms=dict(percentiles(loop.stats.latency_ms), clock=loop.stats.latency_clock or None),
        replan_ms=percentiles(loop.stats.replan_ms),
        hover_rms_m=hover_err.rms,
        hover_samples=hover_err.count,
        hit_radius_m=cfg.sim.thrower.hit_radius_m,
        strategy=cfg.mission.strategy,
        thrower=config_to_mapping(cfg.sim.thrower),
        mocap=config_to_mapping(cfg.sim.mocap),
        decisions=[r["decision"] for r in res],
        truth_feasible_per_throw=[r.get("truth_feasible") for r in res],
        throw_ends=dict(ends),
        results=res, results_kept=len(res),
        throw_records=[dataclasses.asdict(r) for r in recs[-RESULTS_KEPT:]],
        signing=_signing_summary(loop.link),
        loop=dict(ticks=loop.stats.ticks, frames=loop.stats.frames, late_ticks=loop.stats.late_ticks,
                  skipped_ticks=loop.stats.skipped_ticks, send_errors=loop.stats.send_errors,
                  frames_coalesced=loop.stats.frames_coalesced, mocap_timeouts=loop.stats.mocap_timeouts,
                  tick_source=cfg.controller.tick_source, command_first=cfg.controller.command_first,
                  answered_on_arrival=loop.stats.answered_on_arrival, off_rhythm=loop.stats.off_rhythm,
                  command_law_mismatches=loop.controller.law_mismatches,
                  rejected_vehicle_poses=loop.stats.rejected_vehicle_poses,
                  invalid_tracking=loop.stats.invalid_tracking, frames_by_arrival=loop.stats.frames_by_arrival,
                  frame_clock_resets=loop.stats.frame_clock_resets,
                  ball_source_silent_max_s=loop.stats.ball_source_silent_s),
        ball_source=cfg.natnet.ball_source,
        marker_tracker=None if loop.markers is None else loop.markers.counters(),
        ball_estimator=dict(tracks=loop.ball.tracks, expired=loop.ball.expired, outliers=loop.ball.outliers),
        controller=loop.controller.stats,
        body_rates=camp.rate_summary(),
        events=[dict(t=t, event=e) for t, e in loop.stats.events], events_total=loop.stats.events.total,
        transitions=[dict(t=t, source=a, target=b, reason=r) for t, a, b, r in loop.controller.transitions],
    )


def _signing_summary(link, vehicle_link=None) -> dict | None:
    """Signing counters (never the key) of the GCS link and, in lockstep, of the simulated vehicle."""
    if link.signing is None and (vehicle_link is None or vehicle_link.signing is None):
        return None
    out = {}
    for name, s in (("gcs", link.signing), ("vehicle", vehicle_link.signing if vehicle_link else None)):
        if s is not None:
            out[name] = dict(dataclasses.asdict(s.counters), rejected=s.counters.rejected)
    return out


def _open_flight_log(path: str | None, cfg: SitlConfig):
    if not path:
        return None
    from gcs.log import FlightLogWriter
    return FlightLogWriter.from_config(path, cfg.log)


TickHook = Callable[[float, float, float, FlightLoop, object], None]
"""on_tick(t [s, virtual], tick wall time [s], tick CPU time of this thread [s], loop, world) after every
lockstep tick (benchmarks)."""


def run_lockstep(cfg: SitlConfig, throws: int, seed: int, timeout_s: float, log_path: str | None,
                 quiet: bool, on_tick: TickHook | None = None) -> dict:
    """Controller and simulator in one process on a virtual clock.

    Raises SigningMismatchError when signing keeps the vehicle from being heard or obeyed before it is armed."""
    from gcs.io.mavlink import MavlinkLink
    from gcs.log import TlogWriter, new_log_path
    from sim_bridge.vehicle_link import parse_address
    from sim_bridge.world import World

    net = MemoryNetwork()
    world = World(cfg, network=net, max_throws=throws, seed=seed, results_file="")
    gcs_addr = parse_address(cfg.sim.link.gcs_address)
    link = MavlinkLink.from_config(cfg, transport=net.endpoint(gcs_addr), owns_transport=True)  # key errors first
    link.tlog = tlog = TlogWriter(new_log_path(cfg.mavlink.tlog_dir, ".tlog", prefix="sitl-lockstep"))
    natnet = NatNetClient(client_config_from(cfg.natnet, server_host=cfg.sim.mocap.server_ip,
                                             command_port=world.mocap_address[1]),
                          transport=net.endpoint(("127.0.0.1", 0)), open_multicast=lambda g, p, i: net.join(g, p))
    flight_log = _open_flight_log(log_path, cfg)
    loop = FlightLoop(cfg, natnet, link, Controller(cfg, throws=throws), flight_log=flight_log)
    camp = _Campaign(throws, quiet, loop.controller.throw_records_after, by_time=True,
                     omega_max_radps=cfg.vehicle.body_rate_max_radps, truth=TruthCheck(cfg))
    world.on_result = lambda r: camp.add(_result_dict(r))
    hover_err = QuantileSketch()
    dt = 1.0 / cfg.controller.rate_hz
    t = 0.0
    hp = np.asarray(cfg.arena.hover_point_m)
    steady_since = None
    # the heap frozen as the real-time loop flies (run_realtime): the tick figures are the product's
    with frozen_heap():
        try:
            while t < timeout_s:
                t += dt
                world.step_until(t)
                w0, c0 = time.perf_counter(), time.thread_time()
                out = loop.tick(t)
                if on_tick is not None:
                    on_tick(t, time.perf_counter() - w0, time.thread_time() - c0, loop, world)
                camp.note_tick(out, loop.stats.replan_ms.last, (time.perf_counter() - w0) * 1e3,
                               (time.thread_time() - c0) * 1e3)
                problem = link.signing_problem(t)
                if problem is not None:
                    raise SigningMismatchError(problem)
                steady = out.mode is Mode.HOVER and "linear" in out.reason and world.phase == "idle"
                steady_since = (steady_since if steady_since is not None else t) if steady else None
                if steady and t - steady_since >= HOVER_SETTLE_S:
                    # steady hover error from true states: between throws, once the hover law has held for 1 s
                    hover_err.append(float(np.linalg.norm(world.vehicle.position_m - hp)))
                if camp.received >= throws:
                    break
        finally:
            if flight_log is not None:
                flight_log.close()
            link.close()
            tlog.close()
            natnet.close()
            world.close()
    summary = _summary(camp, loop, cfg, "lockstep", seed, hover_err)
    summary["signing"] = _signing_summary(link, world.link)
    summary["sim"] = dict(ball_occlusions=world.ball_occlusions, ball_invalid_bursts=world.ball_invalid_bursts,
                          mocap_frames=world.mocap_frames_captured, mocap_frames_dropped=world.mocap_frames_dropped,
                          mocap_stalls=world.mocap_stalls, mocap_frames_stalled=world.mocap_frames_stalled,
                          ghosts=world.ghosts_made, ball_as=cfg.sim.mocap.ball_as)
    return summary


class _ResultsReader:
    """Reads the simulator's JSON-lines results file as it grows (the hits are the simulator's word).

    Only the bytes added since the last read are read; a line still being written waits for its end."""

    def __init__(self, path: str, camp: _Campaign) -> None:
        self.path, self.camp, self.offset = path, camp, 0

    def read(self) -> None:
        try:
            with open(self.path, "rb") as fh:
                fh.seek(self.offset)
                new = fh.read()
        except OSError:
            return
        end = new.rfind(b"\n") + 1
        self.offset += end
        for line in new[:end].splitlines():
            if line.strip():
                self.camp.add(json.loads(line))


def _result_dict(r) -> dict:
    d = dataclasses.asdict(r) if dataclasses.is_dataclass(r) else dict(r)
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}



def run_realtime_sitl(cfg: SitlConfig, config_path: str | None, throws: int, seed: int, timeout_s: float,
                      log_path: str | None, quiet: bool) -> dict:
    """Start sim-bridge in its own process on free loopback ports and fly against it over UDP."""
    from gcs.io.mavlink import MavlinkLink
    from gcs.log import TlogWriter, new_log_path

    mav_port = free_udp_port()
    mocap_port = free_udp_port()
    data_port = free_udp_port()  # multicast: the group's port, free on this host
    tmp = tempfile.mkdtemp(prefix="gcs-sitl-")
    results_path = os.path.join(tmp, "results.jsonl")
    cfg = config_with(cfg, sim__link__gcs_address=f"127.0.0.1:{mav_port}", sim__mocap__command_port=mocap_port,
                sim__thrower__seed=seed, natnet__command_port=mocap_port, natnet__server_ip="127.0.0.1",
                sim__mocap__data_port=data_port, natnet__data_port=data_port,
                natnet__multicast_group=cfg.sim.mocap.multicast_group,
                mavlink__url=f"udpin:127.0.0.1:{mav_port}", sim__link__results_file=results_path)
    sim_cfg_path = os.path.join(tmp, "sim.yaml")
    Path(sim_cfg_path).write_text(yaml.safe_dump(config_to_mapping(cfg)))
    cmd = [sys.executable, "-m", "sim_bridge", "--config", sim_cfg_path, "--throws", str(throws),
           "--duration", str(timeout_s + 10.0)]
    sim_log_path = os.path.join(tmp, "sim-bridge.log")
    with open(sim_log_path, "w") as sim_out:  # a file, not a pipe nobody reads: a long run cannot block on it
        sim = subprocess.Popen(cmd, stdout=sim_out, stderr=subprocess.STDOUT, text=True)
    link = natnet = tlog = None
    flight_log = _open_flight_log(log_path, cfg)
    camp: _Campaign | None = None
    problem: list[str | None] = [None]
    try:
        link = MavlinkLink.from_config(cfg)  # key errors before any file is made
        link.tlog = tlog = TlogWriter(new_log_path(cfg.mavlink.tlog_dir, ".tlog", prefix="sitl"))
        natnet = NatNetClient(client_config_from(cfg.natnet))
        loop = FlightLoop(cfg, natnet, link, Controller(cfg, throws=throws), flight_log=flight_log)
        camp = _Campaign(throws, quiet, loop.controller.throw_records_after, by_time=False,
                         omega_max_radps=cfg.vehicle.body_rate_max_radps, truth=TruthCheck(cfg))
        reader = _ResultsReader(results_path, camp)
        last_check = [0.0]

        def should_stop() -> bool:
            now = time.monotonic()
            if now - last_check[0] < 0.2:
                return False
            last_check[0] = now
            reader.read()
            problem[0] = link.signing_problem(now)
            return (camp.received >= throws or sim.poll() is not None or loop.controller.mode is Mode.DONE
                    or problem[0] is not None)

        run_realtime(loop, timeout_s, should_stop,
                     on_tick=lambda out: camp.note_tick(out, loop.stats.replan_ms.last))
        if problem[0] is not None:
            raise SigningMismatchError(problem[0])
        reader.read()
        summary = _summary(camp, loop, cfg, "realtime", seed, QuantileSketch())
        summary["sim_exit_code"] = sim.poll()
        summary["sim_log"] = sim_log_path
        if summary["sim_exit_code"] not in (None, 0):
            print(f"gcs sitl: sim-bridge exited with code {summary['sim_exit_code']}:\n"
                  + Path(sim_log_path).read_text()[-2000:], file=sys.stderr)
        return summary
    finally:
        if flight_log is not None:
            flight_log.close()
        if link is not None:
            link.close()
        if tlog is not None:
            tlog.close()
        if natnet is not None:
            natnet.close()
        if sim.poll() is None:
            sim.send_signal(signal.SIGINT)
            try:
                sim.wait(5.0)
            except subprocess.TimeoutExpired:
                sim.kill()
                sim.wait()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="gcs sitl", description=__doc__.splitlines()[0])
    add_arguments(p)
    a = p.parse_args(argv)
    _check_args(a)
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")  # e.g. the vehicle's rejections
    if a.profile and a.config:
        raise SystemExit("gcs sitl: --profile and --config are exclusive")
    profile = None
    try:
        config_path = str(profile_path(a.profile)) if a.profile else a.config
        if a.faults:
            from sim_bridge.faults import load_fault_profile, profile_config_path, resolve_profile
            a.faults = resolve_profile(a.faults)  # a shipped profile by name, from any folder
            profile = load_fault_profile(a.faults)
            named = profile_config_path(a.faults, profile)
            if config_path and named is not None:
                # said, not silent: the profile's stated reactions and times are for the flight config it names
                print(f"gcs sitl: warning: {config_path} replaces the flight config {named} that the fault profile "
                      f"{a.faults} names", file=sys.stderr)
            config_path = config_path or named
        cfg = load_sitl_config(config_path)
        if a.settings:
            if not a.lockstep:
                raise ConfigError("--set needs --lockstep (the real-time simulator reads the config file: put the "
                                  "setting there)")
            cfg = config_with_settings(cfg, a.settings)
    except ConfigError as exc:
        print(f"gcs sitl: {exc}", file=sys.stderr)
        return 2
    seed = cfg.sim.thrower.seed if a.seed is None else a.seed
    timeout = a.timeout if a.timeout is not None else 30.0 + 15.0 * a.throws
    print(f"gcs sitl: {warm_up()}", flush=True)  # compile the planner before anything flies, never in the loop
    t0 = time.monotonic()
    show: Callable[[dict], None] = _print_summary
    try:
        if profile is not None:
            from gcs.cli.fault_campaign import print_summary, run_fault_campaign
            show = print_summary
            timeout = a.timeout if a.timeout is not None else 60.0 + 30.0 * a.throws
            summary = run_fault_campaign(cfg, profile, Path(a.faults).stem, a.throws, seed, timeout, a.log, a.quiet)
        elif a.lockstep:
            summary = run_lockstep(cfg, a.throws, seed, timeout, a.log, a.quiet)
        else:
            summary = run_realtime_sitl(cfg, a.config, a.throws, seed, timeout, a.log, a.quiet)
    except (SigningKeyError, SigningMismatchError) as exc:
        print(f"gcs sitl: {exc}", file=sys.stderr)
        return 2
    summary["wall_time_s"] = time.monotonic() - t0
    show(summary)
    if a.json_out:
        write_json(Path(a.json_out), summary)
    if profile is not None:
        return 0 if summary["throws"] >= a.throws and not summary["crashes"]["software"] else 1
    if a.plot:
        if not a.log:
            print("gcs sitl: --plot needs --log to draw from; skipping the plot", file=sys.stderr)
        else:
            from gcs.cli.plot import plot_flight
            plot_flight(a.log, a.plot)
            print(f"plot written to {a.plot}")
    return 0 if summary["throws"] >= a.throws else 1


def write_json(path: Path, data: dict) -> None:
    """A summary as JSON (numpy numbers included), its folder made if needed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1, default=_json_default))


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _print_summary(s: dict) -> None:
    att = s["attempted"]
    rate = s["hit_rate_among_attempted"]
    dt = s["detection_tick_ms"]
    print(f"summary ({s['mode']}, seed {s['seed']}, {s['strategy']}): {s['throws']} throws, {s['detected']} detected, "
          f"{s['feasible_at_detection']} feasible at detection, {att} attempted "
          f"({100 * (s['attempted_fraction'] or 0):.0f}%), {s['hits']} hits; "
          f"hits among attempted {s['hits_among_attempted']}/{att}"
          + (f" = {100 * rate:.1f}%" if rate is not None else "")
          + f"; closest approach p50 {_fmt(s['closest_approach_attempted_m']['p50'], 100)} cm (attempted)"
          + f"; detection ticks (controller) p50/p99 {_fmt(dt['p50'])}/{_fmt(dt['p99'])} ms, interception ticks "
          + f"{_fmt(s['intercept_tick_ms']['p50'])}/{_fmt(s['intercept_tick_ms']['p99'])} ms"
          + f"; frame {_LATENCY_FROM.get(s['tick_latency_ms'].get('clock'), 'read')} to command sendto p50/p99 "
            f"{_fmt(s['tick_latency_ms']['p50'])}/{_fmt(s['tick_latency_ms']['p99'])} ms"
          + f" ({s['loop']['answered_on_arrival']} of {s['loop']['frames']} frames answered on arrival, "
            f"{s['loop']['off_rhythm']} off the frame rhythm, {s['loop']['frames_coalesced']} shared a tick)"
          + f"; replan p50/p99 {_fmt(s['replan_ms']['p50'])}/{_fmt(s['replan_ms']['p99'])} ms"
          + (f"; hover RMS {_fmt(s['hover_rms_m'], 1000)} mm" if s.get("hover_rms_m") is not None else ""))
    if "truth_feasible" in s:
        tf = s["truth_feasible"]
        print(f"truth ({s['truth_reaction_s']:.2f} s after release, true states, full limits): {tf} of "
              f"{s['throws']} throws feasible"
              + (f" ({s['truth_unknown']} unknown)" if s.get("truth_unknown") else "")
              + f"; hits among them {s['hits_among_truth_feasible']}/{tf}; not attempted "
              f"{s['truth_feasible_not_attempted']} (refused at the first look {s['truth_feasible_refused_first_look']}, "
              f"of them never judged again {s['truth_feasible_lost_to_first_look']})")
    b = s["body_rates"]
    print(f"body rates while intercepting (limit {b['omega_max_radps']:.1f} rad/s, {b['intercept_ticks']} ticks): "
          f"plan over the limit {100 * b['planned_over_fraction']:.1f}% (worst {b['planned_max_radps']:.2f}), "
          f"command over it {100 * b['commanded_over_fraction']:.1f}% (worst {b['commanded_max_radps']:.2f}); "
          f"best effort {100 * b['best_effort_fraction']:.1f}%; on an arrival (mission.finish) "
          f"{100 * b['arrival_fraction']:.1f}%")


_LATENCY_FROM = {"kernel arrival": "arrival (kernel timestamp)", "read": "read"}


def _fmt(x, scale: float = 1.0) -> str:
    return "n/a" if x is None else f"{x * scale:.2f}"
