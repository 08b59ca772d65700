"""The live view (--live) and the recording (--mcap, gcs export), read by independent readers.

The MCAP is read with the ``mcap`` library and its messages decoded with ``protobuf`` from the
schemas the file carries; the live view is read by a plain ``websockets`` client speaking the
Foxglove WebSocket protocol v1. Both are checked against the flight log of the same run.
"""

from __future__ import annotations

import asyncio
import base64
import dataclasses
import errno
import io
import json
import logging
import socket
import struct
import subprocess
import sys
import math
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("foxglove")
mcap_reader = pytest.importorskip("mcap.reader")
websockets = pytest.importorskip("websockets")
pytest.importorskip("google.protobuf")
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory  # noqa: E402

from gcs.config import load_config  # noqa: E402
from gcs.live.outputs import RecordSocket  # noqa: E402
from gcs.live.tee import TeeSink  # noqa: E402
from gcs.live.views import DEFAULT_SCENE_RATE_HZ, FlightViewer, SceneSettings, tilt_quaternion  # noqa: E402
from gcs.live.worker import decode_record, encode_record  # noqa: E402

EXPECTED_SCHEMAS = {
    "/arena": ("foxglove.SceneUpdate", "protobuf"),
    "/tf": ("foxglove.FrameTransform", "protobuf"),
    "/vehicle/pose": ("foxglove.PoseInFrame", "protobuf"),
    "/ball": ("foxglove.SceneUpdate", "protobuf"),
    "/plan": ("foxglove.SceneUpdate", "protobuf"),
    "/series": ("gcs.Series", "jsonschema"),
    "/log": ("foxglove.Log", "protobuf"),
}
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]  # the SDK's server names protocol v1 the latter


