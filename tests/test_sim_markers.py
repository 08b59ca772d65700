"""The simulator as a real OptiTrack arena streams it: the ball as an unlabeled marker (with strays, a hand
marker and ghosts beside it, ids that change), delivery stalls with truthful stamps, and the harness's
truth feasibility from the world's truth record.

Frames go through the product's NatNet server and codec, over real loopback UDP where it matters, and are
read by the product's NatNetClient and by the independent PyPI ``natnet`` package."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.io import frames as fr
from gcs.io import natnet as nn
from gcs.io.natnet_client import NatNetClient, NatNetClientConfig
from gcs.io.transport import MemoryNetwork
from sim_bridge.ball import BallParams, propagate
from sim_bridge.config import sitl_config_from_mapping
from sim_bridge.quad import QuadState
from sim_bridge.thrower import solve_release_velocity
from sim_bridge.world import HAND_MARKER_OFFSET_M, MARKER_ID_FIRST, UNLABELED_PARAMS, World
from gcs.harness.loopback import QUIET_MOCAP, LoopbackRig as Rig

QUIET = {k: v for k, v in QUIET_MOCAP.items() if k != "command_port"}
MARKERS = {"ball_as": "marker"}


def _decode_pypi(data: bytes, version: tuple[int, int]):
    """A NAT_FRAMEOFDATA datagram read by the PyPI natnet package (None if not installed / not a frame)."""
    try:
        from natnet.data_frame import DataFrame
        from natnet.packet_buffer import PacketBuffer
        from natnet.version import Version
    except ImportError:
        return None
    buf = PacketBuffer(data)
    if buf.read_uint16() != 7:
        return None
    buf.read_uint16()
    return DataFrame.read_from_buffer(buf, Version(*version))


def _udp_rig(mocap: dict, thrower: dict | None = None) -> tuple[Rig, NatNetClient]:
    rig = Rig({"sim": {"mocap": {**MARKERS, **mocap}, "thrower": thrower or {}}})
    host, port = rig.world.mocap_address
    client = NatNetClient(NatNetClientConfig(server_host=host, command_port=port, unlabeled_markers=True))
    return rig, client


def _run_udp(rig: Rig, client: NatNetClient, seconds: float, out: list) -> None:
    """Step the world in 20 ms pieces; every frame as (product MocapFrame, raw datagram)."""
    end = rig.world.t_s + seconds
    while rig.world.t_s < end - 1e-9:
        rig.step(0.02)
        now = rig.world.t_s
        grams = client.receive(now)
        got = client.take(grams, now)
        raw = {nn.decode_datagram(d.data, client.version).message.frame_number: d.data
               for d in grams if client.version is not None
               and nn.peek_message_id(d.data) == nn.MessageId.FRAMEOFDATA}
        out.extend((f, raw.get(f.frame_number)) for f in got)


def _arena(p, w: World) -> np.ndarray:
    return fr.arena_from_mocap(np.asarray(p, dtype=float), w.arena_from_mocap)


@pytest.mark.parametrize("version", [(3, 0), (4, 1)], ids=["3.0", "4.1"])
def test_ball_marker_over_udp_read_by_our_client_and_pypi(version):
    rig, client = _udp_rig({"natnet_version": list(version), "strays": 3, "stray_absent_probability": 0.0})
    try:
        w = rig.world
        got: list = []
        _run_udp(rig, client, 0.4, got)  # handshake; the ball is not thrown yet: no ball marker
        assert got, "no frames"
        assert len(w.stray_positions_m) == 3

        def is_stray(m) -> bool:
            return float(np.min(np.linalg.norm(w.stray_positions_m - _arena(m.position_m, w), axis=1))) < 1e-4

        for f, _ in got[-10:]:
            assert [b.body_id for b in f.bodies] == [1]  # the vehicle is a rigid body, no ball body
            assert len(f.markers) == 3 and all(is_stray(m) for m in f.markers)
        p0, v0 = np.array([2.0, 0.5, 1.2]), np.array([-1.5, 0.0, 4.0])
        th = w.launch_ball(p0, v0)
        n0 = len(got)
        _run_udp(rig, client, 0.5, got)
        params = BallParams(w.cfg.vehicle.g_mps2, 0.0, w.cfg.sim.thrower.ball_radius_m)
        seen = peers = 0
        for f, raw in got[n0:]:
            t_cap = f.server_timestamp_s
            if t_cap <= th.release_time_s + 1e-9:  # captured before the launch
                continue
            ball = [m for m in f.markers if not is_stray(m)]
            assert len(ball) == 1, f.markers
            m = ball[0]
            assert m.marker_id >> 16 == 0 and m.marker_id >= MARKER_ID_FIRST and m.params == UNLABELED_PARAMS == 0x12
            assert m.size_m == pytest.approx(2 * w.cfg.sim.thrower.ball_radius_m)
            dt = round((t_cap - th.release_time_s) / w.dt_s) * w.dt_s
            truth = propagate(p0, v0, params, dt, w.dt_s)[0]
            assert np.allclose(_arena(m.position_m, w), truth, atol=1e-5), (t_cap, m.position_m, truth)
            assert f.body("vehicle") is not None
            peer = _decode_pypi(raw, version)
            if peer is not None:
                assert [b.id_num for b in peer.rigid_bodies] == [1]
                mine = [x for x in peer.labeled_markers if x.id_num == m.marker_id]
                assert len(mine) == 1 and mine[0].model_id == 0 and mine[0].param == 0x12
                assert mine[0].pos == pytest.approx(m.position_m)
                assert len(peer.labeled_markers) == len(f.markers) == 4
                peers += 1
            seen += 1
        assert seen >= 80
        try:
            import natnet  # noqa: F401
        except ImportError:
            return
        assert peers == seen  # every frame also read by the independent client
    finally:
        client.close()
        rig.close()


def test_ids_change_when_lost_and_found_hand_and_ghosts_over_udp():
    rig, client = _udp_rig({"ghost_rate_hz": 40.0},
                           {"before_release": "hand", "hold_s": 0.5, "windup_s": 0.15, "hand_marker": True})
    try:
        w = rig.world
        got: list = []
        _run_udp(rig, client, 0.3, got)
        t_throw = w.t_s
        th = w.throw_now()
        n0 = len(got)
        _run_udp(rig, client, 0.8, got)
        w.occlude_ball(0.05)
        n1 = len(got)
        _run_udp(rig, client, 0.2, got)
        rel = th.release_time_s
        hand_rel = np.array(th.release_position_m) + np.array(HAND_MARKER_OFFSET_M)

        def sized(f, size):  # ghosts are 8-20 mm: the ball (40 mm) and the hand (14 mm) are told by size
            return [m for m in f.markers if abs(m.size_m - size) < 1e-6]

        hand_late = []
        for f, _ in got[n0:]:
            t = f.server_timestamp_s
            if t_throw + 1e-9 < t < rel - 1e-9:
                # in the hand: the ball marker visible (before_release: hand), the hand marker beside it
                (ball,), (hand,) = sized(f, 0.04), sized(f, 0.014)
                b = _arena(ball.position_m, w)
                assert float(np.linalg.norm(b - np.array(th.release_position_m))) < 1.0
                assert np.allclose(_arena(hand.position_m, w) - b, HAND_MARKER_OFFSET_M, atol=1e-5)
            if t > rel + 0.3:
                (hand,) = sized(f, 0.014)
                hand_late.append(_arena(hand.position_m, w))
        hand_late = np.array(hand_late)
        # the hand decelerated and stopped near the release point: not a ballistic path
        assert len(hand_late) > 30 and np.linalg.norm(hand_late - hand_late[0], axis=1).max() < 1e-3
        assert float(np.linalg.norm(hand_late[0] - hand_rel)) < 0.6
        # the occlusion: the ball marker was absent, then came back with a new id
        ball_ids = []
        for f, _ in got[n1 - 5:]:
            b = sized(f, 0.04)
            ball_ids.append(b[0].marker_id if b else None)
        assert None in ball_ids
        first_gap = ball_ids.index(None)
        ids_before = {i for i in ball_ids[:first_gap] if i is not None}
        ids_after = {i for i in ball_ids[first_gap:] if i is not None}
        assert ids_before and ids_after and not ids_before & ids_after
        # ghosts: short-lived markers (1-3 frames), each with an id of its own
        lifetimes: dict[int, int] = {}
        for f, _ in got[n0:]:
            for m in f.markers:
                lifetimes[m.marker_id] = lifetimes.get(m.marker_id, 0) + 1
        short = [i for i, n in lifetimes.items() if n <= 3]
        assert w.ghosts_made >= 20 and len(short) >= 15
        assert all(i >> 16 == 0 for i in lifetimes)
    finally:
        client.close()
        rig.close()


def _mem_world(mocap: dict, thrower: dict | None = None, seed: int = 1) -> tuple[World, NatNetClient, MemoryNetwork]:
    net = MemoryNetwork()
    cfg = sitl_config_from_mapping({"sim": {"mocap": {**QUIET, **mocap}, "thrower": thrower or {}}})
    w = World(cfg, network=net, seed=seed, initial_state=QuadState.at_rest((0.0, 0.0, 0.0)))
    client = NatNetClient(NatNetClientConfig(server_host=w.mocap_address[0], command_port=w.mocap_address[1],
                                             unlabeled_markers=True), transport=net.endpoint())
    return w, client, net


def _run_steps(w: World, client: NatNetClient, seconds: float, out: list, raw: list | None = None) -> None:
    """Every physics step, read what arrived (arrival time = the step's time)."""
    for _ in range(int(round(seconds / w.dt_s))):
        w.step()
        grams = client.receive(w.t_s)
        if raw is not None:
            raw.extend(d.data for d in grams if nn.peek_message_id(d.data) == nn.MessageId.FRAMEOFDATA)
        out.extend(client.take(grams, w.t_s))


def test_stall_burst_frames_come_bunched_with_truthful_stamps():
    w, client, _ = _mem_world({**MARKERS, "stall_every_s": 0.6, "stall_s": [0.1, 0.2], "stall_then": "burst"})
    with w:
        got: list = []
        _run_steps(w, client, 3.0, got)
        assert w.mocap_stalls >= 2 and w.mocap_frames_stalled >= 30
        numbers = [f.frame_number for f in got[1:]]
        assert numbers == list(range(numbers[0], numbers[0] + len(numbers)))  # none lost
        period = 1.0 / w.cfg.sim.mocap.rate_hz
        stamps = np.array([f.server_timestamp_s for f in got])
        exposure = np.array([f.camera_mid_exposure_ticks for f in got]) / 10_000_000
        assert np.all(np.diff(stamps) > 0) and np.all(np.diff(exposure) > 0)
        assert np.allclose(exposure, stamps, atol=1e-7)
        # the stamps are the capture times: on the capture grid, whenever the frame was delivered
        assert np.allclose(np.diff(stamps), period, atol=1e-9)
        arrivals = np.array([f.received_s for f in got])
        bunches: dict[float, int] = {}
        for a in arrivals:
            bunches[round(a, 6)] = bunches.get(round(a, 6), 0) + 1
        assert max(bunches.values()) >= 15  # >= 0.1 s of frames at once
        late = arrivals - stamps
        assert late.min() == pytest.approx(w.cfg.sim.mocap.latency_s, abs=1.5e-3)
        assert 0.1 <= late.max() <= 0.21


def test_stall_drop_frames_numbered_but_lost():
    w, client, _ = _mem_world({**MARKERS, "stall_every_s": 0.6, "stall_s": [0.1, 0.2], "stall_then": "drop"})
    with w:
        got: list = []
        _run_steps(w, client, 3.0, got)
        numbers = np.array([f.frame_number for f in got[1:]])
        gaps = np.diff(numbers)
        assert gaps.max() >= 20 and w.mocap.counters.frames_withheld == w.mocap_frames_stalled >= 40
        stamps = np.array([f.server_timestamp_s for f in got[1:]])
        assert np.allclose(np.diff(stamps), gaps / w.cfg.sim.mocap.rate_hz, atol=1e-9)  # stamps still truthful


ARENA = {**MARKERS, "strays": 4, "ghost_rate_hz": 20.0, "marker_id_change_probability": 0.02,
         "stall_every_s": 1.0, "ball_noise_m": 0.001, "position_noise_m": 0.0005}
HAND = {"before_release": "hand", "hold_s": 0.5, "windup_s": 0.15, "hand_marker": True}


def _frames_bytes(seed: int) -> list[bytes]:
    w, client, _ = _mem_world(ARENA, HAND, seed=seed)
    with w:
        raw: list[bytes] = []
        got: list = []
        _run_steps(w, client, 0.4, got, raw)
        w.throw_now()
        _run_steps(w, client, 1.2, got, raw)
        return raw


def test_same_seed_same_frames():
    a, b, c = _frames_bytes(5), _frames_bytes(5), _frames_bytes(6)
    assert len(a) > 200 and a == b
    assert a != c


def test_ball_marker_absent_while_unseen():
    """before_release hidden: absent in the hand; after_landing untracked: absent below the height;
    the mislabelled burst: present, off the ball."""
    w, client, _ = _mem_world({**MARKERS, "ball_invalid_burst_probability": 0.0},
                              {"before_release": "hidden", "hold_s": 0.3, "after_landing": "untracked",
                               "untracked_below_m": 0.3})
    with w:
        got: list = []
        _run_steps(w, client, 0.3, got)
        th = w.throw_now()
        _run_steps(w, client, 3.0, got)
        rel = th.release_time_s
        for f in got:
            t = f.server_timestamp_s
            if t < rel - 1e-9:
                assert not f.markers  # idle and in the hand: hidden
            elif rel + 0.01 < t < rel + 0.5:
                assert len(f.markers) == 1
        assert not got[-1].markers  # under the net: gone
    # a burst of mislabelled frames: the marker is sent off the ball's position
    w, client, _ = _mem_world({**MARKERS, "ball_invalid_burst_probability": 0.5, "ball_invalid_burst_frames": [3, 3]})
    with w:
        got = []
        _run_steps(w, client, 0.2, got)
        w.launch_ball((1.0, 0.0, 1.0), (0.0, 0.0, 4.0))
        _run_steps(w, client, 0.3, got)
        assert w.ball_invalid_bursts >= 3
        offs = []
        for f in got:
            if f.markers and f.server_timestamp_s > w.throw.release_time_s:
                dt = round((f.server_timestamp_s - w.throw.release_time_s) / w.dt_s) * w.dt_s
                truth = propagate((1.0, 0.0, 1.0), (0.0, 0.0, 4.0), BallParams(w.cfg.vehicle.g_mps2, 0.0), dt,
                                  w.dt_s)[0]
                offs.append(float(np.linalg.norm(_arena(f.markers[0].position_m, w) - truth)))
        assert min(offs) < 1e-5 and 0.09 < max(offs) < 0.31


# ---------------------------------------------------------------------------- truth feasibility

def _truth_of_throw(p0, aim, flight_s: float, drag: float) -> dict:
    from gcs.harness.tally import result_dict as _result_dict
    from gcs.harness.truth import TruthCheck
    rig = Rig()
    try:
        w = rig.world
        rig.go_offboard_and_arm()
        rig.hover_at(w.hover_point_m)
        params = BallParams(w.cfg.vehicle.g_mps2, drag, w.cfg.sim.thrower.ball_radius_m)
        v0, err = solve_release_velocity(p0, aim, flight_s, params, w.dt_s)
        assert err < 1e-6
        w.launch_ball(p0, v0, drag)
        rel = w.t_s
        while len(w.results) == 0 and w.t_s < rel + 5.0:
            rig.stream(0.1)  # hover thrust, zero rates: the vehicle waits at the hover point
        r = _result_dict(w.results[-1])
        assert r["truth_time_s"] == pytest.approx(rel + 0.1, abs=1.5e-3)
        assert np.allclose(r["truth_vehicle_position_m"], w.hover_point_m, atol=0.02)
        assert np.allclose(r["release_velocity_mps"], v0)
        feasible, why = TruthCheck(w.cfg)(r)
        return dict(r, feasible=feasible, why=why)
    finally:
        rig.close()


def test_truth_feasible_throw_at_the_hover_point():
    r = _truth_of_throw((3.5, 0.0, 1.3), (0.0, 0.0, 1.5), 1.0, 0.05)
    assert r["feasible"] is True, r["why"]


def test_truth_infeasible_throw_aimed_6_m_away():
    aim = (6.0, 0.0, 1.5)
    assert math.dist(aim, (0.0, 0.0, 1.5)) == pytest.approx(6.0)
    r = _truth_of_throw((0.0, 4.0, 1.2), aim, 1.0, 0.05)
    assert r["feasible"] is False, r["why"]
    assert "no feasible interception time" in r["why"] or "no candidate" in r["why"]
