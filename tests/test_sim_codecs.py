"""The simulator's own codecs against the real thing and against the controller's: two opinions.

``sim_bridge`` encodes NatNet (``natnet_encoder``, ``natnet_requests``), PX4's parameter values
(``param_encoding``) and every frame conversion (``sim_frames``) without the controller's modules,
so a mistake in one shows as a disagreement here instead of being made on both sides. Checked:

- NatNet against real Motive traffic (``../shared/natnet_captures``, read at test time; skipped when
  absent): every Motive 2.1 frame of the recorded session and the single-frame captures re-encode
  byte for byte from their decoded content, so do the model definition, the echo replies and the
  responses; server info and the unrecognised-request reply match outside the bytes Motive leaves
  uninitialised after the name's NUL; the session's client requests parse as the controller's
  decoder reads them;
- against the PyPI ``natnet`` client's parser (when installed), an implementation of neither side;
- seeded random frames, model definitions and requests of every bitstream the simulator speaks,
  through the controller's decoder (and the controller's encoder's bytes for the same content);
- PARAM_VALUE / PARAM_SET through pymavlink, the controller's decoder and the wire bytes;
- the frame conversions against ``gcs.io.frames`` on random vectors and rotations (1e-12), and
  against physical cases neither module supplies (a nose-up pitch is a positive MAVLink pitch).
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v10 import common as mavlink1
from pymavlink.dialects.v20 import common as mavlink2
from scipy.spatial.transform import Rotation

from gcs.io import frames
from gcs.io import mavparam
from gcs.io import natnet as nn
from support.natnet_captures import captures_dir, skip_reason
from support.pcapng import read_udp
from sim_bridge import natnet_encoder as wire
from sim_bridge import natnet_requests as req
from sim_bridge import param_encoding as pe
from sim_bridge import sim_frames as sf

CAPTURES = captures_dir()
needs_captures = pytest.mark.skipif(CAPTURES is None, reason=skip_reason())
SESSION = "python_natnet/raw/traffic.pcapng"
VERSIONS = wire.ENCODABLE_VERSIONS
VERSION_IDS = [f"{a}.{b}" for a, b in VERSIONS]


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def same_float(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


# ------------------------------------------------------------------ the controller's decode, as sim content


def sim_frame(f: nn.FrameOfData) -> wire.Frame:
    """A frame the controller's decoder read, as the simulator's encoder takes it (what it can carry)."""
    assert not (f.skeletons or f.assets or f.force_plates or f.devices or f.end_of_data or f.software_latency_s)
    return wire.Frame(
        frame_number=f.frame_number,
        rigid_bodies=tuple(wire.RigidBody(b.body_id, b.position_m, b.orientation_xyzw, b.mean_error_m, b.params)
                           for b in f.rigid_bodies),
        labeled_markers=tuple(wire.LabeledMarker(m.marker_id, m.position_m, m.size_m, m.params, m.residual)
                              for m in f.labeled_markers),
        marker_sets=tuple(wire.MarkerSet(m.name, m.positions_m) for m in f.marker_sets),
        legacy_markers_m=f.legacy_markers_m, timecode=f.timecode, timecode_subframe=f.timecode_sub,
        timestamp_s=f.timestamp_s, mid_exposure_ticks=f.camera_mid_exposure_ticks,
        data_received_ticks=f.camera_data_received_ticks, transmit_ticks=f.transmit_ticks,
        precision_timestamp_s=f.precision_timestamp_s, precision_timestamp_frac=f.precision_timestamp_frac,
        params=f.params)


def nn_frame(f: wire.Frame) -> nn.FrameOfData:
    """The same content as the controller's encoder takes it."""
    return nn.FrameOfData(
        frame_number=f.frame_number,
        rigid_bodies=tuple(nn.RigidBody(b.body_id, b.position_m, b.orientation_xyzw, b.mean_error_m, b.params)
                           for b in f.rigid_bodies),
        marker_sets=tuple(nn.MarkerSet(m.name, m.positions_m) for m in f.marker_sets),
        legacy_markers_m=f.legacy_markers_m,
        labeled_markers=tuple(nn.LabeledMarker(m.marker_id, m.position_m, m.size_m, m.params, m.residual)
                              for m in f.labeled_markers),
        timecode=f.timecode, timecode_sub=f.timecode_subframe, timestamp_s=f.timestamp_s,
        camera_mid_exposure_ticks=f.mid_exposure_ticks, camera_data_received_ticks=f.data_received_ticks,
        transmit_ticks=f.transmit_ticks, precision_timestamp_s=f.precision_timestamp_s,
        precision_timestamp_frac=f.precision_timestamp_frac, params=f.params)


def sim_model(m: nn.ModelDef) -> wire.ModelDef:
    out: list[wire.Description] = []
    for d in m.descriptions:
        if isinstance(d, nn.RigidBodyDescription):
            out.append(wire.RigidBodyDescription(
                d.name, d.body_id, d.parent_id, d.offset_m,
                tuple(wire.RigidBodyMarker(k.offset_m, k.active_label, k.name) for k in d.markers), d.orientation_xyzw))
        else:
            assert isinstance(d, nn.MarkerSetDescription)
            out.append(wire.MarkerSetDescription(d.name, d.marker_names))
    return wire.ModelDef(tuple(out))


# ------------------------------------------------------------------ seeded random content


def _name(rng: np.random.Generator) -> str:
    alphabet = "abcXYZ_09 -äé☃"
    return "".join(alphabet[i] for i in rng.integers(0, len(alphabet), int(rng.integers(0, 12))))


def _float(rng: np.random.Generator, special: float = 0.02) -> float:
    """A float32 value; now and then a non-finite one (the impairments send them on purpose)."""
    u = rng.random()
    if u < special:
        return [math.nan, math.inf, -math.inf, 0.0, -0.0][int(rng.integers(0, 5))]
    return f32(float(rng.normal(0.0, 10.0 ** rng.uniform(-4, 3))))


