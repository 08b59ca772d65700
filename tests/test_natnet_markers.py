"""Unlabeled markers (the ball as one marker) and the exposure stamp, through NatNetClient.

Real Motive captures (read from ../shared/natnet_captures at test time, never copied here) fix
which list holds unlabeled markers in each bitstream version; frames our encoder writes go over
real loopback UDP for every encodable version; the independent PyPI `natnet` decoder reads the
same bytes."""

from __future__ import annotations

import logging
import math
import socket
import time

import pytest

from gcs.io import natnet as nn
from gcs.io.natnet_client import (
    MAX_MARKERS_PER_FRAME,
    NO_MARKER_ID,
    Datagram,
    MocapMarker,
    NatNetClient,
    NatNetClientConfig,
    client_config_from,
)
from gcs.io.transport import MemoryNetwork
from support import natnet_captures as caps

SERVER = ("127.0.0.1", 1510)
WALL_TIMEOUT_S = 2.0


# ---------------------------------------------------------------- helpers


def capture(capture_id: str) -> tuple[bytes, dict]:
    d = caps.captures_dir()
    if d is None:
        pytest.skip(caps.skip_reason())
    for c in caps.load_manifest(d):
        if c["id"] == capture_id:
            return (d / c["file"]).read_bytes(), c
    pytest.fail(f"capture {capture_id!r} is not in {d / 'manifest.json'}")


def memory_client(**cfg):
    """A client on the in-memory network and a fake server endpoint at the server's address."""
    net = MemoryNetwork()
    fake = net.endpoint(SERVER)
    cfg.setdefault("mode", "unicast")
    cfg.setdefault("bodies", {"vehicle": 1})
    client = NatNetClient(NatNetClientConfig(**cfg), transport=net.endpoint(("127.0.0.1", 0)))
    return fake, client


def feed(client, *datagrams: bytes, t_s: float = 0.01):
    """Hand datagrams from the server to the client's frame path; the frames it makes."""
    return client.take([Datagram(d, SERVER, t_s, None) for d in datagrams], t_s)


def server_info(version, clock_hz=10_000_000, data_port=1510):
    return nn.ServerInfo("Motive", (3, 1, 0, 0), (version[0], version[1], 0, 0),
                         nn.ConnectionInfo(clock_hz, data_port, False))


def lm(model: int, member: int, pos, size=0.015, params=0x12):
    return nn.LabeledMarker((model << 16) | member, pos, size, params, 0.0001)


# ---------------------------------------------------------------- real captures


def test_real_motive21_frame_gives_exactly_its_unlabeled_marker():
    """pn_frame_v3: the legacy list holds the rigid body's 5 markers, the labeled list those 5 as
    model 2 plus marker 50007 (model 0, params 0x12, 0.020 m): only 50007 comes out."""
    info, _ = capture("pn_serverinfo_v3")
    frame, entry = capture("pn_frame_v3")
    _, client = memory_client(bodies={"quad": 2}, unlabeled_markers=True)
    (f,) = feed(client, info, frame)
    assert client.server_clock_frequency_hz == 3312787
    want = entry["expect"]
    assert f.frame_number == 162734
    assert len(f.markers) == 1
    m = f.markers[0]
    assert isinstance(m, MocapMarker) and m.marker_id == 50007 and m.params == 0x12
    assert m.size_m == pytest.approx(0.020, abs=0.0005)
    assert m.size_m == pytest.approx(want["labeled_markers[*].size"][5], rel=1e-6)
    assert m.position_m == pytest.approx(want["labeled_markers[*].position"][5], rel=1e-6)
    rigid_markers = {tuple(p) for p in want["labeled_markers[*].position"][:5]}
    legacy = {tuple(p) for p in nn.decode(frame, (3, 0)).legacy_markers_m}
    assert legacy and m.position_m not in legacy | rigid_markers
    # the exposure stamp, in seconds of the server's clock
    assert f.camera_mid_exposure_ticks == want["camera_mid_exposure"]
    assert f.exposure_server_s == want["camera_mid_exposure"] / 3312787
    c = client.counters
    assert c.markers_reported == 1 and c.markers_dropped_nonfinite == c.markers_dropped_duplicate == 0
    s = client.stream_summary()
    assert s.rigid_bodies == ((2, None),) and s.missing_roles == () and s.unlabeled_markers_last_frame == 1


