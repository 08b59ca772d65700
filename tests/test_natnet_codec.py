"""NatNet codec: golden bytes assembled field by field from the protocol description (never by the
encoder), for every encodable version and every data-set and descriptor type; the request forms
OptiTrack's clients send; trailing data skipped and counted; round trips; rejection of malformed
datagrams; and a fuzz test that mutates valid packets (only NatNetDecodeError escapes, allocation
stays bounded by the datagram's size)."""

from __future__ import annotations

import collections
import math
import random
import struct
import tracemalloc

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.io import natnet as nn

V30, V31, V40, V41, V42 = (3, 0), (3, 1), (4, 0), (4, 1), (4, 2)
VERSIONS = [V30, V31, V40, V41, V42]


def p(fmt: str, *v: object) -> bytes:
    return struct.pack("<" + fmt, *v)


def header(msg_id: int, payload: bytes) -> bytes:
    return p("H", msg_id) + p("H", len(payload)) + payload


def sized(version) -> bool:
    """4.1+: an int32 byte size follows every list count and descriptor type tag."""
    return version >= (4, 1)


def lst(version, count: int, items: bytes) -> bytes:
    out = p("i", count)
    if sized(version):
        out += p("i", len(items))
    return out + items


# Values exact in float32, so decoded values compare equal.
BODY_A = dict(i=1, pos=(1.5, -0.25, 2.0), q=(0.0, 0.5, -0.5, 0.70703125), err=0.0009765625, params=1)
BODY_B = dict(i=2, pos=(-3.0, 1.125, 0.0625), q=(0.0, 0.0, 0.0, 1.0), err=0.0, params=0)


def g_body(b: dict) -> bytes:
    """id, x y z, qx qy qz qw, mean error, int16 params: 38 bytes."""
    return p("i", b["i"]) + p("3f", *b["pos"]) + p("4f", *b["q"]) + p("f", b["err"]) + p("h", b["params"])


def o_body(b: dict) -> nn.RigidBody:
    return nn.RigidBody(b["i"], b["pos"], b["q"], b["err"], b["params"])


def g_marker(mid, pos, size, params, residual) -> bytes:
    return p("i", mid) + p("3f", *pos) + p("f", size) + p("h", params) + p("f", residual)


LM = ((3 << 16) | 5, (1.0, 1.0, 1.0), 0.015625, 4, 0.5)


def g_suffix(version, timestamp=0.5, ticks=(1, 2, 3), prec=(4, 5), params=1, tc=(0, 0)) -> bytes:
    out = p("I", tc[0]) + p("I", tc[1]) + p("d", timestamp) + p("3Q", *ticks)
    if version >= (4, 1):
        out += p("I", prec[0]) + p("I", prec[1])
    return out + p("h", params) + p("i", 0)


def golden_frame(version) -> bytes:
    """Two rigid bodies, every other list empty."""
    payload = p("i", 4242)
    payload += lst(version, 0, b"") + lst(version, 0, b"")  # marker sets, unlabelled markers
    payload += lst(version, 2, g_body(BODY_A) + g_body(BODY_B))
    payload += lst(version, 0, b"")  # skeletons
    if version >= (4, 1):
        payload += lst(version, 0, b"")  # assets
    payload += lst(version, 0, b"") + lst(version, 0, b"") + lst(version, 0, b"")  # labelled, plates, devices
    payload += g_suffix(version, 12.345, (123456789, 123456799, 123456999), (1700000000, 2**31), 2, (0x01020304, 7))
    return header(7, payload)


def frame_object(version) -> nn.FrameOfData:
    extra = dict(precision_timestamp_s=1700000000, precision_timestamp_frac=2**31) if version >= (4, 1) else {}
    return nn.FrameOfData(4242, rigid_bodies=(o_body(BODY_A), o_body(BODY_B)), timecode=0x01020304, timecode_sub=7,
                          timestamp_s=12.345, camera_mid_exposure_ticks=123456789,
                          camera_data_received_ticks=123456799, transmit_ticks=123456999, params=2, **extra)


def golden_rich_frame(version) -> bytes:
    """Every data set non-empty, to pin the layout (and 4.1+ byte sizes) of each."""
    ms = b"all\0" + p("i", 2) + p("3f", 1.0, 2.0, 3.0) + p("3f", 4.0, 5.0, 6.0)
    skel = p("i", 9) + p("i", 1) + g_body(BODY_B)
    plate = p("i", 11) + p("i", 2) + p("i", 1) + p("f", 9.5) + p("i", 0)  # 2 channels: 1 sample, none
    device = p("i", 12) + p("i", 1) + p("i", 2) + p("f", 1.0) + p("f", -1.0)
    payload = p("i", 1)
    payload += lst(version, 1, ms)
    payload += lst(version, 1, p("3f", 0.5, 0.25, 0.125))
    payload += lst(version, 1, g_body(BODY_A))
    payload += lst(version, 1, skel)
    if version >= (4, 1):
        asset = p("i", 21) + p("i", 1) + g_body(BODY_A) + p("i", 1) + g_marker(*LM)
        payload += lst(version, 1, asset)
    payload += lst(version, 1, g_marker(*LM))
    payload += lst(version, 1, plate)
    payload += lst(version, 1, device)
    payload += g_suffix(version)
    return header(7, payload)


