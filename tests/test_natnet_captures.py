"""The codec and the client against real Motive traffic: the recorded captures in
``../shared/natnet_captures/`` (see tests/support/natnet_captures.py for where they are looked for).

Every single-packet capture must decode to the values its manifest entry gives (read by other
decoders or by OptiTrack's SampleClient); the recorded Motive 2.1 session (raw/traffic.pcapng) must
decode datagram by datagram, agree with what SampleClient printed for the same frames, and replay
through NatNetClient: all 518 frames delivered and the rigid body resolved by its name."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from gcs.io import natnet as nn
from gcs.io.natnet_client import NatNetClient, NatNetClientConfig
from gcs.io.transport import MemoryNetwork
from support.natnet_captures import as_manifest, captures_dir, check_expect, load_manifest, mismatch, skip_reason
from support.pcapng import read_udp

CAPTURES = captures_dir()
pytestmark = pytest.mark.skipif(CAPTURES is None, reason=skip_reason())
MANIFEST = load_manifest(CAPTURES) if CAPTURES is not None else []
SINGLE = [c for c in MANIFEST if c.get("kind") != "pcap"]
PCAP = [c for c in MANIFEST if c.get("kind") == "pcap"]
SESSION = "python_natnet/raw/traffic.pcapng"


def version_of(entry: dict) -> tuple[int, int] | None:
    return tuple(entry["natnet_version"]) if entry["message"] in ("FRAMEOFDATA", "MODELDEF") else None


@pytest.mark.parametrize("entry", SINGLE, ids=[c["id"] for c in SINGLE])
def test_single_capture_decodes_to_its_manifest_values(entry):
    data = (CAPTURES / entry["file"]).read_bytes()
    decoded = nn.decode_datagram(data, version_of(entry))
    assert decoded.skipped_bytes == 0, "a real Motive datagram has no byte this codec does not know"
    problems = check_expect(as_manifest(decoded.message), entry["expect"], entry.get("rel_tol"), entry.get("abs_tol"))
    assert not problems, "\n".join(problems)


def test_every_manifest_entry_has_a_shape_these_tests_check():
    """A manifest entry these tests would not look at must not pass silently."""
    for c in SINGLE:
        assert c["file"] != SESSION and set(c["expect"]) and c["message"] in ("SERVERINFO", "MODELDEF", "FRAMEOFDATA"), c["id"]
    for c in PCAP:
        assert c["file"] == SESSION and "expect_count" in c and ("expect_each" in c or "expect_list" in c), c["id"]
    versions = [tuple(c["natnet_version"]) for c in MANIFEST]
    assert sum(v[0] == 3 for v in versions) >= 10 and sum(v[0] == 2 for v in versions) >= 6


def test_checker_notices_a_wrong_value():
    """The manifest comparison is not vacuous: a perturbed expectation fails."""
    entry = next(c for c in SINGLE if c["id"] == "pn_frame_v3")
    msg = as_manifest(nn.decode((CAPTURES / entry["file"]).read_bytes(), (3, 0)))
    for path, bad in [("frame_number", 162735), ("rigid_bodies[0].position", [0.17, 1.45, -0.74]),
                      ("labeled_markers[*].params", [10] * 6), ("labeled_markers#", 5), ("timestamp", 1356.2)]:
        assert check_expect(msg, {path: bad}, entry.get("rel_tol")), path


def test_camera_descriptions_carry_their_names():
    entry = next(c for c in SINGLE if c["id"] == "pn_modeldef_cameras_v3")
    model = nn.decode((CAPTURES / entry["file"]).read_bytes(), (3, 0))
    cams = [d for d in model.descriptions if isinstance(d, nn.CameraDescription)]
    assert [c.name for c in cams] == ["Prime 13 #28108", "Prime 13 #28107", "Prime 13 #28105", "Prime 13 #28106"]
    assert all(abs(sum(q * q for q in c.orientation_xyzw) - 1.0) < 1e-3 for c in cams)  # unit quaternions


# ---------------------------------------------------------------- the recorded session


@pytest.fixture(scope="module")
def session():
    return read_udp(CAPTURES / SESSION)


def selected(session, select: dict) -> list:
    ids = select["msg_id"] if isinstance(select["msg_id"], list) else [select["msg_id"]]
    out = []
    for u in session:
        if "src" in select and u.src != select["src"]:
            continue
        if "dst" in select and u.dst != select["dst"]:
            continue
        if "dport" in select and u.dport != select["dport"]:
            continue
        if nn.peek_message_id(u.payload) not in ids:
            continue
        prefix = select.get("skip_request_prefix")
        if prefix and u.payload[4:4 + len(prefix)] == prefix.encode():
            continue
        out.append(u)
    return out


@pytest.mark.parametrize("entry", PCAP, ids=[c["id"] for c in PCAP])
def test_session_datagrams_decode_to_their_manifest_values(session, entry):
    version = tuple(entry["natnet_version"])
    picked = selected(session, entry["select"])
    assert len(picked) == entry["expect_count"]
    decoded = [as_manifest(nn.decode(u.payload, version)) for u in picked]
    tol = dict(rel_tol=entry.get("rel_tol"), abs_tol=entry.get("abs_tol"))
    for i, d in enumerate(decoded):
        if "expect_each" in entry:
            problems = check_expect(d, entry["expect_each"], **tol)
            assert not problems, f"datagram #{picked[i].index}: " + "\n".join(problems)
        if "expect_list" in entry:
            problems = check_expect(d, entry["expect_list"][i], **tol)
            assert not problems, f"datagram #{picked[i].index}: " + "\n".join(problems)
    if "expect_frame_numbers" in entry:
        first, last = entry["expect_frame_numbers"]
        assert [d["frame_number"] for d in decoded] == list(range(first, last + 1))


def sampleclient_frames(path: Path) -> dict[int, dict]:
    """What OptiTrack's SampleClient printed per frame (2 decimals). Its threads interleave lines, so a
    line is attributed to the frame block it appears in and unknown lines are ignored."""
    frames: dict[int, dict] = {}
    cur: dict | None = None
    expect_pose = False
    num = r"(-?\d+(?:\.\d+)?)"
    for line in path.read_text(errors="replace").splitlines():
        if m := re.match(r"FrameID : (\d+)", line):
            cur = frames.setdefault(int(m.group(1)), dict(other=[], bodies=[], labeled=[]))
        elif cur is None:
            continue
        elif m := re.match(r"Timestamp : " + num, line):
            cur["timestamp"] = float(m.group(1))
        elif m := re.match(r"Other Marker \d+ : " + r"\s+".join([num] * 3), line):
            cur["other"].append([float(x) for x in m.groups()])
        elif m := re.match(r"Rigid Body \[ID=(\d+)\s+Error=" + num + r"\s+Valid=(\d)\]", line):
            cur["bodies"].append(dict(id=int(m.group(1)), error=float(m.group(2)), valid=m.group(3) == "1"))
            expect_pose = True
        elif expect_pose and (vals := re.findall(num, line)) and len(vals) == 7 and line.startswith("\t"):
            cur["bodies"][-1]["pose"] = [float(v) for v in vals]
            expect_pose = False
        elif m := re.match(r"Labeled Marker \[ModelID=(\d+), MarkerID=(\d+), Occluded=(\d), PCSolved=(\d), "
                           r"ModelSolved=(\d)\] \[size=" + num + r"\] \[pos=" + ",".join([num] * 3) + r"\]", line):
            g = m.groups()
            cur["labeled"].append(dict(model_marker=[int(g[0]), int(g[1])], flags=[int(g[2]), int(g[3]), int(g[4])],
                                       size=float(g[5]), pos=[float(x) for x in g[6:9]]))
        elif m := re.match(r"(Force Plate|Device) \[Count=(\d+)\]", line):
            cur["plates" if m.group(1) == "Force Plate" else "devices"] = int(m.group(2))
    return frames


def test_session_frames_agree_with_optitracks_sampleclient(session):
    entry = next(c for c in PCAP if "sampleclient" in c)
    printed = sampleclient_frames(CAPTURES / entry["sampleclient"])
    assert len(printed) == 251
    tol = entry["abs_tol"]
    ours = {}
    for u in selected(session, entry["select"]):
        f = nn.decode(u.payload, (3, 0))
        ours[f.frame_number] = f
    compared = 0
    for number, s in printed.items():
        f = ours[number]
        want = dict(timestamp=s["timestamp"], other=s["other"],
                    bodies=[dict(id=b["id"], error=b["error"], valid=b["valid"], pose=b["pose"]) for b in s["bodies"]],
                    labeled=s["labeled"], plates=s["plates"], devices=s["devices"])
        got = dict(timestamp=f.timestamp_s, other=[list(p) for p in f.legacy_markers_m],
                   bodies=[dict(id=b.body_id, error=b.mean_error_m, valid=b.tracking_valid,
                                pose=[*b.position_m, *b.orientation_xyzw]) for b in f.rigid_bodies],
                   labeled=[dict(model_marker=[m.model_id, m.member_id],
                                 flags=[m.params & 1, (m.params >> 1) & 1, (m.params >> 2) & 1],
                                 size=m.size_m, pos=list(m.position_m)) for m in f.labeled_markers],
                   plates=len(f.force_plates), devices=len(f.devices))
        bad = mismatch(got, want, None, tol, f"frame {number}")
        assert bad is None, bad
        compared += 1
    assert compared == 251


class ReplayEndpoint:
    """Sends recorded datagrams from a recorded source address into an in-memory network."""

    def __init__(self, net: MemoryNetwork, address) -> None:
        self.t = net.endpoint(address)

    def send(self, payload: bytes, to) -> None:
        self.t.sendto(payload, to)


@pytest.mark.parametrize("mode", ["auto", "multicast"])
def test_session_replays_through_natnet_client(session, mode):
    """Motive's half of the session, from its recorded addresses (192.168.0.106: command port 1510,
    data 1511 to 239.255.42.99:1511), in recorded order and time, into a NatNetClient; the client's own
    requests go nowhere (what Motive answered is in the recording)."""
    server_ip = "192.168.0.106"
    net = MemoryNetwork()
    command = ReplayEndpoint(net, (server_ip, 1510))
    data = ReplayEndpoint(net, (server_ip, 1511))
    client = NatNetClient(
        NatNetClientConfig(server_host=server_ip, local_host="192.168.0.100", mode=mode, bodies={"quad": "RaceQuad"},
                           server_timeout_s=30.0),
        transport=net.endpoint(("192.168.0.100", 0)),
        open_multicast=lambda group, port, interface: net.join(group, port))
    t0 = session[0].time_s
    frames = []
    for u in session:
        if u.src != server_ip:
            continue
        if u.dst == "239.255.42.99":
            data.send(u.payload, (u.dst, u.dport))
        else:
            command.send(u.payload, client.local_address)
        frames += client.poll(u.time_s - t0)
    c = client.counters
    assert len(frames) == 518 and c.frames_received == 518
    assert [f.frame_number for f in frames] == list(range(162734, 163252))
    assert c.garbage_dropped == 0 and c.frames_lost == 0 and c.stale_frames_dropped == 0 and c.skipped_bytes == 0
    assert client.version == (3, 0) and client.multicast_address == ("239.255.42.99", 1511)
    assert client.body_ids == {"quad": 2}
    named = [f for f in frames if f.body("quad") is not None]
    # the model definitions arrive after the 10th frame; from then on every frame carries the body by name
    assert len(named) >= 500 and named[-1].frame_number == 163251
    assert all(f.body("quad").name == "RaceQuad" and f.body("quad").tracking_valid for f in named)
    first_named = frames.index(named[0])
    assert all(f.body("quad") is not None for f in frames[first_named:])
    assert named[0].body("quad").position_m == pytest.approx((0.1744466, 1.4471314, -0.734304), abs=0.01)


def test_bodies_peeked_from_real_frames_are_the_decoded_ones(session):
    """Command first reads the vehicle's body from the datagram in place (natnet.peek_rigid_body): on
    every recorded Motive frame it is peeked as decoded (with the frame number), for every body id."""
    frames = [((CAPTURES / c["file"]).read_bytes(), tuple(c["natnet_version"])) for c in SINGLE
              if c["message"] == "FRAMEOFDATA"]
    for entry in PCAP:
        if entry["select"]["msg_id"] == int(nn.MessageId.FRAMEOFDATA):
            frames += [(u.payload, tuple(entry["natnet_version"])) for u in selected(session, entry["select"])]
    peeked = 0
    for data, version in frames:
        frame = nn.decode(data, version)
        fixed = nn._frame_readers(version).rigid_body_fixed
        for b in frame.rigid_bodies:
            got = nn.peek_rigid_body(data, version, b.body_id)
            if not fixed:
                assert got is None
                continue
            assert got is not None and got[0] == frame.frame_number
            assert repr(got[1]) == repr([x for x in frame.rigid_bodies if x.body_id == b.body_id][-1])
            peeked += 1
        assert nn.peek_rigid_body(data, version, 10**6) is None
    assert peeked > 500
