""".tlog written by MavlinkLink (both directions, both constructors) read back by pymavlink and
mavlogdump.py; the per-tick flight log round trip."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as m2  # noqa: E402

from gcs.io.mavlink import LinkSettings, MavlinkLink  # noqa: E402
from gcs.io.thrust_map import ThrustMap  # noqa: E402
from gcs.io.transport import MemoryNetwork, free_udp_port  # noqa: E402
from gcs.log import (BallEstimateLog, CommandLog, FlightLogWriter, PlanLog, TickRecord,  # noqa: E402
                     TimingsLog, TlogWriter, VehicleEstimateLog, new_log_path, read_flight_log, to_jsonable,
                     sample_path)

MAVLOGDUMP = Path(sys.executable).with_name("mavlogdump.py")
EPOCH = 1_700_000_000.0


class _ToTransport:
    def __init__(self, transport: Any, dest: tuple[str, int]) -> None:
        self.transport, self.dest = transport, dest

    def write(self, buf: bytes) -> None:
        self.transport.sendto(bytes(buf), self.dest)


def read_tlog(path: Path) -> list[Any]:
    conn = mavutil.mavlink_connection(str(path), dialect="common")
    try:
        out = []
        while (m := conn.recv_msg()) is not None:
            out.append(m)
        return out
    finally:
        conn.close()


def _exercise(link: MavlinkLink, vehicle_mav: Any, pump: Any) -> None:
    """Traffic both ways at virtual times 10.0 .. 10.3 s."""
    vehicle_mav.heartbeat_send(m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_PX4, 1, 0, m2.MAV_STATE_STANDBY)
    vehicle_mav.statustext_send(m2.MAV_SEVERITY_INFO, b"ready to fly")
    pump(lambda: link.poll(10.0).statustexts_total == 1)
    link.send_heartbeat(10.1)
    link.send_attitude_target(10.2, 9.81, (0.0, 0.5, 0.0))
    link.arm(now_s=10.3)


def _types(msgs: list[Any]) -> list[tuple[str, int]]:
    return [(m.get_type(), m.get_srcSystem()) for m in msgs]


EXPECTED = [("HEARTBEAT", 1), ("STATUSTEXT", 1), ("HEARTBEAT", 255), ("SET_ATTITUDE_TARGET", 255),
            ("COMMAND_LONG", 255)]


def test_tlog_from_transport_link_read_by_pymavlink_and_mavlogdump(tmp_path: Path) -> None:
    path = tmp_path / "run.tlog"
    net = MemoryNetwork()
    g, v = net.endpoint(), net.endpoint()
    tlog = TlogWriter(path, epoch_offset_s=EPOCH)
    link = MavlinkLink.from_transport(g, None, LinkSettings(), ThrustMap("linear", 20.0), tlog=tlog)
    vehicle = m2.MAVLink(_ToTransport(v, g.address), 1, 1)
    v.sendto(b"\x00garbage\x01", g.address)  # never logged: not a MAVLink packet

    def pump(until: Any) -> None:
        assert until()

    _exercise(link, vehicle, pump)
    link.close()
    tlog.close()
    g.close()
    v.close()
    assert tlog.packets == 5

    msgs = read_tlog(path)
    assert _types(msgs) == EXPECTED
    stamps = [m._timestamp for m in msgs]
    assert stamps == pytest.approx([EPOCH + 10.0, EPOCH + 10.0, EPOCH + 10.1, EPOCH + 10.2, EPOCH + 10.3],
                                   abs=1e-6)
    sat = msgs[3]
    assert sat.type_mask == 128 and sat.body_pitch_rate == pytest.approx(-0.5) and sat.thrust == pytest.approx(
        9.81 / 20.0)
    # the raw layout: 8-byte big-endian microseconds, then the packet
    raw = path.read_bytes()
    assert int.from_bytes(raw[:8], "big") == int(round((EPOCH + 10.0) * 1e6)) and raw[8] == 0xFD

    out = subprocess.run([sys.executable, str(MAVLOGDUMP), "--format", "json", str(path)],
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    dumped = [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
    assert [d["meta"]["type"] for d in dumped] == [t for t, _ in EXPECTED]
    assert dumped[1]["data"]["text"] == "ready to fly"
    assert dumped[4]["data"]["command"] == 400
    assert dumped[0]["meta"]["timestamp"] == pytest.approx(EPOCH + 10.0, abs=1e-3)


def test_tlog_from_url_link(tmp_path: Path) -> None:
    path = tmp_path / "url.tlog"
    port = free_udp_port()
    tlog = TlogWriter(path, epoch_offset_s=EPOCH)
    link = MavlinkLink.from_url(f"udpin:127.0.0.1:{port}", LinkSettings(), ThrustMap("linear", 20.0), tlog=tlog)
    peer = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1,
                                      dialect="common")
    try:
        def pump(until: Any) -> None:
            deadline = time.monotonic() + 2.0
            while not until():
                assert time.monotonic() < deadline, "no traffic"
                time.sleep(0.002)

        _exercise(link, peer.mav, pump)
        got: list[str] = []
        deadline = time.monotonic() + 2.0
        while len(got) < 3 and time.monotonic() < deadline:
            m = peer.recv_match(blocking=False)
            if m is None:
                time.sleep(0.002)
            elif m.get_type() != "BAD_DATA":
                got.append(m.get_type())
        assert got == ["HEARTBEAT", "SET_ATTITUDE_TARGET", "COMMAND_LONG"]
    finally:
        link.close()
        peer.close()
        tlog.close()
    assert _types(read_tlog(path)) == EXPECTED
    out = subprocess.run([sys.executable, str(MAVLOGDUMP), str(path)], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    assert [ln.split(": ", 1)[1].split(" ", 1)[0] for ln in out.stdout.splitlines() if ": " in ln] == \
        [t for t, _ in EXPECTED]


def test_tlog_default_offset_is_wall_clock(tmp_path: Path) -> None:
    path = tmp_path / "wall.tlog"
    mav = m2.MAVLink(None, 1, 1)
    with TlogWriter(path) as w:
        before = time.time()
        w.write(mav.heartbeat_encode(2, 12, 0, 0, 3).pack(mav), 5000.0)
        w.write(mav.heartbeat_encode(2, 12, 0, 0, 3).pack(mav), 5002.5)
        w.write(mav.heartbeat_encode(2, 12, 0, 0, 3).pack(mav), math.nan)  # kept, stamp reused
    msgs = read_tlog(path)
    assert len(msgs) == 3
    assert before - 1 <= msgs[0]._timestamp <= time.time() + 1
    assert msgs[1]._timestamp - msgs[0]._timestamp == pytest.approx(2.5, abs=1e-5)
    assert msgs[2]._timestamp == pytest.approx(msgs[1]._timestamp)


def test_new_log_path_is_unique(tmp_path: Path) -> None:
    a = new_log_path(tmp_path / "runs", ".tlog", wall_time_s=0.0)
    a.write_bytes(b"")
    b = new_log_path(tmp_path / "runs", ".tlog", wall_time_s=0.0)
    assert a.name == "gcs-19700101-000000.tlog" and b.name == "gcs-19700101-000000-1.tlog"


# --------------------------------------------------------------------------- flight log


def _record(t: float) -> TickRecord:
    tt, path = sample_path(lambda ts: np.stack([ts, 0 * ts, 1.5 + 0 * ts], axis=1), t, t + 1.0, n=20)
    return TickRecord(
        t_s=t, state="INTERCEPT", reason="throw detected",
        vehicle=VehicleEstimateLog(p_m=np.array([0.0, 0.1, 1.5]), v_mps=(0.0, 0.0, 0.0),
                                   a_mps2=np.array([0.0, 0.0, math.nan])),
        ball=BallEstimateLog(p_m=[3.0, 0.0, 1.2], v_mps=[-4.0, 0.0, 3.0], drag_per_m=0.08),
        plan=PlanLog(status="OK", t_hat_s=t + 0.6, target_m=np.array([0.3, 0.0, 1.8]), c_x=0.4, c_z=0.7,
                     time_to_rest_s=1.1, path_t_s=tt, path_m=path),
        command=CommandLog(thrust_mps2=11.0, body_rates_flu_radps=np.array([0.1, -0.2, 0.0]), throttle=0.55),
        timings=TimingsLog(tick_latency_ms=0.4, replan_ms=np.float64(0.3)),
        extra={"candidates": np.int64(17), "hit": np.bool_(False)})


def test_flight_log_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "flight.jsonl"
    with FlightLogWriter(path) as w:
        for k in range(5):
            w.write(_record(0.005 * k))
        w.write({"t_s": 1.0, "state": "HOLD", "reason": "mocap lost", "plan": None, "x": math.inf})
    recs = read_flight_log(path)
    assert len(recs) == 6
    r = recs[2]
    assert set(r) == {"t_s", "state", "reason", "vehicle", "ball", "plan", "command", "timings", "extra"}
    assert r["t_s"] == pytest.approx(0.01) and r["state"] == "INTERCEPT" and r["reason"] == "throw detected"
    assert r["vehicle"]["p_m"] == [0.0, 0.1, 1.5] and r["vehicle"]["a_mps2"] == [0.0, 0.0, None]
    assert r["ball"] == {"p_m": [3.0, 0.0, 1.2], "v_mps": [-4.0, 0.0, 3.0], "drag_per_m": 0.08}
    plan = r["plan"]
    assert plan["status"] == "OK" and plan["c_x"] == 0.4 and plan["c_z"] == 0.7 and plan["time_to_rest_s"] == 1.1
    assert plan["t_hat_s"] == pytest.approx(0.61) and plan["target_m"] == [0.3, 0.0, 1.8]
    assert len(plan["path_t_s"]) == 20 and np.asarray(plan["path_m"]).shape == (20, 3)
    assert r["command"] == {"thrust_mps2": 11.0, "body_rates_flu_radps": [0.1, -0.2, 0.0], "throttle": 0.55,
                            "throttle_clipped": False}
    assert r["timings"] == {"tick_latency_ms": 0.4, "replan_ms": 0.3}
    assert r["extra"] == {"candidates": 17, "hit": False}
    assert recs[5] == {"t_s": 1.0, "state": "HOLD", "reason": "mocap lost", "plan": None, "x": None}
    # NaN never reaches the file as a bare NaN token
    assert "NaN" not in path.read_text() and "Infinity" not in path.read_text()


def test_flight_log_defaults_are_null(tmp_path: Path) -> None:
    path = tmp_path / "f.jsonl"
    with FlightLogWriter(path) as w:
        w.write(TickRecord(t_s=0.0, state="IDLE"))
    (r,) = read_flight_log(path)
    assert r["vehicle"] is None and r["plan"] is None and r["command"] is None
    assert r["timings"] == {"tick_latency_ms": None, "replan_ms": None}


def test_flight_log_truncated_last_line_is_dropped(tmp_path: Path) -> None:
    path = tmp_path / "cut.jsonl"
    with FlightLogWriter(path) as w:
        for k in range(3):
            w.write(_record(float(k)))
    full = path.read_bytes()
    last_start = full.rstrip(b"\n").rfind(b"\n") + 1
    path.write_bytes(full[: last_start + 37])  # killed in the middle of the third line
    recs = read_flight_log(path)
    assert [r["t_s"] for r in recs] == [0.0, 1.0]
    path.write_bytes(full + b"\n\n")  # trailing blank lines are fine
    assert len(read_flight_log(path)) == 3


def test_flight_log_damage_in_the_middle_raises(tmp_path: Path) -> None:
    path = tmp_path / "bad.jsonl"
    path.write_text('{"t_s": 0}\n{"t_s": \n{"t_s": 2}\n')
    with pytest.raises(ValueError, match="line 2"):
        read_flight_log(path)


def test_flight_log_refuses_unknown_types(tmp_path: Path) -> None:
    with FlightLogWriter(tmp_path / "x.jsonl") as w:
        with pytest.raises(TypeError):
            w.write({"t_s": 0.0, "obj": object()})
        with pytest.raises(TypeError):
            w.write([1, 2])  # type: ignore[arg-type]
    assert read_flight_log(tmp_path / "x.jsonl") == []


def test_sample_path_validation() -> None:
    t, p = sample_path(lambda ts: np.zeros((len(ts), 3)), 0.0, 2.0)
    assert t.shape == (20,) and p.shape == (20, 3) and t[-1] == 2.0
    for args in ((0.0, math.nan), (1.0, 0.0)):
        with pytest.raises(ValueError):
            sample_path(lambda ts: np.zeros((len(ts), 3)), *args)


def test_flight_log_rotates_by_size_and_keeps_n_files(tmp_path: Path) -> None:
    path = tmp_path / "flight.jsonl"
    line = len(json.dumps(to_jsonable(_record(0.0)), separators=(",", ":"))) + 1
    with FlightLogWriter(path, max_bytes=5 * line + 10, keep=3) as w:
        for k in range(40):
            w.write(_record(float(k)))
        assert w.rotations == 7 and w.records == 40
    files = [path.with_name(f"flight.jsonl.{n}") for n in (3, 2, 1)] + [path]  # oldest first
    assert sorted(tmp_path.iterdir()) == sorted(files)  # .4 and older were dropped
    for f in files:
        assert f.stat().st_size <= 5 * line + 10
    ts = [r["t_s"] for f in files for r in read_flight_log(f)]
    assert ts == [float(k) for k in range(20, 40)]  # the newest 20 records, in order, none split


def test_flight_log_record_larger_than_the_limit_gets_a_file_of_its_own(tmp_path: Path) -> None:
    path = tmp_path / "f.jsonl"
    with FlightLogWriter(path, max_bytes=100, keep=2) as w:
        w.write({"t_s": 0.0})
        w.write({"t_s": 1.0, "big": "x" * 500})
        w.write({"t_s": 2.0})
    assert [r["t_s"] for r in read_flight_log(path.with_name("f.jsonl.2"))] == [0.0]
    assert [r["t_s"] for r in read_flight_log(path.with_name("f.jsonl.1"))] == [1.0]
    assert [r["t_s"] for r in read_flight_log(path)] == [2.0]


def test_flight_log_rotation_comes_from_the_config(tmp_path: Path) -> None:
    from gcs.config import config_with, default_config
    cfg = config_with(default_config(), log__flight_log_max_mb=0.002, log__flight_log_keep=2)
    with FlightLogWriter.from_config(tmp_path / "f.jsonl", cfg.log) as w:
        assert (w.max_bytes, w.keep) == (2000, 2)
        for k in range(100):
            w.write(_record(float(k)))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.jsonl", "f.jsonl.1", "f.jsonl.2"]
    never = FlightLogWriter.from_config(tmp_path / "g.jsonl", default_config().log)
    assert never.max_bytes == 100_000_000
    never.close()
    with pytest.raises(ValueError):
        FlightLogWriter(tmp_path / "h.jsonl", max_bytes=-1)


def test_flight_log_fast_path_writes_what_the_walk_writes() -> None:
    """A plain dict record skips to_jsonable (json's C encoder takes it as it is): seeded records of every
    kind give the same line either way, and those json cannot take as they are still go through the walk."""
    import enum

    from gcs.log import _json_line

    class Colour(enum.Enum):
        RED = 1

    rng = np.random.default_rng(7)
    leaves = [lambda: float(rng.normal()), lambda: int(rng.integers(-5, 5)), lambda: "txt", lambda: None,
              lambda: bool(rng.integers(2)), lambda: np.float64(rng.normal()), lambda: math.nan,
              lambda: np.float32(1.5), lambda: np.int64(3), lambda: np.bool_(True), lambda: Colour.RED,
              lambda: np.arange(3.0), lambda: (1.0, 2.0), lambda: -math.inf]

    def value(depth: int):
        r = rng.integers(0, 10)
        if depth < 3 and r == 0:
            return [value(depth + 1) for _ in range(int(rng.integers(0, 4)))]
        if depth < 3 and r == 1:
            return {f"k{i}": value(depth + 1) for i in range(int(rng.integers(0, 4)))}
        return leaves[int(rng.integers(len(leaves)))]()

    fast = 0
    for _ in range(3000):
        rec = {f"f{i}": value(0) for i in range(int(rng.integers(1, 6)))}
        walked = json.dumps(to_jsonable(rec), allow_nan=False, separators=(",", ":")) + "\n"
        assert _json_line(rec) == walked
        try:
            json.dumps(rec, allow_nan=False)
            fast += 1
        except (TypeError, ValueError):
            pass
    assert 300 < fast < 2700  # both paths were taken


def test_intercept_runs_split_a_log_at_each_interception_and_a_start_rule_begins_them_later() -> None:
    from gcs.log import intercept_runs
    modes = ["hover", "intercept", "intercept", "recover", "intercept", "intercept", "intercept", "hover",
             "intercept"]
    chain = [False, False, False, False, False, True, False, False, False]
    recs = [dict(t_s=float(k), mode=m, chain=c) for k, (m, c) in enumerate(zip(modes, chain))]
    assert [[r["t_s"] for r in run] for run in intercept_runs(recs)] == [[1.0, 2.0], [4.0, 5.0, 6.0], [8.0]]
    runs = intercept_runs(recs, starts=lambda r: r["chain"])
    assert [[r["t_s"] for r in run] for run in runs] == [[5.0, 6.0]]
    assert intercept_runs([]) == [] and intercept_runs(recs[:1]) == []
