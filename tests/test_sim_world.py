"""The World in-process on a MemoryNetwork: lockstep GCS, automatic throws, the NatNet stream."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav2

from sim_bridge.config import sitl_config_from_mapping
from gcs.io.natnet_client import NatNetClient, NatNetClientConfig
from gcs.io.transport import MemoryNetwork
from sim_bridge.ball import BallParams, propagate
from sim_bridge.quad import QuadInput, QuadState
from sim_bridge.world import World

# these tests read the ball as a rigid body (its tracking-valid flag carries the arena behaviours); the ball
# as an unlabeled marker (the default) is tests/test_sim_markers.py
QUIET = {"position_noise_m": 0.0, "ball_noise_m": 0.0, "attitude_noise_rad": 0.0,
         "drop_probability": 0.0, "invalid_probability": 0.0, "ball_as": "rigid_body"}


class MemGcs:
    """A minimal lockstep GCS: pymavlink codec over a MemoryTransport at sim.link.gcs_address."""

    def __init__(self, net: MemoryNetwork, world: World) -> None:
        host, port = world.cfg.sim.link.gcs_address.split(":")
        self.t = net.endpoint((host, int(port)))
        self.enc = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.dec = mav2.MAVLink(None)
        self.w = world
        self.msgs: list = []

    def send(self, msg) -> None:
        self.t.sendto(msg.pack(self.enc), self.w.mavlink_address)

    def setpoint(self, thrust: float | None = None) -> None:
        th = self.w.params.hover_throttle if thrust is None else thrust
        self.send(self.enc.set_attitude_target_encode(0, 1, 1, 128, [1, 0, 0, 0], 0.0, 0.0, 0.0, th))

    def run(self, seconds: float, stream: bool = True) -> None:
        for _ in range(int(round(seconds * 50))):
            if stream:
                self.setpoint()
            self.w.step_until(self.w.t_s + 0.02)
            while (item := self.t.recvfrom()) is not None:
                self.msgs += self.dec.parse_buffer(item[0]) or []

    def command(self, cmd: int, *p: float) -> int:
        params = list(p) + [0.0] * (7 - len(p))
        self.send(self.enc.command_long_encode(1, 1, cmd, 0, *params))
        self.run(0.02)
        return [m for m in self.msgs if m.get_type() == "COMMAND_ACK" and m.command == cmd][-1].result

    def texts(self) -> list[str]:
        return [m.text for m in self.msgs if m.get_type() == "STATUSTEXT"]


def _world(net: MemoryNetwork, mocap: dict | None = None, thrower: dict | None = None, **kw) -> World:
    cfg = sitl_config_from_mapping({"sim": {"mocap": {**QUIET, **(mocap or {})}, "thrower": thrower or {}}})
    return World(cfg, network=net, **kw)


def test_automatic_throws_in_lockstep_only_when_hovering(tmp_path):
    net = MemoryNetwork()
    results = tmp_path / "r.jsonl"
    with _world(net, thrower={"interval_s": 0.5}, max_throws=2, results_file=str(results)) as w:
        gcs = MemGcs(net, w)
        gcs.run(2.0)
        assert w.thrower.count == 0  # disarmed on the floor: no throws
        gcs.run(0.2)
        assert gcs.command(176, 1, 6) == 0 and gcs.command(400, 1) == 0
        w.place_vehicle(QuadState.hovering(w.hover_point_m, w.params.g_mps2),
                        QuadInput((0, 0, 0), w.params.hover_throttle))
        gcs.run(0.4)
        assert w.thrower.count == 0 and w.phase == "idle"  # not yet settled
        gcs.run(8.0)
        assert w.thrower.count == 2 and len(w.results) == 2
        assert [r.throw_index for r in w.results] == [1, 2]
        texts = gcs.texts()
        for r in w.results:
            assert any(t == r.text for t in texts)
        assert len(results.read_text().splitlines()) == 2
        gcs.run(3.0)
        assert w.thrower.count == 2  # max_throws reached
        gcs.t.close()


@pytest.mark.parametrize("version", [(3, 1), (4, 1)])
def test_natnet_stream_y_up_ball_hidden_until_release(version):
    net = MemoryNetwork()
    with _world(net, mocap={"natnet_version": list(version)},
                initial_state=QuadState.at_rest((1.0, 2.0, 0.0))) as w:
        client = NatNetClient(NatNetClientConfig(server_host=w.mocap_address[0], command_port=w.mocap_address[1]),
                              transport=net.endpoint())
        frames = []

        def run(seconds):
            for _ in range(int(round(seconds / w.dt_s))):
                w.step()
                frames.extend(client.poll(w.t_s))

        run(0.5)
        assert client.version == version
        assert len(frames) > 50
        f = frames[-1]
        veh, ball = f.body("vehicle"), f.body("ball")
        assert veh.tracking_valid and np.allclose(veh.position_m, (1.0, 0.0, -2.0))  # Y-up: (x, z, -y)
        assert np.allclose(veh.orientation_xyzw, (0, 0, 0, 1))
        assert not ball.tracking_valid
        # 200 Hz, stamped at capture, delivered 5 ms later
        stamps = np.array([fr.server_timestamp_s for fr in frames[-50:]])
        assert np.allclose(np.diff(stamps), 0.005, atol=1e-9)
        assert frames[-1].received_s - frames[-1].server_timestamp_s == pytest.approx(0.005, abs=1.5e-3)

        th = w.throw_now(hold_s=0.2)
        n0 = len(frames)
        run(0.1)
        assert not any(fr.body("ball").tracking_valid for fr in frames[n0:])
        run(0.2)
        tracked = [fr for fr in frames[n0:] if fr.body("ball").tracking_valid]
        assert tracked
        first = tracked[0]
        # mocap position of the first tracked frame is the release point (Y-up)
        p = np.array(th.release_position_m)
        assert np.linalg.norm(np.array(first.body("ball").position_m) - (p[0], p[2], -p[1])) < 0.05
        run(3.0)
        last = frames[-1].body("ball")
        assert last.tracking_valid and last.position_m[1] == pytest.approx(0.02)  # lying on the floor
        client.close()


def test_mocap_noise_drops_and_invalid_flags():
    net = MemoryNetwork()
    mocap = {"position_noise_m": 0.001, "attitude_noise_rad": 0.0, "drop_probability": 0.2,
             "invalid_probability": 0.1}
    with _world(net, mocap=mocap, initial_state=QuadState.at_rest((0.0, 0.0, 0.0))) as w:
        client = NatNetClient(NatNetClientConfig(server_host=w.mocap_address[0], command_port=w.mocap_address[1]),
                              transport=net.endpoint())
        frames = []
        for _ in range(3000):
            w.step()
            frames.extend(client.poll(w.t_s))
        # ~ 0.2 s handshake, then 200 Hz with 20 % dropped
        assert 0.1 < w.mocap_frames_dropped / w.mocap_frames_captured < 0.3
        assert client.counters.frames_lost > 50
        valid = [fr.body("vehicle") for fr in frames if fr.body("vehicle").tracking_valid]
        assert 0.8 < len(valid) / len(frames) < 0.97
        xs = np.array([b.position_m[0] for b in valid])
        assert 0.0007 < xs.std() < 0.0013
        client.close()


def test_same_seed_same_throws():
    a, b = _world(MemoryNetwork(), seed=5), _world(MemoryNetwork(), seed=5)
    try:
        assert a.throw_now(0.0) == b.throw_now(0.0)
    finally:
        a.close(); b.close()


def test_fuzzed_mavlink_never_crashes_the_vehicle():
    """Valid frames with hostile values (NaN, inf, huge, random masks and ids) and bit-flipped ones."""
    net = MemoryNetwork()
    with _world(net) as w:
        gcs = MemGcs(net, w)
        rng = np.random.default_rng(3)
        specials = [float("nan"), float("inf"), -float("inf"), 3e38, -3e38, 0.0, 1.0, 6.0, 21196.0]

        def val():
            return float(rng.choice(specials)) if rng.random() < 0.5 else float(rng.normal(0, 100))

        sent = 0
        for i in range(600):
            if rng.random() < 0.5:
                cmd = int(rng.choice([400, 176, 21, 512, int(rng.integers(0, 65535))]))
                m = gcs.enc.command_long_encode(int(rng.choice([0, 1, 2])), 1, cmd, 0, *[val() for _ in range(7)])
            else:
                m = gcs.enc.set_attitude_target_encode(0, int(rng.choice([0, 1, 2])), 1, int(rng.choice([128, 7, 0, 255])),
                                                       [val() for _ in range(4)], val(), val(), val(), val())
            data = bytearray(m.pack(gcs.enc))
            if rng.random() < 0.3:
                data[int(rng.integers(0, len(data)))] ^= 1 << int(rng.integers(0, 8))
            if rng.random() < 0.1:
                data = data[: int(rng.integers(0, len(data)))]
            gcs.t.sendto(bytes(data), w.mavlink_address)
            sent += 1
            if i % 10 == 0:
                w.step()
        gcs.run(0.5, stream=False)
        c = w.link.counters
        assert c.datagrams_received == sent
        assert c.messages_received + c.dropped >= sent * 0.9
        assert all(np.isfinite(w.vehicle.position_m))
        assert gcs.command(31000) == 3  # still answering
        gcs.t.close()


# ------------------------------------------------------------------ arena behaviours


class _Stream:
    """A world and a NatNet client on a MemoryNetwork: the ball as the controller would receive it."""

    def __init__(self, mocap: dict | None = None, thrower: dict | None = None, seed: int = 4) -> None:
        self.net = MemoryNetwork()
        self.w = _world(self.net, mocap=mocap, thrower=thrower, seed=seed,
                        initial_state=QuadState.at_rest((0.0, 0.0, 0.0)))
        self.client = NatNetClient(NatNetClientConfig(server_host=self.w.mocap_address[0],
                                                      command_port=self.w.mocap_address[1]),
                                   transport=self.net.endpoint())
        self.rows: list[tuple[float, bool, np.ndarray, str]] = []  # (capture time, valid, arena position, phase)
        M = np.asarray(self.w.cfg.natnet.arena_from_mocap)
        self._M = M

    def run(self, seconds: float) -> None:
        for _ in range(int(round(seconds / self.w.dt_s))):
            self.w.step()
            for fr in self.client.poll(self.w.t_s):
                b = fr.body("ball")
                self.rows.append((fr.server_timestamp_s, b.tracking_valid, self._M @ np.asarray(b.position_m),
                                  self.w.phase))

    def since(self, t0: float):
        return [r for r in self.rows if r[0] >= t0 - 1e-9]

    def close(self) -> None:
        self.client.close()
        self.w.close()


def test_after_landing_the_ball_lies_visible_or_goes_untracked_until_the_next_throw():
    for mode in ("visible", "untracked"):
        s = _Stream(thrower={"after_landing": mode, "untracked_below_m": 0.1})
        try:
            s.run(0.3)
            th = s.w.throw_now(hold_s=0.0)
            s.run(3.0)  # flies and comes down
            assert s.w.ball.on_floor and s.w.results and not s.w.results[0].hit
            flight = [r for r in s.since(th.release_time_s) if r[1]]
            assert flight and min(r[2][2] for r in flight) <= (0.021 if mode == "visible" else 0.1 + 0.05)
            tail = s.rows[-50:]
            if mode == "visible":
                assert all(r[1] for r in tail) and all(abs(r[2][2] - 0.02) < 1e-9 for r in tail)
            else:
                assert not any(r[1] for r in tail)
                low = [r for r in s.since(th.release_time_s) if r[2][2] < 0.1]
                assert low and not any(r[1] for r in low)  # never seen below untracked_below_m
            th2 = s.w.throw_now(hold_s=0.0)
            s.run(0.1)
            assert any(r[1] for r in s.since(th2.release_time_s)), "the next release is seen again"
        finally:
            s.close()


def test_before_release_the_ball_is_hidden_or_moves_in_a_visible_hand():
    hold, windup = 0.6, 0.15
    for mode in ("hidden", "hand"):
        s = _Stream(thrower={"before_release": mode, "hold_s": hold, "windup_s": windup, "hand_wobble_m": 0.03,
                             "hand_wobble_hz": 2.0})
        try:
            s.run(0.3)
            t0 = s.w.t_s
            th = s.w.throw_now()
            s.run(hold + 0.1)
            held = [r for r in s.since(t0 + 0.01) if r[0] < th.release_time_s - 1e-9]
            assert len(held) > 50
            if mode == "hidden":
                assert not any(r[1] for r in held)
                continue
            assert all(r[1] for r in held)
            pos = np.array([r[2] for r in held])
            t = np.array([r[0] for r in held])
            p_rel, v_rel = np.array(th.release_position_m), np.array(th.release_velocity_mps)
            # wobble: moves by centimetres, never free fall
            early = pos[t < th.release_time_s - windup - 0.01]
            assert 0.01 < np.ptp(early, axis=0).max() <= 0.03 + 1e-9
            acc = np.diff(early, 2, axis=0) / 0.005 ** 2
            assert np.all(np.linalg.norm(acc + [0.0, 0.0, 9.81], axis=1) > 5.0)
            # wind-up: ends at the release point with the release velocity (no jump into the flight)
            assert np.linalg.norm(pos[-1] - (p_rel - v_rel * (th.release_time_s - t[-1]))) < 0.01
            assert np.linalg.norm((pos[-1] - pos[-2]) / 0.005 - v_rel) < 0.05 * np.linalg.norm(v_rel) + 0.3
            after = [r for r in s.since(th.release_time_s) if r[3] == "flight"]
            assert after and all(r[1] for r in after)
        finally:
            s.close()


def test_a_hidden_ball_appears_only_after_the_reveal_delay():
    s = _Stream(thrower={"before_release": "hidden", "reveal_delay_s": 0.1})
    try:
        s.run(0.3)
        th = s.w.throw_now(hold_s=0.1)
        s.run(0.5)
        first = next(r for r in s.rows if r[1])
        assert th.release_time_s + 0.1 - 1e-9 <= first[0] < th.release_time_s + 0.1 + 0.0051
        assert first[2][2] > th.release_position_m[2]  # already well into its climb
    finally:
        s.close()


def test_occlusions_and_tracking_invalid_bursts_in_flight():
    s = _Stream(mocap={"ball_occlusion_probability": 0.05, "ball_occlusion_s": [0.05, 0.1],
                       "ball_invalid_burst_probability": 0.03, "ball_invalid_burst_frames": [3, 5]}, seed=7)
    try:
        s.run(0.3)
        for _ in range(4):
            s.w.throw_now(hold_s=0.0)
            s.run(1.0)
        assert s.w.ball_occlusions >= 3 and s.w.ball_invalid_bursts >= 3
        flight = [r for r in s.rows if r[3] == "flight"]
        # runs of invalid frames: occlusions hold the last seen position, bursts are 0.1-0.3 m off the path
        runs, cur = [], []
        for r in flight:
            if not r[1]:
                cur.append(r)
            elif cur:
                runs.append(cur)
                cur = []
        assert len(runs) >= 4
        frozen = [run for run in runs if len({tuple(x[2]) for x in run}) == 1 and len(run) >= 9]
        assert frozen, "no occlusion seen (frozen position, 0.05-0.1 s = 10-20 frames)"
        moving = [run for run in runs if len({tuple(x[2]) for x in run}) == len(run) >= 3]
        assert moving, "no tracking-invalid burst seen (positions moving, off the path)"
        valid_share = sum(r[1] for r in flight) / len(flight)
        assert 0.3 < valid_share < 0.95
    finally:
        s.close()


@pytest.mark.parametrize("rate", [100.0, 240.0, 360.0])
def test_mocap_at_motive_rates(rate):
    s = _Stream(mocap={"rate_hz": rate})
    try:
        s.run(1.0)
        stamps = np.array([r[0] for r in s.rows])
        assert np.allclose(np.diff(stamps[-50:]), 1.0 / rate, atol=1.1e-3)  # on the 1 kHz physics grid
        assert abs(len(stamps[stamps > 0.5]) - 0.5 * rate) <= 2
    finally:
        s.close()


@pytest.mark.parametrize("rate", [200.0, 240.0, 360.0])
def test_a_frame_shows_the_ball_where_it_was_at_the_frame_stamp(rate):
    """A frame is stamped with its capture time, so it shows the world at that time, also between the
    physics steps (240 and 360 Hz against a 1 kHz physics): sampled at the next step instead, the ball
    is up to 1 ms late in a repeating pattern (7 mm at 7 m/s), which a drag estimate reads as a
    swinging drag. The reference is the ball's own flight from its release, integrated to each stamp."""
    s = _Stream(mocap={"rate_hz": rate})
    try:
        s.run(0.3)
        th = s.w.throw_now(hold_s=0.1)
        s.run(0.6)
        cfg = s.w.cfg
        params = BallParams(cfg.vehicle.g_mps2, th.drag_per_m, cfg.sim.thrower.ball_radius_m)
        flight = [r for r in s.since(th.release_time_s + 0.005) if r[1] and r[0] < th.release_time_s + 0.45]
        assert len(flight) >= 0.4 * rate
        err = [np.linalg.norm(p - propagate(th.release_position_m, th.release_velocity_mps, params,
                                            t - th.release_time_s, s.w.dt_s)[0]) for t, _, p, _ in flight]
        speed = float(np.linalg.norm(th.release_velocity_mps))
        assert speed > 3.0
        # linear interpolation inside a 1 ms step: |a| dt^2 / 8, about 2 um; a step late: mm
        assert max(err) < 2e-5, f"worst {max(err) * 1e3:.3f} mm off the ball's position at the stamp"
    finally:
        s.close()


def test_arena_options_are_validated():
    from gcs.config import ConfigError
    with pytest.raises(ConfigError, match="ball_occlusion_s must be"):
        sitl_config_from_mapping({"sim": {"mocap": {"ball_occlusion_s": [0.3, 0.1]}}})
    with pytest.raises(ConfigError, match="windup_s"):
        sitl_config_from_mapping({"sim": {"thrower": {"before_release": "hand", "hold_s": 0.1, "windup_s": 0.2}}})
    with pytest.raises(ConfigError, match="one of hidden, hand"):
        sitl_config_from_mapping({"sim": {"thrower": {"before_release": "pocket"}}})
