"""Vehicle estimator on a synthetic manoeuvre.

The truth here is a rigid body with what the estimator does not know exactly:
thrust 3 % stronger than commanded, linear drag, a 20 ms body-rate lag (the
estimator assumes the commanded rates act at once), on top of the 10 ms command
delay and 20 ms thrust lag it does model. Mocap: 0.5 mm / 2 mrad noise, 5 ms
latency.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gcs.config import default_config
from gcs.estimation.vehicle import NoTrackError, PoseStatus, VehicleEstimator

G = 9.81
H = 5e-4                 # truth step [s]
CMD_LAT = 0.010
MOCAP_LAT = 0.005


def command(t):
    thrust = G + 3.0 * math.sin(2 * math.pi * t) + (4.0 if 1.5 <= t < 1.8 else 0.0)
    rates = np.array([2.0 * math.sin(2 * math.pi * 0.7 * t), 2.0 * math.sin(2 * math.pi * 0.9 * t + 0.5), 0.5])
    return thrust, rates


def simulate(T=2.6, tick=0.005, tau_a=0.02, tau_w=0.02, scale=1.03, drag=0.05):
    n = int(round(T / H))
    p = np.array([0.0, 0.0, 5.0])          # high enough never to reach the ground (contact) height
    v = np.zeros(3)
    R = np.eye(3)
    a_act, w_act = G, np.zeros(3)
    cmds, pending = [], []
    out = {k: np.empty((n + 1, 3)) for k in ("p", "v", "a")}
    out["R"] = np.empty((n + 1, 3, 3))
    next_tick = 0.0
    for i in range(n + 1):
        t = i * H
        if t >= next_tick - 1e-12:
            th, w = command(next_tick)
            cmds.append((next_tick, th, w))
            pending.append((next_tick + CMD_LAT, th, w))
            next_tick += tick
        while len(pending) > 1 and pending[1][0] <= t + 1e-12:
            pending.pop(0)
        th_c, w_c = (pending[0][1], pending[0][2]) if pending[0][0] <= t + 1e-12 else (G, np.zeros(3))
        acc = R[:, 2] * a_act * scale - np.array([0.0, 0.0, G]) - drag * v
        out["p"][i], out["v"][i], out["a"][i], out["R"][i] = p, v, acc, R
        p = p + v * H + 0.5 * acc * H * H
        v = v + acc * H
        a_act += (th_c - a_act) * (1 - math.exp(-H / tau_a))
        w_act = w_act + (w_c - w_act) * (1 - math.exp(-H / tau_w))
        R = R @ Rotation.from_rotvec(w_act * H).as_matrix()
    out["cmds"] = cmds
    return out


@pytest.fixture(scope="module")
def sim():
    return simulate()


def pose_stream(sim, seed=0, jitter=False, pos_noise=0.0005, att_noise=0.002):
    """(arrival time, truth index, noisy position, noisy R) at 200 Hz or jittered 100-360 Hz."""
    rng = np.random.default_rng(seed)
    T = (len(sim["p"]) - 1) * H
    if jitter:
        tc = np.cumsum(rng.uniform(1 / 360, 1 / 100, int(T * 400)))
    else:
        tc = np.arange(0.0, T, 0.005)
    tc = tc[tc < T - MOCAP_LAT - 0.01]
    for t in tc:
        i = int(round(t / H))
        R = sim["R"][i] @ Rotation.from_rotvec(rng.normal(0, att_noise, 3)).as_matrix()
        yield i * H + MOCAP_LAT, i, sim["p"][i] + rng.normal(0, pos_noise, 3), R


def run(sim, est, poses, use_commands=True, t_from=0.5):
    """Feed commands (as sent up to each arrival) and poses; errors of state_at(arrival) vs truth."""
    cmds = sim["cmds"]
    ci = 0
    errs = []
    for ta, _, z, R in poses:
        while use_commands and ci < len(cmds) and cmds[ci][0] <= ta:
            est.note_command(*cmds[ci])
            ci += 1
        est.update_pose(ta, z, R)
        s = est.state_at(ta)
        j = int(round(ta / H))
        if ta > t_from:
            errs.append(np.concatenate([s.position - sim["p"][j], s.velocity - sim["v"][j],
                                        s.acceleration - sim["a"][j]]))
    if not errs:
        return None, None
    e = np.array(errs)
    norms = np.stack([np.linalg.norm(e[:, 0:3], axis=1), np.linalg.norm(e[:, 3:6], axis=1),
                      np.linalg.norm(e[:, 6:9], axis=1)], axis=1)
    return np.sqrt(np.mean(norms ** 2, axis=0)), norms.max(axis=0)


def make(**kw):
    kw.setdefault("mocap_latency_s", MOCAP_LAT)
    kw.setdefault("command_latency_s", CMD_LAT)
    return VehicleEstimator(**kw)


def snapshot(est):
    kf = est._kf
    return (tuple(kf.x), kf.covariance().tobytes(), est._t_filter, tuple(est._R), est._thrust,
            tuple(est._cmd_t), tuple(est._cmd_thrust), est.accepted_poses, est.outlier_poses, est.reinits)


# --------------------------------------------------------------------- accuracy


@pytest.mark.parametrize("seed", range(2))
@pytest.mark.parametrize("jitter", [False, True])
def test_velocity_and_acceleration_error_bounds(sim, seed, jitter):
    est = make()
    rms, mx = run(sim, est, pose_stream(sim, seed, jitter))
    assert rms[0] < 0.0015 and mx[0] < 0.006          # position [m]
    assert rms[1] < 0.05 and mx[1] < 0.15             # velocity [m/s]
    assert rms[2] < 0.35 and mx[2] < 1.0              # acceleration [m/s^2]
    assert est.outlier_poses == 0 and est.reinits == 0


def test_latency_compensation_reduces_current_position_error(sim):
    with_comp, _ = run(sim, make(), pose_stream(sim, 1))
    without, _ = run(sim, make(mocap_latency_s=0.0), pose_stream(sim, 1))
    assert with_comp[0] < 0.2 * without[0], (with_comp[0], without[0])
    assert with_comp[0] < 0.0015


def test_thrust_input_gives_acceleration_before_position_shows_it(sim):
    with_cmd, _ = run(sim, make(), pose_stream(sim, 2))
    no_cmd, _ = run(sim, make(), pose_stream(sim, 2), use_commands=False)
    assert with_cmd[2] < 0.2 * no_cmd[2], (with_cmd[2], no_cmd[2])
    # the +4 m/s^2 step commanded at 1.5 s acts at 1.51 s (20 ms thrust lag): 40 ms later the
    # estimate has it, while the position has moved by only ~2 mm because of it
    est = make()
    cmds = sim["cmds"]
    ci = 0
    for ta, _, z, R in pose_stream(sim, 2):
        if ta > 1.55:
            break
        while ci < len(cmds) and cmds[ci][0] <= ta:
            est.note_command(*cmds[ci])
            ci += 1
        est.update_pose(ta, z, R)
    s = est.state_at(1.55)
    j = int(round(1.55 / H))
    assert np.linalg.norm(s.acceleration - sim["a"][j]) < 0.5
    before = sim["a"][int(round(1.505 / H))]
    assert np.linalg.norm(sim["a"][j] - before) > 1.0          # the step is really there


@pytest.mark.parametrize("with_commands", [True, False])
def test_hover_is_still(with_commands):
    """Hover commands (thrust g, no rates) or none at all: the estimate stays near rest."""
    rng = np.random.default_rng(4)
    est = make()
    V, A = [], []
    for i in range(400):
        t = i * 0.005
        if with_commands:
            est.note_command(t, G, [0.0, 0.0, 0.0])
        est.update_pose(t, np.array([0.2, -0.1, 1.5]) + rng.normal(0, 0.0005, 3), np.eye(3))
        s = est.state_at(t)
        if i >= 100:
            V.append(s.velocity)
            A.append(s.acceleration)
    V, A = np.array(V), np.array(A)
    v_rms = np.sqrt(np.mean(np.sum(V ** 2, axis=1)))
    a_rms = np.sqrt(np.mean(np.sum(A ** 2, axis=1)))
    if with_commands:
        assert v_rms < 0.05 and a_rms < 0.2, (v_rms, a_rms)
    else:                                   # plain constant-acceleration filter: noisier, unbiased
        assert v_rms < 0.08 and a_rms < 1.5, (v_rms, a_rms)
        assert np.linalg.norm(A.mean(axis=0)) < 0.3
    assert s.age_s == pytest.approx(MOCAP_LAT)


# --------------------------------------------------------------------- faults


def test_outlier_poses_are_gated_and_a_gap_reinitialises(sim):
    est = make()
    poses = list(pose_stream(sim, 3))
    cmds = sim["cmds"]
    ci = 0
    jumps = {100, 250, 251}
    for k, (ta, _, z, R) in enumerate(poses[:300]):
        while ci < len(cmds) and cmds[ci][0] <= ta:
            est.note_command(*cmds[ci])
            ci += 1
        r = est.update_pose(ta, z + (np.array([0.0, 0.2, 0.0]) if k in jumps else 0.0), R)
        assert (r.status is PoseStatus.OUTLIER) == (k in jumps)
    assert est.outlier_poses == 3 and est.reinits == 0
    s = est.state_at(poses[299][0])
    assert np.linalg.norm(s.position - sim["p"][int(round(poses[299][0] / H))]) < 0.003
    ta, _, z, R = poses[299 + 50]                       # 0.25 s later > reinit_after_s
    r = est.update_pose(ta, z, R)
    assert r.status is PoseStatus.REINITIALISED and "gap" in r.reason and est.reinits == 1


@pytest.mark.parametrize("case", ["nan", "far", "inf_t", "shape", "R_scaled", "R_reflect", "R_nan", "R_shape",
                                  "t_equal", "t_earlier", "text"])
def test_bad_pose_raises_and_leaves_state_bit_identical(sim, case):
    est = make()
    poses = list(pose_stream(sim, 0))[:40]
    run(sim, est, poses, t_from=10.0)
    ta, _, z, R = poses[-1]
    before = snapshot(est)
    s0 = est.state_at(ta + 0.01)
    t_new = ta + 0.005
    bad = {
        "nan": (t_new, [np.nan, 0, 1], R), "far": (t_new, [1e5, 0, 1], R), "inf_t": (math.inf, z, R), "shape": (t_new, z[:2], R),
        "R_scaled": (t_new, z, 1.01 * R), "R_reflect": (t_new, z, R @ np.diag([1, 1, -1.0])),
        "R_nan": (t_new, z, np.full((3, 3), np.nan)), "R_shape": (t_new, z, np.eye(2)),
        "t_equal": (ta, z, R), "t_earlier": (ta - 0.001, z, R), "text": ("x", z, R),
    }[case]
    rejected = est.rejected_poses
    with pytest.raises(ValueError):
        est.update_pose(*bad)
    assert snapshot(est) == before
    assert est.rejected_poses == rejected + 1
    s1 = est.state_at(ta + 0.01)
    assert np.array_equal(s0.position, s1.position) and np.array_equal(s0.velocity, s1.velocity)


@pytest.mark.parametrize("args", [(math.nan, 9.8, [0, 0, 0]), (1.0, math.inf, [0, 0, 0]), (1.0, -1.0, [0, 0, 0]),
                                  (1.0, 9.8, [0, 0]), (1.0, 9.8, [0, np.nan, 0]), (0.5, 9.8, [0, 0, 0])])
def test_bad_command_raises_and_changes_nothing(args):
    est = make()
    est.note_command(0.5, 9.81, [0.0, 0.0, 0.0])
    est.update_pose(0.6, [0, 0, 1], np.eye(3))
    before = snapshot(est)
    with pytest.raises(ValueError):
        est.note_command(*args)
    assert snapshot(est) == before and est.rejected_commands == 1


def test_state_at_contract():
    est = make()
    with pytest.raises(NoTrackError):
        est.state_at(0.0)
    est.update_pose(1.0, [0, 0, 1], np.eye(3))
    with pytest.raises(ValueError):
        est.state_at(0.9)                              # before the capture instant (1.0 - 5 ms)
    with pytest.raises(ValueError):
        est.state_at(math.nan)
    s = est.state_at(1.0)
    with pytest.raises(ValueError):
        s.position[0] = 3.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.t_s = 2.0


def test_from_config_takes_latencies_from_their_sections():
    cfg = default_config()
    est = VehicleEstimator.from_config(cfg)
    assert est.mocap_latency_s == cfg.natnet.latency_s
    assert est.command_latency_s == cfg.controller.command_latency_s
    assert est.config == cfg.vehicle_estimator


def test_fuzzed_input_raises_only_value_error_and_state_stays_finite():
    from hypothesis import given, settings, strategies as st

    num = st.floats(allow_nan=True, allow_infinity=True, width=64) | st.floats(-3.0, 3.0)
    rot = st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3).map(lambda r: Rotation.from_rotvec(r).as_matrix())
    anyR = rot | st.lists(st.lists(num, min_size=3, max_size=3), min_size=3, max_size=3)

    @settings(max_examples=60, deadline=None, derandomize=True)
    @given(st.lists(st.tuples(st.booleans(), st.floats(0.0, 2.0) | num, st.lists(num, min_size=3, max_size=3),
                              anyR, num), min_size=1, max_size=30))
    def check(seq):
        est = make()
        est.update_pose(0.0, [0.0, 0.0, 1.0], np.eye(3))
        for is_cmd, t, v, R, a in seq:
            try:
                if is_cmd:
                    est.note_command(t, a, v)
                else:
                    est.update_pose(t, v, R)
            except ValueError:
                pass
        s = est.state_at(est._t_filter + 0.01)
        assert np.all(np.isfinite(s.position)) and np.all(np.isfinite(s.velocity))
        assert np.all(np.isfinite(s.acceleration))
        assert np.allclose(s.R @ s.R.T, np.eye(3), atol=1e-6)

    check()


def test_resting_on_the_ground_with_idle_thrust_then_take_off():
    """Idle thrust on the floor must not predict a fall through it; take-off then shows at once."""
    rng = np.random.default_rng(9)
    est = make()
    z0 = 0.04
    for i in range(400):                                   # 2 s on the ground, idle commands
        t = i * 0.005
        est.note_command(t, 1.0, [0.0, 0.0, 0.0])
        r = est.update_pose(t + MOCAP_LAT, np.array([0.0, 0.0, z0]) + rng.normal(0, 0.0005, 3), np.eye(3))
        assert r.status is not PoseStatus.OUTLIER
    s = est.state_at(400 * 0.005)
    assert est.reinits == 0 and np.linalg.norm(s.velocity) < 0.08 and abs(s.acceleration[2]) < 1.5
    # take-off: 12 m/s^2 commanded at t = 2.0 s acts from 2.01 s (with the 20 ms thrust lag)
    est.note_command(2.0, 12.0, [0.0, 0.0, 0.0])
    s = est.state_at(2.01 + 0.08)
    expected = 12.0 * (1 - math.exp(-0.08 / 0.02)) + 1.0 * math.exp(-0.08 / 0.02) - G
    assert abs(s.acceleration[2] - expected) < 1.0          # the offset carries the ground phase's noise


def test_with_poses_gone_the_command_history_stays_bounded_and_predictions_unchanged():
    """Mocap lost for good while the failsafe keeps commanding at 200 Hz for 30 s. The estimator the loop
    queries every tick keeps a bounded history; its prediction is bit-identical to one integrated from the
    last pose over every command (an estimator never queried keeps them all)."""
    from gcs.estimation.vehicle import STALE_MARGIN_S
    rng = np.random.default_rng(4)
    looped, oracle = make(), make()
    for e in (looped, oracle):
        e.update_pose(0.0, [0.0, 0.0, 1.5], np.eye(3))
    kept = []
    for k in range(1, 6001):
        t = k * 0.005
        thrust, rates = 9.81 + rng.normal(0.0, 0.3), rng.normal(0.0, 0.2, 3)
        looped.state_at(t + CMD_LAT)
        for e in (looped, oracle):
            e.note_command(t, thrust, rates)
        kept.append(looped.commands_kept)
    c = looped.config
    assert max(kept) <= (c.reinit_after_s + STALE_MARGIN_S + c.command_history_s) / 0.005 + 5
    assert kept[-1] <= c.command_history_s / 0.005 + 5 and oracle.commands_kept == 6000
    a, b = looped.state_at(30.0 + CMD_LAT), oracle.state_at(30.0 + CMD_LAT)
    for name in ("position", "velocity", "acceleration", "R"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.age_s == b.age_s > 29.0
    r = looped.update_pose(30.02, [0.0, 0.0, 1.4], np.eye(3))
    assert r.status is PoseStatus.REINITIALISED and "gap" in r.reason


def test_a_pose_that_would_need_dropped_commands_restarts_the_track():
    e = make()
    e.update_pose(0.0, [0.0, 0.0, 1.5], np.eye(3))
    for k in range(1, 1001):  # 5 s of commands, queried: the history before the checkpoint goes
        e.state_at(k * 0.005 + CMD_LAT)
        e.note_command(k * 0.005, 9.81, (0.0, 0.0, 0.0))
    r = e.update_pose(0.1 + MOCAP_LAT, [0.0, 0.0, 1.5], np.eye(3))  # arrives impossibly late
    assert r.status is PoseStatus.REINITIALISED and "dropped" in r.reason


# --------------------------------------------------------------------- the lean filter against filterpy


VE_CFG = default_config().vehicle_estimator


def _close(a, b, what, rel=1e-12):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = max(1.0, float(np.max(np.abs(b))))
    assert np.max(np.abs(a - b)) <= rel * scale, (what, float(np.max(np.abs(a - b))), scale)


def _same_filters(lean, ref, t):
    _close(lean._kf.x, ref._kf.x, "x")
    P = ref._kf.covariance()
    _close(lean._kf.covariance(), P, "P")
    assert np.max(np.abs(P - P.T)) <= 1e-12 * np.max(np.abs(P))        # the reference stays symmetric ...
    off = P - np.kron(P[::3, ::3], np.eye(3))
    assert np.max(np.abs(off)) <= 1e-12 * np.max(np.abs(P))            # ... and per-axis: kron(P_axis, I3)
    a, b = lean.state_at(t), ref.state_at(t)
    for name in ("position", "velocity", "acceleration", "R"):
        _close(getattr(a, name), getattr(b, name), name)
    assert a.age_s == b.age_s


def _flight_script(sim, seed):
    """A seeded flight for both filters: jittered or regular poses, commands (none for the first 0.3 s),
    position jumps (gated), a streak of them (restart) and a gap (restart)."""
    rng = np.random.default_rng(seed)
    poses = list(pose_stream(sim, seed, jitter=seed % 2 == 1))
    jumps = set(rng.choice(np.arange(20, len(poses)), 8, replace=False).tolist())
    half = len(poses) // 2
    streak = int(rng.integers(40, half - 20))          # first half: a streak of jumps, second: a gap
    gap = int(rng.integers(half, len(poses) - 100))
    cmds = [c for c in sim["cmds"] if c[0] >= 0.3]
    ci, out = 0, []
    for k, (ta, _, z, R) in enumerate(poses):
        if gap <= k < gap + 60:
            continue                                   # 60 poses missing: longer than reinit_after_s
        while ci < len(cmds) and cmds[ci][0] <= ta:
            out.append(("cmd", cmds[ci]))
            ci += 1
        if k in jumps or streak <= k < streak + 10:
            z = z + rng.normal(0.0, 0.2, 3)
        out.append(("pose", (ta, z, R)))
    return out


@pytest.mark.parametrize("seed", range(4))
def test_lean_filter_equals_filterpy_over_a_seeded_flight(sim, seed):
    lean, ref = make(), make(kalman="filterpy")
    statuses = []
    for kind, args in _flight_script(sim, seed):
        if kind == "cmd":
            lean.note_command(*args)
            ref.note_command(*args)
            continue
        ra, rb = lean.update_pose(*args), ref.update_pose(*args)
        assert (ra.status, ra.reason) == (rb.status, rb.reason)
        # the innovation is a difference of metres that leaves millimetres (|z| / |y| ~ 5e3): its
        # distance in sigmas agrees to 1e-12 of the position, not of itself
        _close(ra.mahalanobis if math.isfinite(ra.mahalanobis) else 0.0,
               rb.mahalanobis if math.isfinite(rb.mahalanobis) else 0.0, "mahalanobis",
               1e-12 * float(np.max(np.abs(args[1]))) / VE_CFG.position_std_m)
        statuses.append(ra.status)
        _same_filters(lean, ref, args[0] + CMD_LAT)
    # the script reached every branch: updates, gated poses, restarts
    assert {PoseStatus.ACCEPTED, PoseStatus.OUTLIER, PoseStatus.REINITIALISED} <= set(statuses)
    assert lean.reinits >= 2 and lean.outlier_poses >= 6


def test_lean_filter_equals_filterpy_on_the_ground_and_at_take_off():
    rng = np.random.default_rng(11)
    lean, ref = make(), make(kalman="filterpy")
    for i in range(500):
        t = i * 0.005
        thrust = 1.0 if t < 1.5 else 12.0 + rng.normal(0.0, 0.5)   # idle on the floor, then a climb
        rates = rng.normal(0.0, 0.3, 3) if t >= 1.5 else (0.0, 0.0, 0.0)
        z = [0.0, 0.0, 0.04 + (0.5 * 2.2 * (t - 1.55) ** 2 if t > 1.55 else 0.0)] + rng.normal(0, 0.0005, 3)
        for e in (lean, ref):
            e.note_command(t, thrust, rates)
            e.update_pose(t + MOCAP_LAT, z, np.eye(3))
        _same_filters(lean, ref, t + CMD_LAT)
        if i % 7 == 0:                                   # later queries continue from the checkpoint
            _same_filters(lean, ref, t + 0.05)


def test_unknown_kalman_backend_is_refused():
    with pytest.raises(ValueError, match="kalman"):
        make(kalman="ukf")


# --------------------------------------------------------------------- the float propagation against numpy/scipy


def _numpy_prediction(est, t):
    """The module docstring's model, integrated on the estimator's own pieces with numpy and scipy
    (Rotation.from_rotvec for the attitude): an independent statement of what state_at computes."""
    c = est.config
    x = np.array(est._kf.x, dtype=float)
    R = np.array(est._R, dtype=float).reshape(3, 3)
    thrust = est._thrust
    for a, b, idx in est._pieces(est._t_filter, t):
        h = b - a
        u = np.zeros(3)
        if idx >= 0:
            tc, w = est._cmd_thrust[idx], np.array(est._cmd_rates[idx])
            th0 = thrust if math.isfinite(thrust) else tc
            e = math.exp(-h / c.thrust_time_constant_s)
            mean = tc + (th0 - tc) * c.thrust_time_constant_s / h * (1.0 - e)
            thrust = tc + (th0 - tc) * e
            half = Rotation.from_rotvec(w * 0.5 * h).as_matrix()
            R_mid = R @ half
            u = R_mid[:, 2] * mean - np.array([0.0, 0.0, G])
            R = R_mid @ half
            if x[2] <= c.contact_height_m and u[2] + x[8] <= 0.0:
                u = np.zeros(3)
        acc = x[6:9] + u
        x[:3] += x[3:6] * h + 0.5 * acc * h * h
        x[3:6] += acc * h
    return x[:3], x[3:6], R


@pytest.mark.parametrize("seed", range(3))
def test_float_prediction_matches_a_numpy_scipy_statement_of_the_model(sim, seed):
    est = make()
    n = 0
    for kind, args in _flight_script(sim, seed):
        if kind == "cmd":
            est.note_command(*args)
            continue
        est.update_pose(*args)
        for ahead in (0.0, CMD_LAT, 0.037):
            t = args[0] - MOCAP_LAT + ahead
            est._checkpoint = None                      # from the pose, as the statement integrates
            s = est.state_at(t)
            p, v, R = _numpy_prediction(est, t)
            _close(s.position, p, "position", 1e-13)
            _close(s.velocity, v, "velocity", 1e-13)
            _close(s.R, R, "R", 1e-13)
            n += 1
    assert n > 1000


def test_rodrigues_matches_scipy():
    from gcs.estimation.vehicle import _expm_so3
    rng = np.random.default_rng(5)
    for _ in range(2000):
        w, h = rng.normal(0.0, 5.0, 3), rng.uniform(-0.01, 0.01)
        ours = np.array(_expm_so3(tuple(w), h)).reshape(3, 3)
        assert np.allclose(ours, Rotation.from_rotvec(w * h).as_matrix(), rtol=0, atol=1e-15)


def _ignored_setpoints_then_hover(marked: bool) -> list[tuple[float, float]]:
    """A still vehicle (an autopilot holding on its own for 3 s) while full thrust is sent and ignored,
    then hover setpoints it flies again: (t, estimated vertical acceleration) per tick."""
    rng = np.random.default_rng(5)
    est = make()
    p = np.array([0.0, 0.0, 1.0])
    out = []
    for i in range(1400):
        t = i * 0.005
        if t < 1.0 or t >= 4.0:
            est.note_command(t, G, [0.0, 0.0, 0.0])
        elif marked:
            est.note_no_command(t)
        else:
            est.note_command(t, 18.0, [0.0, 0.0, 0.0])
        est.update_pose(t + MOCAP_LAT, p + rng.normal(0, 0.0005, 3), np.eye(3))
        out.append((t, float(est.state_at(t + MOCAP_LAT).acceleration[2])))
    return out


def test_setpoints_the_vehicle_ignores_teach_the_offset_nothing():
    """Marked as not followed (the loop does so while the heartbeat says disarmed or not offboard), the
    ignored setpoints are no model input: the estimate stays still, and when our hover setpoints are
    flown again the offset has not learnt -8 m/s^2 from them."""
    marked = _ignored_setpoints_then_hover(True)
    unmarked = _ignored_setpoints_then_hover(False)
    resume = [a for t, a in marked if 4.0 <= t < 4.3]
    held = np.array([a for t, a in marked if 1.0 <= t < 4.0])  # no model: the plain random-walk filter
    assert np.sqrt(np.mean(held ** 2)) < 1.0, "a still vehicle estimated accelerating"
    assert max(abs(a) for a in resume) < 1.0
    assert min(a for t, a in unmarked if 4.0 <= t < 4.3) < -4.0  # what the mark prevents
    est = make()
    est.note_command(0.0, G, [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="after the last command"):
        est.note_no_command(0.0)
