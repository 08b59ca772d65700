"""Truth feasibility of a throw: could any controller have taken it, judged from true states?

That separates throws no controller could take from throws ours did not: the product's own
interception-time scan, run once on the simulator's true record of the throw; for a burst, the
product's chain choice through all its balls (:class:`BurstTruthCheck`).
"""

from __future__ import annotations

import numpy as np

from gcs.mission.chain_choice import BallWindow, choose_chain
from gcs.mission.timing import candidate_times, choose_interception_time
from gcs.planning import VehicleLimits, Volume
from sim_bridge.ball import BallParams, propagate
from sim_bridge.config import SitlConfig


class TruthCheck:
    """Truth feasibility of a throw: the product's interception-time scan
    (``gcs.mission.timing.choose_interception_time``, the configured strategy) run
    once on the TRUE state at the reaction point the simulator records
    (``truth_*`` fields of its result, TRUTH_REACTION_S after release): the
    vehicle's true position, velocity and acceleration, candidates along the
    ball's true path (release drag, the world's RK4 at the physics step, from
    the recorded ball state), the full vehicle limits
    (``VehicleLimits.from_config(cfg.vehicle, cfg.mission.cz_margin)``, no choice margin) and the
    planning volume (``Volume.from_config(cfg.arena).shrunk(arena.plan_margin_m)``,
    grown to hold the vehicle if it is outside). Candidate spacing, lead and
    floor height are the mission's. Feasible = a flyable plan exists.
    Called outside the controller's ticks (when a result comes in)."""

    def __init__(self, cfg: SitlConfig) -> None:
        self.cfg = cfg
        self.limits = VehicleLimits.from_config(cfg.vehicle, cfg.mission.cz_margin)
        self.volume = Volume.from_config(cfg.arena).shrunk(cfg.arena.plan_margin_m)
        self.dt_s = 1.0 / cfg.sim.vehicle.physics_rate_hz
        self.offset = np.asarray(cfg.sim.vehicle.hit_offset_m, dtype=float)  # hit point from the body, level

    def __call__(self, r: dict) -> tuple[bool | None, str]:
        """(feasible, reason) for a result dict; (None, why) when the result carries no truth record."""
        if r.get("truth_time_s") is None or r.get("truth_ball_position_m") is None:
            return None, "no truth record (the throw ended before the reaction point)"
        t0 = float(r["truth_time_s"])
        times, pos = self.candidates(r)
        if not len(times):
            return False, "no candidate time: the ball falls below the floor height first"
        p, v, a = self.vehicle(r)
        choice = choose_interception_time(t0, p, v, a, times, pos, self.limits, self.volume.grown_to(p),
                                          self.cfg.mission.strategy, self.cfg.mission.split_criterion,
                                          window_fraction=self.cfg.mission.window_fraction)
        return choice.t_hat_s is not None, choice.reason

    def candidates(self, r: dict) -> tuple[np.ndarray, np.ndarray]:
        """The mission's candidate times [s] from the result's reaction point along the ball's true path,
        and the vehicle positions that put the hit point on the ball then [m, (n, 3)]."""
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

        return candidate_times(t0, predict, mc.floor_height_m, mc.candidate_step_s, mc.min_lead_time_s)

    @staticmethod
    def vehicle(r: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The vehicle's true position, velocity and acceleration at the result's reaction point."""
        return tuple(np.asarray(r[k], dtype=float) for k in (  # type: ignore[return-value]
            "truth_vehicle_position_m", "truth_vehicle_velocity_mps", "truth_vehicle_acceleration_mps2"))


class BurstTruthCheck:
    """Truth feasibility of a burst as one chain: could any controller have taken every ball?

    The product's chain choice (``gcs.mission.chain_choice.choose_chain``, the configured strategy)
    run once from the vehicle's true state at the first ball's reaction point (the vehicle hovers
    then: the thrower waits for it), each ball's candidates along its true path from its own
    reaction point (:meth:`TruthCheck.candidates`: a controller cannot have seen a ball earlier),
    the full limits, the planning volume grown to hold the vehicle. Feasible = a chain through
    every ball flies. It knows every ball's path from the first reaction point on, which no
    controller does: an upper bound on what a chain can take, and a heuristic one where the chain
    choice's search is (docs/multi_interception.md)."""

    def __init__(self, cfg: SitlConfig) -> None:
        self.single = TruthCheck(cfg)

    def __call__(self, balls: list[dict]) -> tuple[bool | None, str]:
        """(feasible, reason) for a burst's result dicts (any order)."""
        balls = sorted(balls, key=lambda b: float(b["release_time_s"]))
        if any(b.get("truth_time_s") is None or b.get("truth_ball_position_m") is None for b in balls):
            return None, "a ball without a truth record (it ended before its reaction point)"
        windows = []
        for b in balls:
            times, pos = self.single.candidates(b)
            if not len(times):
                return False, f"ball {b.get('ball_in_burst')}: no candidate time (below the floor height first)"
            windows.append(BallWindow(f"ball {b.get('ball_in_burst')}", times, pos))
        first = balls[0]
        p, v, a = self.single.vehicle(first)
        choice = choose_chain(float(first["truth_time_s"]), p, v, a, windows, self.single.limits,
                              self.single.volume.grown_to(p), self.single.cfg.mission.strategy)
        caught = choice.ok and len(choice.order) == len(balls)
        if caught:
            return True, f"a chain flies: {', '.join(choice.order)} at " + ", ".join(f"{t:.2f}" for t in choice.times_s)
        dropped = "; ".join(f"{k}: {why}" for k, why in choice.dropped)
        return False, f"no chain through every ball ({choice.reason}; {dropped})"


class TruePath:
    """A ball's true position at a time, from its result's release state: the world's free flight
    (release drag, RK4 at the physics step; no floor, and a hit ball's knock is not followed).
    For matching a track's first sighting, which comes early in the flight, to its ball."""

    def __init__(self, cfg: SitlConfig) -> None:
        self.g_mps2 = cfg.vehicle.g_mps2
        self.radius_m = cfg.sim.thrower.ball_radius_m
        self.dt_s = 1.0 / cfg.sim.vehicle.physics_rate_hz

    def __call__(self, r: dict, t_s: float) -> np.ndarray:
        """The ball of result ``r`` at world time ``t_s`` [s] (at its release point before release) [m]."""
        if r.get("release_position_m") is None or r.get("release_velocity_mps") is None:
            raise ValueError(f"TruePath: result of throw {r.get('throw_index')} carries no release state")
        params = BallParams(self.g_mps2, float(r["drag_per_m"]), self.radius_m)
        p, _ = propagate(r["release_position_m"], r["release_velocity_mps"], params,
                         max(float(t_s) - float(r["release_time_s"]), 0.0), self.dt_s)
        return p
