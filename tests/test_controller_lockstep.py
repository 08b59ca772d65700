"""The whole controller against the simulator, in one process on a virtual clock.

Same code paths as `gcs sitl --lockstep`: NatNet bytes and MAVLink packets go
through the real codecs over an in-memory network; hits are the simulator's.
"""

import numpy as np
import pytest

from sim_bridge.config import default_sitl_config
from gcs.io.mavlink import MavlinkLink
from gcs.io.natnet_client import NatNetClient, client_config_from
from gcs.io.transport import MemoryNetwork
from gcs.loop import FlightLoop
from gcs.mission.controller import Controller, Mode
from sim_bridge.vehicle_link import parse_address
from sim_bridge.world import World


class Rig:
    def __init__(self, throws=0, seed=1, cfg=None):
        self.cfg = cfg = cfg or default_sitl_config()
        self.net = MemoryNetwork()
        self.world = World(cfg, network=self.net, max_throws=throws, seed=seed, results_file="")
        self.link = MavlinkLink.from_config(cfg, transport=self.net.endpoint(parse_address(cfg.sim.link.gcs_address)),
                                            owns_transport=True)
        self.natnet = NatNetClient(client_config_from(cfg.natnet, command_port=self.world.mocap_address[1]),
                                   transport=self.net.endpoint(("127.0.0.1", 0)))
        self.loop = FlightLoop(cfg, self.natnet, self.link, Controller(cfg, throws=throws))
        self.t = 0.0
        self.outputs = []

    def run(self, seconds, until=None):
        dt = 1.0 / self.cfg.controller.rate_hz
        end = self.t + seconds
        while self.t < end:
            self.t += dt
            self.world.step_until(self.t)
            out = self.loop.tick(self.t)
            self.outputs.append(out)
            if until is not None and until(out):
                return out
        return None

    def close(self):
        self.link.close()
        self.natnet.close()
        self.world.close()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def _hovering(r):
    out = r.run(20.0, until=lambda o: o.mode is Mode.HOVER)
    assert out is not None, "never reached the hover point"
    r.run(1.0)
    return out


def test_takeoff_and_steady_hover(rig):
    _hovering(rig)
    hp = np.array(rig.cfg.arena.hover_point_m)
    errs = []
    for _ in range(400):  # 2 s at 200 Hz
        rig.run(0.005)
        errs.append(np.linalg.norm(rig.world.vehicle.position_m - hp))
    rms = float(np.sqrt(np.mean(np.square(errs))))
    assert rig.loop.controller.mode is Mode.HOVER
    assert rms < 0.01, f"hover RMS {rms * 1000:.1f} mm"  # the issue-5 target
    # steady: no bang-bang limit cycle, the command stays near hover thrust
    thrusts = [o.thrust_mps2 for o in rig.outputs[-400:]]
    assert max(thrusts) - min(thrusts) < 3.0


def test_mocap_loss_triggers_failsafe_and_recovers(rig):
    _hovering(rig)
    real_poll = rig.natnet.poll
    rig.natnet.poll = lambda now_s: (real_poll(now_s), [])[1]  # frames arrive but are lost at the edge
    out = rig.run(1.0, until=lambda o: o.mode is Mode.FAILSAFE)
    assert out is not None and "mocap" in out.reason
    assert out.thrust_mps2 < rig.cfg.vehicle.g_mps2  # descending, not climbing
    rig.natnet.poll = real_poll
    out = rig.run(10.0, until=lambda o: o.mode is Mode.HOVER)
    assert out is not None, "did not resume after the track came back"


def test_heartbeat_loss_triggers_failsafe(rig):
    _hovering(rig)
    rig.link.poll = lambda now_s: rig.link.state  # nothing read: heartbeats stop arriving
    out = rig.run(rig.cfg.mavlink.heartbeat_timeout_s + 1.0, until=lambda o: o.mode is Mode.FAILSAFE)
    assert out is not None and "heartbeat" in out.reason


def test_infeasible_throw_is_refused_with_a_reason(rig):
    _hovering(rig)
    # a lob far outside the arena: the vehicle must not try it
    rig.world.launch_ball([9.0, 9.0, 1.0], [0.5, 0.5, 6.0], drag_per_m=0.05)
    out = rig.run(1.5, until=lambda o: "refused" in o.event)
    assert out is not None, "throw not refused"
    assert "no feasible interception time" in out.event
    assert out.mode is Mode.HOVER


def test_three_throws_are_hit():
    r = Rig(throws=3, seed=1)
    try:
        r.run(60.0, until=lambda o: len(r.world.results) >= 3)
        res = r.world.results
        assert len(res) == 3
        assert sum(x.hit for x in res) >= 2, [(x.hit, x.distance_m) for x in res]
        assert r.loop.controller.stats["attempted"] >= 2
    finally:
        r.close()


def test_lands_and_disarms_after_the_last_throw():
    r = Rig(throws=1, seed=2)
    try:
        out = r.run(60.0, until=lambda o: o.mode is Mode.DONE)
        assert out is not None, "never landed"
        assert "disarm" in out.actions
        r.run(2.0)
        assert len(r.world.results) == 1
        assert r.world.vehicle.position_m[2] < 0.05
        assert not r.link.state.armed
    finally:
        r.close()


def test_garbage_on_both_links_is_counted_and_survived(rig):
    _hovering(rig)
    attacker = rig.net.endpoint(("127.0.0.1", 0))
    gcs_address = parse_address(rig.cfg.sim.link.gcs_address)
    rng = np.random.default_rng(3)
    for k in range(200):
        attacker.sendto(rng.bytes(int(rng.integers(1, 300))), gcs_address)
        attacker.sendto(rng.bytes(int(rng.integers(1, 300))), rig.natnet.local_address)
        if k % 20 == 0:
            attacker.sendto(b"\x07\x00\xff\xff" + rng.bytes(40), rig.natnet.local_address)  # frame header, lies
        rig.run(0.005)
    rig.run(1.0)
    assert rig.loop.controller.mode is Mode.HOVER
    assert rig.natnet.counters.garbage_dropped >= 200
    assert rig.link.state.counters.garbage + rig.link.state.counters.bad_crc + rig.link.state.counters.truncated > 0
    hp = np.array(rig.cfg.arena.hover_point_m)
    assert np.linalg.norm(rig.world.vehicle.position_m - hp) < 0.02
    attacker.close()


def test_a_stall_of_the_ground_station_mid_throw_is_survived():
    """The GCS freezes for 100 ms during an interception (machines do): frames queue up, the
    loop catches up on the next tick, and the throw is still flown to the end and hit."""
    r = Rig(throws=1, seed=1)
    try:
        out = r.run(30.0, until=lambda o: o.mode is Mode.INTERCEPT)
        assert out is not None
        r.run(0.2)
        r.world.step_until(r.t + 0.1)  # the world goes on, the GCS does not tick
        r.t += 0.1
        r.run(5.0, until=lambda o: len(r.world.results) >= 1)
        assert r.world.results and r.world.results[0].hit, r.world.results
        assert r.loop.stats.rejected_vehicle_poses == 0  # queued frames got distinct arrival times
    finally:
        r.close()