def rich_frame_object(version) -> nn.FrameOfData:
    extra = {}
    if version >= (4, 1):
        extra = dict(assets=(nn.Asset(21, (o_body(BODY_A),), (nn.AssetMarker(*LM),)),),
                     precision_timestamp_s=4, precision_timestamp_frac=5)
    return nn.FrameOfData(
        frame_number=1, rigid_bodies=(o_body(BODY_A),),
        marker_sets=(nn.MarkerSet("all", ((1.0, 2.0, 3.0), (4.0, 5.0, 6.0))),),
        legacy_markers_m=((0.5, 0.25, 0.125),), skeletons=(nn.Skeleton(9, (o_body(BODY_B),)),),
        labeled_markers=(nn.LabeledMarker(*LM),),
        force_plates=(nn.AnalogDevice(11, ((9.5,), ())),), devices=(nn.AnalogDevice(12, ((1.0, -1.0),)),),
        timestamp_s=0.5, camera_mid_exposure_ticks=1, camera_data_received_ticks=2, transmit_ticks=3, params=1,
        **extra)


def sender(name: str, app: tuple, natnet: tuple) -> bytes:
    return name.encode().ljust(256, b"\0") + p("4B", *app) + p("4B", *natnet)


# ---------------------------------------------------------------- frames


@pytest.mark.parametrize("version", VERSIONS)
def test_golden_two_body_frame(version):
    golden = golden_frame(version)
    assert nn.encode(frame_object(version), version) == golden
    decoded = nn.decode_datagram(golden, version)
    assert decoded.message == frame_object(version) and decoded.skipped_bytes == 0
    assert [b.tracking_valid for b in decoded.message.rigid_bodies] == [True, False]
    assert decoded.message.rigid_bodies[0].orientation_xyzw[3] == 0.70703125  # scalar last


def test_frame_sizes_per_version():
    base = 4 + 4 + 7 * 4 + 2 * 38 + 42 + 4  # header, frame no, 7 counts, 2 bodies, suffix, end of data
    assert [len(golden_frame(v)) for v in VERSIONS] == [base, base, base, base + 4 + 8 * 4 + 8, base + 4 + 8 * 4 + 8]


@pytest.mark.parametrize("version", VERSIONS)
def test_golden_rich_frame(version):
    golden = golden_rich_frame(version)
    assert nn.encode(rich_frame_object(version), version) == golden
    assert nn.decode(golden, version) == rich_frame_object(version)
    lm = nn.decode(golden, version).labeled_markers[0]
    assert (lm.model_id, lm.member_id) == (3, 5)


def test_frame_decoded_with_the_wrong_layout_is_rejected():
    with pytest.raises(nn.NatNetDecodeError):
        nn.decode(golden_frame(V41), V31)
    with pytest.raises(nn.NatNetDecodeError):
        nn.decode(golden_frame(V31), V41)


def test_41_sized_lists_skip_and_count_slack_and_refuse_overruns():
    payload = p("i", 7) + lst(V41, 0, b"") + lst(V41, 0, b"")
    body = g_body(BODY_A) + b"NEWFIELD"  # a newer server's extra per-list data
    payload += p("i", 1) + p("i", len(body)) + body
    payload += lst(V41, 0, b"") * 5 + g_suffix(V41)
    d = nn.decode_datagram(header(7, payload), V41)
    assert d.message.rigid_bodies == (o_body(BODY_A),) and d.skipped_bytes == 8
    short = bytearray(golden_frame(V41))
    at = 4 + 4 + 8 + 8 + 4  # the rigid-body list's byte size
    assert struct.unpack_from("<i", short, at)[0] == 76
    for wrong in (75, -1, 10**6):
        bad = bytearray(short)
        struct.pack_into("<i", bad, at, wrong)
        with pytest.raises(nn.NatNetDecodeError):
            nn.decode(bytes(bad), V41)


def test_frame_without_end_of_data_tag_is_accepted():
    g = golden_frame(V31)
    cut = g[:-4]
    assert nn.decode(cut[:2] + p("H", len(cut) - 4) + cut[4:], V31) == frame_object(V31)


def test_unknown_newer_minor_versions_decode_with_the_newest_known_layout():
    lay = nn.layout((4, 7))
    assert lay.newer_than_known and lay.layout_version == nn.NEWEST_KNOWN_VERSION
    assert nn.decode(golden_frame(V42), (4, 7)) == frame_object(V42)
    for bad in [(5, 0), (1, 9), (0, 0), (4,), "4.1", (4.5, 1)]:
        assert not nn.is_decodable(bad)
        with pytest.raises(nn.NatNetVersionError):
            nn.decode(golden_frame(V41), bad)


# ---------------------------------------------------------------- 2.x frames (decode only)


