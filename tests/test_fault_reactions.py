"""Each fault kind, injected once into a lockstep flight, meets its stated reaction.

One flight per test worker (a module fixture): the campaign's own machinery
(impaired transports on all four endpoints, the director's injection, the
per-injection watch that compares what happens with the stated reaction,
truth checks for the flight volume and touch-downs) with the tests choosing
the fault, direction and phase. The simulator runs at 500 Hz physics to keep
the suite short; everything else is the campaign's flight (configs/fault_campaign_flight.yaml).
"""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from gcs.cli.fault_campaign import print_summary
from gcs.harness.faults import Campaign, with_fresh_signing_key
from gcs.harness.faults.campaign import AFTERMATH_S
from gcs.harness.faults.autopilots import VIEWS
from gcs.config import config_with
from sim_bridge import faults as F
from sim_bridge import impair
from sim_bridge.ardupilot import CopterMode
from sim_bridge.config import load_sitl_config

REPO = Path(__file__).resolve().parents[1]

# one flight per worker carries every test's fault into the next: under xdist's default distribution
# the tests a worker got, and so the flight each fault met, changed from run to run (mocap_loss_for_good/up
# failed in 2 of 4 runs at 1fa3c8b). The group runs them in one worker, in this order, as a serial run does
# (conftest.py turns xdist's load distribution into loadgroup).
pytestmark = pytest.mark.xdist_group("fault_reactions_flight")

CASES = [
    # (fault, direction, phase)
    ("mocap_loss_50ms", "down", "hover"),
    ("mocap_loss_200ms", "down", "hover"),
    ("mocap_loss_200ms", "up", "hover"),
    ("mocap_loss_1s", "down", "hover"),
    ("ball_untracked", "down", "hover"),
    ("ball_absent", "down", "hover"),
    ("mocap_frames_jump", "down", "hover"),
    ("mocap_frames_restart", "down", "hover"),
    ("mocap_burst_loss", "down", "hover"),
    ("mocap_delay_jitter", "up", "hover"),
    ("mocap_reorder", "down", "hover"),
    ("mocap_duplicates", "down", "hover"),
    ("mocap_garbage", "up", "hover"),
    ("mocap_truncated", "down", "hover"),
    ("mocap_oversized", "down", "hover"),
    ("mocap_non_finite", "down", "hover"),
    ("mavlink_loss_300ms", "down", "hover"),
    ("mavlink_loss_300ms", "up", "hover"),
    ("mavlink_loss_1s", "down", "hover"),
    ("mavlink_loss_1s", "up", "hover"),
    ("mavlink_burst_loss", "up", "hover"),
    ("mavlink_delay_jitter", "down", "hover"),
    ("mavlink_reorder", "up", "hover"),
    ("mavlink_duplicates", "up", "hover"),
    ("mavlink_garbage", "down", "hover"),
    ("mavlink_truncated", "up", "hover"),
    ("mavlink_oversized", "up", "hover"),
    ("mavlink_non_finite", "down", "hover"),
    ("mavlink_non_finite", "up", "hover"),
    ("spoof_disarm", "up", "hover"),
    ("spoof_setpoint", "up", "hover"),
    ("spoof_heartbeat", "down", "hover"),
    ("clock_step_forward", "host", "hover"),
    ("clock_step_back", "host", "hover"),
    ("mocap_loss_for_good", "down", "hover"),
    ("mavlink_loss_for_good", "down", "hover"),
    ("mavlink_loss_for_good", "up", "hover"),
    ("mocap_loss_for_good", "up", "hover"),
    ("vehicle_reboot", "vehicle", "ground"),
]


def _config():
    return config_with(load_sitl_config(REPO / "configs" / "fault_campaign_flight.yaml"), sim__vehicle__physics_rate_hz=500.0)


@pytest.fixture(scope="module")
def camp():
    profile = F.FaultProfile(faults=tuple(F.FaultEntry(fault=n) for n in F.FAULT_NAMES))
    c = Campaign(_config(), profile, "test", throws=10 ** 6, seed=11)
    while c.loop.controller.mode.value != "hover":
        assert c.tick(inject=False) and c.t < 30.0, "never reached the hover point"
    yield c
    c.close()


