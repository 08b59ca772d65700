"""NatNet codec: golden bytes built field by field from the SDK layout,
round trips, and rejection of every malformed datagram."""

from __future__ import annotations

import math
import time
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.io import natnet as nn

V31 = (3, 1)
V41 = (4, 1)
VERSIONS = [V31, V41]


def p(fmt: str, *v: object) -> bytes:
    return struct.pack("<" + fmt, *v)


def header(msg_id: int, payload: bytes) -> bytes:
    return p("H", msg_id) + p("H", len(payload)) + payload


# Two bodies with float32-exact values, so decoded values compare equal.
BODY_A = dict(i=1, pos=(1.5, -0.25, 2.0), q=(0.0, 0.5, -0.5, 0.70703125), err=0.0009765625, params=1)
BODY_B = dict(i=2, pos=(-3.0, 1.125, 0.0625), q=(0.0, 0.0, 0.0, 1.0), err=0.0, params=0)


def golden_body(b: dict) -> bytes:
    return (
        p("i", b["i"])
        + p("f", b["pos"][0]) + p("f", b["pos"][1]) + p("f", b["pos"][2])
        + p("f", b["q"][0]) + p("f", b["q"][1]) + p("f", b["q"][2]) + p("f", b["q"][3])
        + p("f", b["err"])
        + p("h", b["params"])
    )


def golden_list(version, count: int, items: bytes) -> bytes:
    """count, then (4.1 only) the byte size of the items, then the items."""
    out = p("i", count)
    if version == V41:
        out += p("i", len(items))
    return out + items


def golden_frame(version) -> bytes:
    """NAT_FRAMEOFDATA with two rigid bodies, every other list empty."""
    payload = p("i", 4242)  # frame number
    payload += golden_list(version, 0, b"")  # marker sets
    payload += golden_list(version, 0, b"")  # legacy (unlabeled) markers
    payload += golden_list(version, 2, golden_body(BODY_A) + golden_body(BODY_B))
    payload += golden_list(version, 0, b"")  # skeletons
    if version == V41:
        payload += golden_list(version, 0, b"")  # assets
    payload += golden_list(version, 0, b"")  # labeled markers
    payload += golden_list(version, 0, b"")  # force plates
    payload += golden_list(version, 0, b"")  # devices
    payload += p("I", 0x01020304)  # timecode
    payload += p("I", 7)  # timecode sub
    payload += p("d", 12.345)  # timestamp [s]
    payload += p("Q", 123456789)  # camera mid-exposure ticks
    payload += p("Q", 123456799)  # camera data received ticks
    payload += p("Q", 123456999)  # transmit ticks
    if version == V41:
        payload += p("I", 1700000000)  # precision timestamp seconds
        payload += p("I", 2**31)  # precision timestamp fraction
    payload += p("h", 2)  # params: tracked models changed
    payload += p("i", 0)  # end of data
    return header(7, payload)


def frame_object(version) -> nn.FrameOfData:
    def body(b):
        return nn.RigidBody(b["i"], b["pos"], b["q"], b["err"], b["params"])

    extra = dict(precision_timestamp_s=1700000000, precision_timestamp_frac=2**31) if version == V41 else {}
    return nn.FrameOfData(
        frame_number=4242,
        rigid_bodies=(body(BODY_A), body(BODY_B)),
        timecode=0x01020304,
        timecode_sub=7,
        timestamp_s=12.345,
        camera_mid_exposure_ticks=123456789,
        camera_data_received_ticks=123456799,
        transmit_ticks=123456999,
        params=2,
        **extra,
    )