def test_golden_2x_frames():
    """Before 3.0 a frame's rigid bodies carry their markers (2.0+: with ids and sizes), the suffix a
    software-latency float; tracking and frame flags come with 2.6, double timestamps with 2.7."""
    rb_markers = p("i", 1) + p("3f", 0.5, 0.5, 0.5) + p("i", 77) + p("f", 0.01)
    for version in [(2, 5), (2, 6), (2, 7), (2, 9), (2, 11)]:
        body = p("i", 3) + p("3f", 1.0, 2.0, 3.0) + p("4f", 0.0, 0.0, 0.0, 1.0) + rb_markers + p("f", 0.25)
        if version >= (2, 6):
            body += p("h", 0)
        labeled = p("i", 5) + p("3f", 1.0, 1.0, 1.0) + p("f", 0.02) + (p("h", 3) if version >= (2, 6) else b"")
        payload = p("i", 99) + p("i", 0) + p("i", 0) + p("i", 1) + body + p("i", 0) + p("i", 1) + labeled
        if version >= (2, 9):
            payload += p("i", 0)  # force plates
        if version >= (2, 11):
            payload += p("i", 0)  # devices
        payload += p("f", 1.5) + p("I", 0) + p("I", 0)
        payload += p("d", 12.5) if version >= (2, 7) else p("f", 12.5)
        payload += (p("h", 1) if version >= (2, 6) else b"") + p("i", 0)
        f = nn.decode(header(7, payload), version)
        assert f.frame_number == 99 and f.software_latency_s == 1.5 and f.timestamp_s == 12.5
        assert f.rigid_bodies == (nn.RigidBody(3, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0), 0.25, 0 if version >= (2, 6) else 1),)
        assert f.labeled_markers == (nn.LabeledMarker(5, (1.0, 1.0, 1.0), 0.019999999552965164, 3 if version >= (2, 6) else 0),)
        assert f.params == (1 if version >= (2, 6) else 0)
    with pytest.raises(nn.NatNetEncodeError):
        nn.encode(nn.FrameOfData(1), (2, 9))


# ---------------------------------------------------------------- model definitions


def g_rb_desc(version, name, body_id, parent, offset, markers, orientation=(0.0, 0.0, 0.0, 1.0)) -> bytes:
    out = name.encode() + b"\0" + p("i", body_id) + p("i", parent) + p("3f", *offset)
    if version >= (4, 2):
        out += p("4f", *orientation)
    out += p("i", len(markers))
    out += b"".join(p("3f", *m[0]) for m in markers)
    out += b"".join(p("i", m[1]) for m in markers)
    if version >= (4, 0):
        out += b"".join(m[2].encode() + b"\0" for m in markers)
    return out


def g_modeldef(version, descriptors: list[tuple[int, bytes]]) -> bytes:
    payload = p("i", len(descriptors))
    for type_id, body in descriptors:
        payload += p("i", type_id) + (p("i", len(body)) if sized(version) else b"") + body
    return header(5, payload)


