"""End to end over real loopback sockets in real time: `gcs sitl` starts `sim-bridge` as its own
process and flies 5 throws against it through NatNet and MAVLink. Hits are the simulator's."""

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.realtime


def test_gcs_sitl_hits_at_least_four_of_five(tmp_path):
    out = tmp_path / "sitl.json"
    log = tmp_path / "flight.jsonl"
    proc = subprocess.run([sys.executable, "-m", "gcs.cli.main", "sitl", "--throws", "5", "--seed", "1",
                           "--json", str(out), "--log", str(log), "--timeout", "150"],
                          capture_output=True, text=True, timeout=240, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    s = json.loads(out.read_text())
    assert s["mode"] == "realtime" and s["throws"] == 5
    assert s["hit_radius_m"] == pytest.approx(0.10)
    assert s["hits"] >= 4, proc.stdout[-3000:]
    assert s["sim_exit_code"] is None or s["sim_exit_code"] == 0
    for key in ("attempted", "miss_distance_m", "tick_latency_ms", "replan_ms"):
        assert key in s
    assert s["tick_latency_ms"]["p50"] is not None
    # ticking on mocap: latency from the kernel's arrival stamp; most frames get a tick of their own (the ones
    # that do not arrive while a replan runs: see benchmarks/latency.py for the hover figures)
    assert s["loop"]["tick_source"] == "mocap" and s["tick_latency_ms"]["clock"] == "kernel arrival"
    assert s["loop"]["frames"] > 1000 and s["loop"]["frames_coalesced"] < 0.5 * s["loop"]["frames"]
    assert "frame arrival (kernel timestamp) to command sendto" in proc.stdout
    assert log.stat().st_size > 0
    assert "summary (realtime" in proc.stdout
    assert list((tmp_path / "runs").glob("*.tlog")), "no .tlog written"