def test_real_occluded_frame_has_no_unlabeled_marker():
    info, _ = capture("pn_serverinfo_v3")
    frame, _ = capture("pn_frame_occluded_v3")
    _, client = memory_client(unlabeled_markers=True)
    (f,) = feed(client, info, frame)
    assert f.markers == () and f.exposure_server_s == 8642283567331 / 3312787
    s = client.stream_summary()
    assert s.unlabeled_markers_last_frame == 0
    assert s.rigid_bodies == ((7, None),) and s.missing_roles == ("vehicle",)


def test_markers_are_off_unless_configured_but_the_summary_counts_them():
    info, _ = capture("pn_serverinfo_v3")
    frame, _ = capture("pn_frame_v3")
    _, client = memory_client()
    (f,) = feed(client, info, frame)
    assert f.markers == () and client.counters.markers_reported == 0
    assert client.stream_summary().unlabeled_markers_last_frame == 1


@pytest.mark.parametrize("info_id, frame_id, version, want_ids", [
    # Motive 1.5 / 1.7.2: the labeled list holds the rigid body's markers as model id 0; the other-markers
    # list the two markers away from it, without ids
    ("optirx_serverinfo_2_5", "optirx_frame_2_5", (2, 5), [NO_MARKER_ID, NO_MARKER_ID]),
    ("optirx_serverinfo_2_7", "optirx_frame_2_7", (2, 7), [NO_MARKER_ID, NO_MARKER_ID]),
    ("optirx_serverinfo_2_9", "optirx_frame_2_9", (2, 9), []),
    # Motive 1.10: the four other markers repeated in the labeled list as model 0: ids and sizes from there
    ("pn_serverinfo_v2", "pn_frame_v2", (2, 10), [7542, 7618, 7634, 7637]),
], ids=["2.5", "2.7", "2.9", "2.10"])
def test_2x_unlabeled_markers_come_from_the_other_markers_list_once(info_id, frame_id, version, want_ids):
    info, _ = capture(info_id)
    frame, _ = capture(frame_id)
    decoded = nn.decode(frame, version)
    _, client = memory_client(unlabeled_markers=True)
    (f,) = feed(client, info, frame)
    assert client.version == version and client.server_clock_frequency_hz is None
    assert f.exposure_server_s is None  # a 2.x server announces no clock frequency
    assert [m.marker_id for m in f.markers] == want_ids
    assert [m.position_m for m in f.markers] == list(decoded.legacy_markers_m)
    body_markers = {p for s in decoded.marker_sets if s.name != "all" for p in s.positions_m}
    assert not body_markers & {m.position_m for m in f.markers}
    for m in f.markers:
        if m.marker_id == NO_MARKER_ID:
            assert m.size_m == 0.0 and m.params == 0
        else:
            assert 0.005 < m.size_m < 0.05 and m.params == 0x02
    assert client.stream_summary().unlabeled_markers_last_frame == len(want_ids)


# ---------------------------------------------------------------- bad input


