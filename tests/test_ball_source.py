"""The ball as the stream carries it: an unlabeled marker among strays, ghosts and a hand, or a
rigid body; frames bunched after delivery stalls, timed by their own stamps; and a ball source that
finds nothing says so, with what the stream does carry.

Whole flights in lockstep (the real NatNet and MAVLink codecs over an in-memory network, the
simulator's markers, strays, ghosts, hand and stalls); hits are the simulator's, from truth.
"""

from __future__ import annotations

import re

from gcs.config import config_with
from gcs.mission.controller import Mode
from gcs.harness.lockstep import LockstepFlight
from sim_bridge.config import default_sitl_config, load_sitl_config
from gcs.config import DEFAULT_CONFIG_PATH


def _events(f: LockstepFlight) -> list[str]:
    return [e for _, e in f.loop.stats.events]


def test_a_rigid_body_source_on_a_marker_stream_says_so_and_names_the_option():
    cfg = config_with(default_sitl_config(), natnet__ball_source="rigid_body", sim__mocap__ball_as="marker",
                      sim__mocap__strays=3, sim__thrower__interval_s=600.0)
    f = LockstepFlight(cfg)
    try:
        f.run(9.0)
        said = [e for e in _events(f) if e.startswith("natnet.ball_source is rigid_body")]
        # once after 2 s of frames, again every 5 s while it lasts
        assert len(said) == 2, _events(f)
        assert "no rigid body 'ball'" in said[0] and re.search(r"[23] unlabeled markers", said[0])  # strays flicker
        assert "set natnet.ball_source: markers" in said[0]
    finally:
        f.close()


def test_a_marker_source_on_a_rigid_body_stream_names_the_body():
    cfg = config_with(default_sitl_config(), natnet__ball_source="markers", sim__mocap__ball_as="rigid_body",
                      sim__thrower__interval_s=600.0)
    f = LockstepFlight(cfg)
    try:
        f.run(4.0)
        said = [e for e in _events(f) if e.startswith("natnet.ball_source is markers")]
        assert len(said) == 1, _events(f)
        assert "ball (#2)" in said[0] and "natnet.ball_source: rigid_body and natnet.ball_body: ball" in said[0]
    finally:
        f.close()


def _markers_hard(**over):
    cfg = load_sitl_config(DEFAULT_CONFIG_PATH.parent / "arena_markers_hard.yaml")
    return config_with(cfg, **over)


def test_the_ball_among_strays_ghosts_and_a_hand_is_found_and_hit():
    """arena_markers_hard (the ball an unlabeled marker, held visibly in a hand with its own marker,
    4 strays, ghosts at 5 Hz, id changes, stalls): three throws, each confirmed once and hit."""
    f = LockstepFlight(_markers_hard(), throws=3)
    try:
        f.run(40.0, until=lambda o: len(f.world.results) >= 3)
        res = list(f.world.results)
        assert len(res) == 3 and all(r.hit for r in res), (res, f.events)
        tr = f.loop.markers
        # each ball confirmed (a ball knocked by the vehicle flies on and may be confirmed again: it is
        # no new throw), no stray, ghost or hand ever
        assert tr is not None and tr.confirmations >= 3, tr.counters()
        assert f.world.ghosts_made > 0 and tr.ghosts_ignored > 0
        recs = f.loop.controller.throw_records
        assert [r.decision for r in recs] == ["accepted"] * 3
        assert f.loop.controller.stats["throws_seen"] == 3
    finally:
        f.close()


def test_delivery_stalls_bunch_frames_but_not_the_ball_or_the_vehicle():
    """Stalls of 150 ms about every 1.5 s, the held frames then delivered at once with their true
    stamps: every throw is hit, none is ended as a new ball, no FAILSAFE, no clock re-basing."""
    f = LockstepFlight(_markers_hard(sim__mocap__stall_every_s=1.5, sim__mocap__stall_s=[0.15, 0.15],
                                     sim__mocap__stall_then="burst"), throws=3)
    try:
        f.run(40.0, until=lambda o: len(f.world.results) >= 3)
        res = list(f.world.results)
        assert f.world.mocap_stalls >= 5
        assert len(res) == 3 and all(r.hit for r in res), (res, f.events)
        ev = _events(f)
        assert not any("prediction does not explain" in e for e in ev), ev
        # in the air a stall is flown on prediction (on the ground, before take-off, a FAILSAFE is the rule)
        airborne = ("takeoff", "hover", "intercept", "recover")
        fs = [tr for tr in f.loop.controller.transitions if tr[1] in airborne and tr[2] == "failsafe"]
        assert not fs, fs
        assert any("flying on prediction" in e for e in ev)
        assert f.loop.stats.frame_clock_resets == 0 and f.loop.stats.frames_by_arrival == 0
        assert f.loop.stats.rejected_vehicle_poses == 0
        assert f.loop.controller.mode is not Mode.FAILSAFE
    finally:
        f.close()