def _vec(rng: np.random.Generator, n: int = 3) -> tuple:
    return tuple(_float(rng) for _ in range(n))


def random_frame(rng: np.random.Generator, version: wire.Version) -> wire.Frame:
    i32, i16 = (-2**31, 2**31), (-2**15, 2**15)
    precise = version >= (4, 1)
    return wire.Frame(
        frame_number=int(rng.integers(*i32)),
        rigid_bodies=tuple(wire.RigidBody(int(rng.integers(*i32)), _vec(rng), _vec(rng, 4), _float(rng),
                                          int(rng.integers(*i16))) for _ in range(int(rng.integers(0, 5)))),
        labeled_markers=tuple(wire.LabeledMarker(int(rng.integers(*i32)), _vec(rng), _float(rng),
                                                 int(rng.integers(*i16)), _float(rng))
                              for _ in range(int(rng.integers(0, 7)))),
        marker_sets=tuple(wire.MarkerSet(_name(rng), tuple(_vec(rng) for _ in range(int(rng.integers(0, 4)))))
                          for _ in range(int(rng.integers(0, 3)))),
        legacy_markers_m=tuple(_vec(rng) for _ in range(int(rng.integers(0, 4)))),
        timecode=int(rng.integers(0, 2**32)), timecode_subframe=int(rng.integers(0, 2**32)),
        timestamp_s=float(rng.uniform(0, 1e6)) if rng.random() > 0.02 else math.nan,
        mid_exposure_ticks=int(rng.integers(0, 2**63)), data_received_ticks=int(rng.integers(0, 2**63)),
        transmit_ticks=int(rng.integers(0, 2**63)),
        precision_timestamp_s=int(rng.integers(0, 2**32)) if precise else 0,
        precision_timestamp_frac=int(rng.integers(0, 2**32)) if precise else 0,
        params=int(rng.integers(*i16)))


def random_model(rng: np.random.Generator, version: wire.Version) -> wire.ModelDef:
    out: list[wire.Description] = []
    for _ in range(int(rng.integers(0, 5))):
        if rng.random() < 0.6:
            markers = tuple(wire.RigidBodyMarker(_vec(rng), int(rng.integers(-5, 5)),
                                                 _name(rng) if version >= (4, 0) else "")
                            for _ in range(int(rng.integers(0, 4))))
            out.append(wire.RigidBodyDescription(_name(rng), int(rng.integers(0, 1000)), int(rng.integers(-1, 5)),
                                                 _vec(rng), markers, _vec(rng, 4) if version >= (4, 2) else None))
        else:
            out.append(wire.MarkerSetDescription(_name(rng), tuple(_name(rng) for _ in range(int(rng.integers(0, 4))))))
    return wire.ModelDef(tuple(out))


def assert_frame_read(got: nn.FrameOfData, want: wire.Frame) -> None:
    """What the controller's decoder read is the simulator's content, field by field."""
    assert got.frame_number == want.frame_number
    assert len(got.rigid_bodies) == len(want.rigid_bodies) and len(got.labeled_markers) == len(want.labeled_markers)
    for g, w in zip(got.rigid_bodies, want.rigid_bodies):
        assert g.body_id == w.body_id and g.params == w.params
        vals = list(zip(g.position_m + g.orientation_xyzw + (g.mean_error_m,),
                        w.position_m + w.orientation_xyzw + (w.mean_error_m,)))
        assert all(same_float(a, b) for a, b in vals), (g, w)
    for g, w in zip(got.labeled_markers, want.labeled_markers):
        assert (g.marker_id, g.params) == (w.marker_id, w.params)
        assert all(same_float(a, b) for a, b in zip(g.position_m + (g.size_m, g.residual),
                                                     w.position_m + (w.size_m, w.residual)))
    assert [m.name for m in got.marker_sets] == [m.name for m in want.marker_sets]
    for g, w in zip(got.marker_sets, want.marker_sets):
        assert len(g.positions_m) == len(w.positions_m)
        assert all(same_float(a, b) for p, q in zip(g.positions_m, w.positions_m) for a, b in zip(p, q))
    assert len(got.legacy_markers_m) == len(want.legacy_markers_m)
    assert all(same_float(a, b) for p, q in zip(got.legacy_markers_m, want.legacy_markers_m) for a, b in zip(p, q))
    assert (got.timecode, got.timecode_sub, got.params) == (want.timecode, want.timecode_subframe, want.params)
    assert same_float(got.timestamp_s, want.timestamp_s)
    assert (got.camera_mid_exposure_ticks, got.camera_data_received_ticks, got.transmit_ticks) == \
        (want.mid_exposure_ticks, want.data_received_ticks, want.transmit_ticks)
    assert (got.precision_timestamp_s, got.precision_timestamp_frac) == \
        (want.precision_timestamp_s, want.precision_timestamp_frac)
    assert not (got.skeletons or got.assets or got.force_plates or got.devices)


# ================================================================== NatNet: real Motive traffic


@pytest.fixture(scope="module")
def session():
    if CAPTURES is None:
        pytest.skip(skip_reason())
    return read_udp(CAPTURES / SESSION)


@needs_captures
@pytest.mark.parametrize("name", ["python_natnet/mocapframe_packet_v3.bin",
                                  "python_natnet/mocapframe_packet_occluded_v3.bin"])
def test_motive_frames_reencode_byte_for_byte(name):
    """Motive 2.1 frames (marker sets, other markers, a body, labeled markers with residuals, stamps)."""
    data = (CAPTURES / name).read_bytes()
    frame = sim_frame(nn.decode(data, (3, 0)))
    assert frame.rigid_bodies and frame.labeled_markers and (frame.marker_sets or frame.legacy_markers_m)
    assert wire.encode_frame(frame, (3, 0)) == data
    assert wire.read_frame(data, (3, 0)) == frame  # and the simulator reads a real frame back as it was sent