CAL = tuple(tuple(float(r * 12 + c) for c in range(12)) for r in range(12))
CORNERS = ((0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (0.5, 0.0, 0.5), (0.0, 0.0, 0.5))


def every_descriptor(version) -> tuple[list[tuple[int, bytes]], nn.ModelDef]:
    names = version >= (4, 0)
    orient = (0.0, 0.0, 0.0, 1.0) if version >= (4, 2) else None
    m1 = ((0.5, 0.0, 0.0), 7, "m1" if names else "")
    ms = b"vehicle\0" + p("i", 2) + b"m1\0m2\0"
    rb = g_rb_desc(version, "vehicle", 1, -1, (0.0, 0.0, 0.0), [m1])
    bone = g_rb_desc(version, "Hip", 1, 0, (0.0, 0.75, 0.0), [])
    skel = b"Skeleton 1\0" + p("i", 4) + p("i", 1) + bone
    plate = (p("i", 1) + b"FP-01\0" + p("f", 0.5) + p("f", 0.5) + p("3f", 0.0, 0.0, 0.0)
             + p("144f", *(v for row in CAL for v in row)) + p("12f", *(v for c in CORNERS for v in c))
             + p("i", 2) + p("i", 1) + p("i", 2) + b"Fx\0Fy\0")
    device = p("i", 2) + b"DAQ\0" + b"SN42\0" + p("i", 1) + p("i", 1) + p("i", 1) + b"ch0\0"
    camera = b"Prime 13 #1\0" + p("3f", 1.0, 2.0, 3.0) + p("4f", 0.0, 0.0, 0.0, 1.0)
    asset = (b"Trained\0" + p("i", 3) + p("i", 9) + p("i", 1) + g_rb_desc(version, "part", 2, -1, (0.0, 0.0, 0.0), [])
             + p("i", 1) + b"am1\0" + p("i", 5) + p("3f", 0.1, 0.2, 0.3) + p("f", 0.015625) + p("h", 1))
    wire = [(0, ms), (1, rb), (2, skel), (3, plate), (4, device), (5, camera), (6, asset)]
    model = nn.ModelDef((
        nn.MarkerSetDescription("vehicle", ("m1", "m2")),
        nn.RigidBodyDescription("vehicle", 1, -1, (0.0, 0.0, 0.0), (nn.RigidBodyMarkerDescription(*m1),), orient),
        nn.SkeletonDescription("Skeleton 1", 4, (nn.RigidBodyDescription("Hip", 1, 0, (0.0, 0.75, 0.0), (), orient),)),
        nn.ForcePlateDescription(1, "FP-01", 0.5, 0.5, (0.0, 0.0, 0.0), CAL, CORNERS, 2, 1, ("Fx", "Fy")),
        nn.DeviceDescription(2, "DAQ", "SN42", 1, 1, ("ch0",)),
        nn.CameraDescription("Prime 13 #1", (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0)),
        nn.AssetDescription("Trained", 3, 9, (nn.RigidBodyDescription("part", 2, -1, (0.0, 0.0, 0.0), (), orient),),
                            (nn.MarkerDescription("am1", 5, (0.10000000149011612, 0.20000000298023224, 0.30000001192092896),
                                                  0.015625, 1),)),
    ))
    return wire, model


@pytest.mark.parametrize("version", VERSIONS)
def test_golden_modeldef_with_every_descriptor_type(version):
    wire, model = every_descriptor(version)
    golden = g_modeldef(version, wire)
    d = nn.decode_datagram(golden, version)
    assert d.message == model and d.skipped_bytes == 0
    assert nn.encode(model, version) == golden
    assert {r.name: r.body_id for r in d.message.rigid_bodies()} == {"vehicle": 1}


def test_modeldef_41_keeps_unknown_descriptors_and_counts_them():
    unknown = b"future descriptor"
    wire, model = every_descriptor(V41)
    golden = g_modeldef(V41, [(42, unknown)] + wire)
    d = nn.decode_datagram(golden, V41)
    assert d.message.descriptions[0] == nn.OpaqueDescription(42, unknown)
    assert d.message.descriptions[1:] == model.descriptions and d.skipped_bytes == len(unknown)
    assert nn.encode(d.message, V41) == golden
    with pytest.raises(nn.NatNetDecodeError, match="no known layout"):  # 3.x has no size to skip by
        nn.decode(g_modeldef(V31, [(42, unknown)]), V31)


def test_modeldef_41_descriptor_slack_is_skipped_and_counted():
    rb = g_rb_desc(V41, "vehicle", 1, -1, (0.0, 0.0, 0.0), []) + b"\x01\x02\x03"
    d = nn.decode_datagram(g_modeldef(V41, [(1, rb)]), V41)
    assert d.message.rigid_bodies()[0].name == "vehicle" and d.skipped_bytes == 3


def test_golden_2x_modeldef():
    """Before 3.0 a rigid-body description has no markers; force plates and later types have no
    known layout there."""
    rb = b"RigidBody 1\0" + p("i", 1) + p("i", -1) + p("3f", 0.0, 0.0, 0.0)
    model = nn.decode(g_modeldef((2, 10), [(1, rb), (0, b"RigidBody 1\0" + p("i", 1) + b"Marker1\0")]), (2, 10))
    assert model.descriptions == (nn.RigidBodyDescription("RigidBody 1", 1),
                                  nn.MarkerSetDescription("RigidBody 1", ("Marker1",)))
    with pytest.raises(nn.NatNetDecodeError, match="no known layout"):
        nn.decode(g_modeldef((2, 10), [(5, b"cam\0" + bytes(28))]), (2, 10))


def test_encoder_refuses_fields_the_version_lacks():
    with pytest.raises(nn.NatNetEncodeError, match="4.0"):
        nn.encode(nn.ModelDef((nn.RigidBodyDescription("b", 1, markers=(nn.RigidBodyMarkerDescription((0, 0, 0), 0, "m"),)),)), V31)
    with pytest.raises(nn.NatNetEncodeError, match="4.2"):
        nn.encode(nn.ModelDef((nn.RigidBodyDescription("b", 1, orientation_xyzw=(0, 0, 0, 1)),)), V41)
    with pytest.raises(nn.NatNetEncodeError, match="4.1"):
        nn.encode(rich_frame_object(V41), V40)
    with pytest.raises(nn.NatNetEncodeError):
        nn.encode(nn.FrameOfData(2**31), V31)  # int32 frame number
    with pytest.raises(nn.NatNetEncodeError):
        nn.encode(nn.ServerInfo("x" * 256, (0, 0, 0, 0), (4, 1, 0, 0)))
    with pytest.raises(nn.NatNetEncodeError, match="version"):
        nn.encode(frame_object(V41))
    too_many = tuple(nn.RigidBody(i, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)) for i in range(2000))
    with pytest.raises(nn.NatNetEncodeError, match="exceeds"):
        nn.encode(nn.FrameOfData(1, rigid_bodies=too_many), V41)


# ---------------------------------------------------------------- other messages