def test_bad_markers_are_dropped_and_counted_never_the_frame(caplog):
    fake, client = memory_client(unlabeled_markers=True)
    body = nn.RigidBody(1, (0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    markers = (
        lm(0, 1, (1.0, 2.0, 3.0)),  # good
        lm(0, 2, (math.nan, 2.0, 3.0)),
        lm(0, 3, (1.0, math.inf, 3.0)),
        lm(0, 4, (1.0, 2.0, -math.inf)),
        lm(0, 5, (1.0, 2.0, 3.0), size=-0.01),
        lm(0, 6, (1.0, 2.0, 3.0), size=math.nan),
        lm(0, 7, (1.0, 2.0, 3.0), size=math.inf),
        lm(0, 1, (4.0, 5.0, 6.0)),  # duplicate id: the first is kept
        lm(3, 1, (7.0, 8.0, 9.0), params=0x0A),  # labeled (model 3): not an unlabeled marker
        lm(3, 2, (7.5, 8.0, 9.0), params=0x10),  # flagged unlabeled although it names a model: reported
        lm(0, 8, (0.5, 0.5, 0.5), size=0.0, params=0x02),  # good, size unknown
    )
    frames = []
    with caplog.at_level(logging.WARNING, logger="gcs.io.natnet_client"):
        feed(client, nn.encode(server_info((4, 1))))
        for k in range(3):
            frames += feed(client, nn.encode(nn.FrameOfData(k + 1, rigid_bodies=(body,), labeled_markers=markers,
                                                    camera_mid_exposure_ticks=10_000_000 * (k + 1)), (4, 1)),
                           t_s=0.01 * (k + 1))
    assert len(frames) == 3 and all(f.body("vehicle") is not None for f in frames)
    for f in frames:
        assert [(m.marker_id, m.position_m) for m in f.markers] == [
            (1, (1.0, 2.0, 3.0)), ((3 << 16) | 2, (7.5, 8.0, 9.0)), (8, (0.5, 0.5, 0.5))]
    assert [f.exposure_server_s for f in frames] == [1.0, 2.0, 3.0]
    c = client.counters
    assert (c.markers_dropped_nonfinite, c.markers_dropped_size, c.markers_dropped_duplicate) == (9, 9, 3)
    assert c.markers_reported == 9 and c.garbage_dropped == 0 and c.frames_received == 3
    warnings = [r.getMessage() for r in caplog.records]
    assert sum("non-finite position" in w for w in warnings) == 1
    assert sum("with size" in w for w in warnings) == 1
    assert sum("twice" in w for w in warnings) == 1


def test_absurd_marker_count_is_truncated_and_counted(caplog):
    fake, client = memory_client(unlabeled_markers=True)
    n = MAX_MARKERS_PER_FRAME + 150
    markers = tuple(lm(0, i + 1, (0.001 * i, 1.0, 0.0)) for i in range(n))
    data = nn.encode(nn.FrameOfData(1, labeled_markers=markers), (4, 1))
    with caplog.at_level(logging.WARNING, logger="gcs.io.natnet_client"):
        (f,) = feed(client, nn.encode(server_info((4, 1))), data)
        (g,) = feed(client, nn.encode(nn.FrameOfData(2, labeled_markers=markers), (4, 1)))
    assert len(f.markers) == len(g.markers) == MAX_MARKERS_PER_FRAME
    assert [m.marker_id for m in f.markers] == list(range(1, MAX_MARKERS_PER_FRAME + 1))
    c = client.counters
    assert c.marker_lists_truncated == 2 and c.markers_dropped_truncated == 2 * 150
    assert sum("only the first" in r.getMessage() for r in caplog.records) == 1


def test_zero_stamp_or_no_frequency_gives_no_exposure():
    _, client = memory_client()
    (f,) = feed(client, nn.encode(server_info((3, 1))), nn.encode(nn.FrameOfData(1), (3, 1)))
    assert f.exposure_server_s is None and client.server_clock_frequency_hz == 10_000_000
    _, client = memory_client()
    (g,) = feed(client, nn.encode(server_info((3, 1), clock_hz=0)),
                nn.encode(nn.FrameOfData(1, camera_mid_exposure_ticks=12345), (3, 1)))
    assert g.exposure_server_s is None and client.server_clock_frequency_hz is None


def test_config_switch_and_adapter():
    from gcs.config import NatNetConfig

    assert NatNetClientConfig().unlabeled_markers is False
    # the ball as a marker (the default: a real arena's taped ball): markers on, the vehicle the only body
    cfg = client_config_from(NatNetConfig())
    assert cfg.unlabeled_markers is True and cfg.bodies == {"vehicle": "vehicle"}
    cfg = client_config_from(NatNetConfig(ball_source="rigid_body", ball_body="#2"))
    assert cfg.unlabeled_markers is False and cfg.bodies == {"vehicle": "vehicle", "ball": 2}
    with pytest.raises(ValueError, match="unlabeled_markers"):
        NatNetClientConfig(unlabeled_markers="yes")  # type: ignore[arg-type]


def test_stream_summary_names_bodies_seen_lately_and_missing_roles():
    fake, client = memory_client(bodies={"vehicle": 1, "ball": 9})
    quad, other = nn.RigidBody(1, (0.0, 0.0, 0.0), (0, 0, 0, 1.0)), nn.RigidBody(4, (1.0, 0.0, 0.0), (0, 0, 0, 1.0))
    s0 = client.stream_summary()
    assert s0.frames_received == 0 and s0.rigid_bodies == () and s0.missing_roles == ("vehicle", "ball")
    feed(client, nn.encode(server_info((4, 2))), nn.encode(nn.FrameOfData(1, rigid_bodies=(quad, other)), (4, 2)),
         t_s=1.0)
    feed(client, nn.encode(nn.FrameOfData(2, rigid_bodies=(quad,)), (4, 2)), t_s=2.5)
    s = client.stream_summary(window_s=2.0)
    assert s.rigid_bodies == ((1, None), (4, None)) and s.missing_roles == ("ball",) and s.last_frame_number == 2
    feed(client, nn.encode(nn.FrameOfData(3, rigid_bodies=(quad,)), (4, 2)), t_s=3.5)
    assert client.stream_summary(window_s=2.0).rigid_bodies == ((1, None),)
    assert client.stream_summary(window_s=2.0).frames_received == 3


# ---------------------------------------------------------------- real UDP, every encodable version


class RawServer:
    """The server side by hand on a real socket: answers NAT_CONNECT with our encoder's server info,
    then sends the frames it is given."""

    def __init__(self, version, clock_hz):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.version, self.clock_hz = version, clock_hz
        self.client = None

    def service(self):
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except BlockingIOError:
                return
            if nn.peek_message_id(data) == nn.MessageId.CONNECT:
                self.client = addr
                self.sock.sendto(nn.encode(server_info(self.version, self.clock_hz, self.port)), addr)

    def send(self, frame):
        self.sock.sendto(nn.encode(frame, self.version), self.client)

    def close(self):
        self.sock.close()


def pump(client, server, predicate, frames):
    deadline = time.monotonic() + WALL_TIMEOUT_S
    t = 0.0
    while not predicate():
        frames.extend(client.poll(t))
        server.service()
        if time.monotonic() > deadline:
            raise AssertionError("timed out waiting on loopback")
        time.sleep(0.0005)
        t += 0.001


@pytest.mark.parametrize("version", nn.ENCODABLE_VERSIONS, ids=lambda v: f"{v[0]}.{v[1]}")
def test_markers_and_exposure_over_udp(version):
    clock_hz = 3312787  # Motive 2.1's, from the real capture
    server = RawServer(version, clock_hz)
    client = NatNetClient(NatNetClientConfig(command_port=server.port, bodies={"vehicle": 1}, unlabeled_markers=True))
    try:
        frames = []
        pump(client, server, lambda: client.connected, frames)
        assert client.server_clock_frequency_hz == clock_hz
        quad = nn.RigidBody(1, (0.1, 1.0, -0.5), (0.0, 0.0, 0.0, 1.0), 0.0002, 1)
        sent = []
        for k in range(5):
            ball = lm(0, 50007 + (k // 3), (0.5, 1.5 + 0.01 * k, -0.25), size=0.02, params=0x12)
            stray = lm(0, 60000 + k, (2.0, 0.1, 0.3), size=0.012, params=0x10)
            body_markers = tuple(lm(1, i, (0.1 + 0.02 * i, 1.0, -0.5), params=0x0A) for i in range(1, 4))
            ticks = 1416497730518 + k * 27607  # 120 Hz on that clock
            extra = {}
            if nn.layout(version).precision_timestamp:
                extra = dict(precision_timestamp_s=1700000000 + k, precision_timestamp_frac=2**31)
            sent.append((ball, stray, ticks))
            server.send(nn.FrameOfData(k + 1, rigid_bodies=(quad,), labeled_markers=body_markers + (ball, stray),
                                       legacy_markers_m=tuple(m.position_m for m in body_markers),
                                       camera_mid_exposure_ticks=ticks, camera_data_received_ticks=ticks + 900,
                                       transmit_ticks=ticks + 1000, timestamp_s=1356.0 + k / 120.0, **extra))
        pump(client, server, lambda: len(frames) >= 5, frames)
    finally:
        client.close()
        server.close()
    assert [f.frame_number for f in frames] == [1, 2, 3, 4, 5]
    for f, (ball, stray, ticks) in zip(frames, sent):
        assert [m.marker_id for m in f.markers] == [ball.marker_id, stray.marker_id]
        got_ball = f.markers[0]
        assert got_ball.position_m == pytest.approx(ball.position_m, abs=1e-6)
        assert got_ball.size_m == pytest.approx(0.02, abs=1e-7) and got_ball.params == 0x12
        assert f.markers[1].params == 0x10
        assert f.exposure_server_s == ticks / clock_hz
        assert f.body("vehicle") is not None
    spacing = [b.exposure_server_s - a.exposure_server_s for a, b in zip(frames, frames[1:])]
    assert spacing == pytest.approx([27607 / clock_hz] * 4, abs=1e-9)
    assert client.counters.markers_reported == 10 and client.counters.garbage_dropped == 0


# ---------------------------------------------------------------- the independent PyPI decoder


def _pypi_unlabeled(datagram: bytes, version) -> list[tuple[int, tuple, float, int]]:
    """The unlabeled markers of a frame as the PyPI `natnet` package decodes them (its frame path:
    header, then DataFrame.read_from_buffer), by the same rule (model id 0 or the unlabeled flag)."""
    natnet_pypi = pytest.importorskip("natnet", reason="the PyPI natnet client (test extra) is not installed")
    buf = natnet_pypi.packet_buffer.PacketBuffer(datagram)
    assert buf.read_uint16() == nn.MessageId.FRAMEOFDATA
    buf.read_uint16()
    frame = natnet_pypi.DataFrame.read_from_buffer(buf, natnet_pypi.Version(*version))
    return [(m.id_num, tuple(m.pos), m.size, m.param) for m in frame.labeled_markers
            if m.model_id == 0 or m.unlabeled]


def assert_same_markers(ours, theirs):
    assert [(i, p) for i, _, _, p in ours] == [(i, p) for i, _, _, p in theirs]  # ids and params exactly
    for (_, pos, size, _), (_, their_pos, their_size, _) in zip(ours, theirs):
        assert pos == pytest.approx(their_pos, rel=1e-12) and size == pytest.approx(their_size, rel=1e-12)


def _ours(datagram: bytes, version, info: bytes) -> list[tuple[int, tuple, float, int]]:
    _, client = memory_client(unlabeled_markers=True)
    (f,) = feed(client, info, datagram)
    return [(m.marker_id, m.position_m, m.size_m, m.params) for m in f.markers]


def test_pypi_decoder_reads_the_same_unlabeled_marker_from_the_real_frame():
    info, _ = capture("pn_serverinfo_v3")
    frame, _ = capture("pn_frame_v3")
    theirs = _pypi_unlabeled(frame, (3, 0))
    assert [t[0] for t in theirs] == [50007]
    assert_same_markers(_ours(frame, (3, 0), info), theirs)


@pytest.mark.parametrize("version", nn.ENCODABLE_VERSIONS, ids=lambda v: f"{v[0]}.{v[1]}")
def test_pypi_decoder_agrees_on_our_encoded_markers(version):
    markers = (lm(2, 1, (0.1, 1.0, 0.2), params=0x0A), lm(0, 50007, (0.5, 1.5, -0.25), size=0.02),
               lm(0, 41, (2.0, 0.1, 0.3), size=0.012, params=0x10 | 0x01), lm(5, 3, (1.0, 1.0, 1.0), params=0x18))
    extra = {}
    if nn.layout(version).precision_timestamp:
        extra = dict(precision_timestamp_s=17, precision_timestamp_frac=5)
    data = nn.encode(nn.FrameOfData(3, rigid_bodies=(nn.RigidBody(1, (0, 0, 0), (0, 0, 0, 1.0)),),
                                    labeled_markers=markers, legacy_markers_m=((9.0, 9.0, 9.0),),
                                    camera_mid_exposure_ticks=123456789, **extra), version)
    theirs = _pypi_unlabeled(data, version)
    ours = _ours(data, version, nn.encode(server_info(version)))
    assert [t[0] for t in theirs] == [50007, 41, (5 << 16) | 3]
    assert_same_markers(ours, theirs)
