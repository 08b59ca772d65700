"""One lockstep flight: the World and the whole FlightLoop on one virtual clock, and the sitl run on it.

:class:`LockstepFlight` is the only place a lockstep flight is assembled: the simulator
(``sim_bridge.world.World``) and the controller's loop (NatNet client, MAVLink link, estimators,
controller) over an in-memory network, the real NatNet and MAVLink codecs in between. Each of the
four endpoints can be wrapped (the fault campaign impairs them, benchmarks tap them) and the
tick's compute time can be charged to the virtual clock (:mod:`gcs.harness.charge`).
:func:`run_lockstep` flies ``gcs sitl --lockstep`` on it: throws until the simulator reported
them, truth-checked, summarised.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from gcs.io.natnet_client import NatNetClient, client_config_from
from gcs.io.signing import SigningMismatchError
from gcs.io.transport import DatagramTransport, MemoryNetwork, MemoryTransport
from gcs.loop import FlightLoop, frozen_heap
from gcs.mission.controller import Controller, Mode, TickOutput
from gcs.streaming_stats import QuantileSketch
from gcs.harness.charge import NO_CHARGE, Charger, ComputeCharge
from gcs.harness.summary import flight_summary, signing_summary, sim_summary
from gcs.harness.tally import ThrowTally, result_dict
from gcs.harness.truth import BurstTruthCheck, TruePath, TruthCheck
from sim_bridge.config import SitlConfig

MOCAP_DOWN, MOCAP_UP, MAVLINK_DOWN, MAVLINK_UP = "mocap_down", "mocap_up", "mavlink_down", "mavlink_up"
"""The four endpoints by the direction they receive: the GCS's NatNet client, the simulator's NatNet
server, the GCS's MAVLink link, the simulated vehicle's MAVLink endpoint."""
ENDPOINTS = (MOCAP_DOWN, MOCAP_UP, MAVLINK_DOWN, MAVLINK_UP)

Wrap = Callable[[str, MemoryTransport], DatagramTransport]
"""wrap(endpoint name, its in-memory transport) -> the transport that endpoint uses."""

HOVER_SETTLE_S = 1.0  # hover RMS counts samples once the linear hover law has held this long


def _as_is(name: str, transport: MemoryTransport) -> DatagramTransport:
    return transport


def _log_as_is(flight_log):
    """wrap_log's default: the loop writes to the JSON-lines flight log (or nothing) alone."""
    return flight_log


@dataclass(frozen=True)
class TickTiming:
    """Wall and thread-CPU time of the last loop tick (perf_counter / thread_time) [s]."""

    wall_start_s: float
    wall_s: float
    cpu_s: float


