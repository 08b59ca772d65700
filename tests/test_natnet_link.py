"""NatNet client <-> mocap server: handshake, streaming, selection, keep-alive
and garbage handling, over real loopback UDP and over the in-memory network."""

from __future__ import annotations

import math
import socket
import struct
import time

import pytest

from gcs.io import natnet as nn
from gcs.io.natnet_client import NatNetClient, NatNetClientConfig, client_config_from, parse_body_selector
from gcs.io.transport import MemoryNetwork, UdpTransport
from sim_bridge.mocap_server import BodyPose, MocapServer, MocapServerConfig

VERSIONS = [(3, 1), (4, 1)]
WALL_TIMEOUT_S = 2.0


def pump(client, server, predicate, t_s=0.0, frames=None):
    """Service both ends on real sockets until `predicate()` or a wall timeout."""
    deadline = time.monotonic() + WALL_TIMEOUT_S
    while True:
        got = client.poll(t_s)
        if frames is not None:
            frames.extend(got)
        if predicate():
            return
        server.service(t_s)
        if time.monotonic() > deadline:
            raise AssertionError("timed out waiting on loopback")
        time.sleep(0.0005)


@pytest.fixture
def raw_socket():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    yield sock
    sock.close()


@pytest.fixture
def closer():
    things = []
    yield things.append
    for t in reversed(things):
        t.close()


def udp_pair(closer, version, bodies=None, **server_kw):
    server = MocapServer(MocapServerConfig(command_port=0, version=version, **server_kw))
    closer(server)
    cfg = NatNetClientConfig(command_port=server.port, **({} if bodies is None else {"bodies": bodies}))
    client = NatNetClient(cfg)
    closer(client)
    return client, server


def poses(k: int, vehicle_valid: bool = True):
    return [
        BodyPose("vehicle", (0.1 * k, 1.0, -0.5), (0.0, 0.0, 0.0, 1.0), tracking_valid=vehicle_valid),
        BodyPose("ball", (2.0, 0.25 * k, 3.0), (0.0, 0.70710677, 0.0, 0.70710677), mean_error_m=0.0005),
    ]


# ---------------------------------------------------------------- real UDP


@pytest.mark.parametrize("version", VERSIONS)
def test_handshake_and_streaming_over_udp(closer, version):
    client, server = udp_pair(closer, version)
    assert server.address[0] == "127.0.0.1" and server.port != 0
    pump(client, server, lambda: client.connected and not client.unresolved_roles)
    assert client.version == version
    assert client.body_ids == {"vehicle": 1, "ball": 2}
    assert server.clients == (client.local_address,)
    assert client.server_info.connection == nn.ConnectionInfo(10_000_000, server.port, False)  # Motive 2.x+ sends it

    frames = []
    for k in range(10):
        server.send_frame(poses(k, vehicle_valid=k != 3), t_s=1.0 + 0.005 * k)
    pump(client, server, lambda: len(frames) >= 10, frames=frames, t_s=0.1)
    assert [f.frame_number for f in frames] == list(range(1, 11))
    for k, f in enumerate(frames):
        v, b = f.body("vehicle"), f.body("ball")
        assert v.name == "vehicle" and v.body_id == 1 and b.body_id == 2
        assert v.position_m == pytest.approx((0.1 * k, 1.0, -0.5), abs=1e-6)
        assert b.position_m == pytest.approx((2.0, 0.25 * k, 3.0), abs=1e-6)
        assert b.orientation_xyzw == pytest.approx((0.0, 0.70710677, 0.0, 0.70710677), abs=1e-6)
        assert v.tracking_valid == (k != 3) and b.tracking_valid
        assert f.server_timestamp_s == pytest.approx(1.0 + 0.005 * k)
        # arrival on the caller's clock: the poll's 0.1 s, moved back by the age the kernel stamp shows
        assert f.arrival_realtime_ns is not None and 0.1 - 2.0 < f.received_s <= 0.1
    c = client.counters
    assert c.frames_received == 10 and c.garbage_dropped == 0 and c.frames_lost == 0
    assert server.counters.frames_sent == 10 and server.counters.connects == 1