def test_session_frames_reencode_byte_for_byte(session):
    """All 518 frames of the recorded Motive 2.1 session."""
    frames_seen = [u.payload for u in session if wire.message_id(u.payload) == wire.MessageId.FRAMEOFDATA]
    assert len(frames_seen) == 518
    for data in frames_seen:
        assert wire.encode_frame(sim_frame(nn.decode(data, (3, 0))), (3, 0)) == data


@needs_captures
def test_motive_model_definition_reencodes_byte_for_byte():
    """A rigid body with five markers and two marker sets (the descriptions the simulator can send)."""
    data = (CAPTURES / "python_natnet/modeldef_packet_v3.bin").read_bytes()
    model = sim_model(nn.decode(data, (3, 0)))
    assert [type(d).__name__ for d in model.descriptions] == ["RigidBodyDescription", "MarkerSetDescription",
                                                              "MarkerSetDescription"]
    assert wire.encode_model(model, (3, 0)) == data


def _same_outside_name_padding(ours: bytes, motive: bytes) -> None:
    """Equal bytes, except that Motive leaves its 256-byte name field uninitialised after the NUL
    (where ours is zero)."""
    assert len(ours) == len(motive) and ours[:4] == motive[:4]
    name_end = motive.index(b"\0", 4) + 1
    assert ours[:name_end] == motive[:name_end]
    assert ours[name_end:4 + wire.NAME_FIELD_BYTES] == bytes(4 + wire.NAME_FIELD_BYTES - name_end)
    assert ours[4 + wire.NAME_FIELD_BYTES:] == motive[4 + wire.NAME_FIELD_BYTES:]


@needs_captures
def test_server_info_matches_motives():
    data = (CAPTURES / "python_natnet/serverinfo_packet_v3.bin").read_bytes()
    info = nn.decode(data)
    c = info.connection
    ours = wire.encode_server_info(wire.ServerInfo(
        wire.Sender(info.app_name, info.app_version, info.natnet_version),
        wire.ConnectionInfo(c.high_res_clock_frequency_hz, c.data_port, c.is_multicast, c.multicast_group)))
    assert (info.app_name, c.high_res_clock_frequency_hz, c.data_port, c.is_multicast) == ("Motive", 3312787, 1511,
                                                                                           True)
    _same_outside_name_padding(ours, data)


def test_session_replies_match_motives(session):
    """Motive's echo replies, responses and its unrecognised-request reply, as the simulator writes them."""
    seen = {wire.MessageId.ECHORESPONSE: 0, wire.MessageId.RESPONSE: 0, wire.MessageId.UNRECOGNIZED_REQUEST: 0}
    for u in session:
        mid = wire.message_id(u.payload)
        if mid == wire.MessageId.ECHORESPONSE:
            request_ticks, server_ticks = struct.unpack_from("<QQ", u.payload, 4)
            assert wire.encode_echo_response(request_ticks, server_ticks) == u.payload
        elif mid == wire.MessageId.RESPONSE:
            assert wire.encode_response(u.payload[4:]) == u.payload
        elif mid == wire.MessageId.UNRECOGNIZED_REQUEST:
            s = nn.decode(u.payload).sender
            _same_outside_name_padding(
                wire.encode_unrecognized_request(wire.Sender(s.app_name, s.app_version, s.natnet_version)), u.payload)
        else:
            continue
        seen[mid] += 1
    assert seen == {wire.MessageId.ECHORESPONSE: 9, wire.MessageId.RESPONSE: 3, wire.MessageId.UNRECOGNIZED_REQUEST: 1}


_KINDS = {nn.ConnectRequest: req.Connect, nn.Request: req.Request, nn.RequestModelDef: req.RequestModelDef,
          nn.KeepAlive: req.KeepAlive, nn.RequestFrameOfData: req.RequestFrameOfData, nn.Disconnect: req.Disconnect,
          nn.EchoRequest: req.EchoRequest, nn.Discovery: req.Discovery}


def test_session_client_requests_parse_as_the_controller_reads_them(session):
    """What OptiTrack's NatNetLib 3.0 SampleClient sent Motive: discovery, connect, text requests (one
    binary), echo probes, a model-definition request."""
    sent = [u.payload for u in session if u.dst == "192.168.0.106" or u.dst.endswith(".255")]
    parsed = [req.parse_request(d) for d in sent]
    kinds = [type(p.message).__name__ for p in parsed]
    assert kinds.count("EchoRequest") == 9 and kinds.count("Request") == 4 and kinds[:3] == ["Discovery", "Connect",
                                                                                             "Request"]
    connect = next(p.message for p in parsed if isinstance(p.message, req.Connect))
    assert connect == req.Connect("NatNetLib", (3, 0, 0, 0), (3, 0, 0, 0))
    commands = [p.message.command for p in parsed if isinstance(p.message, req.Request)]
    assert commands[1:] == ["FrameRate", "AnalogSamplesPerMocapFrame", "TestRequest"] and \
        commands[0].startswith("service20,-1,")
    for data, p in zip(sent, parsed):
        theirs = nn.decode_datagram(data)
        assert _KINDS[type(theirs.message)] is type(p.message) and theirs.skipped_bytes == p.skipped_bytes
        if isinstance(p.message, req.EchoRequest):
            assert p.message.request_ticks == theirs.message.request_ticks


# ================================================================== NatNet: the PyPI client's parser


