"""Thrower bursts (sim.thrower.burst, burst_gap_s): the first ball as a single throw, the others on their
own stream; each ball decided from true states; the balls streamed as unlabeled markers or as the bodies
ball, ball2, ... over real loopback UDP, read by the product's NatNet client."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.config import ConfigError
from gcs.harness.loopback import QUIET_MOCAP, LoopbackRig
from gcs.io import frames as fr
from gcs.io.natnet_client import NatNetClient, NatNetClientConfig
from gcs.io.transport import MemoryNetwork
from sim_bridge.ball import BallParams, propagate
from sim_bridge.config import sitl_config_from_mapping
from sim_bridge.quad import QuadState
from sim_bridge.thrower import Thrower
from sim_bridge.world import World

QUIET = {k: v for k, v in QUIET_MOCAP.items() if k != "command_port"}


def _cfg(thrower: dict | None = None, mocap: dict | None = None, arena: dict | None = None):
    return sitl_config_from_mapping({"arena": arena or {}, "sim": {"thrower": thrower or {},
                                                                   "mocap": {**QUIET, **(mocap or {})}}})


def _thrower(cfg, seed=7) -> Thrower:
    return Thrower(cfg.sim.thrower, cfg.arena.hover_point_m, cfg.vehicle.g_mps2, 0.001, seed=seed)


def _same_throw(a, b) -> bool:
    keys = ("release_time_s", "release_position_m", "release_velocity_mps", "aim_point_m", "flight_time_s",
            "drag_per_m")
    return all(getattr(a, k) == getattr(b, k) for k in keys)


def test_the_first_ball_of_every_burst_is_the_throw_a_single_throw_makes():
    single = _thrower(_cfg())
    burst = _thrower(_cfg({"burst": 3, "burst_gap_s": [0.5, 0.9]}))
    for k in range(4):
        t = 10.0 * k
        one = single.draw(t)
        balls = burst.draw_burst(t)
        assert _same_throw(one, balls[0]) and one.burst_index is None
        assert [b.ball_in_burst for b in balls] == [1, 2, 3] and {b.burst_index for b in balls} == {k + 1}
        assert not _same_throw(balls[1], balls[2])
    assert single.draw_burst(50.0)[0].burst_index is None  # burst 1: unmarked, as draw


def test_burst_gaps_lie_in_the_range_on_the_step_grid_and_the_last_burst_can_be_cut():
    th = _thrower(_cfg({"burst": 3, "burst_gap_s": [0.5, 0.9]}))
    gaps = []
    for k in range(20):
        balls = th.draw_burst(5.0 * k)
        t = [b.release_time_s for b in balls]
        gaps += list(np.diff(t))
        assert all(abs(x / 0.001 - round(x / 0.001)) < 1e-6 for x in t)
        assert [b.index for b in balls] == list(range(3 * k + 1, 3 * k + 4))
    assert min(gaps) >= 0.5 - 5e-4 and max(gaps) <= 0.9 + 5e-4 and np.std(gaps) > 0.05
    assert len(th.draw_burst(200.0, max_balls=2)) == 2 and len(th.draw_burst(210.0, max_balls=0)) == 1


def test_burst_gap_range_is_validated():
    with pytest.raises(ConfigError, match="burst_gap_s"):
        _cfg({"burst": 2, "burst_gap_s": [0.9, 0.5]})
    with pytest.raises(ConfigError, match="burst"):
        _cfg({"burst": 0})


def _aimed_at_the_floor_point() -> World:
    """Every ball aimed at (0, 0, 0.05), where a vehicle on the floor can stand in its way."""
    cfg = _cfg({"burst": 2, "burst_gap_s": [0.6, 0.6], "aim_radius_m": 0.0, "aim_height_span_m": 0.0,
                "flight_time_s": [1.0, 1.0]}, {"ball_as": "rigid_body"},
               {"hover_point_m": [0.0, 0.0, 0.05], "volume_min_m": [-3.0, -3.0, -0.1], "plan_margin_m": 0.0})
    return World(cfg, network=MemoryNetwork(), initial_state=QuadState.at_rest((0.0, 0.0, 0.0)))


def test_each_ball_of_a_burst_is_hit_or_missed_on_true_states():
    with _aimed_at_the_floor_point() as w:
        w.throw_now(hold_s=0.1)
        (second,) = w.burst_balls
        assert second.throw.release_time_s == pytest.approx(w.throw.release_time_s + 0.6)
        w.run_for(0.3)
        w.place_vehicle(QuadState.at_rest((1.5, 0.0, 0.0)))  # out of the first ball's way
        w.step_until(w.throw.aim_time_s + 0.1)
        assert len(w.results) == 1 and w.burst_busy
        w.place_vehicle(QuadState.at_rest((0.0, 0.0, 0.0)))  # in the second's
        w.step_until(second.throw.aim_time_s + 0.3)
        first, hit = list(w.results)
        assert not w.burst_busy and w.phase == "idle"
    assert (first.throw_index, first.hit, first.burst_index, first.ball_in_burst) == (1, False, 1, 1)
    assert (hit.throw_index, hit.hit, hit.burst_index, hit.ball_in_burst) == (2, True, 1, 2)
    assert first.distance_m > 1.0 and hit.distance_m < 0.1 and w.hits == 1
    assert hit.release_time_s == second.throw.release_time_s and hit.truth_time_s is not None
    assert "(burst 1 ball 2)" in hit.text


def test_a_new_throw_ends_a_ball_in_flight_as_a_miss_and_a_ball_not_yet_thrown_without_a_result():
    with _aimed_at_the_floor_point() as w:
        w.throw_now(hold_s=0.1)
        w.run_for(0.8)  # the second ball is released 0.7 s after the first
        assert [f.phase for f in w.burst_balls] == ["flight"]
        w.throw_now(hold_s=0.1)  # interrupts: the first (flying) and the second (flying) end as misses
        assert [(r.throw_index, r.hit) for r in w.results] == [(1, False), (2, False)]
        w.run_for(0.2)
        w.throw_now(hold_s=0.1)  # the third is in flight, the fourth not yet released: no result for it
        assert [r.throw_index for r in w.results] == [1, 2, 3]


def _udp(thrower: dict, mocap: dict) -> tuple[LoopbackRig, NatNetClient]:
    rig = LoopbackRig({"sim": {"mocap": mocap, "thrower": thrower}})
    host, port = rig.world.mocap_address
    roles = {"vehicle": "vehicle", **{name: name for name in ("ball", "ball2", "ball3")}}
    return rig, NatNetClient(NatNetClientConfig(server_host=host, command_port=port, unlabeled_markers=True,
                                                bodies=roles if mocap.get("ball_as") == "rigid_body" else
                                                {"vehicle": "vehicle"}))


def _frames(rig: LoopbackRig, client: NatNetClient, seconds: float, out: list) -> None:
    end = rig.world.t_s + seconds
    while rig.world.t_s < end - 1e-9:
        rig.step(0.02)
        now = rig.world.t_s
        out.extend(client.take(client.receive(now), now))


def _truth(w: World, throw, t_cap: float) -> np.ndarray:
    dt = round((t_cap - throw.release_time_s) / w.dt_s) * w.dt_s
    params = BallParams(w.cfg.vehicle.g_mps2, throw.drag_per_m, w.cfg.sim.thrower.ball_radius_m)
    return propagate(np.array(throw.release_position_m), np.array(throw.release_velocity_mps), params, dt, w.dt_s)[0]


def test_burst_balls_stream_as_unlabeled_markers_over_udp():
    rig, client = _udp({"burst": 2, "burst_gap_s": [0.3, 0.3], "flight_time_s": [1.2, 1.2]}, {"ball_as": "marker"})
    try:
        w = rig.world
        got: list = []
        _frames(rig, client, 0.3, got)
        w.throw_now(hold_s=0.05)
        first, (second,) = w.throw, w.burst_balls
        _frames(rig, client, 0.6, got)
        both = [f for f in got if f.server_timestamp_s >= second.throw.release_time_s - 1e-9]
        before = [f for f in got
                  if first.release_time_s - 1e-9 <= f.server_timestamp_s < second.throw.release_time_s - 1e-9]
        assert len(both) >= 40 and len(before) >= 40
        assert all(len(f.markers) == 1 for f in before)  # the second ball is hidden until its release
        for f in both:
            assert len(f.markers) == 2 and len({m.marker_id for m in f.markers}) == 2
            seen = sorted(np.round(fr.arena_from_mocap(np.asarray(m.position_m), w.arena_from_mocap), 6).tolist()
                          for m in f.markers)
            truth = sorted(np.round(_truth(w, th, f.server_timestamp_s), 6).tolist() for th in (first, second.throw))
            np.testing.assert_allclose(seen, truth, atol=1e-5)
    finally:
        client.close()
        rig.close()


def test_burst_balls_stream_as_rigid_bodies_over_udp():
    rig, client = _udp({"burst": 3, "burst_gap_s": [0.3, 0.3], "flight_time_s": [1.2, 1.2]},
                       {"ball_as": "rigid_body"})
    try:
        w = rig.world
        got: list = []
        _frames(rig, client, 0.3, got)
        assert [b.body_id for b in got[-1].bodies] == [1, 2, 3, 4]
        w.throw_now(hold_s=0.05)
        throws = [w.throw] + [f.throw for f in w.burst_balls]
        _frames(rig, client, 0.9, got)
        names = ("ball", "ball2", "ball3")
        checked = 0
        named = [f for f in got if all(f.body(name) is not None for name in names)]  # once names are resolved
        assert len(named) >= len(got) - 10
        for f in named:
            t = f.server_timestamp_s
            for name, th in zip(names, throws):
                body = f.body(name)
                if t < th.release_time_s - 1e-9:  # captured before its release (a frame at it shows the release)
                    assert not body.tracking_valid
                else:
                    assert body.tracking_valid
                    got_m = fr.arena_from_mocap(np.asarray(body.position_m), w.arena_from_mocap)
                    np.testing.assert_allclose(got_m, _truth(w, th, t), atol=1e-5)
                    checked += 1
        assert checked >= 150
    finally:
        client.close()
        rig.close()