class LockstepFlight:
    """World + FlightLoop on one virtual clock; hits from the world's truth.

    ``throws``: the simulator's throws (0: none of its own); ``controller_throws``: the throws the
    controller flies before it lands (default ``throws``). ``tlog_prefix``: write a .tlog in
    ``mavlink.tlog_dir`` under that prefix; ``log_path``: the per-tick flight log; ``wrap_log``: the
    sink the loop writes its records to, made from that log or None (gcs.live adds its own). Everything
    is closed by :meth:`close`."""

    def __init__(self, cfg: SitlConfig, throws: int = 0, seed: int = 1, *, controller_throws: int | None = None,
                 wrap: Wrap = _as_is, tlog_prefix: str | None = None, log_path: str | None = None,
                 keep_outputs: bool = False, charge: ComputeCharge = NO_CHARGE, wrap_log=_log_as_is) -> None:
        from gcs.io.mavlink import MavlinkLink
        from gcs.log import FlightLogWriter, TlogWriter, new_log_path
        from sim_bridge.vehicle_link import parse_address
        from sim_bridge.world import World

        self.cfg = cfg
        sm, sl = cfg.sim.mocap, cfg.sim.link
        self.net = net = MemoryNetwork()
        self.charger = Charger(charge, 1.0 / cfg.sim.vehicle.physics_rate_hz, seed) if charge.on else None
        self.transports: dict[str, DatagramTransport] = {}

        def endpoint(name: str, address) -> DatagramTransport:
            t = wrap(name, net.endpoint(address))
            if self.charger is not None and name in (MOCAP_DOWN, MAVLINK_DOWN):
                t = self.charger.hold(t)  # the GCS's sends wait for the tick's charge
            self.transports[name] = t
            return t

        self.world = World(cfg, network=net, mavlink_transport=endpoint(MAVLINK_UP, parse_address(sl.bind_address)),
                           mocap_transport=endpoint(MOCAP_UP, (sm.server_ip, sm.command_port)),
                           max_throws=throws, seed=seed, results_file="")
        self.link = MavlinkLink.from_config(cfg, transport=endpoint(MAVLINK_DOWN, parse_address(sl.gcs_address)),
                                            owns_transport=True)  # key errors before any file is made
        self.tlog = None
        if tlog_prefix is not None:
            self.link.tlog = self.tlog = TlogWriter(new_log_path(cfg.mavlink.tlog_dir, ".tlog", prefix=tlog_prefix))
        self.natnet = NatNetClient(client_config_from(cfg.natnet, server_host=sm.server_ip,
                                                      command_port=self.world.mocap_address[1]),
                                   transport=endpoint(MOCAP_DOWN, ("127.0.0.1", 0)),
                                   open_multicast=lambda g, p, i: net.join(g, p))
        self.flight_log = wrap_log(FlightLogWriter.from_config(log_path, cfg.log) if log_path else None)
        self.loop = FlightLoop(cfg, self.natnet, self.link,
                               Controller(cfg, throws=throws if controller_throws is None else controller_throws),
                               flight_log=self.flight_log)
        self.dt_s = 1.0 / cfg.controller.rate_hz
        self.t = 0.0
        """The virtual time of the last tick [s]."""
        self._grid_s = 0.0  # charged: the tick grid, which a late tick leaves
        self.last_tick = TickTiming(0.0, 0.0, 0.0)
        self.events: list[str] = []
        """run(): every tick's event."""
        self.outputs: list | None = [] if keep_outputs else None  # run(): every tick's output, when asked for

    # ------------------------------------------------------------------ stepping

    def tick(self) -> TickOutput:
        """One controller tick: the world stepped to the next tick time, then the loop's tick there."""
        ch = self.charger
        if ch is None:
            self.t += self.dt_s
            self.world.step_until(self.t)
            return self._timed_tick(self.t)
        g = self._grid_s + self.dt_s
        while g <= self.t + 1e-9:  # grid times a late tick already covered
            g += self.dt_s
        self._grid_s = g
        if ch.busy_until_s > g + 1e-9:
            ch.ticks_late += 1
        t = self.t = max(g, ch.busy_until_s)
        for r in ch.due(t):  # what earlier ticks sent, at its charged time (the world reads it at that step)
            self.world.step_until(r.at_s)
            r.deliver()
        self.world.step_until(t)
        ch.begin(time.perf_counter())
        out = self._timed_tick(t)
        ch.end(t, time.perf_counter())
        return out

    def _timed_tick(self, t: float) -> TickOutput:
        w0, c0 = time.perf_counter(), time.thread_time()
        out = self.loop.tick(t)
        self.last_tick = TickTiming(w0, time.perf_counter() - w0, time.thread_time() - c0)
        return out

    def run(self, seconds: float, until: Callable[[TickOutput], bool] | None = None) -> TickOutput | None:
        """Tick for ``seconds`` of virtual time, keeping events (and outputs, if asked); the output
        that made ``until`` true, else None."""
        end = self.t + seconds
        while self.t < end:
            out = self.tick()
            if self.outputs is not None:
                self.outputs.append(out)
            if out.event:
                self.events.append(out.event)
            if until is not None and until(out):
                return out
        return None

    def throw_at(self, aim_m, flight_time_s: float, release_m=(3.5, 0.0, 1.4), drag_per_m: float = 0.05):
        """Release a ball now that reaches ``aim_m`` after ``flight_time_s`` (drag included)."""
        from sim_bridge.ball import BallParams
        from sim_bridge.thrower import solve_release_velocity

        params = BallParams(g_mps2=self.cfg.vehicle.g_mps2, drag_per_m=drag_per_m,
                            radius_m=self.cfg.sim.thrower.ball_radius_m)
        v0, _ = solve_release_velocity(np.array(release_m, float), np.array(aim_m, float), flight_time_s, params,
                                       self.world.dt_s)
        return self.world.launch_ball(release_m, v0, drag_per_m)

    def close(self) -> None:
        """Close the logs and every endpoint (the link owns its transport)."""
        if self.flight_log is not None:
            self.flight_log.close()
        self.link.close()
        if self.tlog is not None:
            self.tlog.close()
        self.natnet.close()
        self.world.close()
        for name in (MOCAP_DOWN, MOCAP_UP, MAVLINK_UP):  # given: the world and the client close only what they made
            self.transports[name].close()