@pytest.mark.parametrize("version", VERSIONS, ids=VERSION_IDS)
def test_pypi_natnet_parser_reads_sim_frames_and_models(version):
    """The PyPI ``natnet`` package's own parser (python-natnet-client, after OptiTrack's NatNetClient.py)
    on seeded random content. It predates the 4.1 precision timestamp, so from 4.1 on it reads the
    frame params from that field: the params are compared before 4.1 only."""
    natnet_pypi = pytest.importorskip("natnet", reason="the PyPI natnet client (test extra) is not installed")
    from natnet.data_descriptions import DataDescriptions
    from natnet.data_frame import DataFrame
    from natnet.packet_buffer import PacketBuffer
    from natnet.server_info import ServerInfo

    ver = natnet_pypi.Version(*version)
    rng = np.random.default_rng([7, *version])
    u32, u16 = 2**32, 2**16
    for _ in range(60):
        f = random_frame(rng, version)
        got = DataFrame.read_from_buffer(PacketBuffer(wire.encode_frame(f, version)[4:]), ver)
        assert got.prefix.frame_number == f.frame_number % u32
        assert [(b.id_num, b.tracking_valid) for b in got.rigid_bodies] == \
            [(b.body_id % u32, bool(b.params & 1)) for b in f.rigid_bodies]
        for g, w in zip(got.rigid_bodies, f.rigid_bodies):
            assert all(same_float(a, b) for a, b in zip(tuple(g.pos) + tuple(g.rot) + (g.marker_error,),
                                                         w.position_m + w.orientation_xyzw + (w.mean_error_m,)))
        assert [(m.id_num, m.param) for m in got.labeled_markers] == \
            [(m.marker_id % u32, m.params % u16) for m in f.labeled_markers]
        for g, w in zip(got.labeled_markers, f.labeled_markers):
            assert all(same_float(a, b) for a, b in zip(tuple(g.pos) + (g.size,), w.position_m + (w.size_m,)))
            assert same_float(g.residual, w.residual)
        assert [m.model_name for m in got.marker_sets] == [m.name for m in f.marker_sets]
        assert all(same_float(a, b) for g, w in zip(got.marker_sets, f.marker_sets)
                   for p, q in zip(g.marker_pos_list, w.positions_m) for a, b in zip(p, q))
        assert len(got.unlabeled_marker_pos) == len(f.legacy_markers_m)
        assert all(same_float(a, b) for p, q in zip(got.unlabeled_marker_pos, f.legacy_markers_m) for a, b in zip(p, q))
        assert got.skeletons == () and got.labeled_markers is not None
        s = got.suffix
        assert (s.timecode, s.timecode_sub) == (f.timecode, f.timecode_subframe)
        assert same_float(s.timestamp, f.timestamp_s)
        assert (s.stamp_camera_mid_exposure, s.stamp_data_received, s.stamp_transmit) == \
            (f.mid_exposure_ticks, f.data_received_ticks, f.transmit_ticks)
        if version < (4, 1):
            assert s.param == f.params % u16
    for _ in range(30):
        m = random_model(rng, version)
        got = DataDescriptions.read_from_buffer(PacketBuffer(wire.encode_model(m, version)[4:]), ver)
        bodies = [d for d in m.descriptions if isinstance(d, wire.RigidBodyDescription)]
        sets = [d for d in m.descriptions if isinstance(d, wire.MarkerSetDescription)]
        assert [(d.name, d.id_num, d.parent_id) for d in got.rigid_bodies] == \
            [(d.name, d.body_id, d.parent_id % u32) for d in bodies]
        assert [[(k.name or "", k.active_label) for k in d.markers] for d in got.rigid_bodies] == \
            [[(k.name, k.active_label % u32) for k in d.markers] for d in bodies]
        if version >= (4, 2):
            assert all(all(same_float(a, b) for a, b in zip(g.quat, w.orientation_xyzw))
                       for g, w in zip(got.rigid_bodies, bodies))
        assert [(d.name, tuple(d.marker_names)) for d in got.marker_sets] == [(d.name, d.marker_names) for d in sets]
    sent = wire.encode_server_info(wire.ServerInfo(wire.Sender("Motive", (3, 1, 2, 0), (*version, 0, 0)),
                                                   wire.ConnectionInfo(10_000_000, 1511, False)))
    info = ServerInfo.read_from_buffer(PacketBuffer(sent[4:]), None)
    assert info.application_name == "Motive" and (info.nat_net_protocol_version.major,
                                                   info.nat_net_protocol_version.minor) == version


# ================================================================== NatNet: the controller's codec, in bulk


@pytest.mark.parametrize("version", VERSIONS, ids=VERSION_IDS)
def test_random_frames_read_by_the_controller_decoder(version):
    rng = np.random.default_rng([11, *version])
    for _ in range(400):
        f = random_frame(rng, version)
        data = wire.encode_frame(f, version)
        decoded = nn.decode_datagram(data, version)
        assert decoded.skipped_bytes == 0
        assert_frame_read(decoded.message, f)
        assert data == nn.encode(nn_frame(f), version)  # two encoders, one byte stream
        again = wire.read_frame(data, version)
        assert again is not None and wire.encode_frame(again, version) == data


@pytest.mark.parametrize("version", VERSIONS, ids=VERSION_IDS)
def test_random_model_definitions_read_by_the_controller_decoder(version):
    rng = np.random.default_rng([12, *version])
    for _ in range(200):
        m = random_model(rng, version)
        decoded = nn.decode_datagram(wire.encode_model(m, version), version)
        assert decoded.skipped_bytes == 0
        assert repr(sim_model(decoded.message)) == repr(m)  # repr: NaN offsets compare equal, -0.0 stays -0.0


@pytest.mark.parametrize("version", VERSIONS, ids=VERSION_IDS)
def test_fields_a_version_lacks_are_refused(version):
    if version < (4, 1):
        with pytest.raises(wire.NatNetEncodeError, match="4.1"):
            wire.encode_frame(wire.Frame(1, precision_timestamp_s=5), version)
    if version < (4, 2):
        with pytest.raises(wire.NatNetEncodeError, match="4.2"):
            wire.encode_model(wire.ModelDef((wire.RigidBodyDescription("b", 1, orientation_xyzw=(0, 0, 0, 1)),)),
                              version)
    if version < (4, 0):
        with pytest.raises(wire.NatNetEncodeError, match="4.0"):
            wire.encode_model(wire.ModelDef((wire.RigidBodyDescription("b", 1, markers=(
                wire.RigidBodyMarker((0, 0, 0), 0, "m"),)),)), version)
    with pytest.raises(wire.NatNetEncodeError):
        wire.encode_frame(wire.Frame(2**31), version)  # int32 frame number
    with pytest.raises(wire.NatNetEncodeError):
        wire.encode_frame(wire.Frame(1, rigid_bodies=(wire.RigidBody(1, (0, 0, 0), params=2**15),)), version)