SIGNED_CASES = [("spoof_disarm_forced", "up"), ("spoof_disarm", "up"), ("spoof_setpoint", "up"),
                ("spoof_heartbeat", "down")]


def test_catalogue_is_covered():
    kinds = {f for f, _, _ in CASES} | {f for f, _ in SIGNED_CASES}
    assert kinds == set(F.FAULT_NAMES)


@pytest.mark.parametrize("fault, direction, phase", CASES)
def test_stated_reaction_is_seen(camp, fault, direction, phase):
    inj = camp.inject(fault, direction, phase)
    assert not camp.crashes, camp.crashes
    assert inj.met, f"{fault}/{direction}: stated '{F.CATALOGUE[fault].reaction(direction, False).text}', " \
                    f"seen: {inj.seen}"
    assert not inj.departed and not inj.hard_touchdown


def test_the_watch_can_say_not_met(camp, monkeypatch):
    """A 1 s mocap loss judged against 'rides through' must fail, and say why."""
    wrong = dataclasses.replace(F.CATALOGUE["mocap_loss_1s"], reactions={"down": F.RIDES_THROUGH, "up": F.RIDES_THROUGH})
    monkeypatch.setitem(F.CATALOGUE, "mocap_loss_1s", wrong)
    inj = camp.inject("mocap_loss_1s", "down", "hover")
    assert inj.met is False and "FAILSAFE" in inj.seen


def test_without_signing_a_forced_spoofed_disarm_drops_the_vehicle(camp):
    """What signing protects against: PX4 (and the sim) obey a forced disarm from any system in the air."""
    while camp.loop.controller.mode.value != "hover":
        assert camp.tick(inject=False)
    for _ in range(100):
        camp.tick(inject=False)
    assert camp.world.autopilot.armed and camp.world.vehicle.position_m[2] > 1.0
    enc = impair.spoof_encoder(F.SPOOF_COMMAND_SYSTEM)
    camp.wires.mavlink_up.inject(impair.spoof_disarm(enc, 1, force=True), src=("127.0.0.1", 14999))
    camp.tick(inject=False)
    assert not camp.world.autopilot.armed
    while not camp.world.vehicle.on_floor:
        camp.tick(inject=False)
    assert max(camp.touchdowns[-1:]) > 3.0  # a free fall from the hover height, not a landing


@pytest.fixture(scope="module")
def signed_camp(tmp_path_factory):
    cfg = with_fresh_signing_key(_config(), tmp_path_factory.mktemp("key"))
    profile = F.FaultProfile(faults=tuple(F.FaultEntry(fault=n) for n, _ in SIGNED_CASES), signing=True)
    c = Campaign(cfg, profile, "signed", throws=10 ** 6, seed=12)
    while c.loop.controller.mode.value != "hover":
        assert c.tick(inject=False) and c.t < 30.0, "never reached the hover point"
    yield c
    c.close()


@pytest.mark.parametrize("fault, direction", SIGNED_CASES)
def test_with_signing_spoofs_are_rejected(signed_camp, fault, direction):
    inj = signed_camp.inject(fault, direction, "hover")
    assert inj.reaction == F.SIGNING_REJECTS.key
    assert inj.met, inj.seen
    assert signed_camp.world.autopilot.armed


@pytest.fixture(scope="module")
def relanding_camp():
    """A flight of its own: the tests above leave theirs in whatever state their faults made."""
    profile = F.FaultProfile(faults=(F.FaultEntry(fault="mavlink_loss_for_good"),))
    c = Campaign(_config(), profile, "relanding", throws=10 ** 6, seed=13)
    while c.loop.controller.mode.value != "hover":
        assert c.tick(inject=False) and c.t < 30.0, "never reached the hover point"
    yield c
    c.close()