def golden_rich_frame(version) -> bytes:
    """Every list non-empty, to pin the layout (and 4.1 byte sizes) of each."""
    ms = b"all\0" + p("i", 2) + p("3f", 1.0, 2.0, 3.0) + p("3f", 4.0, 5.0, 6.0)
    legacy = p("3f", 0.5, 0.25, 0.125)
    skel = p("i", 9) + p("i", 1) + golden_body(BODY_B)
    labeled = p("i", (3 << 16) | 5) + p("3f", 1.0, 1.0, 1.0) + p("f", 0.015625) + p("h", 4) + p("f", 0.5)
    plate = p("i", 11) + p("i", 2) + p("i", 1) + p("f", 9.5) + p("i", 0)
    device = p("i", 12) + p("i", 1) + p("i", 2) + p("f", 1.0) + p("f", -1.0)
    payload = p("i", 1)
    payload += golden_list(version, 1, ms)
    payload += golden_list(version, 1, legacy)
    payload += golden_list(version, 1, golden_body(BODY_A))
    payload += golden_list(version, 1, skel)
    if version == V41:
        asset = p("i", 21) + p("i", 1) + golden_body(BODY_A) + p("i", 1) + labeled
        payload += golden_list(version, 1, asset)
    payload += golden_list(version, 1, labeled)
    payload += golden_list(version, 1, plate)
    payload += golden_list(version, 1, device)
    payload += p("I", 0) + p("I", 0) + p("d", 0.5) + p("Q", 1) + p("Q", 2) + p("Q", 3)
    if version == V41:
        payload += p("I", 4) + p("I", 5)
    payload += p("h", 1) + p("i", 0)
    return header(7, payload)


def rich_frame_object(version) -> nn.FrameOfData:
    a = nn.RigidBody(BODY_A["i"], BODY_A["pos"], BODY_A["q"], BODY_A["err"], BODY_A["params"])
    b = nn.RigidBody(BODY_B["i"], BODY_B["pos"], BODY_B["q"], BODY_B["err"], BODY_B["params"])
    lm = nn.LabeledMarker((3 << 16) | 5, (1.0, 1.0, 1.0), 0.015625, 4, 0.5)
    extra = {}
    if version == V41:
        extra = dict(
            assets=(nn.Asset(21, (a,), (nn.AssetMarker(lm.marker_id, lm.position_m, lm.size_m, 4, 0.5),)),),
            precision_timestamp_s=4,
            precision_timestamp_frac=5,
        )
    return nn.FrameOfData(
        frame_number=1,
        rigid_bodies=(a,),
        marker_sets=(nn.MarkerSet("all", ((1.0, 2.0, 3.0), (4.0, 5.0, 6.0))),),
        legacy_markers_m=((0.5, 0.25, 0.125),),
        skeletons=(nn.Skeleton(9, (b,)),),
        labeled_markers=(lm,),
        force_plates=(nn.AnalogDevice(11, ((9.5,), ())),),
        devices=(nn.AnalogDevice(12, ((1.0, -1.0),)),),
        timestamp_s=0.5,
        camera_mid_exposure_ticks=1,
        camera_data_received_ticks=2,
        transmit_ticks=3,
        params=1,
        **extra,
    )


# ---------------------------------------------------------------- golden bytes


@pytest.mark.parametrize("version", VERSIONS)
def test_golden_two_body_frame(version):
    golden = golden_frame(version)
    assert nn.encode(frame_object(version), version) == golden
    decoded = nn.decode(golden, version)
    assert decoded == frame_object(version)
    assert [b.tracking_valid for b in decoded.rigid_bodies] == [True, False]
    assert decoded.rigid_bodies[0].orientation_xyzw[3] == 0.70703125  # scalar last


def test_golden_sizes_differ_by_version():
    # 3.1: 4 + 8 lists*4 + 2*38 + 42-byte suffix + 4 eod ; 4.1 adds 9 sizes+asset count, 8 precision bytes
    assert len(golden_frame(V31)) == 4 + 4 + 7 * 4 + 2 * 38 + 42 + 4
    assert len(golden_frame(V41)) == len(golden_frame(V31)) + 4 + 8 * 4 + 8


@pytest.mark.parametrize("version", VERSIONS)
def test_golden_rich_frame(version):
    golden = golden_rich_frame(version)
    assert nn.encode(rich_frame_object(version), version) == golden
    assert nn.decode(golden, version) == rich_frame_object(version)


def test_frame_decoded_with_wrong_version_is_rejected():
    with pytest.raises(nn.NatNetDecodeError):
        nn.decode(golden_frame(V41), V31)
    with pytest.raises(nn.NatNetDecodeError):
        nn.decode(golden_frame(V31), V41)