def gcs(*args: str, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs.cli.main", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd)


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def decoder(schema_name: str, file_descriptor_set: bytes):
    """The protobuf message class of ``schema_name`` from a serialized FileDescriptorSet."""
    pool = descriptor_pool.DescriptorPool()
    pending = list(descriptor_pb2.FileDescriptorSet.FromString(file_descriptor_set).file)
    while pending:  # dependencies first, in whatever order the set lists them
        fd = pending.pop(0)
        try:
            pool.Add(fd)
        except TypeError:
            pending.append(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def per_throw(summary: dict) -> tuple:
    """What a lockstep flight decided and hit, throw by throw (no wall-clock figures)."""
    return summary["results"], summary["decisions"], summary["throw_records"]


def read_mcap(path: Path) -> tuple[dict, dict, dict]:
    """(topic -> schema/encoding/count, topic -> [(log_time, data)], metadata)."""
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f)
        summary = reader.get_summary()
        channels = {ch.topic: dict(schema=summary.schemas[ch.schema_id].name,
                                   schema_encoding=summary.schemas[ch.schema_id].encoding,
                                   schema_data=summary.schemas[ch.schema_id].data,
                                   encoding=ch.message_encoding,
                                   count=summary.statistics.channel_message_counts.get(cid, 0))
                    for cid, ch in summary.channels.items()}
        messages: dict[str, list] = {t: [] for t in channels}
        for _, ch, m in reader.iter_messages(log_time_order=False):
            messages[ch.topic].append((m.log_time, m.data))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    return channels, messages, meta


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One lockstep throw with --log, --mcap and --json (no viewer connected)."""
    d = tmp_path_factory.mktemp("recorded")
    r = gcs("sitl", "--lockstep", "--throws", "1", "--seed", "1", "--quiet", "--log", "f.jsonl", "--mcap", "f.mcap",
            "--json", "s.json", cwd=d)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    records = [json.loads(line) for line in (d / "f.jsonl").read_text().splitlines()]
    return dict(dir=d, stdout=r.stdout, records=records, summary=json.loads((d / "s.json").read_text()))


def scene_due(records: list[dict], rate_hz: float = DEFAULT_SCENE_RATE_HZ) -> list[bool]:
    """Per record, whether it draws the ball and the plan: the first in its 1/rate s slot of flight time,
    or one that starts a throw's ball or a plan (every record at rate 0), from the log alone."""
    due, slot, shown_ball, shown_plan = [], None, None, False
    for r in records:
        ball, plan = r.get("ball") is not None, bool(r.get("plan"))
        now = math.floor(r["t_s"] * rate_hz) if rate_hz > 0 else len(due)
        due.append(now != slot or (ball and r.get("throw") != shown_ball) or (plan and not shown_plan))
        slot, shown_ball, shown_plan = now, r.get("throw") if ball else None, plan
    return due


def expected_counts(records: list[dict], rate_hz: float = DEFAULT_SCENE_RATE_HZ) -> dict[str, int]:
    """Messages per topic the flight log calls for, counted from the log alone."""
    n_ball = n_plan = n_log = 0
    mode = shown_ball = shown_plan = None
    for r, due in zip(records, scene_due(records, rate_hz)):
        ball = r.get("ball") is not None
        n_ball += (ball and due) or (shown_ball is not None and r.get("throw") != shown_ball)
        shown_ball = r.get("throw") if ball else None
        plan = bool(r.get("plan"))
        n_plan += (plan and due) or bool(r.get("candidates")) or bool(shown_plan and not plan)
        shown_plan = plan
        n_log += (r["mode"] != mode) + bool(r.get("event"))
        mode = r["mode"]
    posed = sum(r.get("p") is not None for r in records)
    return {"/series": len(records), "/vehicle/pose": posed, "/tf": posed, "/ball": n_ball, "/plan": n_plan,
            "/log": n_log}


def test_the_mcap_holds_the_flight_logs_records_on_foxglove_schemas(recorded):
    channels, messages, meta = read_mcap(recorded["dir"] / "f.mcap")
    records = recorded["records"]
    assert {t: (c["schema"], c["schema_encoding"]) for t, c in channels.items()} == EXPECTED_SCHEMAS
    assert all(c["encoding"] == ("json" if t == "/series" else "protobuf") for t, c in channels.items())
    assert meta["gcs"]["records_dropped"] == "0" and int(meta["gcs"]["records_handled"]) == len(records)
    counts = {t: c["count"] for t, c in channels.items()}
    assert {t: counts[t] for t in expected_counts(records)} == expected_counts(records)
    assert counts["/ball"] > 25 and counts["/log"] >= 8  # the throw was seen, the modes changed
    offset = int(meta["gcs"]["epoch_offset_ns"])
    assert abs(offset + records[0]["t_s"] * 1e9 - time.time_ns()) < 3600e9  # wall time, as the tlog's
    series = messages["/series"]
    assert [lt - offset for lt, _ in series] == [round(r["t_s"] * 1e9) for r in records]
    for (_, data), r in zip(series, records):
        s = json.loads(data)
        assert s["t_s"] == r["t_s"] and s["mode"] == r["mode"] and s["thrust_mps2"] == r["thrust"]
        if r.get("ball") is not None:
            assert s["ball_std_m"] == pytest.approx(math.sqrt(sum(r["ball_cov"][i][i] for i in range(3))), rel=1e-12)
            assert s["ball_path_end_std_m"] == r["ball_path_std"][-1][1]
        else:
            assert s["ball_std_m"] is None and s["ball_path_end_std_m"] is None
    # the protobuf messages, decoded from the schemas the file carries
    Pose = decoder("foxglove.PoseInFrame", channels["/vehicle/pose"]["schema_data"])
    posed = [r for r in records if r.get("p") is not None]
    for (lt, data), r in zip(messages["/vehicle/pose"][::97], posed[::97]):
        m = Pose.FromString(data)
        assert m.frame_id == "arena" and lt - offset == round(r["t_s"] * 1e9)
        assert (m.pose.position.x, m.pose.position.y, m.pose.position.z) == tuple(r["p"])
        assert m.timestamp.seconds * 10**9 + m.timestamp.nanos == lt
    # the vehicle's attitude: the record's quaternion (a unit one), on the pose and the transform alike
    Tf = decoder("foxglove.FrameTransform", channels["/tf"]["schema_data"])
    assert all(len(r["q_xyzw"]) == 4 for r in posed)
    assert max(abs(sum(x * x for x in r["q_xyzw"]) - 1.0) for r in posed) < 1e-12
    tilted = 0
    for (_, pose_data), (_, tf_data), r in zip(messages["/vehicle/pose"], messages["/tf"], posed):
        o, rot = Pose.FromString(pose_data).pose.orientation, Tf.FromString(tf_data).rotation
        assert (o.x, o.y, o.z, o.w) == (rot.x, rot.y, rot.z, rot.w) == pytest.approx(r["q_xyzw"], abs=1e-15)
        tilted += abs(o.x) + abs(o.y) > 0.05  # tilted by more than ~6 degrees
    assert tilted > 10  # the attitude moves during the interception: not a constant
    Log = decoder("foxglove.Log", channels["/log"]["schema_data"])
    texts = [Log.FromString(d).message for _, d in messages["/log"]]
    events = [r["event"] for r in records if r.get("event")]
    assert [t for t in texts if not t.startswith("mode ")] == events
    assert any(t.startswith("mode intercept") for t in texts) and any("accepted" in t for t in events)
    Scene = decoder("foxglove.SceneUpdate", channels["/ball"]["schema_data"])
    balls = [r for r in records if r.get("ball") is not None]
    first = Scene.FromString(messages["/ball"][0][1])
    assert first.entities[0].id == f"ball/{balls[0]['throw']}"
    sphere = first.entities[0].spheres[0].pose.position
    assert (sphere.x, sphere.y, sphere.z) == tuple(balls[0]["ball"])
    last = Scene.FromString(messages["/ball"][-1][1])
    assert [d.id for d in last.deletions] == [f"ball/{balls[0]['throw']}"]  # the throw ended
    paths = [Scene.FromString(d).entities[0].lines for _, d in messages["/ball"][10:-1]]
    assert all(len(lines) == 1 and len(lines[0].points) >= 2 for lines in paths)  # each has its predicted path
    arena = Scene.FromString(messages["/arena"][0][1])
    volume = next(e for e in arena.entities if e.id == "flight_volume")
    cfg = load_config(None)
    xs = {p.x for p in volume.lines[0].points}
    assert xs == {cfg.arena.volume_min_m[0], cfg.arena.volume_max_m[0]} and len(volume.lines[0].points) == 24


def test_the_mcap_shows_each_balls_uncertainty_as_the_flight_log_has_it(recorded):
    channels, messages, meta = read_mcap(recorded["dir"] / "f.mcap")
    offset = int(meta["gcs"]["epoch_offset_ns"])
    r_ball = load_config(None).ball.radius_m
    records = recorded["records"]
    balls = {round(r["t_s"] * 1e9): r for r in records if r.get("ball") is not None}
    drawn = {round(r["t_s"] * 1e9) for r, due in zip(records, scene_due(records)) if due and r.get("ball") is not None}
    Scene = decoder("foxglove.SceneUpdate", channels["/ball"]["schema_data"])
    shown = 0
    for lt, data in messages["/ball"]:
        r = balls.get(lt - offset)
        if r is None:
            continue  # the deletion after the throw
        shown += 1
        spheres = Scene.FromString(data).entities[0].spheres
        cov = np.array(r["ball_cov"])
        assert np.allclose(cov, cov.T, rtol=0, atol=1e-18) and np.linalg.eigvalsh(cov).min() > 0.0
        # the ellipsoid: the covariance's principal axes, ball radius + 3 std along each
        axes_std = np.sqrt(np.linalg.eigvalsh(cov))
        e = spheres[1]
        assert sorted((e.size.x, e.size.y, e.size.z)) == pytest.approx(sorted(2 * (r_ball + 3 * axes_std)), rel=1e-9)
        q = (e.pose.orientation.x, e.pose.orientation.y, e.pose.orientation.z, e.pose.orientation.w)
        R = Rotation.from_quat(q).as_matrix()
        assert R @ np.diag(((np.array([e.size.x, e.size.y, e.size.z]) / 2 - r_ball) / 3) ** 2) @ R.T == \
            pytest.approx(cov, rel=1e-6, abs=1e-12)
        # a sphere at each std point along the predicted path (those above the floor), sized by its std
        path = spheres[2:]
        assert 1 <= len(path) <= len(r["ball_path_std"]) == 4
        assert [p.size.x for p in path] == pytest.approx([2 * (r_ball + 3 * sd) for _, sd in
                                                          r["ball_path_std"][:len(path)]], rel=1e-12)
    assert shown == len(drawn) > 25 and {lt - offset for lt, _ in messages["/ball"]} - drawn == \
        {lt - offset for lt, _ in messages["/ball"][-1:]}  # the scene rate's records, then the deletion
    # positive, and shrinking as the ball is tracked: now, and at the path's end (the interception)
    recs = list(balls.values())
    now_std = [math.sqrt(np.trace(r["ball_cov"])) for r in recs]
    end_std = [r["ball_path_std"][-1][1] for r in recs]
    assert min(now_std) > 0.0 and min(end_std) > 0.0
    third = len(recs) // 3
    assert max(now_std[-third:]) < min(now_std[:5]) and np.median(now_std[-third:]) < 0.7 * now_std[0]
    assert np.median(end_std[-third:]) < 0.2 * np.median(end_std[:third])
    assert all(sd[1] < later[1] for r in recs for sd, later in zip(r["ball_path_std"], r["ball_path_std"][1:]))


def test_the_ball_covariance_carries_the_snapshots_as_the_predictor_does():
    """Against central differences of the controller's predictor (as ThrowStatus.position_std_m)."""
    from gcs.estimation.ball import BallState, propagate_ball
    from gcs.mission.throw import ThrowPhase, ThrowStatus
    rng = np.random.default_rng(5)
    for _ in range(10):
        scale = np.array([0.002] * 3 + [0.1] * 3 + [0.03])  # std ~ mm, 0.1 m/s, 0.03 /m, correlated
        L = rng.normal(size=(7, 7)) * scale[:, None]
        P = L @ L.T / 7
        p0, v0, k = np.array([3.0, 0.5, 1.5]), np.array([-4.0, -0.5, 4.0]) + rng.normal(size=3), rng.uniform(0.01, 0.15)
        st = ThrowStatus(0.01, ThrowPhase.IN_FLIGHT, 1, BallState(0.0, p0, v0, k, P))
        times = np.array([0.01, 0.2, 0.35, 0.5])
        got = st.position_covariances(times)
        assert np.array_equal(got.position_m, st.predict(times[:1])[0])
        assert np.array_equal(got.velocity_mps, st.predict_states(times[:1])[1][0])
        J = np.zeros((4, 3, 7))
        J[:, :, :3] = np.eye(3)
        for i in range(4):
            d = np.zeros(4)
            d[i] = 1e-4
            hi = propagate_ball(p0, v0 + d[:3], k + d[3], times, st.g_mps2, st.step_s)[0]
            lo = propagate_ball(p0, v0 - d[:3], k - d[3], times, st.g_mps2, st.step_s)[0]
            J[:, :, 3 + i] = (hi - lo) / 2e-4
        want = J @ P @ J.transpose(0, 2, 1)
        std, want_std = (np.sqrt(np.trace(c, axis1=1, axis2=2)) for c in (got.covariances_m2, want))
        assert std == pytest.approx(want_std, rel=0.05)  # the kernel's worst, half a second ahead
        assert got.covariances_m2[0] == pytest.approx(want[0], rel=1e-3, abs=1e-12)
    at_snapshot = st.position_covariances(np.array([0.0]))
    assert np.array_equal(at_snapshot.covariances_m2[0], P[:3, :3])


def test_the_flight_log_ball_kernel_is_compiled_once_before_the_flight():
    from gcs import jit
    from gcs.estimation.ball import BallState
    from gcs.estimation.ball import _ball_cov_kernel, position_covariance_warm_up
    from gcs.mission.throw import ThrowPhase, ThrowStatus
    if not jit.JIT_ENABLED:
        pytest.skip("the kernels run interpreted")
    position_covariance_warm_up()
    compiled = list(_ball_cov_kernel.signatures)
    P = np.eye(7) * 1e-4
    for a in (P, np.asarray(P)[:, :]):
        a = a.copy()
        a.setflags(write=False)  # read-only, as the estimator's states are
        v = np.array([-4.0, 0.0, 4.0])
        v.setflags(write=False)
        st = ThrowStatus(0.01, ThrowPhase.IN_FLIGHT, 1, BallState(0.0, np.array([3.0, 0.0, 1.5]), v, 0.1, a))
        st.position_covariances(np.linspace(0.01, 0.6, 5))
    assert _ball_cov_kernel.signatures == compiled and len(compiled) == 1  # nothing compiled in flight


def export_beside_the_flights_recording(d: Path, log: str, out: str) -> tuple[tuple, tuple]:
    """``gcs export log --mcap out`` in ``d``; the flight's own recording (f.mcap) and the export, read,
    after checking that they have the same channels with the same message counts."""
    r = gcs("export", log, "--mcap", out, cwd=d, timeout=120)
    assert r.returncode == 0, r.stderr
    live, exported = read_mcap(d / "f.mcap"), read_mcap(d / out)
    assert {t: (c["schema"], c["count"]) for t, c in exported[0].items()} == \
        {t: (c["schema"], c["count"]) for t, c in live[0].items()}
    return live, exported


def old_flight_log(records: list[dict]) -> list[dict]:
    """The records as the flight log held them before the attitude, the ball's velocity and covariance."""
    new = ("q_xyzw", "ball_v", "ball_cov", "ball_path_std")
    return [{k: v for k, v in r.items() if k not in new} for r in records]


def test_an_old_flight_log_without_attitude_or_covariance_still_exports_and_shows(recorded):
    d = recorded["dir"]
    old = old_flight_log(recorded["records"])
    (d / "old.jsonl").write_text("".join(json.dumps(r) + "\n" for r in old))
    _, (channels, messages, _) = export_beside_the_flights_recording(d, "old.jsonl", "old.mcap")
    g = load_config(None).vehicle.g_mps2
    Pose = decoder("foxglove.PoseInFrame", channels["/vehicle/pose"]["schema_data"])
    posed = [x for x in old if x.get("p") is not None]
    for (_, data), rec in zip(messages["/vehicle/pose"][::97], posed[::97]):
        o = Pose.FromString(data).pose.orientation
        a = rec["a"]
        assert (o.x, o.y, o.z, o.w) == pytest.approx(tilt_quaternion((a[0], a[1], a[2] + g)), abs=1e-15)
    Scene = decoder("foxglove.SceneUpdate", channels["/ball"]["schema_data"])
    entities = [Scene.FromString(data).entities for _, data in messages["/ball"][:-1]]
    assert len(entities[0][0].spheres) == 1  # the ball; too few estimates for a fit
    assert all(len(e[0].spheres) == 2 for e in entities[3:])  # the ball and the fit's spread sphere (at 50 Hz)
    series = [json.loads(x) for _, x in messages["/series"]]
    assert all(s["ball_std_m"] is None and s["ball_path_end_std_m"] is None for s in series)
    assert any(s["ball_spread_m"] is not None for s in series)


def test_gcs_export_writes_the_same_channels_from_the_flight_log(recorded):
    d = recorded["dir"]
    (live, live_msgs, live_meta), (_, exp_msgs, exp_meta) = export_beside_the_flights_recording(d, "f.jsonl",
                                                                                                 "e.mcap")
    offset = int(live_meta["gcs"]["epoch_offset_ns"])
    assert exp_meta["gcs"]["epoch_offset_ns"] == "0"
    for topic in ("/series", "/ball", "/log"):
        assert [(lt - offset, data) for lt, data in live_msgs[topic]] != []
        assert [lt for lt, _ in exp_msgs[topic]] == [lt - offset for lt, _ in live_msgs[topic]]
    assert [json.loads(x) for _, x in exp_msgs["/series"]] == [json.loads(x) for _, x in live_msgs["/series"]]
    assert gcs("export", "missing.jsonl", "--mcap", "x.mcap", cwd=d, timeout=60).returncode == 2


async def watch(port: int, out: dict) -> None:
    """Subscribe to every channel; leave as soon as the ball is on the scene (during the throw)."""
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, max_size=None) as ws:
        out["subprotocol"] = ws.subprotocol
        channels: dict[int, dict] = {}
        while not any(c["topic"] == "/log" for c in channels.values()):
            msg = json.loads(await asyncio.wait_for(ws.recv(), 30))
            if msg["op"] == "advertise":
                channels.update({c["id"]: c for c in msg["channels"]})
        out["channels"] = channels
        subs = {i: c["topic"] for i, c in enumerate(channels.values(), start=1)}
        by_topic = {c["topic"]: c["id"] for c in channels.values()}
        await ws.send(json.dumps({"op": "subscribe",
                                  "subscriptions": [{"id": i, "channelId": by_topic[t]} for i, t in subs.items()]}))
        got: dict[str, list] = {t: [] for t in subs.values()}
        out["messages"] = got
        while not got["/ball"]:
            frame = await asyncio.wait_for(ws.recv(), 60)
            if isinstance(frame, bytes) and frame[0] == 0x01:
                sub, stamp = struct.unpack_from("<IQ", frame, 1)
                got[subs[sub]].append((stamp, frame[13:]))


