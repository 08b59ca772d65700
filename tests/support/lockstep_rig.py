"""The whole controller against the simulator in one process on a virtual clock, every tick's output kept."""

from __future__ import annotations

from gcs.harness.lockstep import LockstepFlight
from gcs.mission.controller import Mode
from sim_bridge.config import default_sitl_config


class Rig(LockstepFlight):
    """The lockstep flight of `gcs sitl --lockstep` (the default SITL config unless one is given),
    with ``outputs`` holding what every tick returned."""

    def __init__(self, throws: int = 0, seed: int = 1, cfg: object | None = None) -> None:
        super().__init__(cfg or default_sitl_config(), throws=throws, seed=seed, keep_outputs=True)


def hovering(r: Rig):
    """Fly until the controller holds the hover point, then 1 s more; the tick output that reached HOVER."""
    out = r.run(20.0, until=lambda o: o.mode is Mode.HOVER)
    assert out is not None, "never reached the hover point"
    r.run(1.0)
    return out