def test_unknown_versions_and_oversized_frames_are_refused():
    for v in [(2, 9), (4, 3), (5, 0), (3,), "4.1"]:
        with pytest.raises(wire.NatNetEncodeError):
            wire.encode_frame(wire.Frame(1), v)  # type: ignore[arg-type]
    many = tuple(wire.LabeledMarker(k, (0.0, 0.0, 0.0)) for k in range(2600))  # 26 bytes each: > 65507
    with pytest.raises(wire.NatNetEncodeError, match="UDP"):
        wire.encode_frame(wire.Frame(1, labeled_markers=many), (4, 1))
    with pytest.raises(wire.NatNetEncodeError):
        wire.encode_server_info(wire.ServerInfo(wire.Sender("x" * 256, (1, 0, 0, 0), (4, 1, 0, 0))))


@pytest.mark.parametrize("version", VERSIONS, ids=VERSION_IDS)
def test_read_frame_takes_only_whole_frames_of_its_version(version):
    rng = np.random.default_rng([13, *version])
    f = random_frame(rng, version)
    data = wire.encode_frame(f, version)
    assert wire.read_frame(data, version) is not None
    for cut in range(4, len(data)):  # cut short, the header's size patched to agree: the lists run out
        short = struct.pack("<HH", wire.MessageId.FRAMEOFDATA, cut - 4) + data[4:cut]
        assert wire.read_frame(short, version) is None
    longer = data + b"\0"
    assert wire.read_frame(longer, version) == wire.read_frame(data, version)  # past the header's size: not read
    resized = struct.pack("<HH", wire.MessageId.FRAMEOFDATA, len(longer) - 4) + longer[4:]
    assert wire.read_frame(resized, version) is None  # a byte after the end-of-data tag
    assert wire.read_frame(wire.encode_server_info(wire.ServerInfo(wire.Sender("M", (1, 0, 0, 0), (4, 1, 0, 0)))),
                           version) is None
    skeleton = nn.encode(nn.FrameOfData(1, skeletons=(nn.Skeleton(3),)), version)
    assert wire.read_frame(skeleton, version) is None  # the simulator has none: not one of its frames


@pytest.mark.parametrize("version", VERSIONS, ids=VERSION_IDS)
def test_frame_rewrites_of_the_impairments_read_as_meant(version):
    """sim_bridge.impair rewrites frames in flight with this encoder (read back, changed, encoded):
    the controller's decoder must see exactly the change meant and nothing else."""
    from sim_bridge import impair
    rng = np.random.default_rng([14, *version])
    for _ in range(150):
        f = random_frame(rng, version)
        ids = [b.body_id for b in f.rigid_bodies]
        if not ids or len(set(ids)) != len(ids):  # the log names a body by its id
            continue
        data = wire.encode_frame(f, version)
        before = nn.decode(data, version)
        body = f.rigid_bodies[int(rng.integers(0, len(f.rigid_bodies)))].body_id
        untracked = nn.decode(impair.natnet_hide_body(version, body, absent=False)(data), version)
        want = tuple(nn.RigidBody(b.body_id, b.position_m, b.orientation_xyzw, b.mean_error_m, b.params & ~1)
                     if b.body_id == body else b for b in before.rigid_bodies)
        assert repr(untracked.rigid_bodies) == repr(want)  # repr: NaN fields compare equal
        absent = nn.decode(impair.natnet_hide_body(version, body, absent=True)(data), version)
        assert [b.body_id for b in absent.rigid_bodies] == [b.body_id for b in before.rigid_bodies if b.body_id != body]
        log: list = []
        spoiled = nn.decode(impair.natnet_non_finite(version, np.random.default_rng(int(rng.integers(0, 2**31))),
                                                     log)(data), version)
        (field, value), = log
        assert not math.isfinite(value)
        if field == "timestamp_s":
            assert same_float(spoiled.timestamp_s, value) and repr(spoiled.rigid_bodies) == repr(before.rigid_bodies)
        else:
            _, bid, name = field.split(" ")
            k = ids.index(int(bid))
            vals = lambda b: b.position_m + b.orientation_xyzw + (b.mean_error_m,)  # noqa: E731
            changed = [i for i, (x, y) in enumerate(zip(vals(spoiled.rigid_bodies[k]), vals(before.rigid_bodies[k])))
                       if not same_float(x, y)]
            assert changed in ([impair.NATNET_BODY_FIELDS.index(name)], []) and \
                same_float(vals(spoiled.rigid_bodies[k])[impair.NATNET_BODY_FIELDS.index(name)], value)
        assert (spoiled.frame_number, spoiled.transmit_ticks) == (before.frame_number, before.transmit_ticks)