def golden_sender(name: str, app: tuple, natnet: tuple) -> bytes:
    return name.encode().ljust(256, b"\0") + p("4B", *app) + p("4B", *natnet)


def test_golden_server_info_3x_and_4x():
    g3 = header(1, golden_sender("Motive", (2, 3, 0, 0), (3, 1, 0, 0)))
    info3 = nn.ServerInfo("Motive", (2, 3, 0, 0), (3, 1, 0, 0))
    assert nn.encode(info3) == g3
    assert nn.decode(g3) == info3 and info3.protocol_version == (3, 1)

    tail = p("Q", 10_000_000) + p("H", 1511) + p("?", False) + p("4B", 239, 255, 42, 99)
    g4 = header(1, golden_sender("Motive", (3, 1, 0, 0), (4, 1, 0, 0)) + tail)
    info4 = nn.ServerInfo("Motive", (3, 1, 0, 0), (4, 1, 0, 0), nn.ConnectionInfo(10_000_000, 1511, False))
    assert nn.encode(info4) == g4
    assert nn.decode(g4) == info4
    assert len(g4) == 4 + 279


def test_golden_connect_matches_sdk_layout():
    # SDK: "Ping" in a 256-byte name, versions, connection options
    # (subscribed-only flag, requested bitstream), padding: 271 payload bytes.
    body = bytearray(271)
    body[0:4] = b"Ping"
    body[265:269] = bytes([4, 1, 0, 0])
    g = header(0, bytes(body))
    msg = nn.ConnectRequest(requested_version=(4, 1, 0, 0))
    assert nn.encode(msg) == g
    assert nn.decode(g) == msg
    assert nn.decode(header(0, b"Ping\0")) == nn.ConnectRequest("Ping")  # legacy hello


def test_golden_empty_messages():
    assert nn.encode(nn.KeepAlive()) == p("HH", 10, 0)
    assert nn.encode(nn.RequestModelDef()) == p("HH", 4, 0)
    assert nn.decode(p("HH", 10, 0)) == nn.KeepAlive()
    assert nn.decode(p("HH", 4, 0)) == nn.RequestModelDef()
    assert nn.decode(p("HH", 4, 4) + p("i", 1)) == nn.RequestModelDef(1)
    assert nn.decode(p("HH", 9, 0)) == nn.Disconnect()
    assert nn.decode(header(2, b"Bitstream\0")) == nn.Request("Bitstream")


def golden_rb_description(version, name, body_id, parent, offset, markers) -> bytes:
    out = name.encode() + b"\0" + p("i", body_id) + p("i", parent) + p("3f", *offset)
    out += p("i", len(markers))
    out += b"".join(p("3f", *m[0]) for m in markers)
    out += b"".join(p("i", m[1]) for m in markers)
    if version == V41:
        out += b"".join(m[2].encode() + b"\0" for m in markers)
    return out


@pytest.mark.parametrize("version", VERSIONS)
def test_golden_modeldef(version):
    ms_body = b"vehicle\0" + p("i", 2) + b"m1\0m2\0"
    m1 = ((0.5, 0.0, 0.0), 0, "m1" if version == V41 else "")
    rb1 = golden_rb_description(version, "vehicle", 1, -1, (0.0, 0.0, 0.0), [m1])
    rb2 = golden_rb_description(version, "ball", 2, -1, (0.0, 0.25, 0.0), [])
    payload = p("i", 3)
    for type_id, body in ((0, ms_body), (1, rb1), (1, rb2)):
        payload += p("i", type_id)
        if version == V41:
            payload += p("i", len(body))
        payload += body
    golden = header(5, payload)
    model = nn.ModelDef(
        (
            nn.MarkerSetDescription("vehicle", ("m1", "m2")),
            nn.RigidBodyDescription("vehicle", 1, -1, (0.0, 0.0, 0.0), (nn.RigidBodyMarkerDescription(*m1),)),
            nn.RigidBodyDescription("ball", 2, -1, (0.0, 0.25, 0.0)),
        )
    )
    assert nn.encode(model, version) == golden
    decoded = nn.decode(golden, version)
    assert decoded == model
    assert {d.name: d.body_id for d in decoded.rigid_bodies()} == {"vehicle": 1, "ball": 2}


