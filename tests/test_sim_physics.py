"""sim_bridge physics on its own: quad (eqs. 2-3, lags, floor), ball, thrower, hit decision."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.config import sitl_config_from_mapping
from gcs.io.transport import MemoryNetwork
from sim_bridge.ball import BallParams, BallState, propagate, step_ball
from sim_bridge.quad import Quad, QuadInput, QuadParams, QuadState, rotation_exp, step_quad
from sim_bridge.thrower import Thrower, solve_release_velocity
from sim_bridge.world import World, closest_approach

DT = 1e-3
G = 9.81


def _run(p: QuadParams, s: QuadState, u: QuadInput, seconds: float) -> QuadState:
    for _ in range(int(round(seconds / DT))):
        s = step_quad(p, s, u, DT)
    return s


def test_rotation_exp_is_exact_for_constant_rate():
    w = np.array([0.3, -1.2, 2.0])
    R = np.eye(3)
    for _ in range(1000):
        R = R @ rotation_exp(w * DT)
    from scipy.spatial.transform import Rotation
    expect = Rotation.from_rotvec(w * 1.0).as_matrix()
    assert np.allclose(R, expect, atol=1e-12)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-13)


def test_hover_at_true_hover_throttle_is_still():
    p = QuadParams()
    s = _run(p, QuadState.hovering((0.0, 0.0, 1.5), G), QuadInput((0, 0, 0), p.hover_throttle), 2.0)
    assert np.linalg.norm(s.position_m - [0, 0, 1.5]) < 1e-9


def test_quadratic_true_map_and_limits():
    p = QuadParams(a_full_mps2=20.0, thrust_map_kind="quadratic")
    assert p.thrust_from_throttle(0.5) == pytest.approx(5.0)
    assert p.thrust_from_throttle(2.0) == 20.0 and p.thrust_from_throttle(-1.0) == 0.0
    assert p.thrust_from_throttle(p.hover_throttle) == pytest.approx(G)


def test_free_fall_at_zero_thrust_matches_linear_drag_solution():
    p = QuadParams()
    s0 = QuadState(np.array([0.0, 0.0, 10.0]), np.zeros(3), np.eye(3), np.zeros(3), 0.0)
    s = _run(p, s0, QuadInput(), 1.0)
    c = p.linear_drag_per_s
    z = 10.0 - G / c * (1.0 - (1.0 - math.exp(-c)) / c)
    assert s.position_m[2] == pytest.approx(z, abs=2e-4)
    assert s.velocity_mps[2] == pytest.approx(-G / c * (1 - math.exp(-c)), abs=2e-4)


def test_thrust_and_rate_lags_are_first_order():
    p = QuadParams(rate_time_constant_s=0.02, thrust_time_constant_s=0.03)
    s0 = QuadState.hovering((0, 0, 5.0), 0.0)
    s = _run(p, s0, QuadInput((1.0, 0.0, 0.0), 0.5), 0.03)
    assert s.rates_flu_radps[0] == pytest.approx(1.0 - math.exp(-1.5), rel=1e-9)
    assert s.thrust_mps2 == pytest.approx(0.5 * p.a_full_mps2 * (1 - math.exp(-1.0)), rel=1e-9)


def test_command_latency_delays_the_input():
    p = QuadParams(command_latency_s=0.01)
    q = Quad(p, QuadState.hovering((0, 0, 5.0), 0.0))
    q.command(0.0, QuadInput((0, 0, 0), 1.0))
    assert q.effective_input(0.009).throttle == 0.0
    assert q.effective_input(0.010).throttle == 1.0


def test_floor_holds_a_vehicle_below_weight_and_stops_a_falling_one():
    p = QuadParams()
    s = _run(p, QuadState.at_rest((1.0, 2.0, 0.0)), QuadInput((0.5, 0, 0), 0.3), 1.0)
    assert s.on_floor and np.allclose(s.position_m, [1, 2, 0]) and np.allclose(s.R_arena_flu, np.eye(3))
    s = _run(p, QuadState.hovering((0, 0, 0.5), 0.0), QuadInput(), 1.0)
    assert s.on_floor and s.position_m[2] == 0.0 and np.all(s.velocity_mps == 0.0)
    s = _run(p, QuadState.at_rest((0.0, 0.0, 0.0)), QuadInput((0, 0, 0), 0.8), 0.5)  # lift-off
    assert not s.on_floor and s.position_m[2] > 0.1


def test_ball_without_drag_is_exact_parabola_and_rests_on_the_floor():
    bp = BallParams(G, 0.0, 0.02)
    p, v = propagate((0, 0, 1.0), (3.0, 1.0, 4.0), bp, 0.8, DT)
    assert np.allclose(p, [2.4, 0.8, 1.0 + 4.0 * 0.8 - 0.5 * G * 0.64], atol=1e-12)
    s = BallState(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]))
    for _ in range(2000):
        s = step_ball(bp, s, DT)
    assert s.on_floor and s.position_m[2] == pytest.approx(0.02) and np.all(s.velocity_mps == 0)
    t_land = math.sqrt(2 * 0.98 / G)
    assert s.position_m[0] == pytest.approx(t_land, abs=2e-3)


def test_ball_drag_slows_it():
    p_drag, v_drag = propagate((0, 0, 1), (8.0, 0, 3.0), BallParams(G, 0.1), 0.5, DT)
    p_free, _ = propagate((0, 0, 1), (8.0, 0, 3.0), BallParams(G, 0.0), 0.5, DT)
    assert p_drag[0] < p_free[0] - 0.1
    # RK4 at 1 kHz agrees with a 10x finer integration to well below a micrometre
    p_fine, _ = propagate((0, 0, 1), (8.0, 0, 3.0), BallParams(G, 0.1), 0.5, DT / 10)
    assert np.linalg.norm(p_drag - p_fine) < 1e-9


@pytest.mark.parametrize("k", [0.0, 0.05, 0.3])
def test_release_velocity_solve_with_drag(k):
    bp = BallParams(G, k)
    v0, err = solve_release_velocity((4.0, 1.0, 1.2), (0.2, -0.3, 1.6), 1.1, bp, DT)
    assert err < 1e-8
    assert np.linalg.norm(propagate((4.0, 1.0, 1.2), v0, bp, 1.1, DT)[0] - [0.2, -0.3, 1.6]) < 1e-8


def test_thrower_draws_within_the_configured_ranges_and_is_seeded():
    cfg = sitl_config_from_mapping({})
    st = cfg.sim.thrower
    a = Thrower(st, (0, 0, 1.5), G, DT, seed=7)
    b = Thrower(st, (0, 0, 1.5), G, DT, seed=7)
    for _ in range(20):
        ta, tb = a.draw(0.0), b.draw(0.0)
        assert ta == tb
        p0 = np.array(ta.release_position_m)
        aim = np.array(ta.aim_point_m)
        assert st.distance_m[0] <= np.hypot(p0[0], p0[1]) <= st.distance_m[1]
        assert st.release_height_m[0] <= p0[2] <= st.release_height_m[1]
        assert np.hypot(aim[0], aim[1]) <= st.aim_radius_m and abs(aim[2] - 1.5) <= st.aim_height_span_m
        assert st.flight_time_s[0] <= ta.flight_time_s <= st.flight_time_s[1]
        assert st.drag_per_m[0] <= ta.drag_per_m <= st.drag_per_m[1]
        assert ta.aim_error_m < 1e-6


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_thrown_ball_passes_the_aim_point_at_the_drawn_time(seed):
    net = MemoryNetwork()
    with World(network=net, seed=seed) as w:
        w.step_until(0.1)
        th = w.throw_now(hold_s=0.2)
        assert not w.ball_tracked
        w.step_until(th.release_time_s)
        assert w.ball_tracked
        n = int(math.floor(th.flight_time_s / w.dt_s))
        w.step_until(th.release_time_s + n * w.dt_s)
        before = w.ball.position_m.copy()
        w.step()
        after = w.ball.position_m.copy()
        frac = (th.flight_time_s - n * w.dt_s) / w.dt_s
        at_t = before + frac * (after - before)
        assert np.linalg.norm(at_t - th.aim_point_m) < 0.01
        assert np.linalg.norm(before - th.aim_point_m) < 0.03  # the step grid alone is already close
        w.step_until(w.t_s + 3.0)
        assert w.ball.on_floor and w.ball_tracked
        assert len(w.results) == 1 and w.results[0].throw_index == th.index


def test_closest_approach_between_steps():
    d, s = closest_approach(np.array([-0.15, 0.05, 0.0]), np.array([0.15, 0.05, 0.0]))
    assert d == pytest.approx(0.05) and s == pytest.approx(0.5)
    d, s = closest_approach(np.array([0.3, 0, 0]), np.array([0.2, 0, 0]))
    assert d == pytest.approx(0.2) and s == 1.0


def _hovering_world(tmp_path=None, **kw) -> World:
    """A world whose vehicle hovers at (0, 0, 1.5) under the autopilot's API (no sockets needed)."""
    cfg = sitl_config_from_mapping({"sim": {"mocap": {"command_port": 0}, "link": {
        "results_file": str(tmp_path / "results.jsonl") if tmp_path else ""}}})
    w = World(cfg, network=MemoryNetwork(), **kw)
    hover = w.params.hover_throttle
    for t in (0.0, 0.4, 0.8, 1.0):
        w.autopilot.attitude_target(t, 128, (0.0, 0.0, 0.0), hover)
    assert w.autopilot.set_mode(1.0, 1, 6, 0).accepted
    assert w.autopilot.arm_disarm(1.0, 1, 0, w.vehicle).accepted
    w._k = 1000  # the world clock joins the autopilot's at 1.0 s
    w.place_vehicle(QuadState.hovering((0.0, 0.0, 1.5), G), QuadInput((0, 0, 0), hover))
    return w


