"""The four impaired wires of a fault-campaign flight, and the counters a reaction is judged by."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from gcs.loop import FlightLoop
from sim_bridge import faults as F
from sim_bridge import impair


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