def test_modeldef_41_keeps_unknown_descriptors_and_31_rejects_them():
    camera = b"cam0\0" + p("3f", 0, 0, 0) + p("4f", 0, 0, 0, 1)
    payload41 = p("i", 1) + p("i", 5) + p("i", len(camera)) + camera
    decoded = nn.decode(header(5, payload41), V41)
    assert decoded == nn.ModelDef((nn.OpaqueDescription(5, camera),))
    assert nn.encode(decoded, V41) == header(5, payload41)
    with pytest.raises(nn.NatNetDecodeError):
        nn.decode(header(5, p("i", 1) + p("i", 5) + camera), V31)


# ---------------------------------------------------------------- rejection


def all_valid_packets():
    out = []
    for v in VERSIONS:
        out.append((v, golden_frame(v)))
        out.append((v, golden_rich_frame(v)))
        model = nn.ModelDef((nn.RigidBodyDescription("vehicle", 1), nn.MarkerSetDescription("m", ("a",))))
        out.append((v, nn.encode(model, v)))
    out.append((V41, nn.encode(nn.ServerInfo("Motive", (3, 1, 0, 0), (4, 1, 0, 0), nn.ConnectionInfo(1, 2, False)))))
    out.append((V31, nn.encode(nn.ServerInfo("Motive", (2, 0, 0, 0), (3, 1, 0, 0)))))
    out.append((V41, nn.encode(nn.ConnectRequest())))
    return out


@pytest.mark.parametrize("version,packet", all_valid_packets())
def test_every_truncation_is_rejected(version, packet):
    assert nn.decode(packet, version) is not None
    for n in range(len(packet)):
        cut = packet[:n]
        with pytest.raises(nn.NatNetDecodeError):
            nn.decode(cut, version)
        if n >= 4:
            # Same cut but with the header's size made consistent: the payload parser
            # itself must notice. (CONNECT is lenient about short hellos by design,
            # and a 4.x SERVERINFO cut right after its sSender part is the 3.x form.)
            patched = cut[:2] + p("H", n - 4) + cut[4:]
            if nn.peek_message_id(packet) == nn.MessageId.CONNECT:
                continue
            if nn.peek_message_id(packet) == nn.MessageId.SERVERINFO and n - 4 == 264:
                assert nn.decode(patched).connection is None
                continue
            with pytest.raises(nn.NatNetDecodeError):
                nn.decode(patched, version)


@pytest.mark.parametrize("version,packet", all_valid_packets())
def test_extra_bytes_are_rejected(version, packet):
    with pytest.raises(nn.NatNetDecodeError, match="oversized"):
        nn.decode(packet + b"\0", version)
    # consistent header, but trailing bytes inside the payload
    grown = packet[:2] + p("H", len(packet) - 4 + 3) + packet[4:] + b"abc"
    if nn.peek_message_id(packet) in (nn.MessageId.CONNECT,):
        return
    with pytest.raises(nn.NatNetDecodeError):
        nn.decode(grown, version)


def test_oversized_datagram_and_unknown_id():
    big = p("HH", 7, 65535) + bytes(nn.MAX_DATAGRAM_BYTES)
    with pytest.raises(nn.NatNetDecodeError, match="oversized"):
        nn.decode(big, V41)
    with pytest.raises(nn.NatNetDecodeError, match="unknown message id"):
        nn.decode(p("HH", 42, 0), V41)
    with pytest.raises(nn.NatNetDecodeError):
        nn.decode(b"", V41)
    with pytest.raises(nn.NatNetDecodeError, match="version"):
        nn.decode(golden_frame(V41))  # frame needs the version


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("field", range(8))
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_rigid_body_is_rejected(version, field, bad):
    values = [*BODY_A["pos"], *BODY_A["q"], BODY_A["err"]]
    values[field] = bad
    b = nn.RigidBody(1, tuple(values[0:3]), tuple(values[3:7]), values[7], 1)
    packet = nn.encode(nn.FrameOfData(1, rigid_bodies=(b,)), version)
    with pytest.raises(nn.NatNetDecodeError, match="non-finite"):
        nn.decode(packet, version)
    # also inside a skeleton
    packet = nn.encode(nn.FrameOfData(1, skeletons=(nn.Skeleton(1, (b,)),)), version)
    with pytest.raises(nn.NatNetDecodeError, match="non-finite"):
        nn.decode(packet, version)


