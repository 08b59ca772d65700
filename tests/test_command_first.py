"""Command first (``controller.command_first``, gcs.loop): a frame is answered at once with the last
tick's command law on the frame's own attitude; the tick runs after it.

Flown in lockstep against the simulator through the real codecs (the rig of tests/support/lockstep_rig.py).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.config import config_with
from gcs.io import frames
from gcs.estimation.vehicle import PoseStatus, VehicleEstimator
from gcs.mission.controller import LAW_MAX_AGE_S, Controller, Mode, TickInput, VehicleEstimate
from sim_bridge.config import default_sitl_config
from support.lockstep_rig import Rig


class Recorder:
    """Wraps the rig's controller tick and reflex and its NatNet receive/take: per tick, the frames read, the
    answer's (effect time, attitude, command), the tick's own output, the law it left, and the
    attitude the estimator has for the answer's effect time once it took the frame."""

    def __init__(self, rig: Rig) -> None:
        self.ticks: list[dict] = []
        loop = rig.loop
        c, nat = loop.controller, loop.natnet
        tick, receive, take, reflex = c.tick, nat.receive, nat.take, c.reflex
        self._frames: list = []
        self._answer = None

        def receive_rec(now_s):
            self._answer = None
            return receive(now_s)

        def take_rec(datagrams, now_s):
            self._frames = take(datagrams, now_s)
            return self._frames

        def reflex_rec(t_s, R):
            got = reflex(t_s, R)
            self._answer = (t_s, np.array(R), got)
            return got

        def tick_rec(inp):
            out = tick(inp)
            a = self._answer
            R_est = None
            if a is not None and loop.vehicle.has_track:
                R_est = loop.vehicle.state_at(a[0]).R
            self.ticks.append(dict(inp=inp, own=out, law=c.law, frames=self._frames, answer=a, R_est=R_est,
                                   gated=loop.vehicle.outlier_poses + loop.vehicle.reinits))
            return out

        nat.receive = receive_rec
        nat.take = take_rec
        c.tick = tick_rec
        c.reflex = reflex_rec


def _on(cfg=None):
    return config_with(cfg or default_sitl_config(), controller__command_first=True)


def _fly(cfg, throws: int, seconds: float, seed: int = 1) -> tuple[Rig, Recorder, list]:
    rig = Rig(throws=throws, seed=seed, cfg=cfg)
    rec = Recorder(rig)
    try:
        rig.run(seconds, until=lambda o: o.mode is Mode.DONE)
    finally:
        rig.close()
    return rig, rec, rig.outputs


def test_frames_are_answered_with_the_law_of_the_tick_before_and_every_command_has_its_law():
    cfg = _on()
    rig, rec, outs = _fly(cfg, throws=2, seconds=60.0)
    c = rig.loop.controller
    modes = {o.mode for o in outs}
    assert {Mode.TAKEOFF, Mode.HOVER, Mode.INTERCEPT, Mode.RECOVER, Mode.LAND, Mode.DONE} <= modes
    assert sum(r.hit for r in rig.world.results) == 2
    # every command a tick made came from a law, and that law was kept (none held fixed as a bug)
    assert c.law_mismatches == 0
    answered = [i for i, o in enumerate(outs) if o.on_arrival]
    assert rig.loop.stats.answered_on_arrival == len(answered) > 0.9 * rig.loop.stats.frames
    compared = 0
    for i in answered:
        prev, now = rec.ticks[i - 1], rec.ticks[i]
        t_eff, R, cmd = now["answer"]
        assert t_eff == pytest.approx(now["inp"].t_s + rig.cfg.controller.command_latency_s, abs=1e-12)
        # the command sent is the previous tick's law at this effect time and attitude
        assert (outs[i].thrust_mps2, outs[i].body_rates_flu_radps) == cmd == c.hover_law.law_command(prev["law"], t_eff, R)
        assert prev["own"].send
        if now["gated"] != prev["gated"]:
            continue  # the estimator gated this frame's pose (touch-down): the answer used it all the same
        compared += 1
        # the answer's attitude is the one the estimator has for that instant once it took the frame
        assert np.allclose(R, now["R_est"], atol=1e-12)
        # the tick that answered plans from one tick interval later: where its law will be used
        assert now["inp"].vehicle.t_s - t_eff == pytest.approx(1.0 / rig.cfg.controller.rate_hz, rel=1e-6)
    assert compared > len(answered) - 20
    # the tick's own command is not sent, and the law it left matches it where it was made
    for t in rec.ticks:
        if t["own"].send and t["inp"].vehicle is not None:
            v = t["inp"].vehicle
            assert c.hover_law.law_command(t["law"], v.t_s, v.R) == (t["own"].thrust_mps2, t["own"].body_rates_flu_radps)