def _client_datagrams(rng: np.random.Generator) -> list[bytes]:
    """Requests as the controller's encoder writes them, as OptiTrack's and the PyPI clients send them
    (NULs the header counts or not, binary requests), then cut, padded and garbled copies."""
    good = [nn.encode(nn.ConnectRequest()), nn.encode(nn.ConnectRequest("NatNetLib", (3, 0, 0, 0), (3, 0, 0, 0))),
            nn.encode(nn.KeepAlive()), nn.encode(nn.RequestModelDef()), nn.encode(nn.RequestModelDef(5)),
            nn.encode(nn.RequestFrameOfData()), nn.encode(nn.Disconnect()), nn.encode(nn.Request("FrameRate")),
            nn.encode(nn.EchoRequest(123456789)), nn.encode(nn.Discovery(nn.Sender("NatNetLib", (4, 0, 0, 0),
                                                                                  (4, 0, 0, 0)))),
            b"\x00\x00\x05\x00Ping\x00", b"\x0a\x00\x01\x00\x00", b"\x04\x00\x00\x00\x00", b"\x00\x00\x00\x00",
            b"\x02\x00\x09\x00Bitstream", b"\x02\x00\x06\x00ab\xff\xfe\x00z",
            nn.encode(nn.ServerInfo("Motive", (3, 1, 0, 0), (4, 1, 0, 0))), nn.encode(nn.Response(b"\x01\x02")),
            nn.encode(nn.ServerInfo("Motive", (3, 1, 0, 0), (4, 1, 0, 0), nn.ConnectionInfo(10, 1511, True))),
            nn.encode(nn.EchoResponse(5, 6)), nn.encode(nn.MessageString("hello")),
            nn.encode(nn.UnrecognizedRequest(nn.Sender("Motive", (3, 1, 0, 0), (4, 1, 0, 0)))),
            nn.encode(nn.FrameOfData(1), (4, 1)), nn.encode(nn.UnrecognizedRequest())]
    out = list(good)
    for g in good:
        out.append(g[:int(rng.integers(0, len(g)))])
        out.append(g + rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes())
        b = bytearray(g)
        b[int(rng.integers(0, len(b)))] ^= 1 << int(rng.integers(0, 8))
        out.append(bytes(b))
    out += [rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes() for _ in range(300)]
    return out


def test_requests_parse_as_the_controller_decodes_them():
    """Kind, fields and skipped bytes agree wherever the controller's decoder reads a request; what it
    cannot read, the simulator cannot either. A message a server sends is NotARequest (frames and model
    definitions unread, other messages held to their layout)."""
    rng = np.random.default_rng(21)
    for data in _client_datagrams(rng):
        try:
            theirs = nn.decode_datagram(data)
        except nn.NatNetDecodeError:
            theirs = None
        try:
            ours = req.parse_request(data)
        except req.NatNetRequestError:
            ours = None
        if wire.message_id(data) in (wire.MessageId.FRAMEOFDATA, wire.MessageId.MODELDEF) and ours is not None:
            assert ours.message == req.NotARequest(wire.message_id(data))  # not read (theirs needs the version)
            continue
        assert (theirs is None) == (ours is None), data
        if theirs is None:
            continue
        if isinstance(ours.message, req.NotARequest):
            assert ours.message.message_id == wire.message_id(data) and type(theirs.message) not in _KINDS
            assert ours.skipped_bytes == theirs.skipped_bytes, data
            continue
        m, t = ours.message, theirs.message
        assert _KINDS[type(t)] is type(m) and ours.skipped_bytes == theirs.skipped_bytes, data
        if isinstance(m, req.Connect):
            assert (m.client_name, m.app_version, m.natnet_version, m.subscribed_only, m.requested_version) == \
                (t.app_name, t.app_version, t.natnet_version, t.subscribed_data_only, t.requested_version)
        elif isinstance(m, req.Request):
            assert m.command == t.command
        elif isinstance(m, req.RequestModelDef):
            assert m.types == t.types
        elif isinstance(m, req.EchoRequest):
            assert m.request_ticks == t.request_ticks
        elif isinstance(m, req.Discovery):
            assert m.client_name == t.sender.app_name


def test_garbage_never_escapes_the_request_parser():
    rng = np.random.default_rng(22)
    for _ in range(3000):
        data = rng.integers(0, 256, int(rng.integers(0, 400)), dtype=np.uint8).tobytes()
        if rng.random() < 0.5 and len(data) >= 4:  # a known id and a plausible size, to get past the header
            data = struct.pack("<HH", int(rng.choice([0, 2, 4, 6, 9, 10, 12, 14])), len(data) - 4 - int(
                rng.integers(0, min(4, len(data) - 3)))) + data[4:]
        try:
            req.parse_request(data)
        except req.NatNetRequestError:
            pass
    with pytest.raises(req.NatNetRequestError, match="larger"):
        req.parse_request(b"\x0a\x00\x00\x00" + bytes(wire.MAX_DATAGRAM_BYTES))


# ================================================================== PX4 parameter values


INT32_EDGES = [0, 1, 4, -1, 2**31 - 1, -2**31, 0x7F800000, 0x7FC00000, 0x7F7FFFFF, 0x00800000, -0x00800000]
"""Zero, small, extremes, the bit patterns of +inf and of a quiet NaN, the largest and smallest normals."""


def _snan_pattern(v: int) -> bool:
    bits = v & 0xFFFFFFFF
    return (bits & 0x7F800000) == 0x7F800000 and bool(bits & 0x007FFFFF) and not bits & 0x00400000


def _int32_values(rng: np.random.Generator) -> list[int]:
    vals = INT32_EDGES + [int(v) for v in rng.integers(-2**31, 2**31, 3000)] + list(range(-300, 300))
    return [v for v in vals if not _snan_pattern(v)]


def test_int32_params_travel_bytewise_through_pymavlink_and_the_controller():
    """PARAM_VALUE as the simulator sends it: the integer's own four bytes open the payload (the MAVLink
    parameter protocol's bytewise encoding), and the controller reads the integer back."""
    rng = np.random.default_rng(31)
    tx = mavlink2.MAVLink(None, 1, 1)
    rx = mavlink2.MAVLink(None, 255, 190)
    for v in _int32_values(rng):
        frame = bytes(tx.param_value_encode(b"EKF2_EV_CTRL", pe.field_float(v, pe.MAV_PARAM_TYPE_INT32),
                                            pe.MAV_PARAM_TYPE_INT32, 9, 3).pack(tx))
        assert frame[10:14] == struct.pack("<i", v)
        msg = rx.parse_char(frame)
        assert msg is not None and msg.get_type() == "PARAM_VALUE"
        assert pe.field_of(msg) == struct.pack("<i", v)
        assert pe.value_from_field(pe.field_of(msg), pe.MAV_PARAM_TYPE_INT32) == v
        assert mavparam.decode_param(mavparam.param_field_bytes(msg), mavparam.MAV_PARAM_TYPE_INT32,
                                     mavparam.ParamEncoding.BYTEWISE) == v