def test_41_list_size_must_match_content():
    good = bytearray(golden_frame(V41))
    rb_size_at = 4 + 4 + 8 + 8 + 4  # header, frame no, 2 empty lists, rigid-body count
    assert struct.unpack_from("<i", good, rb_size_at)[0] == 76
    for wrong in (75, 77, -1, 10**6):
        bad = bytearray(good)
        struct.pack_into("<i", bad, rb_size_at, wrong)
        with pytest.raises(nn.NatNetDecodeError):
            nn.decode(bytes(bad), V41)


def test_huge_counts_fail_fast():
    payload = p("i", 1) + p("i", 2**31 - 1) + bytes(64)
    with pytest.raises(nn.NatNetDecodeError):
        nn.decode(header(7, payload), V31)
    payload = p("i", 1) + p("i", -5) + bytes(64)
    with pytest.raises(nn.NatNetDecodeError, match="negative"):
        nn.decode(header(7, payload), V31)


def test_bad_utf8_name_is_a_decode_error():
    payload = p("i", 1) + p("i", 1) + b"\xff\xfe\0" + p("i", 0) + p("i", 1) + p("i", 0)
    with pytest.raises(nn.NatNetDecodeError, match="UTF-8"):
        nn.decode(header(5, payload), V31)


def test_unsupported_version_is_a_programming_error():
    with pytest.raises(ValueError) as exc:
        nn.decode(golden_frame(V41), (2, 9))
    assert not isinstance(exc.value, nn.NatNetDecodeError)
    with pytest.raises(ValueError):
        nn.encode(frame_object(V41), (4, 2))


def test_encoder_refuses_what_the_wire_cannot_carry():
    with pytest.raises(nn.NatNetEncodeError):
        nn.encode(rich_frame_object(V41), V31)  # assets only from 4.1
    with pytest.raises(nn.NatNetEncodeError):
        nn.encode(nn.FrameOfData(2**31), V31)  # int32 frame number
    with pytest.raises(nn.NatNetEncodeError):
        nn.encode(nn.ServerInfo("x" * 256, (0, 0, 0, 0), (4, 1, 0, 0)))
    too_many = tuple(nn.RigidBody(i, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)) for i in range(2000))
    with pytest.raises(nn.NatNetEncodeError, match="exceeds"):
        nn.encode(nn.FrameOfData(1, rigid_bodies=too_many), V41)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.binary(max_size=600), version=st.sampled_from(VERSIONS))
def test_random_garbage_only_raises_decode_error(data, version):
    try:
        nn.decode(data, version)
    except nn.NatNetDecodeError:
        pass


@settings(max_examples=300, deadline=None)
@given(
    msg_id=st.sampled_from([int(m) for m in nn.MessageId] + [11, 99, 65535]),
    payload=st.binary(max_size=400),
    version=st.sampled_from(VERSIONS),
)
def test_garbage_with_consistent_header_only_raises_decode_error(msg_id, payload, version):
    try:
        nn.decode(p("HH", msg_id, len(payload)) + payload, version)
    except nn.NatNetDecodeError:
        pass


@settings(max_examples=300, deadline=None)
@given(data=st.data(), version=st.sampled_from(VERSIONS))
def test_mutated_valid_packets_only_raise_decode_error(data, version):
    packet = bytearray(data.draw(st.sampled_from([golden_frame(version), golden_rich_frame(version)])))
    for _ in range(data.draw(st.integers(1, 6))):
        i = data.draw(st.integers(0, len(packet) - 1))
        packet[i] = data.draw(st.integers(0, 255))
    try:
        nn.decode(bytes(packet), version)
    except nn.NatNetDecodeError:
        pass


