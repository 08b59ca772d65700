"""A lockstep flight for tests: the World and the whole FlightLoop on one virtual clock, the real
NatNet and MAVLink codecs over an in-memory network; hits are the World's, from true states."""

from __future__ import annotations

import numpy as np

from gcs.io.mavlink import MavlinkLink
from gcs.io.natnet_client import NatNetClient, client_config_from
from gcs.io.transport import MemoryNetwork
from gcs.loop import FlightLoop
from gcs.mission.controller import Controller
from sim_bridge.ball import BallParams
from sim_bridge.thrower import solve_release_velocity
from sim_bridge.vehicle_link import parse_address
from sim_bridge.world import World


class LockstepFlight:
    """World + FlightLoop on one virtual clock; hits from the world's truth."""

    def __init__(self, cfg, throws: int = 0, seed: int = 1, keep_outputs: bool = False) -> None:
        self.cfg = cfg
        self.net = MemoryNetwork()
        self.world = World(cfg, network=self.net, max_throws=throws, seed=seed, results_file="")
        self.link = MavlinkLink.from_config(cfg, transport=self.net.endpoint(parse_address(cfg.sim.link.gcs_address)),
                                            owns_transport=True)
        self.natnet = NatNetClient(client_config_from(cfg.natnet, command_port=self.world.mocap_address[1]),
                                   transport=self.net.endpoint(("127.0.0.1", 0)))
        self.loop = FlightLoop(cfg, self.natnet, self.link, Controller(cfg, throws=throws))
        self.t = 0.0
        self.events: list[str] = []
        self.outputs: list | None = [] if keep_outputs else None  # every tick's output, when asked for

    def run(self, seconds: float, until=None):
        dt = 1.0 / self.cfg.controller.rate_hz
        end = self.t + seconds
        while self.t < end:
            self.t += dt
            self.world.step_until(self.t)
            out = self.loop.tick(self.t)
            if self.outputs is not None:
                self.outputs.append(out)
            if out.event:
                self.events.append(out.event)
            if until is not None and until(out):
                return out
        return None

    def throw_at(self, aim_m, flight_time_s: float, release_m=(3.5, 0.0, 1.4), drag_per_m: float = 0.05):
        """Release a ball now that reaches ``aim_m`` after ``flight_time_s`` (drag included)."""
        params = BallParams(g_mps2=self.cfg.vehicle.g_mps2, drag_per_m=drag_per_m,
                            radius_m=self.cfg.sim.thrower.ball_radius_m)
        v0, _ = solve_release_velocity(np.array(release_m, float), np.array(aim_m, float), flight_time_s, params,
                                    self.world.dt_s)
        return self.world.launch_ball(release_m, v0, drag_per_m)

    def close(self) -> None:
        self.link.close()
        self.natnet.close()
        self.world.close()