def test_what_answering_first_costs_in_hover_is_one_frame_of_the_tick_s_command():
    """The answer flies the previous tick's hover law (position and velocity one frame old, the
    attitude fresh): it is no farther from the tick's own command than that tick's command is from
    the one before (the hover command moves by tenths of m/s^2 and rad/s from frame to frame on the
    mocap noise)."""
    rig, rec, outs = _fly(_on(), throws=0, seconds=16.0)
    answer_off, step = [], []
    for i, o in enumerate(outs):
        own, before = rec.ticks[i]["own"], rec.ticks[i - 1]["own"]
        if o.on_arrival and own.mode is Mode.HOVER and "linear" in own.reason and rec.ticks[i]["inp"].t_s > 12.0:
            answer_off.append((abs(o.thrust_mps2 - own.thrust_mps2),
                               math.dist(o.body_rates_flu_radps[:2], own.body_rates_flu_radps[:2])))
            step.append((abs(before.thrust_mps2 - own.thrust_mps2),
                         math.dist(before.body_rates_flu_radps[:2], own.body_rates_flu_radps[:2])))
    assert len(step) > 300
    med_answer, med_step = np.median(answer_off, axis=0), np.median(step, axis=0)
    assert np.all(med_answer <= 1.1 * med_step), (med_answer, med_step)
    assert np.all(med_answer > 0.0)  # it is the law of the tick before, not this tick's command


def test_command_first_is_the_default_and_off_each_tick_sends_its_own_command():
    assert default_sitl_config().controller.command_first
    cfg = config_with(default_sitl_config(), controller__command_first=False)
    rig, rec, outs = _fly(cfg, throws=0, seconds=8.0)
    assert rig.loop.stats.answered_on_arrival == 0
    assert not any(o.on_arrival for o in outs)
    for o, t in zip(outs, rec.ticks):
        assert (o.thrust_mps2, o.body_rates_flu_radps) == (t["own"].thrust_mps2, t["own"].body_rates_flu_radps)


def test_only_frames_on_the_rhythm_are_answered_the_others_get_the_tick_s_own_command():
    """A frame after a lost one (or sharing a tick) came off the frame rhythm: the law of the tick
    before was planned for the frame one interval on, so the tick sends its own command. Every frame
    answered came alone, next in number, within FRAME_RHYTHM_TOLERANCE of one interval after the
    frame before; the interval's running mean keeps to the frame rate with a fifth of them lost."""
    from gcs.loop import FRAME_RHYTHM_TOLERANCE
    cfg = _on(config_with(default_sitl_config(), sim__mocap__drop_probability=0.2))
    rig, rec, outs = _fly(cfg, throws=0, seconds=10.0)
    period = 1.0 / cfg.sim.mocap.rate_hz
    answered = off = 0
    last = None
    for o, t in zip(outs, rec.ticks):
        if not t["frames"]:
            continue
        f = t["frames"][-1]
        before, last = last, f
        if before is None:
            continue
        on = (len(t["frames"]) == 1 and f.frame_number == before.frame_number + 1
              and abs(f.received_s - before.received_s - period) <= FRAME_RHYTHM_TOLERANCE * period)
        if o.on_arrival:
            answered += 1
            assert on, (before, f)
        elif not on:
            off += 1
            assert (o.thrust_mps2, o.body_rates_flu_radps) == (t["own"].thrust_mps2, t["own"].body_rates_flu_radps)
    assert answered > 0.5 * len(outs) and off > 0.1 * len(outs)
    assert rig.loop.stats.off_rhythm >= off
    assert abs(rig.loop.frame_interval_s - period) < 0.02 * period


