"""The whole controller against the simulator, in one process on a virtual clock.

Same code paths as `gcs sitl --lockstep`: NatNet bytes and MAVLink packets go
through the real codecs over an in-memory network; hits are the simulator's.
"""

import numpy as np
import pytest

from gcs.mission.controller import Action, Mode
from sim_bridge.vehicle_link import parse_address
from support.lockstep_rig import Rig, hovering


def test_takeoff_and_steady_hover(lockstep_rig):
    hovering(lockstep_rig)
    hp = np.array(lockstep_rig.cfg.arena.hover_point_m)
    errs = []
    for _ in range(400):  # 2 s at 200 Hz
        lockstep_rig.run(0.005)
        errs.append(np.linalg.norm(lockstep_rig.world.vehicle.position_m - hp))
    rms = float(np.sqrt(np.mean(np.square(errs))))
    assert lockstep_rig.loop.controller.mode is Mode.HOVER
    assert rms < 0.01, f"hover RMS {rms * 1000:.1f} mm"  # the issue-5 target
    # steady: no bang-bang limit cycle, the command stays near hover thrust
    thrusts = [o.thrust_mps2 for o in lockstep_rig.outputs[-400:]]
    assert max(thrusts) - min(thrusts) < 3.0


@pytest.mark.parametrize("fraction, a_full, bound_m", [(None, None, 0.08), (None, 21.5, 0.12), (1.0, None, None)])
def test_the_take_off_climbs_to_the_hover_point_without_overshooting_the_thrust_map_error(fraction, a_full, bound_m):
    """The simulator's thrust is 3 % above the controller's thrust map (7.5 % in sim_harsh), which the
    hover law learns only once it hovers. A take-off planned at the full thrust limit (fraction 1)
    climbs at its bounds, and over seeds 1-5 overshot the hover point by 5-32 cm (33-58 cm at 7.5 %);
    below the limit (mission.takeoff_thrust_fraction, 0.4 by default) it has room to absorb the error:
    3-6 cm (5-9 cm). Truth heights, three seeds each."""
    from gcs.config import config_with
    from sim_bridge.config import default_sitl_config

    cfg = default_sitl_config()
    if fraction is not None:
        cfg = config_with(cfg, mission__takeoff_thrust_fraction=fraction)
    if a_full is not None:
        cfg = config_with(cfg, sim__vehicle__a_full_mps2=a_full)
    z_hover = cfg.arena.hover_point_m[2]
    overshoots = []
    for seed in (1, 2, 3):
        rig = Rig(cfg=cfg, seed=seed)
        try:
            zs = []
            out = rig.run(20.0, until=lambda o: (zs.append(rig.world.vehicle.position_m[2]), o.mode is Mode.HOVER)[1])
            assert out is not None, "never reached the hover point"
            overshoots.append(max(zs) - z_hover)
        finally:
            rig.close()
    shown = ", ".join(f"{x * 100:.1f}" for x in overshoots)
    if bound_m is None:
        assert max(overshoots) > 0.15, f"the full-limit take-off overshot only {shown} cm"
    else:
        assert max(overshoots) < bound_m, f"overshot the hover point by {shown} cm"


def test_mocap_loss_triggers_failsafe_and_recovers(lockstep_rig):
    hovering(lockstep_rig)
    real_receive = lockstep_rig.natnet.receive
    lockstep_rig.natnet.receive = lambda now_s: (real_receive(now_s), [])[1]  # frames arrive but are lost at the edge
    out = lockstep_rig.run(1.0, until=lambda o: o.mode is Mode.FAILSAFE)
    assert out is not None and "mocap" in out.reason
    assert out.thrust_mps2 < lockstep_rig.cfg.vehicle.g_mps2  # descending, not climbing
    lockstep_rig.natnet.receive = real_receive
    out = lockstep_rig.run(10.0, until=lambda o: o.mode is Mode.HOVER)
    assert out is not None, "did not resume after the track came back"


def test_a_throw_just_after_a_mocap_outage_in_hover_is_taken():
    """faults_all seed 2, throw 136: a 1 s mocap outage in hover ended, the ball left the hand 44 ms
    later and was refused: the resume re-ran the take-off, whose settle at the hover point took
    0.76 s, and only HOVER takes throws. A FAILSAFE begun in the air resumes in RECOVER to the
    quickest stop, and HOVER follows as soon as the vehicle is slow."""
    r = Rig()  # no throws of the simulator's own: only the crafted one
    try:
        hovering(r)
        real_receive = r.natnet.receive
        r.natnet.receive = lambda now_s: (real_receive(now_s), [])[1]  # frames arrive but are lost at the edge
        assert r.run(1.0, until=lambda o: o.mode is Mode.FAILSAFE) is not None
        r.run(0.9 * r.cfg.mission.failsafe_land_after_s)  # 1 s in all, as the campaign's: held, no LAND asked
        r.natnet.receive = real_receive
        out = r.run(1.0, until=lambda o: o.mode is not Mode.FAILSAFE)
        assert out is not None and out.mode is Mode.RECOVER, out
        r.run(0.04)
        r.world.launch_ball([1.8, -3.8, 1.6], [-1.9, 3.6, 5.2], drag_per_m=0.03)
        out = r.run(2.0, until=lambda o: "accepted" in o.event or "refused" in o.event)
        assert out is not None and "accepted" in out.event, out
        r.run(3.0, until=lambda o: len(r.world.results) >= 1)
        assert r.world.results and r.world.results[0].hit, r.world.results
    finally:
        r.close()


