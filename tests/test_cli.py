"""The command line as a user runs it: sitl in lockstep with JSON, log and plot; config checks; errors."""

import json
import math
import subprocess
import sys

import pytest

from gcs.cli.main import main


def test_sitl_lockstep_json_log_and_plot(tmp_path):
    out, log, png = tmp_path / "s.json", tmp_path / "f.jsonl", tmp_path / "p.png"
    r = subprocess.run([sys.executable, "-m", "gcs.cli.main", "sitl", "--lockstep", "--throws", "2", "--seed", "2",
                        "--json", str(out), "--log", str(log), "--plot", str(png)],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    s = json.loads(out.read_text())
    for key in ("throws", "detected", "feasible_at_detection", "attempted", "hits", "closest_approach_m",
                "detection_tick_ms", "tick_latency_ms", "replan_ms", "hit_radius_m",
                "thrower"):
        assert key in s
    assert s["throws"] == 2 and len(s["results"]) == 2
    assert r.stdout.count("throw ") >= 2 and "summary (lockstep" in r.stdout
    assert r.stdout.index("planner warm-up") < r.stdout.index("throw ")  # compiled before the flight
    # the body-rate counts of the summary, recounted from the flight log (every interception tick is in it)
    b = s["body_rates"]
    recs = [json.loads(line) for line in log.read_text().splitlines()]
    icpt = [x for x in recs if x["mode"] == "intercept" and x.get("plan")]
    assert b["intercept_ticks"] == len(icpt) > 0
    assert b["planned_max_radps"] == pytest.approx(max(x["plan"]["max_body_rate"] for x in icpt))
    assert b["commanded_max_radps"] == pytest.approx(max(math.hypot(*x["rates"][:2]) for x in icpt))
    assert b["planned_over_ticks"] == sum(x["plan"]["max_body_rate"] > b["omega_max_radps"] + 1e-9 for x in icpt)
    assert b["best_effort_ticks"] == sum("best effort" in (x["event"] or "") for x in icpt)
    assert 0.0 <= b["planned_over_fraction"] <= 1.0 and "body rates while intercepting" in r.stdout
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    tlogs = list((tmp_path / "runs").glob("*.tlog"))
    assert tlogs and tlogs[0].stat().st_size > 1000  # lockstep flights are logged too
    r2 = subprocess.run([sys.executable, "-m", "gcs.cli.main", "plot", str(log), "--out", str(tmp_path / "q.png")],
                        capture_output=True, text=True, timeout=120)
    assert r2.returncode == 0 and (tmp_path / "q.png").exists()


def test_bad_arguments_are_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["sitl", "--throws", "0"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("vehicle:\n  a_max_mps2: -3\n")
    assert main(["sitl", "--lockstep", "--config", str(bad)]) == 2
    assert "vehicle.a_max_mps2" in capsys.readouterr().err
    assert main(["config", "--check", str(bad)]) == 2
    assert main(["nonsense"]) == 2
    assert main(["plot", str(tmp_path / "missing.jsonl")]) == 2


def test_config_command(capsys, tmp_path):
    assert main(["config", "--reference"]) == 0
    assert "`vehicle.a_max_mps2`" in capsys.readouterr().out
    good = tmp_path / "g.yaml"
    good.write_text("mission:\n  strategy: earliest\n")
    assert main(["config", "--check", str(good)]) == 0


def test_charge_compute_is_refused_where_it_cannot_apply(tmp_path, capsys):
    """--charge-compute charges lockstep's virtual clock: refused in real time and with --faults; a bad
    distribution file is named."""
    with pytest.raises(SystemExit, match="--charge-compute needs --lockstep"):
        main(["sitl", "--charge-compute", "measured"])
    with pytest.raises(SystemExit, match="--charge-compute needs --lockstep"):
        main(["sitl", "--lockstep", "--faults", "faults_all", "--charge-compute", "measured"])
    bad = tmp_path / "lat.json"
    bad.write_text("[0.002, -1]")
    assert main(["sitl", "--lockstep", "--throws", "1", "--charge-compute", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "item 1" in err, err


def test_sitl_autopilot_ardupilot_flies_the_ardupilot_personality_end_to_end(tmp_path):
    """--autopilot ardupilot sets both sides: the simulator answers as an ArduPilot Copter (HEARTBEAT
    autopilot 3, GUIDED_NOGPS = custom mode 20 once flying) and the ground station flies it."""
    from pymavlink import mavutil
    out = tmp_path / "s.json"
    r = subprocess.run([sys.executable, "-m", "gcs.cli.main", "sitl", "--lockstep", "--autopilot", "ardupilot",
                        "--throws", "1", "--seed", "3", "--quiet", "--json", str(out)],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    s = json.loads(out.read_text())
    assert s["throws"] == 1 and s["hits"] == 1
    tlog = next((tmp_path / "runs").glob("*.tlog"))
    m = mavutil.mavlink_connection(str(tlog))
    beats = []
    while (msg := m.recv_match(type="HEARTBEAT")) is not None:
        if msg.get_srcSystem() == 1:
            beats.append((msg.autopilot, msg.custom_mode))
    assert beats and {a for a, _ in beats} == {mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA}
    assert 20 in {c for _, c in beats}  # GUIDED_NOGPS