def test_golden_server_info_with_and_without_connection_info():
    g2 = header(1, sender("Motive", (1, 10, 0, 0), (2, 10, 0, 0)))  # Motive 1.x: sender block only
    info2 = nn.ServerInfo("Motive", (1, 10, 0, 0), (2, 10, 0, 0))
    assert nn.encode(info2) == g2 and nn.decode(g2) == info2
    tail = p("Q", 10_000_000) + p("H", 1511) + p("?", True) + p("4B", 239, 255, 42, 99)
    g3 = header(1, sender("Motive", (2, 1, 0, 0), (3, 0, 0, 0)) + tail)
    info3 = nn.ServerInfo("Motive", (2, 1, 0, 0), (3, 0, 0, 0), nn.ConnectionInfo(10_000_000, 1511, True))
    assert nn.encode(info3) == g3 and nn.decode(g3) == info3 and len(g3) == 4 + 279
    assert info3.protocol_version == (3, 0) and info3.connection.multicast_address == "239.255.42.99"
    with pytest.raises(nn.NatNetDecodeError, match="server info"):
        nn.decode(header(1, sender("Motive", (2, 1, 0, 0), (3, 0, 0, 0)) + tail[:7]))


def test_golden_connect_forms():
    """The SDK's NatNetClient.py: sSender ("Ping") + options (subscribed-only flag, requested bitstream)
    + padding; NatNetLib: the sSender block alone; PyPI natnet: "Ping\\0"; PacketClient.cpp: nothing."""
    body = bytearray(271)
    body[0:4] = b"Ping"
    body[265:269] = bytes([4, 1, 0, 0])
    msg = nn.ConnectRequest(requested_version=(4, 1, 0, 0))
    assert nn.encode(msg) == header(0, bytes(body))
    assert nn.decode_datagram(header(0, bytes(body))) == nn.Decoded(msg, 2)  # the 2 padding bytes
    lib = sender("NatNetLib", (3, 0, 0, 0), (3, 0, 0, 0))
    assert nn.decode(header(0, lib)) == nn.ConnectRequest("NatNetLib", (3, 0, 0, 0), (3, 0, 0, 0))
    assert nn.decode(header(0, b"Ping\0")) == nn.ConnectRequest("Ping")
    assert nn.decode(header(0, b"")) == nn.ConnectRequest("")


def test_sdk_request_forms_and_their_nul():
    """OptiTrack's NatNetClient.py writes a 0-byte payload size and then a NUL; the PyPI natnet client
    counts that NUL in the size. Either way it is one unknown byte, skipped and counted."""
    for mid, msg in ((4, nn.RequestModelDef()), (10, nn.KeepAlive()), (6, nn.RequestFrameOfData()), (9, nn.Disconnect())):
        assert nn.encode(msg) == p("HH", mid, 0)
        assert nn.decode_datagram(p("HH", mid, 0)) == nn.Decoded(msg, 0)
        assert nn.decode_datagram(p("HH", mid, 0) + b"\0") == nn.Decoded(msg, 1)  # SDK
        assert nn.decode_datagram(p("HH", mid, 1) + b"\0") == nn.Decoded(msg, 1)  # PyPI natnet
    assert nn.decode(p("HH", 4, 4) + p("i", 1)) == nn.RequestModelDef(1)
    assert nn.decode(header(2, b"FrameRate\0")) == nn.Request("FrameRate")
    assert nn.decode(header(2, b"FrameRate")) == nn.Request("FrameRate")  # NUL left out: still a request
    assert nn.decode(header(2, b"service20,-1,\r\x08\r\xcb\0")).command.startswith("service20,-1,")  # binary inside


def test_golden_unrecognized_echo_discovery_response_string():
    s = sender("Motive", (2, 1, 0, 0), (3, 0, 0, 0))
    sb = nn.Sender("Motive", (2, 1, 0, 0), (3, 0, 0, 0))
    for data, msg in [
        (header(100, s), nn.UnrecognizedRequest(sb)),  # Motive sends its sender block
        (header(100, b""), nn.UnrecognizedRequest()),
        (header(12, p("Q", 278237946)), nn.EchoRequest(278237946)),
        (header(13, p("Q", 278237946) + p("Q", 1416497730518)), nn.EchoResponse(278237946, 1416497730518)),
        (header(14, s), nn.Discovery(sb)),
        (header(3, p("f", 120.0)), nn.Response(p("f", 120.0))),
        (header(8, b"hello\0"), nn.MessageString("hello")),
    ]:
        assert nn.decode(data) == msg
        assert nn.encode(msg) == data