def test_heartbeat_loss_triggers_failsafe(lockstep_rig):
    hovering(lockstep_rig)
    lockstep_rig.link.poll = lambda now_s: lockstep_rig.link.state  # nothing read: heartbeats stop arriving
    out = lockstep_rig.run(lockstep_rig.cfg.mavlink.heartbeat_timeout_s + 1.0, until=lambda o: o.mode is Mode.FAILSAFE)
    assert out is not None and "heartbeat" in out.reason


def test_infeasible_throw_is_refused_with_a_reason(lockstep_rig):
    hovering(lockstep_rig)
    # a lob far outside the arena: the vehicle must not try it
    lockstep_rig.world.launch_ball([5.5, 5.5, 1.0], [0.5, 0.5, 6.0], drag_per_m=0.05)
    out = lockstep_rig.run(1.5, until=lambda o: "refused" in o.event)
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
        assert Action.DISARM in out.actions
        r.run(2.0)
        assert len(r.world.results) == 1
        assert r.world.vehicle.position_m[2] < 0.05
        assert not r.link.state.armed
    finally:
        r.close()


def test_garbage_on_both_links_is_counted_and_survived(lockstep_rig):
    hovering(lockstep_rig)
    attacker = lockstep_rig.net.endpoint(("127.0.0.1", 0))
    gcs_address = parse_address(lockstep_rig.cfg.sim.link.gcs_address)
    rng = np.random.default_rng(3)
    for k in range(200):
        attacker.sendto(rng.bytes(int(rng.integers(1, 300))), gcs_address)
        attacker.sendto(rng.bytes(int(rng.integers(1, 300))), lockstep_rig.natnet.local_address)
        if k % 20 == 0:
            # a frame header, and lies after it
            attacker.sendto(b"\x07\x00\xff\xff" + rng.bytes(40), lockstep_rig.natnet.local_address)
        lockstep_rig.run(0.005)
    lockstep_rig.run(1.0)
    assert lockstep_rig.loop.controller.mode is Mode.HOVER
    assert lockstep_rig.natnet.counters.garbage_dropped >= 200
    counters = lockstep_rig.link.state.counters
    assert counters.garbage + counters.bad_crc + counters.truncated > 0
    hp = np.array(lockstep_rig.cfg.arena.hover_point_m)
    assert np.linalg.norm(lockstep_rig.world.vehicle.position_m - hp) < 0.02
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


@pytest.mark.parametrize("occlusion_s, restarts", [(0.2, False), (0.38, True)])
def test_an_occlusion_mid_interception_keeps_the_throw_and_its_time(occlusion_s, restarts):
    """Issue 8 item 2: the ball vanishes for 0.2 s (the filter bridges it) or 0.38 s (the filter restarts,
    drag estimate kept): the controller flies on the prediction, keeps its fixed interception time through
    the occlusion and the throw's id to the end, and the simulator counts a hit. After the ball is back, a
    new time may replace the fixed one only as a re-choice that says why (the prediction moved: a throw
    judged at its confirmation carries a young drag estimate)."""
    r = Rig(throws=1, seed=1)
    try:
        out = r.run(30.0, until=lambda o: o.mode is Mode.INTERCEPT)
        assert out is not None
        t_hat, tid = out.t_hat_s, out.throw.throw_id
        tracks = r.loop.ball.tracks
        r.run(0.15)
        back_s = out.t_s + 0.15 + occlusion_s + 0.1   # the ball seen again, with room for its track to settle
        r.world.occlude_ball(occlusion_s)
        seen = []
        r.run(5.0, until=lambda o: (seen.append(o), len(r.world.results) >= 1)[1])
        # the interception ends when the command-effect time of the next command passes t_hat: 10 ms
        # of command latency and, answering frames first, one tick before (the tick plans for the next)
        flying = [o for o in seen if o.t_s < min(o.t_hat_s or t_hat, t_hat) - 0.01 - 1.0 / r.cfg.controller.rate_hz]
        during = [o for o in flying if o.t_s < back_s]
        assert during and all(o.mode is Mode.INTERCEPT and o.t_hat_s == t_hat for o in during)
        assert all(o.mode is Mode.INTERCEPT for o in flying)
        assert all(o.throw.throw_id == tid and o.throw.in_flight for o in flying)
        changed = [(a, b) for a, b in zip(flying, flying[1:]) if b.t_hat_s != a.t_hat_s]
        assert all("fixed time became infeasible" in b.event or "choosing the time again" in a.event
                   for a, b in changed), [(a.event, b.event) for a, b in changed]
        assert (r.loop.ball.tracks > tracks) is restarts
        assert any("ball track restarted" in o.event for o in seen) is restarts
        ends = [o.event for o in seen if " ended: " in o.event]
        assert len(ends) == 1 and "throw 1 ended: interception time passed" in ends[0], ends
        assert r.world.results[0].hit, r.world.results
    finally:
        r.close()


