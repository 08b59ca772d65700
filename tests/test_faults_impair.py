"""The fault machinery on its own: impaired transports, faulty datagrams, the loop clock, profiles.

Real codecs throughout: NatNet frames from ``gcs.io.natnet`` read by the real
``NatNetClient``, MAVLink packets from pymavlink read by the GCS link and the
simulated vehicle's endpoint, all over a ``MemoryNetwork``.
"""

import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav2

from gcs.config import ConfigError, config_reference
from gcs.io import natnet
from gcs.io.clock import LoopClock
from gcs.io.mavlink import LinkSettings, MavlinkLink
from gcs.io.natnet_client import NatNetClient, NatNetClientConfig
from gcs.io.thrust_map import ThrustMap
from gcs.io.transport import MemoryNetwork
from sim_bridge import faults as F
from sim_bridge import impair
from sim_bridge.autopilot import Autopilot
from sim_bridge.config import default_sitl_config
from sim_bridge.quad import QuadParams, QuadState
from sim_bridge.vehicle_link import VehicleLink

REPO = Path(__file__).resolve().parents[1]


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def pymavlink_messages(data: bytes) -> list:
    """The MAVLink 2 messages in ``data`` as pymavlink's robust parser reads them, BAD_DATA left out."""
    p = mav2.MAVLink(None, 0, 0)
    p.robust_parsing = True
    return [m for m in (p.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]


def pair(seed=1):
    net = MemoryNetwork()
    a = net.endpoint(("127.0.0.1", 0))
    clock = Clock()
    b = impair.ImpairedTransport(net.endpoint(("127.0.0.1", 0)), clock, np.random.default_rng(seed), "b")
    return a, b, clock


def pump(a, b, clock, n, dt=0.001, payload=lambda k: k.to_bytes(4, "little")):
    """Send n datagrams a -> b one per dt, reading b after each; returns [(k, read time)]."""
    got = []
    for k in range(n):
        a.sendto(payload(k), b.address)
        while (item := b.recvfrom()) is not None:
            got.append((int.from_bytes(item[0][:4], "little"), clock.t))
        clock.t += dt
    for _ in range(200):  # drain what is still held
        while (item := b.recvfrom()) is not None:
            got.append((int.from_bytes(item[0][:4], "little"), clock.t))
        clock.t += dt
    return got


def test_idle_wrapper_passes_everything_in_order():
    a, b, clock = pair()
    got = pump(a, b, clock, 500)
    assert [k for k, _ in got] == list(range(500))
    assert b.counters.read == 500 and b.counters.dropped == 0


def test_total_loss_drops_while_active_and_nothing_after():
    a, b, clock = pair()
    b.impairment = impair.Impairment(loss=True)
    assert pump(a, b, clock, 100) == []
    b.clear()
    assert [k for k, _ in pump(a, b, clock, 10)] == list(range(10))
    assert b.counters.dropped == 100


def test_burst_loss_fraction_and_burst_lengths():
    a, b, clock = pair(seed=7)
    b.impairment = impair.Impairment(burst_loss=0.2, burst_mean=4.0, burst_max=10)
    n = 40000
    got = {k for k, _ in pump(a, b, clock, n)}
    lost = [k not in got for k in range(n)]
    frac = sum(lost) / n
    runs, run = [], 0
    for x in lost:
        if x:
            run += 1
        elif run:
            runs.append(run)
            run = 0
    assert 0.18 < frac < 0.22, frac
    assert max(runs) <= 10
    assert 3.0 < np.mean(runs) < 4.5  # bursts, not independent drops (those would average 1.25)


def test_delay_jitter_bounds_and_reorders():
    a, b, clock = pair(seed=3)
    b.impairment = impair.Impairment(delay_max_s=0.05)
    got = pump(a, b, clock, 2000)
    assert sorted(k for k, _ in got) == list(range(2000))  # nothing lost
    delays = [t - k * 0.001 for k, t in got]
    assert min(delays) >= -1e-9 and max(delays) <= 0.05 + 0.001 + 1e-9
    order = [k for k, _ in got]
    assert any(x > y for x, y in zip(order, order[1:]))  # jitter reorders


def test_reorder_and_duplicates():
    a, b, clock = pair(seed=4)
    b.impairment = impair.Impairment(reorder=0.2)
    order = [k for k, _ in pump(a, b, clock, 5000)]
    assert sorted(order) == list(range(5000))
    swaps = sum(1 for x, y in zip(order, order[1:]) if x > y)
    assert 800 < swaps < 1200
    a, b, clock = pair(seed=5)
    b.impairment = impair.Impairment(duplicate=0.2)
    got = [k for k, _ in pump(a, b, clock, 5000)]
    assert set(got) == set(range(5000))
    assert 900 < len(got) - 5000 < 1100


def test_injected_datagrams_arrive_at_their_time_from_the_peer():
    a, b, clock = pair()
    a.sendto(b"real", b.address)
    assert b.recvfrom() == (b"real", a.address)
    b.inject(b"fake", at_s=0.01)
    assert b.recvfrom() is None
    clock.t = 0.01
    assert b.recvfrom() == (b"fake", a.address)
    b.inject(b"spoof", src=("127.0.0.1", 999))
    assert b.recvfrom() == (b"spoof", ("127.0.0.1", 999))


# --------------------------------------------------------------------------- NatNet datagrams

def _frame(n=7, bodies=((1, (0.1, 1.5, -0.2)), (2, (3.0, 1.2, 0.5)))):
    return natnet.FrameOfData(frame_number=n, rigid_bodies=tuple(
        natnet.RigidBody(i, p, (0.0, 0.0, 0.0, 1.0), 0.0001, 1) for i, p in bodies), timestamp_s=1.25)


def test_natnet_non_finite_reaches_every_field():
    v = (4, 1)
    data = natnet.encode(_frame(), v)
    log = []
    rewrite = impair.natnet_non_finite(v, np.random.default_rng(0), log)
    seen = set()
    for _ in range(400):
        f = natnet.decode(rewrite(data), v)
        name, value = log[-1]
        seen.add(name)
        if name == "timestamp_s":
            got = f.timestamp_s
        else:
            body = next(b for b in f.rigid_bodies if f"body {b.body_id} " in name + " ")
            field = name.split()[-1]
            got = (list(body.position_m) + list(body.orientation_xyzw) + [body.mean_error_m])[
                impair.NATNET_BODY_FIELDS.index(field)]
        assert got == value or (math.isnan(got) and math.isnan(value))
    assert seen == {f"body {i} {f}" for i in (1, 2) for f in impair.NATNET_BODY_FIELDS} | {"timestamp_s"}
    assert any(math.isnan(x[1]) for x in log) and any(x[1] == math.inf for x in log) \
        and any(x[1] == -math.inf for x in log)


def test_natnet_hidden_ball_and_renumbering():
    v = (3, 1)
    data = natnet.encode(_frame(), v)
    f = natnet.decode(impair.natnet_hide_body(v, 2, absent=False)(data), v)
    assert [b.tracking_valid for b in f.rigid_bodies] == [True, False]
    f = natnet.decode(impair.natnet_hide_body(v, 2, absent=True)(data), v)
    assert [b.body_id for b in f.rigid_bodies] == [1]
    f = natnet.decode(impair.natnet_renumber(1000)(data), v)
    assert f.frame_number == 1007 and f.rigid_bodies == natnet.decode(data, v).rigid_bodies
    assert impair.natnet_renumber(5)(natnet.encode(natnet.KeepAlive())) is None


def test_natnet_client_counts_faulty_frames_and_keeps_good_ones():
    """Garbage, truncated, oversized (a copy of an older frame padded with junk) and non-finite
    frames reach the real client: each is counted, and the good frames between them are all
    delivered with both bodies, the non-finite ones with the bad body left out."""
    net = MemoryNetwork()
    server = net.endpoint(("127.0.0.1", 1510))
    clock = Clock()
    wire = impair.ImpairedTransport(net.endpoint(("127.0.0.1", 0)), clock, np.random.default_rng(2), "c")
    client = NatNetClient(NatNetClientConfig(command_port=1510, bodies={"vehicle": 1, "ball": 2}), transport=wire)
    client.poll(0.0)
    _, addr = server.recvfrom()
    server.sendto(natnet.encode(natnet.ServerInfo("Motive", (3, 1, 0, 0), (4, 1, 0, 0))), addr)
    client.poll(0.001)
    rng = np.random.default_rng(3)
    log = []
    rewrite = impair.natnet_non_finite((4, 1), rng, log)
    for k in range(1, 41):
        data = natnet.encode(_frame(2 * k), (4, 1))
        server.sendto(data, addr)
        wire.inject(impair.garbage(rng))
        wire.inject(impair.truncated(data, rng))
        wire.inject(impair.oversized(data, rng))
        wire.inject(rewrite(natnet.encode(_frame(2 * k + 1), (4, 1))))
        frames = client.poll(0.001 + 0.005 * k)
        assert [f.frame_number for f in frames] == [2 * k, 2 * k + 1]
        assert len(frames[0].bodies) == 2
        assert len(frames[1].bodies) == (2 if log[-1][0] == "timestamp_s" else 1)
    c = client.counters
    bodies = sum(1 for name, _ in log if name.startswith("body"))
    assert c.garbage_dropped == 2 * 40  # the garbage and the truncated ones
    assert c.stale_frames_dropped == 40 and c.datagrams_with_skipped_bytes == 40  # the padded copies
    assert c.nonfinite_bodies_dropped == bodies and c.frames_received == 80


# --------------------------------------------------------------------------- MAVLink datagrams

def _link_pair():
    """The GCS link and the simulated vehicle's endpoint on one MemoryNetwork."""
    cfg = default_sitl_config()
    net = MemoryNetwork()
    v_t = net.endpoint(("127.0.0.1", 0))
    g_t = net.endpoint(("127.0.0.1", 14540))
    ap = Autopilot.from_config(QuadParams.from_config(cfg), cfg.sim.autopilot, cfg.sim.vehicle.body_rate_limit_radps)
    vehicle = VehicleLink(v_t, ap, gcs_address=g_t.address)
    link = MavlinkLink.from_transport(g_t, v_t.address, LinkSettings(), ThrustMap.from_config(cfg.vehicle.thrust_map))
    return vehicle, link, v_t, g_t, ap


def test_mavlink_non_finite_packets_are_valid_packets_that_both_edges_refuse():
    vehicle, link, v_t, g_t, ap = _link_pair()
    s = QuadState.at_rest()
    rng = np.random.default_rng(1)
    log = []
    rewrite = impair.mavlink_non_finite(rng, log)
    enc = mav2.MAVLink(None, 255, 190)
    # up: setpoints with a NaN/inf rate or thrust are refused by the vehicle
    for k in range(30):
        enc.seq = k
        good = enc.set_attitude_target_encode(k, 1, 1, 128, [1, 0, 0, 0], 0.1, 0.2, 0.3, 0.5).pack(enc)
        bad = rewrite(bytes(good))
        msg = pymavlink_messages(bad)[0]  # a valid packet (CRC checks), same sender and sequence
        assert msg.get_srcSystem() == 255 and msg.get_seq() == k
        g_t.sendto(bad, v_t.address)
    vehicle.poll(0.0, s)
    assert vehicle.counters.setpoints_refused == 30 and vehicle.counters.setpoints_accepted == 0
    assert {f for _, f, _ in log} == set(impair.MAVLINK_USED_FLOATS["SET_ATTITUDE_TARGET"])
    # down: telemetry with a non-finite used field is dropped and counted by the GCS
    venc = mav2.MAVLink(None, 1, 1)
    msgs = [venc.attitude_encode(1, 0.1, 0.2, 0.3, 0, 0, 0), venc.attitude_quaternion_encode(1, 1, 0, 0, 0, 0, 0, 0),
            venc.local_position_ned_encode(1, 1, 2, 3, 0, 0, 0), venc.attitude_target_encode(1, 128, [1, 0, 0, 0],
                                                                                          0, 0, 0, 0.5)]
    for k in range(40):
        v_t.sendto(rewrite(bytes(msgs[k % 4].pack(venc))), g_t.address)
    link.poll(1.0)
    assert link.state.counters.non_finite == 40
    assert link.state.attitude is None and link.state.local_position is None


def test_command_nan_only_in_used_parameters():
    rng = np.random.default_rng(2)
    log = []
    rewrite = impair.mavlink_non_finite(rng, log)
    enc = mav2.MAVLink(None, 255, 190)
    arm = bytes(enc.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(enc))
    mode = bytes(enc.command_long_encode(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0).pack(enc))
    land = bytes(enc.command_long_encode(1, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0).pack(enc))
    for _ in range(50):
        rewrite(arm)
        rewrite(mode)
    assert rewrite(land) is None  # NaN is "unused" for NAV_LAND's params in MAVLink: not a fault
    assert {f for m, f, _ in log if m == "COMMAND_LONG"} == {"param1", "param2"}
    cfg = default_sitl_config()
    ap = Autopilot.from_config(QuadParams.from_config(cfg), cfg.sim.autopilot, cfg.sim.vehicle.body_rate_limit_radps)
    assert ap.arm_disarm(0.0, math.nan, 0.0, QuadState.at_rest()).result.name == "DENIED"
    assert ap.set_mode(0.0, 1.0, math.inf, 0.0).result.name == "DENIED"


def test_spoofed_packets_come_from_their_own_systems():
    enc = impair.spoof_encoder(200)
    msgs = pymavlink_messages(impair.spoof_disarm(enc, 1, force=True))
    assert msgs[0].get_srcSystem() == 200 and msgs[0].param1 == 0.0 and msgs[0].param2 == 21196.0
    hb = pymavlink_messages(impair.spoof_heartbeat(impair.spoof_encoder(2, 1)))[0]
    assert hb.get_srcSystem() == 2 and not hb.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED


# --------------------------------------------------------------------------- the loop clock

def test_loop_clock_absorbs_steps_and_keeps_stalls():
    c = LoopClock(0.005, 1.0)
    assert c(10.0) == (10.0, None)
    assert c(10.005) == (10.005, None)
    t, step = c(10.205)  # a 200 ms stall: real time, kept
    assert step is None and t == pytest.approx(10.205)
    t, step = c(70.0)  # forward step
    assert step is not None and step.step_s == pytest.approx(59.795) and t == pytest.approx(10.21)
    t, step = c(5.0)  # backward step
    assert step.step_s == pytest.approx(-65.0) and t == pytest.approx(10.215)
    assert c(5.005) == (pytest.approx(10.22), None)
    assert c.steps == 2
    with pytest.raises(ValueError):
        c(math.nan)
    with pytest.raises(ValueError):
        LoopClock(0.005, 0.001)


# --------------------------------------------------------------------------- profiles and the docs

def test_shipped_profiles_load_and_cover_the_catalogue():
    paths = sorted((REPO / "configs").glob("faults_*.yaml"))
    assert len(paths) >= 4
    used = set()
    for p in paths:
        prof = F.load_fault_profile(p)
        used |= {e.fault for e in prof.faults}
        cfg = F.profile_config_path(p, prof)
        assert cfg is None or cfg.exists()
    assert used == set(F.FAULT_NAMES)


@pytest.mark.parametrize("entry, needle", [
    ({"fault": "mocap_loss_2s"}, "faults[0].fault (one of"),
    ({"fault": "ball_absent", "direction": "up"}, "ball_absent has no direction 'up'"),
    ({"fault": "vehicle_reboot", "phases": ["intercept"]}, "vehicle_reboot cannot be injected at 'intercept'"),
    ({"fault": "mocap_loss_1s", "weight": 0}, "faults[0].weight"),
    ({"fault": "mocap_loss_1s", "phases": ["orbit"]}, "faults[0].phases[0]"),
])
def test_bad_profiles_name_the_field(tmp_path, entry, needle):
    import yaml
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump({"faults": [entry]}))
    with pytest.raises(ConfigError) as e:
        F.load_fault_profile(p)
    assert needle in str(e.value)