@pytest.mark.parametrize("phase", ["recover", "hover"])
def test_the_take_off_after_the_autopilot_landed_on_its_own_stays_in_the_volume(relanding_camp, phase):
    """Uplink lost for good: PX4's offboard-loss failsafe lands the vehicle while our loop, not yet
    told, still flies its hover law; the link comes back on the ground and the loop takes off again.
    Nothing learnt before may reach that take-off (a wound-up integral fed forward once climbed it
    to 6.75 m under a 4 m ceiling). The campaign's truth check records any departure."""
    departures, flights = len(relanding_camp.departures), relanding_camp.flights
    inj = relanding_camp.inject("mavlink_loss_for_good", "up", phase)
    assert inj.met and "disarmed" in inj.seen, inj.seen
    end = relanding_camp.t + 5.0
    while relanding_camp.t < end:
        assert relanding_camp.tick(inject=False)
    c = relanding_camp
    assert c.flights == flights + 1 and c.loop.controller.mode.value in ("hover", "intercept", "recover")
    assert len(c.departures) == departures, c.departures[departures:]


def test_a_departure_record_keeps_its_deepest_sample(capsys):
    """The campaign's truth check: a departure's record keeps how far out the vehicle went at its
    worst, not only where it first was (a recovery recorded 8 mm out at its first sample had flown
    0.22 m past the wall), and the summary prints it."""
    profile = F.FaultProfile(faults=(F.FaultEntry(fault="mocap_loss_50ms"),))
    c = Campaign(_config(), profile, "depth", throws=10 ** 6, seed=17)
    try:
        while c.loop.controller.mode.value != "hover":
            assert c.tick(inject=False) and c.t < 30.0, "never reached the hover point"
        x_wall = float(c.cfg.arena.volume_max_m[0])
        for out_m in (0.02, 0.10, 0.05):  # teleported past the x wall, at rest, one tick each
            s = c.world.vehicle
            c.world.place_vehicle(dataclasses.replace(s, position_m=np.array([x_wall + out_m, *s.position_m[1:]]),
                                                      velocity_mps=np.zeros(3)))
            assert c.tick(inject=False)
        assert len(c.departures) == 1
        rec = c.departures[0]
        assert rec["position_m"][0] == pytest.approx(x_wall + 0.02, abs=1e-3)
        assert rec["depth_m"] == pytest.approx(0.10, abs=1e-3)
        assert rec["worst_position_m"][0] == pytest.approx(x_wall + 0.10, abs=1e-3)
        summary = c.summary()
        assert summary["departures"] == 1 and summary["departure_records"][0]["depth_m"] == rec["depth_m"]
        print_summary(summary)
        assert "up to 10.0 cm out" in capsys.readouterr().out
    finally:
        c.close()


def test_a_departure_soon_after_a_faults_observation_closed_is_that_faults():
    """An observation closes once the flight has been normal for settle_s; a vehicle handed back in a bad
    state may leave the volume after that (PX4, a 1 s uplink loss: the re-take-off left it 0.6 s after
    the close, and the departure was counted with no fault). Within AFTERMATH_S of the close it is the
    fault's, judged not met; later it is nobody's."""
    profile = F.FaultProfile(faults=(F.FaultEntry(fault="mocap_loss_50ms"),))
    c = Campaign(_config(), profile, "aftermath", throws=10 ** 6, seed=18)

    def out_and_back() -> None:
        s = c.world.vehicle
        x_wall = float(c.cfg.arena.volume_max_m[0])
        c.world.place_vehicle(dataclasses.replace(s, position_m=np.array([x_wall + 0.05, *s.position_m[1:]]),
                                                  velocity_mps=np.zeros(3)))
        assert c.tick(inject=False)
        c.world.place_vehicle(dataclasses.replace(c.world.vehicle, position_m=s.position_m.copy(),
                                                  velocity_mps=np.zeros(3)))
        for _ in range(int(c.cfg.controller.rate_hz)):  # 1 s: longer than a departure record's 0.5 s join
            assert c.tick(inject=False)

    try:
        while c.loop.controller.mode.value != "hover":
            assert c.tick(inject=False) and c.t < 30.0, "never reached the hover point"
        first = c.inject("mocap_loss_50ms", "down", "hover")
        assert first.met and first.closed_s is not None and c.t - first.closed_s < AFTERMATH_S - 0.1
        out_and_back()
        assert c.departures[-1]["fault"] == first.index
        assert first.met is False and first.departed and "after its observation closed" in first.seen
        second = c.inject("mocap_loss_50ms", "down", "hover")
        assert second.met
        while c.t - second.closed_s <= AFTERMATH_S:
            assert c.tick(inject=False)
        out_and_back()
        assert len(c.departures) == 2 and c.departures[-1]["fault"] is None and second.met
        assert c.summary()["reactions_met"] == 1
    finally:
        c.close()