def test_a_viewer_sees_the_flight_live_and_leaving_mid_throw_changes_nothing(recorded, tmp_path):
    port = free_tcp_port()
    proc = subprocess.Popen([sys.executable, "-m", "gcs.cli.main", "sitl", "--lockstep", "--throws", "1", "--seed",
                             "1", "--quiet", "--json", "s.json", "--live", f"127.0.0.1:{port}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        first = proc.stdout.readline()
        assert first.startswith(f"gcs sitl: live view at ws://127.0.0.1:{port}"), first + proc.stderr.read()
        out: dict = {}
        asyncio.run(watch(port, out))  # connected before the warm-up line: the server was up before the flight
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr[-2000:]
    assert "planner warm-up" in stdout and "0 dropped" in stdout
    assert out["subprotocol"] in SUBPROTOCOLS
    assert {c["topic"]: (c["schemaName"], c["encoding"]) for c in out["channels"].values()} == \
        {t: (s, "json" if e == "jsonschema" else e) for t, (s, e) in EXPECTED_SCHEMAS.items()}
    got = out["messages"]
    series = [json.loads(data) for _, data in got["/series"]]
    assert len(series) > 100 and all(b["t_s"] > a["t_s"] for a, b in zip(series, series[1:]))
    stamps = [s for s, _ in got["/series"]]
    assert stamps == sorted(stamps) and stamps[-1] - stamps[0] == pytest.approx(
        (series[-1]["t_s"] - series[0]["t_s"]) * 1e9, abs=2)
    pose_cls = decoder("foxglove.PoseInFrame", base64.b64decode(
        next(c["schema"] for c in out["channels"].values() if c["topic"] == "/vehicle/pose")))
    pose = pose_cls.FromString(got["/vehicle/pose"][-1][1])
    logged = {round(r["t_s"] * 1e9): r for r in recorded["records"]}  # the flight without a viewer
    epoch_ns = stamps[0] - round(series[0]["t_s"] * 1e9)
    t_ns = pose.timestamp.seconds * 10**9 + pose.timestamp.nanos - epoch_ns
    assert (pose.pose.position.x, pose.pose.position.y, pose.pose.position.z) == tuple(logged[t_ns]["p"])
    o = pose.pose.orientation
    assert (o.x, o.y, o.z, o.w) == pytest.approx(logged[t_ns]["q_xyzw"], abs=1e-15)
    # the ball's uncertainty on the first /ball message: the ellipsoid and the path's std spheres
    scene_cls = decoder("foxglove.SceneUpdate", base64.b64decode(
        next(c["schema"] for c in out["channels"].values() if c["topic"] == "/ball")))
    stamp, data = got["/ball"][0]
    ball = logged[stamp - epoch_ns]
    spheres = scene_cls.FromString(data).entities[0].spheres
    r_ball = load_config(None).ball.radius_m
    axes = sorted(2 * (r_ball + 3 * np.sqrt(np.linalg.eigvalsh(np.array(ball["ball_cov"])))))
    assert sorted((spheres[1].size.x, spheres[1].size.y, spheres[1].size.z)) == pytest.approx(axes, rel=1e-9)
    assert [p.size.x for p in spheres[2:]] == pytest.approx(
        [2 * (r_ball + 3 * sd) for _, sd in ball["ball_path_std"][:len(spheres) - 2]], rel=1e-12)
    assert len(spheres) > 2
    assert per_throw(json.loads((tmp_path / "s.json").read_text())) == per_throw(recorded["summary"])


def test_a_port_in_use_is_refused_before_anything_flies(tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        r = gcs("sitl", "--lockstep", "--throws", "1", "--live", f"127.0.0.1:{port}", cwd=tmp_path, timeout=120)
    assert r.returncode == 2
    assert f"--live 127.0.0.1:{port}" in r.stderr and "in use" in r.stderr
    assert "warm-up" not in r.stdout and not (tmp_path / "runs").exists()
    r = gcs("sitl", "--lockstep", "--throws", "1", "--live", "nohost", cwd=tmp_path, timeout=120)
    assert r.returncode == 2 and "HOST:PORT" in r.stderr


def test_the_server_listens_when_the_live_view_is_open():
    from gcs.live.outputs import LiveOutputs
    live = LiveOutputs.open(load_config(None), "127.0.0.1:0", None)
    try:
        port = int(live.url.rsplit(":", 1)[1])
        socket.create_connection(("127.0.0.1", port), timeout=1).close()
    finally:
        live.close()
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", port), timeout=1).close()


class FullDisk(io.RawIOBase):
    """A file that takes ``room`` bytes, then fails every write with ENOSPC (as a full disk does)."""

    def __init__(self, room: int) -> None:
        self.data = bytearray()
        self.room = room
        self.pos = 0
        self.refused = 0

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def write(self, b) -> int:
        if self.pos + len(b) > self.room:
            self.refused += 1
            raise OSError(errno.ENOSPC, "No space left on device")
        self.data[self.pos:self.pos + len(b)] = b
        self.pos += len(b)
        return len(b)

    def seek(self, offset: int, whence: int = 0) -> int:
        self.pos = offset if whence == 0 else (self.pos + offset if whence == 1 else len(self.data) + offset)
        return self.pos


def test_a_full_disk_mid_recording_is_reported_once_and_the_records_go_on(recorded, caplog):
    from gcs.live.publishing import Publisher
    disk = FullDisk(room=64 * 1024)
    pub = Publisher(SceneSettings.from_config(load_config(None)), mcap=disk)
    with caplog.at_level(logging.WARNING):
        for r in recorded["records"]:
            pub.handle(r)  # never raises: the recording stops, the records keep coming
        pub.close(len(recorded["records"]), 0)
    errors = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(errors) == 1 and "No space left on device" in errors[0].getMessage(), [r.getMessage() for r in errors]
    assert "recording stopped" in errors[0].getMessage() and disk.refused == 1
    assert pub.handled == len(recorded["records"]) and recorded["records"][0]["t_s"] < pub.recording.stopped_at_s
    assert disk.pos <= disk.room and disk.data[:8] == b"\x89MCAP0\r\n"


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full (every write: ENOSPC)")
def test_a_flight_recording_to_a_full_disk_says_so_once_and_flies_on(recorded, tmp_path):
    r = gcs("sitl", "--lockstep", "--throws", "1", "--seed", "1", "--quiet", "--mcap", "/dev/full", "--json", "s.json",
            cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stderr.count("No space left on device") == 1 and "recording stopped" in r.stderr, r.stderr[-2000:]
    assert "MCAP /dev/full stopped at" in r.stdout
    assert per_throw(json.loads((tmp_path / "s.json").read_text())) == per_throw(recorded["summary"])


def test_the_record_socket_drops_and_counts_rather_than_blocks():
    ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    q = RecordSocket(ours, send_buffer_bytes=64 * 1024)
    record = {"t_s": 1.0, "plan": {"path": [[0.1, 0.2, 0.3]] * 20}}
    t0 = time.perf_counter()
    for _ in range(2000):  # nobody reads: the buffer fills
        q.write(record)
    assert time.perf_counter() - t0 < 2.0  # no send waited for the reader
    theirs.setblocking(False)
    got = []
    while True:
        try:
            got.append(decode_record(theirs.recv(1 << 20)))
        except BlockingIOError:
            break
    assert q.written == 2000 and 0 < q.dropped < 2000 and len(got) == 2000 - q.dropped
    assert all(g == record for g in got)
    theirs.close()
    q.write(record)  # the reader is gone: dropped, said once
    q.write(record)
    assert q.lost is not None and q.dropped == 2000 - len(got) + 2
    ours.close()


def test_the_worker_reports_a_failing_view_once_and_reads_on(capsys, caplog):
    from gcs.live import worker
    ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    settings = json.dumps(dataclasses.asdict(SceneSettings.from_config(load_config(None))))
    for rec in ({"t_s": "not a time"}, {"t_s": 1.0}, {"t_s": 2.0}):
        ours.send(encode_record(rec))
    ours.send(encode_record({worker.STOP_KEY: {"written": 3, "dropped": 0}}))
    with caplog.at_level(logging.ERROR):
        assert worker.main(["--fd", str(theirs.detach()), "--settings", settings]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert lines[0] == {"ready": True, "url": None}
    assert lines[-1]["done"] and lines[-1]["handled"] == 0 and "ValueError" in lines[-1]["failure"]
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and errors[0].exc_info
    ours.close()


def test_the_tee_writes_every_sink_and_closes_all():
    class Sink:
        def __init__(self, fail: bool = False) -> None:
            self.records, self.closed, self.fail = [], False, fail

        def write(self, r):
            self.records.append(r)

        def close(self):
            self.closed = True
            if self.fail:
                raise OSError("disk")

    a, b = Sink(fail=True), Sink()
    tee = TeeSink(a, b)
    tee.write({"t_s": 1.0})
    with pytest.raises(OSError):
        tee.close()
    assert a.records == b.records == [{"t_s": 1.0}] and a.closed and b.closed


@pytest.mark.parametrize("direction", [(0.0, 0.0, 1.0), (1.0, 0.0, 9.0), (-2.0, 3.0, 8.0), (0.3, -0.2, 0.1)])
def test_the_tilt_takes_the_vertical_to_the_thrust_direction_without_yaw(direction):
    from scipy.spatial.transform import Rotation
    q = tilt_quaternion(direction)
    d = Rotation.from_quat(q).apply([0.0, 0.0, 1.0])
    assert d == pytest.approx([x / sum(y * y for y in direction) ** 0.5 for x in direction], abs=1e-12)
    assert Rotation.from_quat(q).as_rotvec()[2] == pytest.approx(0.0, abs=1e-12)  # about a horizontal axis


def test_the_view_fits_the_balls_velocity_and_predicts_its_path():
    cfg = load_config(None)
    g = cfg.vehicle.g_mps2
    viewer = FlightViewer(SceneSettings.from_config(cfg, scene_rate_hz=0.0))  # every record draws its scene
    p0, v0 = (3.0, 0.5, 1.5), (-4.0, -0.5, 4.0)

    def ball(t):  # drag-free flight from p0 at t = 0
        return [p0[0] + v0[0] * t, p0[1] + v0[1] * t, p0[2] + v0[2] * t - 0.5 * g * t * t]

    t_hat = 0.9
    views = [viewer.view(dict(t_s=0.005 * k, mode="intercept", p=[0.0, 0.0, 1.5], a=[0.0, 0.0, 0.0],
                              ball=ball(0.005 * k), ball_drag=0.0, throw=7, t_hat=t_hat, target=ball(t_hat),
                              rates=[3.0, 4.0, 0.0], plan=dict(status="ok", path=[[0, 0, 1.5], [0.1, 0, 1.6]])))
             for k in range(12)]
    b = views[-1].ball
    t = 0.005 * 11
    assert b.velocity_mps == pytest.approx([v0[0], v0[1], v0[2] - g * t], abs=1e-9)
    assert b.spread_m == pytest.approx(0.0, abs=1e-9)
    assert b.predicted_path_m[-1] == pytest.approx(ball(t_hat), abs=1e-6)
    assert views[-1].plan.interception_m == pytest.approx(ball(t_hat))
    assert views[-1].series.body_rate_roll_pitch_radps == 5.0
    assert views[-1].series.distance_to_ball_m == pytest.approx(
        sum((x - y) ** 2 for x, y in zip(ball(t), (0.0, 0.0, 1.5))) ** 0.5)
    assert [v.ball.velocity_mps is None for v in views[:4]] == [True, True, True, False]
    after = viewer.view(dict(t_s=0.1, mode="recover", reason="throw ended", p=[0.0, 0.0, 1.5]))
    assert after.ball is None and after.balls_ended == (7,) and after.plan_ended
    assert [x.text for x in after.log_lines] == ["mode recover: throw ended"]


def test_the_shipped_foxglove_layout_names_the_published_channels():
    from gcs.live.channels import SERIES_FIELDS, TOPICS
    layout = json.loads((Path(__file__).resolve().parents[1] / "docs" / "foxglove_layout.json").read_text())
    panels = layout["configById"]
    paths = [p["value"] for c in panels.values() for p in c.get("paths", ())]
    assert paths and all(p.startswith("/series.") and p.split(".", 1)[1] in SERIES_FIELDS for p in paths)
    scene = next(c for k, c in panels.items() if k.startswith("3D!"))
    assert set(scene["topics"]) == {t for t, s in TOPICS.items() if s in ("foxglove.SceneUpdate",
                                                                          "foxglove.PoseInFrame")}
    assert next(c for k, c in panels.items() if k.startswith("RosOut!"))["topicToRender"] == "/log"

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])
    assert sorted(leaves(layout["layout"])) == sorted(panels)  # every panel placed, none missing


def test_the_scene_rate_is_honoured_and_the_series_stays_at_every_record(recorded):
    """``gcs export --scene-hz``: /ball and /plan drawn once a slot of 1/rate s (and where a throw or a plan
    starts), against the flight log; the time series, the vehicle and the log unchanged at every record."""
    d, records = recorded["dir"], recorded["records"]
    read = {}
    for hz in (0.0, 20.0, DEFAULT_SCENE_RATE_HZ):
        r = gcs("export", "f.jsonl", "--mcap", f"r{hz:g}.mcap", "--scene-hz", f"{hz:g}", cwd=d, timeout=120)
        assert r.returncode == 0, r.stderr
        channels, messages, _ = read_mcap(d / f"r{hz:g}.mcap")
        assert {t: c["count"] for t, c in channels.items() if t != "/arena"} == expected_counts(records, hz)
        read[hz] = messages
    every, slow = read[0.0], read[20.0]
    for topic in ("/series", "/tf", "/vehicle/pose", "/log"):
        assert slow[topic] == every[topic] == read[DEFAULT_SCENE_RATE_HZ][topic]
    balls = [r for r in records if r.get("ball") is not None]
    assert len(every["/ball"]) == len(balls) + 1  # every record, then the deletion
    drawn = [lt for lt, _ in slow["/ball"][:-1]]
    slots = [math.floor(lt * 1e-9 * 20.0) for lt in drawn]
    assert slots == sorted(set(slots))  # at most one a slot
    assert set(slots) == {math.floor(r["t_s"] * 20.0) for r in balls}  # and one in each slot the ball is in
    assert drawn[0] == round(balls[0]["t_s"] * 1e9)  # the throw's ball at once, not at its slot's next start
    assert len(drawn) < len(balls) / 5  # the 200 Hz records drawn at 20 Hz: about a tenth of them
    assert slow["/ball"][-1] == every["/ball"][-1]  # the throw's end is not decimated
    assert gcs("export", "f.jsonl", "--mcap", "x.mcap", "--scene-hz", "-1", cwd=d, timeout=60).returncode == 2


def test_the_view_skips_the_scene_between_its_slots():
    viewer = FlightViewer(SceneSettings.from_config(load_config(None), scene_rate_hz=50.0))
    ball = dict(ball=[3.0, 0.0, 1.5], ball_v=[-4.0, 0.0, 2.0], ball_drag=0.05, throw=3,
                ball_cov=[[1e-4, 0, 0], [0, 1e-4, 0], [0, 0, 1e-4]], ball_path_std=[[1.0 + 0.1 * i, 0.02] for i in (1, 2)])
    recs = [dict(t_s=0.005 * k, mode="hover", p=[0.0, 0.0, 1.5]) for k in range(2, 10)]  # no ball yet
    recs += [dict(t_s=0.005 * k, mode="intercept", p=[0.0, 0.0, 1.5], **ball) for k in range(10, 30)]
    views = [viewer.view(r) for r in recs]
    due = [v.scene_due for v in views]
    # slots of 20 ms begin at k = 4, 8, 12, ...; k = 10 starts the throw's ball
    assert [k for k, d in zip(range(2, 30), due) if d] == [2, 4, 8, 10, 12, 16, 20, 24, 28]
    shown = [v.ball for v in views if v.ball is not None]
    assert len(shown) == 20 and all(b.std_m == pytest.approx(math.sqrt(3e-4)) for b in shown)
    assert all(v.series.distance_to_ball_m == pytest.approx(3.0) for v in views[8:])
    assert all((len(v.ball.predicted_path_m) >= 2 and v.ball.ellipsoid is not None) == v.scene_due for v in views[8:])


def test_a_record_crosses_the_socket_as_it_was():
    from gcs.mission.controller import Mode
    record = {"t_s": 1.25, "mode": "intercept", "latency_ms": float("nan"), "rates": [0.1, -0.2, 0.0],
              "plan": {"path": [[0.0, 0.1, 1.5]] * 3, "status": "ok"}, "event": None, "throw": 2}
    back = decode_record(encode_record(record))
    assert math.isnan(back.pop("latency_ms")) and back == {k: v for k, v in record.items() if k != "latency_ms"}
    odd = {"t_s": 2.0, "p": np.array([1.0, 2.0, 3.0]), "n": np.int64(4), "mode": Mode.HOVER}
    back = decode_record(encode_record(odd))  # as they were, not as bytes (marshal would take them so)
    assert type(back["p"]) is np.ndarray and back["p"].tolist() == [1.0, 2.0, 3.0]
    assert type(back["n"]) is np.int64 and back["n"] == 4 and back["mode"] is Mode.HOVER