def test_docs_failsafe_table_and_profile_reference_are_current():
    design, config = ((REPO / "docs" / name).read_text() for name in ("design.md", "config.md"))
    assert F.failsafe_table() in design, "docs/design.md table of failsafes is stale: regenerate (gcs config --faults)"
    assert config_reference(F.FaultProfile) in config, "docs/config.md fault profile reference is stale"


def test_world_reboot_restarts_the_autopilot_silently_then_from_zero():
    """The simulator's reboot: nothing read or sent while booting; then disarmed, hold, sequence and
    boot clock from zero (what the GCS sees through a real pymavlink parser)."""
    from sim_bridge.world import World
    from sim_bridge.vehicle_link import parse_address
    cfg = default_sitl_config()
    net = MemoryNetwork()
    gcs = net.endpoint(parse_address(cfg.sim.link.gcs_address))
    world = World(cfg, network=net, results_file="")
    parser = mav2.MAVLink(None, 0, 0)

    def heard():
        out = []
        while (item := gcs.recvfrom()) is not None:
            out += [m for m in (parser.parse_buffer(item[0]) or []) if m.get_type() != "BAD_DATA"]
        return out

    world.run_for(3.0)
    before = heard()
    assert max(m.time_boot_ms for m in before if hasattr(m, "time_boot_ms")) > 2900
    old_autopilot = world.autopilot
    world.reboot_vehicle(1.5)
    world.run_for(1.4)
    assert heard() == [] and world.vehicle_booting
    world.run_for(0.2)
    after = heard()
    assert not world.vehicle_booting and world.autopilot is not old_autopilot and not world.autopilot.armed
    assert after[0].get_seq() == 0
    assert max(m.time_boot_ms for m in after if hasattr(m, "time_boot_ms")) < 200
    hb = [m for m in after if m.get_type() == "HEARTBEAT"]
    assert hb and not hb[0].base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED
    world.close()
    gcs.close()
