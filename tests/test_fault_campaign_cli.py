"""`gcs sitl --lockstep --faults PROFILE`: a small campaign end to end, through the command a user runs."""

import json
from pathlib import Path

import pytest

from gcs.cli import sitl

REPO = Path(__file__).resolve().parents[1]
PER_FAULT_KEYS = {"stated_reaction", "injected", "met", "not_met", "time_to_react_worst_s", "left_volume",
                  "throws_lost", "seen", "phases"}


def test_small_campaign_writes_the_summary(tmp_path):
    out = tmp_path / "faults.json"
    rc = sitl.main(["--lockstep", "--faults", str(REPO / "configs" / "faults_all.yaml"), "--throws", "3",
                    "--seed", "5", "--json", str(out), "--quiet"])
    s = json.loads(out.read_text())
    assert rc == 0
    assert s["throws"] == 3 and s["injected"] >= 3
    assert s["crashes"] == {"software": 0, "hard_touchdowns": 0} and s["departures"] == 0
    assert s["reactions_met"] == s["injected"], [i["seen"] for i in s["injections"] if not i["met"]]
    assert s["hits_lost_after_fault_ended"] == 0
    assert sum(e["injected"] for e in s["faults"].values()) == s["injected"]
    for key, e in s["faults"].items():
        assert PER_FAULT_KEYS <= set(e), key
    for inj in s["injections"]:
        assert inj["start_s"] <= inj["end_s"] <= inj["closed_s"] and inj["met"] is not None and inj["seen"]


def test_faults_need_lockstep():
    with pytest.raises(SystemExit, match="--faults needs --lockstep"):
        sitl.main(["--faults", str(REPO / "configs" / "faults_all.yaml")])


def test_gcs_faults_refuses_what_is_not_a_fault_summary(tmp_path, capsys):
    from gcs.cli import fault_campaign

    plain = tmp_path / "sitl.json"
    plain.write_text(json.dumps({"mode": "lockstep", "throws": 3}))  # a `gcs sitl --json` without --faults
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    for path, why in ((plain, "not a fault-campaign summary"), (broken, "cannot read a JSON summary"),
                      (tmp_path / "absent.json", "cannot read a JSON summary")):
        with pytest.raises(SystemExit) as e:
            fault_campaign.main([str(path)])
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert str(path) in err and why in err, err


def test_a_config_that_replaces_the_profile_s_flight_config_is_said(tmp_path, capsys):
    """--config with --faults flies that config instead of the one the profile names: said on stderr."""
    cfg = tmp_path / "mine.yaml"
    cfg.write_text("controller:\n  over_rate_factor: 1.1\n")
    out = tmp_path / "f.json"
    rc = sitl.main(["--lockstep", "--faults", str(REPO / "configs" / "faults_all.yaml"), "--config", str(cfg),
                    "--throws", "1", "--seed", "5", "--json", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 0 and out.exists()
    assert f"warning: {cfg} replaces the flight config" in err and "fault_campaign_flight.yaml" in err, err


def test_a_small_ardupilot_campaign_is_judged_as_ardupilot_reacts(tmp_path):
    """`--autopilot ardupilot`: the simulator plays ArduPilot Copter, and each reaction is judged by what
    ArduPilot does (uplink loss: GUID_TIMEOUT levels it in GUIDED_NOGPS; a spoofed disarm: COMMAND_ACK
    FAILED, no text). Judged by PX4's fields, the uplink losses would not be met."""
    profile = tmp_path / "faults_ardupilot.yaml"
    profile.write_text(f"config: {REPO / 'configs' / 'fault_campaign_flight.yaml'}\nfaults:\n"
                       "  - {fault: mavlink_loss_300ms, direction: up}\n  - {fault: mavlink_loss_1s, direction: up}\n"
                       "  - {fault: spoof_disarm}\n  - {fault: spoof_heartbeat}\n")
    out = tmp_path / "faults.json"
    rc = sitl.main(["--lockstep", "--faults", str(profile), "--autopilot", "ardupilot", "--throws", "2",
                    "--seed", "5", "--json", str(out), "--quiet"])
    s = json.loads(out.read_text())
    assert rc == 0 and s["autopilot"] == "ardupilot"
    assert s["injected"] >= 3 and {i["fault"] for i in s["injections"]} >= {"mavlink_loss_300ms", "mavlink_loss_1s"}
    assert s["reactions_met"] == s["injected"], [(i["fault"], i["seen"]) for i in s["injections"] if not i["met"]]
    assert s["crashes"] == {"software": 0, "hard_touchdowns": 0} and s["departures"] == 0
    assert "GUID_TIMEOUT" in s["faults"]["mavlink_loss_300ms/up"]["stated_reaction"]