def test_datagram_and_header_rules():
    with pytest.raises(nn.NatNetDecodeError, match="oversized"):
        nn.decode(p("HH", 7, 65535) + bytes(nn.MAX_DATAGRAM_BYTES), V41)
    with pytest.raises(nn.NatNetDecodeError, match="unknown message id"):
        nn.decode(p("HH", 42, 0), V41)
    with pytest.raises(nn.NatNetDecodeError, match="header"):
        nn.decode(b"\x07\x00", V41)
    with pytest.raises(nn.NatNetDecodeError, match="truncated"):
        nn.decode(p("HH", 10, 5) + b"ab", V41)
    with pytest.raises(nn.NatNetDecodeError, match="version"):
        nn.decode(golden_frame(V41))  # a frame needs the version
    d = nn.decode_datagram(golden_frame(V41) + b"junk", V41)  # bytes beyond the header's size
    assert d.message == frame_object(V41) and d.skipped_bytes == 4
    grown = golden_frame(V41)
    grown = grown[:2] + p("H", len(grown) - 4 + 3) + grown[4:] + b"abc"  # inside the payload, after the message
    assert nn.decode_datagram(grown, V41) == nn.Decoded(frame_object(V41), 3)


def test_counts_are_bounded_by_the_bytes_left():
    for payload in (p("i", 1) + p("i", 2**31 - 1) + bytes(64), p("i", 1) + p("i", 0) + p("i", 0) + p("i", 10**8)):
        with pytest.raises(nn.NatNetDecodeError, match="truncated"):
            nn.decode(header(7, payload), V31)
    with pytest.raises(nn.NatNetDecodeError, match="negative"):
        nn.decode(header(7, p("i", 1) + p("i", -5) + bytes(64)), V31)


def test_names_that_are_not_utf8_do_not_refuse_the_packet():
    payload = p("i", 1) + p("i", 1) + b"Caf\xe9\0" + p("i", 3) + p("i", -1) + p("3f", 0, 0, 0) + p("i", 0)
    model = nn.decode(header(5, payload), V31)
    assert model.descriptions == (nn.RigidBodyDescription("Caf\ufffd", 3),)


def test_non_finite_values_are_passed_on_for_the_client_to_judge():
    b = nn.RigidBody(1, (math.nan, 0.0, math.inf), (0.0, 0.0, 0.0, 1.0))
    f = nn.decode(nn.encode(nn.FrameOfData(1, rigid_bodies=(b,)), V41), V41)
    assert math.isnan(f.rigid_bodies[0].position_m[0]) and math.isinf(f.rigid_bodies[0].position_m[2])


# ---------------------------------------------------------------- fuzz


def valid_packets() -> list[tuple[tuple[int, int], bytes]]:
    out = []
    for v in VERSIONS:
        out += [(v, golden_frame(v)), (v, golden_rich_frame(v)), (v, g_modeldef(v, every_descriptor(v)[0]))]
    out.append(((4, 1), nn.encode(nn.ServerInfo("Motive", (3, 1, 0, 0), (4, 1, 0, 0), nn.ConnectionInfo(1, 2, False)))))
    out.append(((3, 0), nn.encode(nn.ConnectRequest())))
    out.append(((3, 0), header(100, sender("Motive", (2, 1, 0, 0), (3, 0, 0, 0)))))
    return out


def mutate(rng: random.Random, packet: bytes) -> bytes:
    b = bytearray(packet)
    for _ in range(rng.randint(1, 8)):
        op = rng.random()
        i = rng.randrange(len(b)) if b else 0
        if op < 0.45 and b:
            b[i] = rng.randrange(256)
        elif op < 0.65 and len(b) >= 4:  # an int32 field (count, size, id) to an extreme
            j = rng.randrange(len(b) - 3)
            struct.pack_into("<i", b, j, rng.choice([0x7FFFFFFF, -1, -(2**31), 65535, 10**6, rng.randrange(2**31)]))
        elif op < 0.8:
            del b[i:i + rng.randint(1, 16)]
        elif op < 0.9:
            b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 16)))
        else:
            b = b[: rng.randrange(len(b) + 1)]
    if len(b) >= 4 and rng.random() < 0.7:
        struct.pack_into("<H", b, 2, min(len(b) - 4, 65535))  # keep the header consistent half the time or more
    return bytes(b)


def test_fuzz_mutated_valid_packets():
    """Seeded mutations of valid packets: nothing but NatNetDecodeError escapes, and the peak allocation of
    one decode stays within a fixed multiple of the datagram's size (no count is trusted beyond the bytes)."""
    rng = random.Random(20240609)
    packets = valid_packets()
    outcomes = {"decoded": 0, "refused": 0}
    tracemalloc.start()
    try:
        for _ in range(3000):
            version, packet = rng.choice(packets)
            data = mutate(rng, packet)
            tracemalloc.reset_peak()
            before = tracemalloc.get_traced_memory()[0]
            try:
                nn.decode_datagram(data, rng.choice([version, version, V30, V41, V42]))
                outcomes["decoded"] += 1
            except nn.NatNetDecodeError:
                outcomes["refused"] += 1
            peak = tracemalloc.get_traced_memory()[1] - before
            assert peak <= 64 * len(data) + 64_000, (peak, len(data), data[:64])
    finally:
        tracemalloc.stop()
    assert outcomes["decoded"] > 150 and outcomes["refused"] > 150  # both paths exercised