def test_a_ball_sent_untracked_after_landing_does_not_block_the_next_throws():
    """Issue 8 item 1: with the ball lost from the stream just above the landed height, every throw is still
    detected and flown (before: 1 of 10 attempted)."""
    from sim_bridge.config import sitl_config_from_mapping
    cfg = sitl_config_from_mapping({"sim": {"thrower": {"after_landing": "untracked", "untracked_below_m": 0.1}}})
    r = Rig(throws=3, seed=2, cfg=cfg)
    try:
        r.run(60.0, until=lambda o: len(r.world.results) >= 3)
        recs = r.loop.controller.throw_records
        assert len(r.world.results) == 3 and [x.throw_id for x in recs] == [1, 2, 3]
        assert all(x.decision == "accepted" and x.ended for x in recs), recs
        assert r.loop.ball.expired >= 2  # the track expired after each throw instead of living on
        assert sum(x.hit for x in r.world.results) >= 2
    finally:
        r.close()


def test_an_interception_cut_short_by_a_failsafe_still_ends_its_throw_at_its_time():
    """Mocap lost mid-interception: FAILSAFE drops the attempt; the throw still ends when its interception
    time passes (the ball flying on, or knocked, is not a new throw), and the next throw is flown."""
    r = Rig(throws=2, seed=1)
    try:
        out = r.run(30.0, until=lambda o: o.mode is Mode.INTERCEPT)
        t_hat, tid = out.t_hat_s, out.throw.throw_id
        real_receive = r.natnet.receive
        r.natnet.receive = lambda now_s: (real_receive(now_s), [])[1]
        assert r.run(1.0, until=lambda o: o.mode is Mode.FAILSAFE) is not None
        assert r.t < t_hat - 0.1
        r.natnet.receive = real_receive
        seen = []
        r.run(30.0, until=lambda o: (seen.append(o), len(r.world.results) >= 2)[1])
        ends = [o.event for o in seen if " ended: " in o.event]
        assert ends and f"throw {tid} ended: interception time passed" in ends[0] and "abandoned" in ends[0]
        recs = r.loop.controller.throw_records
        assert [x.throw_id for x in recs] == [tid, tid + 1], recs
        assert recs[0].ended == "interception time passed; recovering" and recs[1].decision == "accepted"
    finally:
        r.close()


def _hard_throws_over_the_rate_limit(factor, throws=6, seed=9):
    """sim_hard throws (seed 9; seed 6 stopped exercising the policy once the interception continued
    the maneuver it flies, mission.keep_split, and seed 3 once a throw's judgement screened again where its
    prediction moved, mission.rescreen_moved_m: at 1.25 seed 9 flies 3 ticks over the limit, 2 of them
    past a best effort within it) flown with controller.over_rate_factor = factor: (interception ticks
    flown over the rate limit, of them those where a best effort within the limit was passed over)."""
    from gcs.cli.sitl import profile_path
    from gcs.config import config_with
    from sim_bridge.config import load_sitl_config

    cfg = config_with(load_sitl_config(profile_path("sim_hard")), controller__over_rate_factor=factor)
    r = Rig(throws=throws, seed=seed, cfg=cfg)
    try:
        r.run(30.0 + 8.0 * throws, until=lambda o: r.world.results.total >= throws)
        assert r.world.results.total == throws
        over = [o.event for o in r.outputs if o.mode is Mode.INTERCEPT and "flying over the rate limit" in o.event]
        return len(over), sum("within the rate limit" in e for e in over), r.world.results
    finally:
        r.close()


def test_over_rate_factor_one_holds_the_rate_limit_where_a_best_effort_exists():
    """1.25 flies plans over the limit where the best effort within it moves the aim 8 cm or more
    (the default 1.1 rarely finds such a plan in six throws); 1.0 never does, and flies over the limit only where nothing within it intercepts."""
    over_default, passed_over_default, _ = _hard_throws_over_the_rate_limit(1.25)
    over_held, passed_over_held, _ = _hard_throws_over_the_rate_limit(1.0)
    assert passed_over_default > 0, "these throws no longer exercise the policy: choose others"
    assert passed_over_held == 0
    assert over_held < over_default
