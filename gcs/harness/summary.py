"""The JSON summary of a sitl run: the throws, the controller's and the loop's figures, signing."""

from __future__ import annotations

import collections
import dataclasses

from gcs.config import config_to_mapping
from gcs.loop import FlightLoop, percentiles
from gcs.streaming_stats import QuantileSketch
from gcs.harness.tally import RESULTS_KEPT, ThrowTally
from sim_bridge.config import SitlConfig
from sim_bridge.world import TRUTH_REACTION_S


def flight_summary(tally: ThrowTally, loop: FlightLoop, cfg: SitlConfig, mode: str, seed: int,
                   hover_err: QuantileSketch) -> dict:
    """The JSON summary of a sitl run (``gcs sitl --json``); decides the last throw first."""
    tally.finish()
    res = list(tally.results)
    n = tally.results.total
    att = tally.attempted
    dist = [r["distance_m"] for r in res]
    exact = not tally.results.dropped  # exact percentiles while every throw is kept, else streaming (0.5 %)
    att_dist = [r["distance_m"] for r in res if r["decision"] == "accepted"]
    recs = loop.controller.throw_records
    ends: collections.Counter = collections.Counter(rec.ended or "(not ended)" for rec in recs)
    pct = (50, 90, 99)
    return dict(
        mode=mode, seed=seed, throws=n,
        detected=n - tally.decisions["not detected"], not_detected=tally.decisions["not detected"],
        feasible_at_detection=tally.feasible, attempted=att, feasible_not_attempted=tally.feasible_not_attempted,
        refused=tally.decisions["refused"], lost_during_scan=tally.decisions["lost"],
        extra_detections=tally.extra_detections, stray_detections=tally.stray_detections,
        attempted_fraction=(att / n) if n else None,
        truth_feasible=tally.truth_feasible, hits_among_truth_feasible=tally.hits_among_truth_feasible,
        truth_feasible_not_attempted=tally.truth_feasible_not_attempted,
        truth_feasible_refused_first_look=tally.truth_feasible_refused_first_look,
        truth_feasible_lost_to_first_look=tally.truth_feasible_lost_to_first_look,
        truth_unknown=tally.truth_unknown, truth_reaction_s=TRUTH_REACTION_S,
        hits=tally.hits, hits_among_attempted=tally.hits_among_attempted,
        hit_rate_among_attempted=(tally.hits_among_attempted / att) if att else None,
        closest_approach_m=dict(values=dist, **(percentiles(dist, pct) if exact else tally.closest_m.percentiles(pct))),
        closest_approach_attempted_m=(percentiles(att_dist, pct) if exact
                                      else tally.closest_attempted_m.percentiles(pct)),
        entry_distance_m=tally.entry_m.percentiles((50,)),
        detection_tick_ms=tally.tick_stats("scan_controller"),
        intercept_tick_ms=tally.tick_stats("intercept_controller"),
        detection_loop_tick_ms=tally.tick_stats("scan_loop"),
        detection_loop_tick_cpu_ms=tally.tick_stats("scan_loop_cpu"),
        intercept_loop_tick_ms=tally.tick_stats("intercept_loop"),
        intercept_loop_tick_cpu_ms=tally.tick_stats("intercept_loop_cpu"),
        **({} if not tally.ticks["chain_choice_controller"].count else
           dict(chain_choice_tick_ms=tally.tick_stats("chain_choice_controller"),
                chain_choice_loop_tick_ms=tally.tick_stats("chain_choice_loop"))),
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
        signing=signing_summary(loop.link),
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
        body_rates=tally.rate_summary(),
        bursts=None if tally.bursts is None else tally.bursts.figures(),
        events=[dict(t=t, event=e) for t, e in loop.stats.events], events_total=loop.stats.events.total,
        transitions=[dict(t=t, source=a, target=b, reason=r) for t, a, b, r in loop.controller.transitions],
    )


def signing_summary(link, vehicle_link=None) -> dict | None:
    """Signing counters (never the key) of the GCS link and, in lockstep, of the simulated vehicle."""
    if link.signing is None and (vehicle_link is None or vehicle_link.signing is None):
        return None
    out = {}
    for name, s in (("gcs", link.signing), ("vehicle", vehicle_link.signing if vehicle_link else None)):
        if s is not None:
            out[name] = dict(dataclasses.asdict(s.counters), rejected=s.counters.rejected)
    return out


def sim_summary(world, cfg: SitlConfig) -> dict:
    """What the in-process simulator counted of its arena behaviours (lockstep only)."""
    return dict(ball_occlusions=world.ball_occlusions, ball_invalid_bursts=world.ball_invalid_bursts,
                mocap_frames=world.mocap_frames_captured, mocap_frames_dropped=world.mocap_frames_dropped,
                mocap_stalls=world.mocap_stalls, mocap_frames_stalled=world.mocap_frames_stalled,
                ghosts=world.ghosts_made, ball_as=cfg.sim.mocap.ball_as)