def test_a_frame_without_a_tracked_vehicle_is_not_answered_the_tick_sends_its_own():
    cfg = _on(config_with(default_sitl_config(), sim__mocap__invalid_probability=0.2))
    rig, rec, outs = _fly(cfg, throws=0, seconds=10.0)
    untracked = 0
    for o, t in zip(outs, rec.ticks):
        if not t["frames"]:
            assert not o.on_arrival  # no frame, nothing to answer: the tick's own command
            continue
        vb = t["frames"][-1].body("vehicle")
        if vb is None or not vb.tracking_valid:
            untracked += 1
            assert not o.on_arrival
            assert (o.thrust_mps2, o.body_rates_flu_radps) == (t["own"].thrust_mps2, t["own"].body_rates_flu_radps)
    assert untracked > 50
    assert rig.loop.controller.mode is Mode.HOVER


def _hover_input(t: float, cfg) -> TickInput:
    hp = np.array(cfg.arena.hover_point_m)
    v = VehicleEstimate(t + cfg.controller.command_latency_s, hp, np.zeros(3), np.zeros(3), np.eye(3))
    return TickInput(t, v, True, True, True, True)


def test_the_reflex_expires_with_its_law_and_says_nothing_when_the_tick_sent_nothing():
    cfg = default_sitl_config()
    c = Controller(cfg)
    assert c.reflex(0.0, np.eye(3)) is None  # no tick yet
    out = c.tick(TickInput(0.5, None, False, False, False, False))  # no track, no link: WAIT sends nothing
    assert not out.send and c.law is None and c.reflex(0.5, np.eye(3)) is None
    out = c.tick(_hover_input(1.0, cfg))  # WAIT -> PRESTREAM: idle setpoints are sent
    assert out.send and c.law is not None
    t0 = c.law.t0_s
    assert c.reflex(t0, np.eye(3)) == (out.thrust_mps2, out.body_rates_flu_radps)
    assert c.reflex(t0 + LAW_MAX_AGE_S - 1e-6, np.eye(3)) is not None
    assert c.reflex(t0 + LAW_MAX_AGE_S + 1e-6, np.eye(3)) is None  # a stalled loop's law is not flown
    assert c.reflex(t0 - 1e-3, np.eye(3)) is not None  # a frame a little early: ticks plan ahead to it
    assert c.reflex(t0 - LAW_MAX_AGE_S - 1e-6, np.eye(3)) is None  # a law this far ahead is not this frame's


def _rot(rng) -> np.ndarray:
    """A random rotation (a normal 4-vector as a quaternion, normalised by the conversion)."""
    return np.array(frames.matrix_rows_from_quat_xyzw(rng.normal(size=4)))


@pytest.mark.parametrize("seed", range(20))
def test_carry_attitude_carries_a_pose_as_the_filter_does_after_taking_it(seed):
    """The answer's attitude (carry_attitude, before the filter sees the pose) is the attitude the tick's
    estimate has after update_pose with that pose, over random command histories."""
    rng = np.random.default_rng(seed)
    est = VehicleEstimator(mocap_latency_s=0.004, command_latency_s=0.01)
    t = 0.0
    est.update_pose(t, rng.uniform(-1, 1, 3) + [0, 0, 1.5], _rot(rng))
    R0 = tuple(map(tuple, _rot(rng).tolist()))
    assert est.carry_attitude(0.0, R0, 0.02) == R0  # no command in effect: the attitude stays
    for _ in range(30):
        t += rng.uniform(0.002, 0.012)
        est.note_command(t, rng.uniform(5.0, 15.0), rng.uniform(-6, 6, 3))
        if rng.random() < 0.5:
            t_arr = t + rng.uniform(0.0005, 0.003)
            p, R = est.state_at(t_arr - est.mocap_latency_s).position, _rot(rng)
            t_eff = t_arr + rng.uniform(0.005, 0.02)
            carried = np.array(est.carry_attitude(t_arr - est.mocap_latency_s, tuple(map(tuple, R.tolist())), t_eff))
            assert est.update_pose(t_arr, p, R).status is PoseStatus.ACCEPTED
            assert np.allclose(carried, est.state_at(t_eff).R, atol=1e-12)
            t = t_arr