def test_bulk_list_reader_decodes_as_the_item_reader(monkeypatch):
    """The frames' fixed-size lists (rigid bodies, markers) are unpacked in one call; over the seeded
    mutations above, every outcome (the message and its skipped bytes, or the error's text) is the one
    the item-by-item reader gives."""
    def outcome(data, version):  # repr: a NaN in a decoded value must compare equal to itself
        try:
            return repr(nn.decode_datagram(data, version))
        except nn.NatNetDecodeError as exc:
            return f"error {exc}"

    rng = random.Random(20261222)
    packets = [pv for pv in valid_packets() if nn.peek_message_id(pv[1]) == nn.MessageId.FRAMEOFDATA]
    cases = []
    for _ in range(3000):
        version, packet = rng.choice(packets)
        data = packet if rng.random() < 0.1 else mutate(rng, packet)
        cases.append((data, rng.choice([version, version, V30, V41, V42])))
    # 4.1+ lists carry a byte size: a newer server's longer items leave slack after the known ones
    bodies = tuple(nn.RigidBody(i, (0.5 * i, 1.0, -2.0), (0.0, 0.0, 0.0, 1.0), 1e-3, 1) for i in range(1, 4))
    plain = nn.encode(nn.FrameOfData(7, rigid_bodies=bodies), V41)
    at = 4 + 4 + 8 + 8  # header, frame number, empty marker-set and unlabelled-marker lists
    n, size = struct.unpack_from("<ii", plain, at)
    assert (n, size) == (3, 3 * 38)
    for slack in range(1, 13):
        b = bytearray(plain)
        b[at + 8 + size:at + 8 + size] = bytes(range(slack))
        struct.pack_into("<i", b, at + 4, size + slack)
        struct.pack_into("<H", b, 2, len(b) - 4)
        cases += [(bytes(b), V41), (bytes(b), V42)]
        assert nn.decode_datagram(bytes(b), V41).skipped_bytes == slack
    bulk = [outcome(d, v) for d, v in cases]
    monkeypatch.setattr(nn, "_read_fixed_list", lambda r, lay, what, st, build, item: nn._read_list(r, lay, what, st.size, item))
    itemwise = [outcome(d, v) for d, v in cases]
    assert bulk == itemwise
    decoded = [o for o in bulk if not o.startswith("error")]
    assert len(decoded) > 300 and sum("rigid_bodies=(RigidBody" in o for o in decoded) > 100


def _peek_agrees_with_decode(data: bytes, version) -> str:
    """'peeked', 'refused' (peek None) or 'both refused'; fails where the peek reads a body that the
    full decode, accepting the datagram, reads otherwise (or not at all)."""
    outcomes = []
    for body_id in (1, 2, 7):
        peek = nn.peek_rigid_body(data, version, body_id)
        try:
            frame = nn.decode_datagram(data, version).message
        except nn.NatNetDecodeError:
            frame = None
        if peek is None:
            outcomes.append("refused" if frame is not None else "both refused")
            continue
        if frame is None:
            outcomes.append("peeked, decode refused")
            continue
        assert isinstance(frame, nn.FrameOfData)
        same = [b for b in frame.rigid_bodies if b.body_id == body_id]
        assert same and peek[0] == frame.frame_number and repr(peek[1]) == repr(same[-1]), (peek, frame)
        outcomes.append("peeked")
    return outcomes[0]


def test_a_peeked_rigid_body_is_the_one_the_full_decode_reads():
    """The vehicle's pose is read from a frame before its full decode (command first): over golden
    frames of every layout and 3,000 seeded mutations of them, a body the peek returns is the one
    decode_datagram reads, with its frame number, or decode refuses the datagram; an intact frame of a
    fixed-size-body layout is always peeked."""
    rng = random.Random(20261223)
    frames = [pv for pv in valid_packets() if nn.peek_message_id(pv[1]) == nn.MessageId.FRAMEOFDATA]
    for version, packet in frames:
        peek = nn.peek_rigid_body(packet, version, 1)
        fixed = nn._frame_readers(version).rigid_body_fixed
        assert (peek is not None) == fixed, version
        _peek_agrees_with_decode(packet, version)
    seen = collections.Counter()
    for _ in range(3000):
        version, packet = rng.choice(frames)
        seen[_peek_agrees_with_decode(mutate(rng, packet), rng.choice([version, version, V30, V41, V42]))] += 1
    assert seen["peeked"] > 100 and seen["both refused"] > 100 and seen["refused"] > 10, seen
    assert nn.peek_rigid_body(b"", V41, 1) is None and nn.peek_rigid_body(bytes(100), (9, 9), 1) is None


def test_largest_datagram_of_tiny_items_stays_within_the_allocation_bound():
    n = (nn.MAX_PAYLOAD_BYTES - 200) // 12
    payload = p("i", 1) + p("i", 0) + p("i", n) + bytes(12 * n) + p("i", 0) * 5 + g_suffix(V31)
    tracemalloc.start()
    try:
        frame = nn.decode(header(7, payload), V31)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert len(frame.legacy_markers_m) == n
    assert peak <= 64 * len(payload) + 64_000


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.binary(max_size=600), version=st.sampled_from(VERSIONS))
def test_random_garbage_only_raises_decode_error(data, version):
    try:
        nn.decode(data, version)
    except nn.NatNetDecodeError:
        pass