@pytest.mark.parametrize("version", VERSIONS)
def test_select_by_id_needs_no_model_definitions(closer, version):
    client, server = udp_pair(closer, version, bodies={"vehicle": 1, "ball": 2})
    assert client.body_ids == {"vehicle": 1, "ball": 2}
    pump(client, server, lambda: client.connected)
    frames = []
    server.send_frame(poses(1), t_s=0.5)
    pump(client, server, lambda: frames, frames=frames)
    assert {b.role for b in frames[0].bodies} == {"vehicle", "ball"}
    assert frames[0].body("vehicle").name is None  # no model definitions asked for
    assert client.counters.modeldef_requests_sent == 0
    assert server.counters.modeldef_requests == 0


def test_mixed_selection_and_unknown_name(closer):
    bodies = {"vehicle": "vehicle", "ball": 2, "ghost": "nobody"}
    client, server = udp_pair(closer, (4, 1), bodies=bodies)
    pump(client, server, lambda: client.model is not None)
    assert client.body_ids == {"vehicle": 1, "ball": 2}
    assert client.unresolved_roles == ("ghost",)
    frames = []
    server.send_frame(poses(2), t_s=0.5)
    pump(client, server, lambda: frames, frames=frames)
    assert frames[0].body("ghost") is None
    assert frames[0].body("ball").position_m == pytest.approx((2.0, 0.5, 3.0))


def test_renamed_bodies_resolve_through_model_definitions(closer):
    server = MocapServer(MocapServerConfig(command_port=0, bodies=(("quad7", 11), ("orange", 40))))
    closer(server)
    client = NatNetClient(NatNetClientConfig(command_port=server.port, bodies={"vehicle": "quad7", "ball": "orange"}))
    closer(client)
    pump(client, server, lambda: not client.unresolved_roles)
    assert client.body_ids == {"vehicle": 11, "ball": 40}
    frames = []
    server.send_frame([BodyPose("orange", (1.0, 2.0, 3.0))], t_s=0.0)
    pump(client, server, lambda: frames, frames=frames)
    assert [b.role for b in frames[0].bodies] == ["ball"]


@pytest.mark.parametrize("version", VERSIONS)
def test_frames_on_a_separate_data_port(closer, version):
    data = UdpTransport(("127.0.0.1", 0))
    closer(data)
    server = MocapServer(MocapServerConfig(command_port=0, version=version, client_data_port=data.address[1]))
    closer(server)
    client = NatNetClient(NatNetClientConfig(command_port=server.port), data_transport=data)
    closer(client)
    assert client.data_address == data.address
    pump(client, server, lambda: client.connected and not client.unresolved_roles)
    frames = []
    for k in range(3):
        server.send_frame(poses(k), t_s=0.01 * k)
    pump(client, server, lambda: len(frames) >= 3, frames=frames)
    assert [f.frame_number for f in frames] == [1, 2, 3]


def test_client_binds_its_own_data_port(closer):
    server = MocapServer(MocapServerConfig(command_port=0))
    closer(server)
    client = NatNetClient(NatNetClientConfig(command_port=server.port, mode="unicast", data_port=0))
    closer(client)
    assert client.data_address is not None and client.data_address[1] != client.local_address[1]


GARBAGE = [
    b"",
    b"\x00",
    b"\x07\x00",
    struct.pack("<HH", 0, 10) + b"Ping",  # truncated connect
    struct.pack("<HH", 1, 100) + bytes(100),  # server info too short for its sender block
    struct.pack("<HH", 77, 0),  # unknown id
    bytes(range(256)) * 4,
    b"\xff" * 1200,
]


@pytest.mark.parametrize("version", VERSIONS)
def test_garbage_to_server_is_counted_and_harmless(closer, raw_socket, version):
    client, server = udp_pair(closer, version)
    for g in GARBAGE:
        raw_socket.sendto(g, server.address)
    frame = nn.encode(nn.FrameOfData(1), version)  # well-formed but not a request
    raw_socket.sendto(frame, server.address)
    pump(client, server, lambda: client.connected and not client.unresolved_roles)
    c = server.counters
    assert c.garbage_dropped == len(GARBAGE)
    assert c.unexpected_dropped == 1
    assert c.connects == 1 and server.clients == (client.local_address,)