# ---------------------------------------------------------------- round trips

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(f32, f32, f32)
i32 = st.integers(-(2**31), 2**31 - 1)
i16 = st.integers(-(2**15), 2**15 - 1)
u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)
name = st.text(st.characters(blacklist_characters="\0", blacklist_categories=("Cs",)), max_size=12)
rigid_body = st.builds(nn.RigidBody, i32, vec3, st.tuples(f32, f32, f32, f32), f32, i16)
marker26 = st.tuples(i32, vec3, f32, i16, f32)
analog = st.builds(nn.AnalogDevice, i32, st.lists(st.lists(f32, max_size=3).map(tuple), max_size=3).map(tuple))


def frames(version):
    def build(fields):
        return nn.FrameOfData(**fields)

    fields = st.fixed_dictionaries(
        dict(
            frame_number=i32,
            rigid_bodies=st.lists(rigid_body, max_size=8).map(tuple),
            marker_sets=st.lists(st.builds(nn.MarkerSet, name, st.lists(vec3, max_size=3).map(tuple)), max_size=2).map(tuple),
            legacy_markers_m=st.lists(vec3, max_size=3).map(tuple),
            skeletons=st.lists(st.builds(nn.Skeleton, i32, st.lists(rigid_body, max_size=2).map(tuple)), max_size=2).map(tuple),
            labeled_markers=st.lists(marker26.map(lambda t: nn.LabeledMarker(*t)), max_size=3).map(tuple),
            force_plates=st.lists(analog, max_size=2).map(tuple),
            devices=st.lists(analog, max_size=2).map(tuple),
            timecode=u32,
            timecode_sub=u32,
            timestamp_s=st.floats(allow_nan=False, allow_infinity=False),
            camera_mid_exposure_ticks=u64,
            camera_data_received_ticks=u64,
            transmit_ticks=u64,
            params=i16,
            end_of_data=i32,
        ),
        optional=(
            dict(
                assets=st.lists(
                    st.builds(
                        nn.Asset,
                        i32,
                        st.lists(rigid_body, max_size=2).map(tuple),
                        st.lists(marker26.map(lambda t: nn.AssetMarker(*t)), max_size=2).map(tuple),
                    ),
                    max_size=2,
                ).map(tuple),
                precision_timestamp_s=u32,
                precision_timestamp_frac=u32,
            )
            if version == V41
            else {}
        ),
    )
    return fields.map(build)


@settings(max_examples=80, deadline=None)
@given(frame=frames(V31))
def test_round_trip_frames_31(frame):
    assert nn.decode(nn.encode(frame, V31), V31) == frame


@settings(max_examples=80, deadline=None)
@given(frame=frames(V41))
def test_round_trip_frames_41(frame):
    assert nn.decode(nn.encode(frame, V41), V41) == frame


@settings(max_examples=100, deadline=None)
@given(
    bodies=st.lists(st.tuples(name, i32, i32, vec3), max_size=6),
    version=st.sampled_from(VERSIONS),
)
def test_round_trip_modeldef(bodies, version):
    model = nn.ModelDef(
        tuple(
            nn.RigidBodyDescription(
                n, i, parent, off, (nn.RigidBodyMarkerDescription(off, 3, "m" if version == V41 else ""),)
            )
            for n, i, parent, off in bodies
        )
    )
    assert nn.decode(nn.encode(model, version), version) == model


@settings(max_examples=100, deadline=None)
@given(
    app=name,
    ver=st.tuples(*[st.integers(0, 255)] * 4),
    conn=st.none() | st.builds(nn.ConnectionInfo, u64, st.integers(0, 65535), st.booleans(), st.tuples(*[st.integers(0, 255)] * 4)),
)
def test_round_trip_server_info(app, ver, conn):
    info = nn.ServerInfo(app, ver, (4, 1, 0, 0), conn)
    assert nn.decode(nn.encode(info)) == info


def test_pathological_name_lists_decode_in_linear_time():
    n = 60000
    payload = p("i", 1) + p("i", 0) + b"m\0" + p("i", n) + b"\0" * n
    t0 = time.perf_counter()
    model = nn.decode(header(5, payload), V31)
    assert len(model.descriptions[0].marker_names) == n
    assert time.perf_counter() - t0 < 0.5