@settings(max_examples=300, deadline=None)
@given(msg_id=st.sampled_from([int(m) for m in nn.MessageId] + [11, 99, 65535]), payload=st.binary(max_size=400),
       version=st.sampled_from(VERSIONS))
def test_garbage_with_consistent_header_only_raises_decode_error(msg_id, payload, version):
    try:
        nn.decode(p("HH", msg_id, len(payload)) + payload, version)
    except nn.NatNetDecodeError:
        pass


# ---------------------------------------------------------------- round trips

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(f32, f32, f32)
quat = st.tuples(f32, f32, f32, f32)
i32 = st.integers(-(2**31), 2**31 - 1)
i16 = st.integers(-(2**15), 2**15 - 1)
u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)
name = st.text(st.characters(blacklist_characters="\0", blacklist_categories=("Cs",)), max_size=12)
rigid_body = st.builds(nn.RigidBody, i32, vec3, quat, f32, i16)
marker26 = st.tuples(i32, vec3, f32, i16, f32)
analog = st.builds(nn.AnalogDevice, i32, st.lists(st.lists(f32, max_size=3).map(tuple), max_size=3).map(tuple))
tup = lambda s, n=3: st.lists(s, max_size=n).map(tuple)  # noqa: E731


def frames(version):
    fields = dict(
        frame_number=i32, rigid_bodies=tup(rigid_body, 8),
        marker_sets=tup(st.builds(nn.MarkerSet, name, tup(vec3)), 2), legacy_markers_m=tup(vec3),
        skeletons=tup(st.builds(nn.Skeleton, i32, tup(rigid_body, 2)), 2),
        labeled_markers=tup(marker26.map(lambda t: nn.LabeledMarker(*t))),
        force_plates=tup(analog, 2), devices=tup(analog, 2), timecode=u32, timecode_sub=u32,
        timestamp_s=st.floats(allow_nan=False, allow_infinity=False), camera_mid_exposure_ticks=u64,
        camera_data_received_ticks=u64, transmit_ticks=u64, params=i16, end_of_data=i32)
    if version >= (4, 1):
        fields.update(assets=tup(st.builds(nn.Asset, i32, tup(rigid_body, 2), tup(marker26.map(lambda t: nn.AssetMarker(*t)), 2)), 2),
                      precision_timestamp_s=u32, precision_timestamp_frac=u32)
    return st.fixed_dictionaries(fields).map(lambda kw: nn.FrameOfData(**kw))


@pytest.mark.parametrize("version", VERSIONS)
def test_round_trip_frames(version):
    @settings(max_examples=25, deadline=None)
    @given(frame=frames(version))
    def check(frame):
        assert nn.decode_datagram(nn.encode(frame, version), version) == nn.Decoded(frame, 0)

    check()


def rb_descriptions(version):
    marker = st.builds(nn.RigidBodyMarkerDescription, vec3, i32, name if version >= (4, 0) else st.just(""))
    orient = quat if version >= (4, 2) else st.none()
    return st.builds(nn.RigidBodyDescription, name, i32, i32, vec3, tup(marker), orient)


def descriptions(version):
    rb = rb_descriptions(version)
    return st.one_of(
        st.builds(nn.MarkerSetDescription, name, tup(name)), rb,
        st.builds(nn.SkeletonDescription, name, i32, tup(rb, 2)),
        st.builds(nn.ForcePlateDescription, i32, name, f32, f32, vec3,
                  st.lists(st.lists(f32, min_size=12, max_size=12).map(tuple), min_size=12, max_size=12).map(tuple),
                  st.tuples(vec3, vec3, vec3, vec3), i32, i32, tup(name)),
        st.builds(nn.DeviceDescription, i32, name, name, i32, i32, tup(name)),
        st.builds(nn.CameraDescription, name, vec3, quat),
        st.builds(nn.AssetDescription, name, i32, i32, tup(rb, 2), tup(st.builds(nn.MarkerDescription, name, i32, vec3, f32, i16), 2)),
    )


@pytest.mark.parametrize("version", VERSIONS)
def test_round_trip_modeldefs(version):
    @settings(max_examples=25, deadline=None)
    @given(descs=st.lists(descriptions(version), max_size=5).map(tuple))
    def check(descs):
        model = nn.ModelDef(descs)
        assert nn.decode_datagram(nn.encode(model, version), version) == nn.Decoded(model, 0)

    check()


@settings(max_examples=100, deadline=None)
@given(app=name, ver=st.tuples(*[st.integers(0, 255)] * 4),
       conn=st.none() | st.builds(nn.ConnectionInfo, u64, st.integers(0, 65535), st.booleans(), st.tuples(*[st.integers(0, 255)] * 4)))
def test_round_trip_server_info(app, ver, conn):
    info = nn.ServerInfo(app, ver, (4, 1, 0, 0), conn)
    assert nn.decode(nn.encode(info)) == info