def _fly(w: World, seconds: float) -> None:
    """Step while streaming the hover setpoint through the autopilot API."""
    for _ in range(int(round(seconds / w.dt_s))):
        w.autopilot.attitude_target(w.t_s, 128, (0.0, 0.0, 0.0), w.params.hover_throttle)
        w.step()


def test_hit_detected_on_a_pass_between_two_physics_steps(tmp_path):
    with _hovering_world(tmp_path) as w:
        _fly(w, 0.1)
        # 300 m/s: 0.3 m per step; both step positions are 0.158 m from the centre,
        # the path between them passes 0.05 m away (hit radius 0.10 m).
        t0 = w.t_s
        w.launch_ball((-0.15 - 0.3 * 3, 0.05, 1.5), (300.0, 0.0, 0.0))
        positions = []
        for _ in range(8):
            _fly(w, w.dt_s)
            positions.append(np.linalg.norm(w.ball.position_m - w.hit_point_m))
            if w.results:
                break
        assert w.results, "pass not detected"
        r = w.results[0]
        assert r.hit and r.distance_m == pytest.approx(0.05, abs=1e-3)
        assert min(positions) > 0.1  # never within the radius at a step time
        assert t0 < r.time_s < w.t_s
        assert any(text.startswith("HIT throw 1 closest 0.050 m (entered 0.050 m)") for _, _, text in w.link.texts_sent)
        import json
        lines = (tmp_path / "results.jsonl").read_text().splitlines()
        assert json.loads(lines[0])["hit"] is True and json.loads(lines[0])["throw_index"] == 1


