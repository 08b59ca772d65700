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
    return (kf.x.tobytes(), kf.P.tobytes(), est._t_filter, est._R.tobytes(), est._thrust,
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
