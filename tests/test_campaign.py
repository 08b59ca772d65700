"""Every named profile flown in lockstep (a few throws each, small enough for CI) and the campaign command.

The same code as `gcs campaign` / `gcs sitl --lockstep --profile NAME`: real NatNet bytes and MAVLink
packets over an in-memory network, hits counted by the simulator from true states.
"""

import json
import subprocess
import sys

import pytest

from gcs.cli import campaign
from gcs.config import DEFAULT_CONFIG_PATH
from sim_bridge.config import load_sitl_config

THROWS = 2


@pytest.mark.parametrize("profile", list(campaign.PROFILES))
def test_every_profile_flies_its_throws(profile):
    cfg = load_sitl_config(DEFAULT_CONFIG_PATH.parent / f"{profile}.yaml")
    if cfg.sim.mocap.ball_as == "marker" and getattr(cfg.natnet, "ball_source", None) != "markers":
        pytest.skip("the ball comes as a marker: the profile needs natnet.ball_source: markers (GCS side)")
    s = campaign.run_one(profile, None, THROWS, seed=3, quiet=True)
    assert s["throws"] == THROWS and s["profile"] == profile
    # every throw seen as exactly one throw, every feasible one flown, every one ended with a stated reason
    assert s["detected"] == THROWS and s["not_detected"] == 0 and s["extra_detections"] == 0, s["decisions"]
    assert s["feasible_not_attempted"] == 0 and s["attempted"] == s["feasible_at_detection"] >= 1
    assert all(r["ended"] for r in s["throw_records"]), s["throw_records"]
    assert s["hits_among_attempted"] >= 1
    # truth feasibility from the true states: counted, and every truth-feasible throw is in the totals
    assert s["truth_feasible"] + s["truth_unknown"] <= THROWS and s["truth_unknown"] == 0
    assert len(s["truth_feasible_per_throw"]) == THROWS
    assert s["hits_among_truth_feasible"] <= s["truth_feasible"]
    assert all("records" in r and "truth_feasible" in r for r in s["results"])
    assert s["detection_tick_ms"]["n"] >= 3 * THROWS  # the scan ran in steps over several ticks
    sim = s["sim"]
    if profile == "arena_untracked_after_landing":
        assert s["ball_estimator"]["expired"] >= THROWS - 1  # the lost ball's track expired
    if profile == "arena_occlusions":
        assert sim["ball_occlusions"] >= 1 and sim["ball_invalid_bursts"] >= 1
    if profile.startswith("mocap_"):
        rate = float(profile[len("mocap_"):-len("hz")])
        assert s["mocap"]["rate_hz"] == rate
        assert abs(sim["mocap_frames"] / s["loop"]["ticks"] - 1.0) < 0.02  # one frame per tick


def test_runs_planned_and_unknown_profiles_refused():
    runs = campaign.plan_runs(None, strategies=True)
    assert runs[:len(campaign.PROFILES)] == [(p, None) for p in campaign.PROFILES]
    assert runs[len(campaign.PROFILES):] == [("sim_hard", s) for s in ("earliest", "lowest_speed", "largest_margin")]
    for p in campaign.PROFILES:
        assert (DEFAULT_CONFIG_PATH.parent / f"{p}.yaml").is_file()
    with pytest.raises(SystemExit, match="no profile 'nonsense'"):
        campaign.plan_runs("default,nonsense", strategies=False)


def test_campaign_command_writes_summaries_and_the_table(tmp_path):
    r = subprocess.run([sys.executable, "-m", "gcs.cli.main", "campaign", "--only", "mocap_240hz", "--throws", "1",
                        "--seed", "2", "--out", str(tmp_path / "c"), "--quiet"],
                       capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    summary = json.loads((tmp_path / "c" / "mocap_240hz.json").read_text())
    rows = json.loads((tmp_path / "c" / "campaign.json").read_text())["rows"]
    assert summary["throws"] == 1 and summary["profile"] == "mocap_240hz"
    assert rows[0]["profile"] == "mocap_240hz" and rows[0]["throws"] == 1
    assert "| mocap_240hz | middle | 1 | 1 |" in r.stdout