def test_int32_params_set_by_the_controller_are_read_by_the_simulator():
    rng = np.random.default_rng(32)
    tx = mavlink2.MAVLink(None, 255, 190)
    rx = mavlink2.MAVLink(None, 1, 1)
    for v in _int32_values(rng)[:1500]:
        field = mavparam.encode_param(v, mavparam.MAV_PARAM_TYPE_INT32, mavparam.ParamEncoding.BYTEWISE)
        msg = rx.parse_char(bytes(tx.param_set_encode(1, 1, b"COM_RC_IN_MODE", field,
                                                      mavparam.MAV_PARAM_TYPE_INT32).pack(tx)))
        assert pe.value_from_field(pe.field_of(msg), pe.MAV_PARAM_TYPE_INT32) == v


def test_real32_params_round_trip_and_non_finite_ones_are_refused():
    rng = np.random.default_rng(33)
    tx = mavlink2.MAVLink(None, 1, 1)
    rx = mavlink2.MAVLink(None, 255, 190)
    for v in [0.0, -0.0, 1.5, 3.4028234663852886e38, f32(1e-45)] + [f32(float(x)) for x in rng.normal(0, 1e3, 500)]:
        msg = rx.parse_char(bytes(tx.param_value_encode(b"MC_ROLLRATE_MAX", pe.field_float(v, pe.MAV_PARAM_TYPE_REAL32),
                                                        pe.MAV_PARAM_TYPE_REAL32, 9, 5).pack(tx)))
        assert pe.field_of(msg) == struct.pack("<f", v)
        got = pe.value_from_field(pe.field_of(msg), pe.MAV_PARAM_TYPE_REAL32)
        assert got == v and math.copysign(1, got) == math.copysign(1, v)
        assert mavparam.decode_param(mavparam.param_field_bytes(msg), mavparam.MAV_PARAM_TYPE_REAL32,
                                     mavparam.ParamEncoding.BYTEWISE) == v
    for bad in [math.nan, math.inf, -math.inf]:
        with pytest.raises(pe.ParamEncodingError):
            pe.field_float(bad, pe.MAV_PARAM_TYPE_REAL32)
        with pytest.raises(pe.ParamEncodingError, match="not finite"):
            pe.value_from_field(struct.pack("<f", bad), pe.MAV_PARAM_TYPE_REAL32)


def test_int32_values_a_float_field_cannot_carry_are_refused():
    for bits in [0x7F800001, 0x7FBFFFFF, 0xFF800001, 0xFFBFFFFF]:  # signalling NaNs, both signs
        v = bits - 2**32 if bits >= 2**31 else bits
        assert _snan_pattern(v)
        with pytest.raises(pe.ParamEncodingError, match="signalling"):
            pe.field_float(v, pe.MAV_PARAM_TYPE_INT32)
    for bad in [2**31, -2**31 - 1, 1.0, True, "3"]:
        with pytest.raises(pe.ParamEncodingError):
            pe.field_float(bad, pe.MAV_PARAM_TYPE_INT32)  # type: ignore[arg-type]
    with pytest.raises(pe.ParamEncodingError, match="INT32 and REAL32"):
        pe.field_float(1, mavlink2.MAV_PARAM_TYPE_UINT8)
    with pytest.raises(pe.ParamEncodingError, match="4 bytes"):
        pe.value_from_field(b"\0\0\0", pe.MAV_PARAM_TYPE_INT32)


def test_param_field_is_found_in_mavlink1_frames_too():
    tx = mavlink1.MAVLink(None, 255, 190)
    rx = mavlink1.MAVLink(None, 1, 1)
    msg = rx.parse_char(bytes(tx.param_set_encode(1, 1, b"COM_OBL_RC_ACT", pe.field_float(7, pe.MAV_PARAM_TYPE_INT32),
                                                  pe.MAV_PARAM_TYPE_INT32).pack(tx)))
    assert msg.get_msgbuf()[0] == 0xFE and pe.field_of(msg) == struct.pack("<i", 7)
    assert pe.value_from_field(pe.field_of(msg), pe.MAV_PARAM_TYPE_INT32) == 7


def test_param_ids_are_checked():
    assert pe.param_id("MC_ROLLRATE_MAX") == b"MC_ROLLRATE_MAX" and pe.param_id("A" * 16) == b"A" * 16
    for bad in ["", "A" * 17, "MC_ÄRATE", "A\nB"]:
        with pytest.raises(ValueError):
            pe.param_id(bad)


# ================================================================== frame conversions


def _rotations(n: int, seed: int) -> np.ndarray:
    return Rotation.random(n, random_state=seed).as_matrix()


AXIS_MAPS = [np.asarray(frames.DEFAULT_ARENA_FROM_MOCAP), np.eye(3), np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0],
                                                                             [0.0, 0.0, 1.0]])]


def test_vector_maps_agree_with_the_controller():
    rng = np.random.default_rng(41)
    maps = AXIS_MAPS + list(_rotations(20, 41))
    for M in maps:
        for v in rng.normal(0, 10, (50, 3)):
            assert np.allclose(sf.mocap_from_arena(v, M), frames.mocap_from_arena(v, M), rtol=0, atol=1e-12)
            assert np.allclose(sf.ned_from_arena(v, M), frames.ned_from_arena(v, M), rtol=0, atol=1e-12)
            # and read back the way the controller reads them
            assert np.allclose(frames.arena_from_mocap(sf.mocap_from_arena(v, M), M), v, rtol=0, atol=1e-12)
            assert np.allclose(frames.arena_from_ned(sf.ned_from_arena(v, M), M), v, rtol=0, atol=1e-12)
    for w in rng.normal(0, 5, (200, 3)):
        assert np.allclose(sf.frd_from_flu(w), frames.frd_from_flu_rates(w), rtol=0, atol=1e-12)
        assert np.allclose(sf.flu_from_frd(sf.frd_from_flu(w)), w, rtol=0, atol=0)