def test_miss_reports_the_closest_approach():
    with _hovering_world() as w:
        _fly(w, 0.1)
        w.launch_ball((-2.0, 0.5, 1.5), (10.0, 0.0, 0.981))  # back at 1.5 m when abeam
        _fly(w, 1.0)
        assert np.linalg.norm(w.vehicle.position_m - [0, 0, 1.5]) < 1e-6
        assert len(w.results) == 1
        r = w.results[0]
        assert not r.hit and 0.49 < r.distance_m < 0.5001 and r.time_s == pytest.approx(1.3, abs=0.01)
        (text,) = [x for _, _, x in w.link.texts_sent if x.startswith("MISS throw 1 closest ")]
        assert float(text.split()[4]) == pytest.approx(r.distance_m, abs=5e-4) and "entered" not in text


@pytest.mark.parametrize("offset_m", [0.0, 0.02, 0.07])
def test_a_hit_reports_the_closest_approach_not_the_entry(offset_m):
    """Issue 8 item 4: at 6 m/s the ball enters the 0.10 m radius ~6 mm per step; the reported distance is
    where it would have passed closest (on the continuous path), the entry distance is kept apart."""
    with _hovering_world() as w:
        _fly(w, 0.1)
        w.launch_ball((-1.0, offset_m, 1.5), (6.0, 0.0, 0.5 * G / 6.0), drag_per_m=0.0)  # at 1.5 m when abeam
        _fly(w, 0.6)
        (r,) = w.results
        hp = w.hit_point_m
        assert r.hit
        # the vehicle hovers still and the ball falls a little: the oracle is the ballistic path itself
        t = np.linspace(0.0, 0.4, 400001)
        path = np.stack([-1.0 + 6.0 * t, np.full_like(t, offset_m), 1.5 + 0.5 * G / 6.0 * t - 0.5 * G * t * t],
                        axis=1)
        truth = float(np.min(np.linalg.norm(path - hp, axis=1)))
        assert r.distance_m == pytest.approx(truth, abs=2e-4)
        assert 0.094 < r.entry_distance_m <= 0.1
        # knocked at the closest approach: it fell from there with the (hovering) vehicle's velocity
        assert abs(w.ball.position_m[0] - hp[0]) < 0.02 + 6.0 * w.dt_s