@pytest.mark.parametrize("version", VERSIONS)
def test_garbage_to_client_is_counted_and_harmless(closer, raw_socket, version):
    client, server = udp_pair(closer, version)
    pump(client, server, lambda: client.connected and not client.unresolved_roles)
    for g in GARBAGE:
        raw_socket.sendto(g, client.local_address)  # from our raw socket's address: the server's host
    frames = []
    server.send_frame(poses(0), t_s=0.0)
    pump(client, server, lambda: frames and client.counters.garbage_dropped >= len(GARBAGE), frames=frames)
    assert client.counters.garbage_dropped == len(GARBAGE)
    assert len(frames) == 1 and frames[0].body("vehicle") is not None


def test_non_finite_pose_drops_that_body_not_the_frame():
    net, client, server = memory_pair()
    step(client, server, 0.0, 0.1)
    frames = []
    same_host = net.endpoint(("127.0.0.1", 0))  # the client accepts frames from the server's host
    for k, bad in enumerate((math.nan, math.inf, -math.inf)):
        nan_vehicle = nn.RigidBody(1, (bad, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
        ball = nn.RigidBody(2, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0))
        same_host.sendto(nn.encode(nn.FrameOfData(10 + k, rigid_bodies=(nan_vehicle, ball)), (4, 1)),
                         client.local_address)
        frames += client.poll(0.2 + 0.01 * k)
    assert [f.body("vehicle") for f in frames] == [None, None, None]
    assert [f.body("ball").position_m for f in frames] == [(1.0, 2.0, 3.0)] * 3
    assert client.counters.nonfinite_bodies_dropped == 3 and client.counters.garbage_dropped == 0


def test_sdk_request_forms_are_accepted_and_their_padding_counted():
    """OptiTrack's NatNetClient.py ends 0-byte requests with a NUL the header does not count; the PyPI
    natnet client counts it (size 1). Both must reach the server as requests."""
    net, client, server = memory_pair()
    probe = net.endpoint(("127.0.0.1", 0))
    forms = [
        struct.pack("<HH", 0, 5) + b"Ping\0",  # PyPI natnet connect
        struct.pack("<HH", 4, 0) + b"\0",  # SDK: model-def request, NUL outside the payload
        struct.pack("<HH", 4, 1) + b"\0",  # PyPI natnet: NUL inside the payload
        struct.pack("<HH", 10, 0) + b"\0",  # SDK keep-alive
        struct.pack("<HH", 10, 1) + b"\0",  # PyPI natnet keep-alive
    ]
    for f in forms:
        probe.sendto(f, ("127.0.0.1", 1510))
    server.service(0.0)
    c = server.counters
    assert c.connects == 1 and c.modeldef_requests == 2 and c.keepalives == 2
    assert c.garbage_dropped == 0 and c.skipped_bytes == 4
    replies = []
    while (got := probe.recvfrom()) is not None:
        replies.append(nn.decode(got[0], (4, 1)))
    assert [type(r).__name__ for r in replies] == ["ServerInfo", "ModelDef", "ModelDef"]
    assert {d.name for d in replies[1].rigid_bodies()} == {"vehicle", "ball"}


# ---------------------------------------------------------------- in-memory network, virtual clock


def memory_pair(version=(4, 1), server_kw=None, client_kw=None):
    net = MemoryNetwork()
    server = MocapServer(MocapServerConfig(version=version, **(server_kw or {})), transport=net.endpoint(("127.0.0.1", 1510)))
    client = NatNetClient(NatNetClientConfig(**(client_kw or {})), transport=net.endpoint(("127.0.0.1", 0)))
    return net, client, server


def step(client, server, t0, t1, dt=0.05, frames=None):
    n = int(round((t1 - t0) / dt))
    for i in range(n + 1):
        t = t0 + i * dt
        got = client.poll(t)
        if frames is not None:
            frames.extend(got)
        server.service(t)


@pytest.mark.parametrize("version", VERSIONS)
def test_keepalive_every_second_on_injected_clock(version):
    # no frames are streamed here, so the server-silence timeout is set out of the way
    net, client, server = memory_pair(version, client_kw={"server_timeout_s": 10.0})
    step(client, server, 0.0, 0.1)
    assert client.connected and client.body_ids == {"vehicle": 1, "ball": 2}
    first = client.counters.keepalives_sent
    assert first == 1
    step(client, server, 0.15, 0.95)
    assert client.counters.keepalives_sent == 1  # not yet a second later
    step(client, server, 1.0, 3.6)
    assert client.counters.keepalives_sent == 4  # at ~0.05, 1.05, 2.05, 3.05 s
    assert server.counters.keepalives == 4
    assert client.counters.connects_sent == 1 and client.counters.modeldef_requests_sent == 1


def test_connect_is_retried_until_a_server_answers():
    net = MemoryNetwork()
    client = NatNetClient(NatNetClientConfig(connect_retry_s=0.5), transport=net.endpoint(("127.0.0.1", 0)))
    for k in range(11):
        client.poll(0.1 * k)  # nobody listens at 127.0.0.1:1510 yet
    assert client.counters.connects_sent == 3 and not client.connected  # 0.0, 0.5, 1.0 s
    server = MocapServer(MocapServerConfig(), transport=net.endpoint(("127.0.0.1", 1510)))
    step(client, server, 1.1, 1.7)
    assert client.connected and not client.unresolved_roles


def test_server_forgets_silent_clients_and_client_reconnects():
    net, client, server = memory_pair(server_kw={"client_timeout_s": 2.0}, client_kw={"server_timeout_s": 3.0})
    step(client, server, 0.0, 0.2)
    assert len(server.clients) == 1
    # the client stops ticking (last keep-alive at 0.05 s); the server notices after its timeout
    server.service(2.0)
    assert len(server.clients) == 1
    server.service(2.3)
    assert server.clients == () and server.counters.clients_timed_out == 1
    server.send_frame(poses(0), t_s=2.3)
    assert client.poll(2.3) == []
    # and the client, hearing nothing for server_timeout_s, starts the handshake over
    client.poll(3.3)
    assert not client.connected and client.counters.reconnects == 1 and client.counters.connects_sent == 2
    step(client, server, 3.35, 3.5)
    assert client.connected and len(server.clients) == 1
    frames = []
    server.send_frame(poses(1), t_s=3.5)
    step(client, server, 3.55, 3.6, frames=frames)
    assert len(frames) == 1


def test_disconnect_stops_the_stream():
    net = MemoryNetwork()
    server = MocapServer(MocapServerConfig(version=(4, 1)), transport=net.endpoint(("127.0.0.1", 1510)))
    client_transport = net.endpoint(("127.0.0.1", 0))
    client = NatNetClient(NatNetClientConfig(), transport=client_transport)
    step(client, server, 0.0, 0.1)
    client_transport.sendto(nn.encode(nn.Disconnect()), ("127.0.0.1", 1510))
    server.service(0.2)
    assert server.clients == ()


def test_frame_sequence_counts_lost_and_stale_frames():
    net = MemoryNetwork()
    fake = net.endpoint(("127.0.0.1", 1510))
    client = NatNetClient(NatNetClientConfig(bodies={"vehicle": 1}), transport=net.endpoint(("127.0.0.1", 0)))
    body = nn.RigidBody(1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    client.poll(0.0)
    fake.sendto(nn.encode(nn.FrameOfData(1, rigid_bodies=(body,)), (3, 1)), client.local_address)
    client.poll(0.01)
    assert client.counters.unexpected_dropped == 1  # a frame before the server info
    fake.sendto(nn.encode(nn.ServerInfo("Motive", (2, 3, 0, 0), (3, 1, 0, 0))), client.local_address)
    for n in (1, 2, 2, 5, 4, 6):
        fake.sendto(nn.encode(nn.FrameOfData(n, rigid_bodies=(body,)), (3, 1)), client.local_address)
    frames = client.poll(0.02)
    assert [f.frame_number for f in frames] == [1, 2, 5, 6]
    c = client.counters
    assert c.stale_frames_dropped == 2 and c.frames_lost == 2 and c.frames_received == 4


def test_client_ignores_other_hosts_and_unsupported_versions():
    net, client, server = memory_pair()
    stranger = net.endpoint(("10.0.0.9", 1510))
    step(client, server, 0.0, 0.1)
    stranger.sendto(nn.encode(nn.FrameOfData(99), (4, 1)), client.local_address)
    client.poll(0.15)
    assert client.counters.unexpected_dropped == 1
    # a server info announcing a version we cannot decode is refused
    net2 = MemoryNetwork()
    fake = net2.endpoint(("127.0.0.1", 1510))
    c2 = NatNetClient(NatNetClientConfig(), transport=net2.endpoint(("127.0.0.1", 0)))
    c2.poll(0.0)
    fake.sendto(nn.encode(nn.ServerInfo("Motive", (4, 0, 0, 0), (5, 0, 0, 0))), c2.local_address)
    c2.poll(0.1)
    assert not c2.connected and c2.counters.unsupported_server_info == 1


def test_server_refuses_unknown_requests_and_bodies():
    net, client, server = memory_pair()
    probe = net.endpoint(("127.0.0.1", 0))
    probe.sendto(nn.encode(nn.Request("TestRequest")), ("127.0.0.1", 1510))
    server.service(0.0)
    reply = probe.recvfrom()
    # like Motive (see the capture): the reply carries the server's sender block
    s = server.sender  # the simulator's own sSender type, compared field by field
    assert reply is not None and nn.decode(reply[0]) == nn.UnrecognizedRequest(nn.Sender(s.app_name, s.app_version,
                                                                                         s.natnet_version))
    probe.sendto(nn.encode(nn.Request("Bitstream")), ("127.0.0.1", 1510))
    server.service(0.0)
    assert nn.decode(probe.recvfrom()[0]) == nn.Response(b"Bitstream,4.1\0")
    with pytest.raises(ValueError, match="unknown body"):
        server.send_frame([BodyPose("dragon", (0.0, 0.0, 0.0))], t_s=0.0)
    with pytest.raises(ValueError):
        server.send_frame([], t_s=math.nan)


def test_server_41_precision_timestamp():
    net, client, server = memory_pair((4, 1), client_kw={"bodies": {"ball": 2}})
    step(client, server, 0.0, 0.1)
    probe = net.endpoint(("127.0.0.1", 0))
    probe.sendto(nn.encode(nn.ConnectRequest()), ("127.0.0.1", 1510))
    server.service(0.1)
    probe.recvfrom()  # server info
    server.send_frame(poses(0), t_s=12.25)
    frame = nn.decode(probe.recvfrom()[0], (4, 1))
    assert frame.precision_timestamp_s == 12 and frame.precision_timestamp_frac == 2**30
    assert frame.camera_mid_exposure_ticks == 122_500_000  # 10 MHz clock
    assert [b.body_id for b in frame.rigid_bodies] == [1, 2]


def test_config_adapter_and_selectors():
    from gcs.config import NatNetConfig

    cfg = client_config_from(NatNetConfig(ball_source="rigid_body", ball_body="#2"), keepalive_period_s=0.5)
    assert cfg.bodies == {"vehicle": "vehicle", "ball": 2} and not cfg.unlabeled_markers
    assert cfg.server_host == "127.0.0.1" and cfg.command_port == 1510 and cfg.keepalive_period_s == 0.5
    assert parse_body_selector("#7") == 7 and parse_body_selector(" quad ") == "quad"
    with pytest.raises(ValueError):
        parse_body_selector("#x")
    with pytest.raises(ValueError):
        NatNetClientConfig(keepalive_period_s=0.0)
    with pytest.raises(ValueError):
        MocapServerConfig(version=(2, 9))  # decodable, not encodable
    with pytest.raises(ValueError):
        NatNetClientConfig(version_override=(5, 0))
    with pytest.raises(ValueError):
        NatNetClientConfig(mode="broadcast")
    mc = client_config_from(NatNetConfig(transport="multicast", multicast_group="239.1.2.3", data_port=4000))
    assert (mc.mode, mc.multicast_group, mc.data_port) == ("multicast", "239.1.2.3", 4000)
    assert client_config_from(NatNetConfig(transport="unicast")).data_port is None


def test_version_override_decodes_and_requests_that_bitstream():
    net = MemoryNetwork()
    fake = net.endpoint(("127.0.0.1", 1510))
    client = NatNetClient(
        NatNetClientConfig(bodies={"ball": 2}, version_override=(3, 1)), transport=net.endpoint(("127.0.0.1", 0))
    )
    client.poll(0.0)
    hello = nn.decode(fake.recvfrom()[0])
    assert hello.requested_version == (3, 1, 0, 0)
    # the server says 4.1, but its stream was switched to 3.1 by hand
    fake.sendto(nn.encode(nn.ServerInfo("Motive", (3, 1, 0, 0), (4, 1, 0, 0))), client.local_address)
    body = nn.RigidBody(2, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0))
    fake.sendto(nn.encode(nn.FrameOfData(1, rigid_bodies=(body,)), (3, 1)), client.local_address)
    frames = client.poll(0.1)
    assert client.version == (3, 1) and frames[0].body("ball").position_m == (1.0, 2.0, 3.0)


def test_restarted_server_renumbers_frames_and_bodies():
    net = MemoryNetwork()
    srv_ep = net.endpoint(("127.0.0.1", 1510))
    server = MocapServer(MocapServerConfig(), transport=srv_ep)
    client = NatNetClient(NatNetClientConfig(server_timeout_s=0.5), transport=net.endpoint(("127.0.0.1", 0)))
    frames = []
    for k in range(20):
        t = 0.01 * k
        frames += client.poll(t)
        server.service(t)
        server.send_frame(poses(k), t_s=t)
    assert frames[-1].frame_number >= 19
    server.close()
    srv_ep.close()  # Motive goes away ...
    client.poll(0.2)  # (the last frame in flight)
    client.poll(0.8)  # ... the client notices the silence
    assert not client.connected and client.counters.reconnects == 1
    server = MocapServer(MocapServerConfig(bodies=(("ball", 5), ("vehicle", 6))), transport=net.endpoint(("127.0.0.1", 1510)))
    frames = []
    for k in range(30):
        t = 1.0 + 0.02 * k
        frames += client.poll(t)
        server.service(t)
        if client.connected:
            server.send_frame(poses(k), t_s=t)
    assert client.body_ids == {"vehicle": 6, "ball": 5}
    assert frames and frames[0].frame_number == 1  # not dropped as stale
    assert frames[-1].body("vehicle") is not None and frames[-1].body("vehicle").body_id == 6


def test_server_caps_its_client_list():
    net, client, server = memory_pair(server_kw={"max_clients": 2})
    probes = [net.endpoint(("127.0.0.1", 0)) for _ in range(3)]
    for pr in probes:
        pr.sendto(nn.encode(nn.ConnectRequest()), ("127.0.0.1", 1510))
    server.service(0.0)
    assert len(server.clients) == 2 and server.counters.unexpected_dropped == 1
    assert probes[2].recvfrom() is None


# ---------------------------------------------------------------- multicast

GROUP = "239.255.42.99"


def multicast_server(closer, version=(4, 1), group=GROUP):
    from gcs.io.transport import free_udp_port

    server = MocapServer(MocapServerConfig(command_port=0, version=version, multicast_group=group,
                                           data_port=free_udp_port(), multicast_ttl=0))
    closer(server)
    return server


@pytest.mark.parametrize("version", [(3, 0), (4, 1)])
def test_auto_mode_joins_the_group_the_server_announces(closer, version):
    server = multicast_server(closer, version)
    client = NatNetClient(NatNetClientConfig(command_port=server.port))  # auto; configured group/port unused
    closer(client)
    assert client.multicast_address is None and len(client.data_filenos()) == 1
    pump(client, server, lambda: client.connected and not client.unresolved_roles)
    info = client.server_info.connection
    assert info.is_multicast and (info.multicast_address, info.data_port) == server.data_address
    assert client.multicast_address == server.data_address and len(client.data_filenos()) == 2
    frames = []
    for k in range(5):
        server.send_frame(poses(k), t_s=0.01 * k)
    pump(client, server, lambda: len(frames) >= 5, frames=frames)
    assert [f.frame_number for f in frames] == [1, 2, 3, 4, 5]
    assert all(f.arrival_realtime_ns is not None for f in frames)  # kernel stamps on the group socket too
    assert server.counters.frames_sent == 5 and server.counters.datagrams_sent >= 5


def test_multicast_reaches_every_member_and_needs_no_connect(closer):
    server = multicast_server(closer)
    members = []
    for _ in range(2):
        c = NatNetClient(NatNetClientConfig(command_port=server.port, mode="multicast", data_port=server.data_address[1]))
        closer(c)
        members.append(c)
    assert all(c.multicast_address == server.data_address for c in members)  # joined at construction
    server.send_frame(poses(0), t_s=0.0)  # before any NAT_CONNECT: Motive multicasts regardless of clients
    got: list[list] = [[], []]
    deadline = time.monotonic() + WALL_TIMEOUT_S
    while not all(len(g) >= 3 for g in got):
        for c, g in zip(members, got):
            g.extend(c.poll(0.0))
        server.service(0.0)
        if all(c.connected for c in members):
            server.send_frame(poses(1), t_s=0.01 * server.counters.frames_sent)
        assert time.monotonic() < deadline, "timed out waiting on loopback multicast"
        time.sleep(0.001)
    assert [f.frame_number for f in got[0][:3]] == [f.frame_number for f in got[1][:3]]
    assert got[0][0].frame_number >= 2
    # frame 1 came before either knew the server's version: not decodable yet, dropped and counted
    assert all(c.counters.unexpected_dropped >= 1 for c in members)


def test_auto_mode_follows_a_group_other_than_the_configured_one(closer):
    server = multicast_server(closer, group="239.1.2.3")
    client = NatNetClient(NatNetClientConfig(command_port=server.port, mode="multicast", multicast_group=GROUP,
                                             data_port=server.data_address[1]))
    closer(client)
    assert client.multicast_address == (GROUP, server.data_address[1])
    pump(client, server, lambda: client.connected)
    assert client.multicast_address == ("239.1.2.3", server.data_address[1])
    frames = []
    server.send_frame(poses(0), t_s=0.0)
    pump(client, server, lambda: frames, frames=frames)
    assert client.counters.multicast_joins == 2


def test_unicast_client_and_multicast_server_is_an_error_not_a_silent_fix(closer, caplog):
    server = multicast_server(closer)
    client = NatNetClient(NatNetClientConfig(command_port=server.port, mode="unicast"))
    closer(client)
    with caplog.at_level("ERROR"):
        pump(client, server, lambda: client.connected)
    assert client.counters.mode_mismatches == 1 and client.multicast_address is None
    assert any("no frames will arrive" in r.message for r in caplog.records)
    server.send_frame(poses(0), t_s=0.0)
    time.sleep(0.05)
    assert client.poll(0.1) == []


def test_lockstep_world_streams_multicast_over_the_memory_network():
    from gcs.config import config_with
    from sim_bridge.config import default_sitl_config
    from sim_bridge.world import World

    cfg = config_with(default_sitl_config(), sim__mocap__transport="multicast", sim__mocap__drop_probability=0.0)
    net = MemoryNetwork()
    with World(cfg, network=net, max_throws=0) as world:
        client = NatNetClient(NatNetClientConfig(command_port=world.mocap_address[1]),
                              transport=net.endpoint(("127.0.0.1", 0)), open_multicast=lambda g, p, i: net.join(g, p))
        frames = []
        t = 0.0
        while t < 0.5:
            t += 0.005
            world.step_until(t)
            frames += client.poll(t)
        assert client.multicast_address == ("239.255.42.99", 1511)
        assert len(frames) > 50 and frames[-1].body("vehicle").name == "vehicle"
        assert client.counters.frames_lost == 0