# --------------------------------------------------------------------------- ArduPilot Copter


def _ardupilot_config():
    return config_with(_config(), sim__autopilot__kind="ardupilot", mavlink__autopilot="ardupilot")


@pytest.fixture(scope="module")
def ardupilot_camp():
    """The campaign's flight with the ArduPilot personality (GUID_TIMEOUT 0.1 s, FS_GCS_ENABLE Land); a
    reaction not seen is given up on after 3 s (the judge that must fail waits no longer)."""
    profile = F.FaultProfile(faults=tuple(F.FaultEntry(fault=n) for n in F.FAULT_NAMES), observe_s=3.0)
    c = Campaign(_ardupilot_config(), profile, "ardupilot", throws=10 ** 6, seed=14)
    while c.loop.controller.mode.value != "hover":
        assert c.tick(inject=False) and c.t < 30.0, "never reached the hover point"
    yield c
    c.close()


def test_ardupilot_guided_timeout_is_the_vehicle_s_reaction(ardupilot_camp):
    """Uplink lost 0.3 s: GUID_TIMEOUT after our last setpoint ArduPilot levels and holds altitude in
    GUIDED_NOGPS, saying nothing; our next setpoint is flown again. Judged as ArduPilot does it."""
    c = ardupilot_camp
    texts = len(c.world.link.texts_sent)
    inj = c.inject("mavlink_loss_300ms", "up", "hover")
    assert inj.reaction == F.VEHICLE_FAILSAFE_RETAKE.key
    assert inj.met and "setpoints flown again" in inj.seen, inj.seen
    tick = 1.0 / c.cfg.controller.rate_hz
    assert inj.time_to_react_s <= c.cfg.sim.ardupilot.guid_timeout_s + 2 * tick
    assert c.world.autopilot.mode is CopterMode.GUIDED_NOGPS and c.world.autopilot.armed
    assert len(c.world.link.texts_sent) == texts  # without a message
    assert "GUID_TIMEOUT" in c.summary()["faults"]["mavlink_loss_300ms/up"]["stated_reaction"]


@pytest.mark.parametrize("fault, direction, phase", [("spoof_disarm", "up", "hover"), ("spoof_setpoint", "up", "hover"),
                                                     ("vehicle_reboot", "vehicle", "ground")])
def test_ardupilot_stated_reaction_is_seen(ardupilot_camp, fault, direction, phase):
    # a reboot: ArduPilot streams nothing until asked again, so the GCS sees it only by asking at the
    # heartbeat after the silence (the boot clock then reads back)
    inj = ardupilot_camp.inject(fault, direction, phase)
    assert not ardupilot_camp.crashes, ardupilot_camp.crashes
    if fault == "vehicle_reboot":  # the fixture observes 3 s: too short to take off again, long enough to see it
        assert inj.seen.startswith("restart seen") and inj.time_to_react_s < 0.5, inj.seen
        return
    assert inj.met, f"{fault}/{direction}: seen: {inj.seen}"
    if fault == "spoof_disarm":  # ArduPilot refuses without a text: the ACK says it
        assert inj.detail["ack_result"] == "MAV_RESULT_FAILED" and ardupilot_camp.world.autopilot.armed


def test_a_judge_reading_px4_fields_fails_an_ardupilot_flight(ardupilot_camp, monkeypatch):
    """Judged through PX4's view (Offboard, COM_OF_LOSS_T), the ArduPilot flight never flies our
    setpoints: the same fault that meets its reaction above must not be met."""
    monkeypatch.setitem(VIEWS, "ardupilot", VIEWS["px4"])
    monkeypatch.setattr(ardupilot_camp, "autopilot", VIEWS["px4"])
    inj = ardupilot_camp.inject("mavlink_loss_300ms", "up", "hover")
    assert inj.met is False, inj.seen