def test_attitudes_and_quaternions_agree_with_the_controller():
    Ns = [np.asarray(frames.DEFAULT_NED_FROM_ARENA)] + list(_rotations(5, 42))
    Ms = AXIS_MAPS + list(_rotations(5, 43))
    for R in _rotations(400, 44):
        for N in Ns:
            ours = np.array(sf.R_ned_frd(R, N))
            assert np.allclose(ours, frames.R_ned_frd_from_arena_flu(R, N), rtol=0, atol=1e-12)
            assert np.allclose(frames.R_arena_flu_from_ned_frd(ours, N), R, rtol=0, atol=1e-12)
        for M in Ms:
            q = sf.mocap_quat_xyzw(R, M)
            assert np.allclose(q, frames.mocap_quat_from_R_arena_flu(R, M), rtol=0, atol=1e-12)
            assert np.allclose(frames.R_arena_flu_from_mocap_quat(q, M), R, rtol=0, atol=1e-12)  # the GCS reads it
        q = sf.quat_wxyz_from_matrix(R)
        assert np.allclose(q, frames.quat_wxyz_from_matrix(R), rtol=0, atol=1e-12)
        assert max(abs(c) for c in q) == max(q)  # the largest component is positive
        assert np.allclose(frames.matrix_from_quat_wxyz(q), R, rtol=0, atol=1e-12)
        xyzw = sf.quat_xyzw_from_matrix(R)
        assert np.allclose(sf.matrix_from_quat_xyzw(xyzw), frames.matrix_rows_from_quat_xyzw(xyzw), rtol=0, atol=1e-12)
        assert np.allclose(sf.matrix_from_quat_xyzw(xyzw), R, rtol=0, atol=1e-12)
        rpy = sf.euler_rpy(R)
        assert np.allclose(rpy, frames.euler_rpy_from_matrix(R), rtol=0, atol=1e-12)
        assert sf.yaw_of(R) == pytest.approx(frames.yaw_of_R_arena_flu(R), abs=1e-12)


def test_euler_angles_at_and_near_the_vertical():
    """Pitch +-90 degrees: roll is folded into yaw (0 roll), and the rotation is still the one given."""
    for pitch in (math.pi / 2, -math.pi / 2):
        for yaw in (-2.0, 0.3, 1.2):
            R = Rotation.from_euler("ZYX", [yaw, pitch, 0.0]).as_matrix()
            roll, p, y = sf.euler_rpy(R)
            assert roll == 0.0 and p == pytest.approx(pitch, abs=1e-7)
            assert np.allclose(Rotation.from_euler("ZYX", [y, p, roll]).as_matrix(), R, atol=1e-7)


def test_conversions_mean_what_the_definitions_say():
    """Physical cases neither module supplies: Motive's Y-up axes, and MAVLink's angles of a vehicle
    that yaws towards arena +y (west), pitches its nose up and rolls its right side down."""
    M = frames.DEFAULT_ARENA_FROM_MOCAP
    assert sf.mocap_from_arena((1.0, 2.0, 3.0), M) == (1.0, 3.0, -2.0)  # Y-up: arena z is mocap y
    assert sf.ned_from_arena((1.0, 2.0, 3.0)) == (1.0, -2.0, -3.0)  # x north, y west, z up
    assert sf.frd_from_flu((0.1, 0.2, 0.3)) == (0.1, -0.2, -0.3)
    angle = 0.4
    yawed = Rotation.from_rotvec([0.0, 0.0, math.pi / 2]).as_matrix()  # nose from arena +x to +y (west)
    assert sf.euler_rpy(sf.R_ned_frd(yawed)) == pytest.approx((0.0, 0.0, -math.pi / 2), abs=1e-12)
    nose_up = Rotation.from_rotvec([0.0, -angle, 0.0]).as_matrix()  # about FLU y (left), nose rises
    assert sf.euler_rpy(sf.R_ned_frd(nose_up)) == pytest.approx((0.0, angle, 0.0), abs=1e-12)
    right_down = Rotation.from_rotvec([angle, 0.0, 0.0]).as_matrix()  # about FLU x: left side up, right down
    assert sf.euler_rpy(sf.R_ned_frd(right_down)) == pytest.approx((angle, 0.0, 0.0), abs=1e-12)
    assert sf.yaw_of(yawed) == pytest.approx(math.pi / 2)
    # the mocap pose of a vehicle turned a quarter about arena z is a quarter turn about Motive's y (up)
    q = sf.mocap_quat_xyzw(yawed, M)
    assert q == pytest.approx((0.0, math.sin(math.pi / 4), 0.0, math.cos(math.pi / 4)), abs=1e-12)
    level = sf.R_ned_frd(np.eye(3))
    assert sf.euler_rpy(level) == (0.0, 0.0, 0.0) and all(math.copysign(1, a) > 0 for a in sf.euler_rpy(level))


def test_rotation_validation():
    assert sf.rotation(frames.DEFAULT_NED_FROM_ARENA, "n") == sf.DEFAULT_NED_FROM_ARENA
    for bad, why in [(np.diag([1.0, 1.0, -1.0]), "proper"), (np.diag([1.0, 1.0, 1.001]), "proper"),
                     ([[1.0, 0.0], [0.0, 1.0]], "3x3"), (np.full((3, 3), math.nan), "finite")]:
        with pytest.raises(ValueError, match=why):
            sf.rotation(bad, "arena.ned_from_arena")
    with pytest.raises(ValueError, match="determinant"):
        sf.quat_xyzw_from_matrix(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="direction"):
        sf.matrix_from_quat_xyzw((0.0, 0.0, 0.0, 0.0))