TickHook = Callable[[float, float, float, FlightLoop, object], None]
"""on_tick(t [s, virtual], tick wall time [s], tick CPU time of this thread [s], loop, world) after every
lockstep tick (benchmarks)."""


def run_lockstep(cfg: SitlConfig, throws: int, seed: int, timeout_s: float, log_path: str | None,
                 quiet: bool, on_tick: TickHook | None = None, charge: ComputeCharge = NO_CHARGE,
                 wrap_log=_log_as_is) -> dict:
    """``gcs sitl --lockstep``: controller and simulator in one process on a virtual clock; the summary.

    Raises SigningMismatchError when signing keeps the vehicle from being heard or obeyed before it is armed."""
    # the controller does not land on its own count of throws (controller_throws 0): a track it counts as a
    # throw that is no ball (a hit ball seen again after a loss) would end the flight before the thrower's
    # last throw, and the figures are the thrower's throws; the run ends when their results are in
    f = LockstepFlight(cfg, throws, seed, controller_throws=0, tlog_prefix="sitl-lockstep", log_path=log_path,
                       charge=charge, wrap_log=wrap_log)
    loop, world = f.loop, f.world
    tally = ThrowTally(throws, quiet, loop.controller.throw_records_after, by_time=True,
                       omega_max_radps=cfg.vehicle.body_rate_max_radps, truth=TruthCheck(cfg),
                       ball_position=TruePath(cfg), balls_per_burst=cfg.sim.thrower.burst,
                       burst_truth=BurstTruthCheck(cfg))
    world.on_result = lambda r: tally.add(result_dict(r))
    hover_err = QuantileSketch()
    hp = np.asarray(cfg.arena.hover_point_m)
    steady_since = None
    # the heap frozen as the real-time loop flies (run_realtime): the tick figures are the product's
    with frozen_heap():
        try:
            while f.t < timeout_s:
                out = f.tick()
                t, tick = f.t, f.last_tick
                if on_tick is not None:
                    on_tick(t, tick.wall_s, tick.cpu_s, loop, world)
                tally.note_tick(out, loop.stats.replan_ms.last, tick.wall_s * 1e3, tick.cpu_s * 1e3)
                problem = f.link.signing_problem(t)
                if problem is not None:
                    raise SigningMismatchError(problem)
                steady = out.mode is Mode.HOVER and "linear" in out.reason and world.phase == "idle"
                steady_since = (steady_since if steady_since is not None else t) if steady else None
                if steady and t - steady_since >= HOVER_SETTLE_S:
                    # steady hover error from true states: between throws, once the hover law has held for 1 s
                    hover_err.append(float(np.linalg.norm(world.vehicle.position_m - hp)))
                if tally.received >= throws:
                    break
        finally:
            f.close()
    summary = flight_summary(tally, loop, cfg, "lockstep", seed, hover_err)
    summary["signing"] = signing_summary(f.link, world.link)
    summary["sim"] = sim_summary(world, cfg)
    if f.charger is not None:
        summary["compute_charge"] = f.charger.summary()
    return summary
