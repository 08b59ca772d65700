"""MAVLink 2 signing: the key file, signing and verification (pymavlink's own signing as the independent
oracle), the replay and timestamp rules, bounded stream state, and what may go into a .tlog."""

from __future__ import annotations

import logging
import os
import secrets
import time

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav2  # noqa: E402

from gcs.io import signing as sg  # noqa: E402
from gcs.log import TlogWriter  # noqa: E402
from support.signing import KEY, PacketSink, write_key  # noqa: E402

def _sender(key: bytes | None = KEY, sysid: int = 255, compid: int = 190, **kw):
    """A codec whose packets we keep; signed by a LinkSigning when key is given."""
    m = mav2.MAVLink(PacketSink(), sysid, compid)
    s = None
    if key is not None:
        s = sg.LinkSigning(key, **kw)
        s.attach(m)
    return m, s


def _receiver(key: bytes = KEY, **kw):
    m = mav2.MAVLink(None, 1, 1)
    m.robust_parsing = True
    s = sg.LinkSigning(key, **kw)
    s.attach(m)
    return m, s


def _setpoint(m) -> bytes:
    m.set_attitude_target_send(1, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], 0.1, -0.2, 0.3, 0.55)
    return m.file.packets[-1]


def _kinds(msgs) -> list[str]:
    return [sg.rejection_reason(x) or x.get_type() for x in msgs]


# ---------------------------------------------------------------- key file


def test_key_file_of_64_hex_characters(tmp_path, caplog):
    k = sg.load_signing_key(write_key(tmp_path / "k"))
    assert k.key == KEY and k.warnings == ()
    assert KEY.hex() not in repr(k) and KEY.hex() not in str(k) and str(KEY) not in repr(k)
    (tmp_path / "upper").write_text("  " + KEY.hex().upper() + "\r\n")
    os.chmod(tmp_path / "upper", 0o600)
    assert sg.load_signing_key(tmp_path / "upper").key == KEY
    with caplog.at_level(logging.WARNING):
        loose = sg.load_signing_key(write_key(tmp_path / "loose", mode=0o644))
    assert loose.key == KEY and "chmod 600" in loose.warnings[0] and "0644" in loose.warnings[0]
    assert "chmod 600" in caplog.text and KEY.hex() not in caplog.text


@pytest.mark.parametrize("content, needle", [
    (KEY.hex()[:-1], "must hold one key of 64 hexadecimal characters (32 bytes); it holds 63 characters"),
    (KEY.hex() + "00", "it holds 66 characters"),
    (KEY.hex()[:-2] + "zz", "not hexadecimal digits"),
    ("", "it holds 0 characters"),
    ("00" * 32, "all-zero key"),
])
def test_bad_key_files_say_what_is_wrong_without_showing_the_key(tmp_path, content, needle):
    p = tmp_path / "key"
    p.write_text(content)
    with pytest.raises(sg.SigningKeyError) as e:
        sg.load_signing_key(p)
    assert needle in str(e.value) and str(p) in str(e.value)
    assert KEY.hex()[:40] not in str(e.value)


def test_unreadable_key_file(tmp_path):
    with pytest.raises(sg.SigningKeyError, match="cannot read the MAVLink signing key file .*missing"):
        sg.load_signing_key(tmp_path / "missing")
    with pytest.raises(sg.SigningKeyError, match="cannot read"):
        sg.load_signing_key(tmp_path)  # a directory
    assert sg.signing_from_file("") is None


# ---------------------------------------------------------------- sign and verify


def test_what_we_sign_pymavlink_verifies_and_the_reverse():
    ours, _ = _sender()
    pkt = _setpoint(ours)
    assert len(pkt) > sg.SIGNATURE_BLOCK_BYTES and pkt[2] & mav2.MAVLINK_IFLAG_SIGNED
    theirs = mav2.MAVLink(None, 1, 1)  # pymavlink's own check, an independent implementation
    theirs.signing.secret_key = KEY
    msg = theirs.parse_buffer(pkt)[0]
    assert msg.get_type() == "SET_ATTITUDE_TARGET" and msg.get_signed() and msg.thrust == pytest.approx(0.55)

    tx = mav2.MAVLink(PacketSink(), 255, 190)
    tx.signing.secret_key, tx.signing.sign_outgoing = KEY, True
    tx.signing.timestamp = sg.timestamp_now()
    rx, s = _receiver()
    assert _kinds(rx.parse_buffer(_setpoint(tx))) == ["SET_ATTITUDE_TARGET"]
    assert s.counters.accepted_signed == 1 and s.counters.rejected == 0


def test_unsigned_wrong_key_and_replay_are_rejected_and_counted():
    rx, s = _receiver()
    good, _ = _sender()
    p1, p2 = _setpoint(good), _setpoint(good)
    plain, _ = _sender(key=None)
    other, _ = _sender(key=secrets.token_bytes(32))
    got = rx.parse_buffer(p1 + _setpoint(plain) + _setpoint(other) + p1 + p2 + p1)
    assert _kinds(got) == ["SET_ATTITUDE_TARGET", sg.UNSIGNED, sg.BAD_SIGNATURE, sg.REPLAY,
                           "SET_ATTITUDE_TARGET", sg.REPLAY]
    c = s.counters
    assert (c.accepted_signed, c.rejected_unsigned, c.rejected_bad_signature, c.rejected_replay) == (2, 1, 1, 2)
    assert c.rejected == 4
    src = sg.packet_source(got[2].data)
    assert (src.msg_name, src.src_system, src.src_component, src.signed) == ("SET_ATTITUDE_TARGET", 255, 190, True)


def test_a_tampered_byte_breaks_the_signature():
    rx, s = _receiver()
    m, _ = _sender()
    pkt = bytearray(_setpoint(m))
    pkt[12] ^= 0x01  # a payload byte: the CRC fails first
    pkt2 = bytearray(_setpoint(m))
    pkt2[-1] ^= 0x01  # the signature itself
    assert _kinds(rx.parse_buffer(bytes(pkt)))[0] == "BAD_DATA"
    assert _kinds(rx.parse_buffer(bytes(pkt2))) == [sg.BAD_SIGNATURE]


def test_allowlisted_messages_pass_unsigned_others_do_not():
    rx, s = _receiver(accept_unsigned=sg.message_ids(sg.PX4_UNSIGNED_ALLOWLIST))
    plain, _ = _sender(key=None)
    plain.heartbeat_send(6, 8, 0, 0, 4)
    plain.command_long_send(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
    assert _kinds(rx.parse_buffer(b"".join(plain.file.packets))) == ["HEARTBEAT", sg.UNSIGNED]
    assert s.counters.accepted_unsigned == 1 and s.counters.rejected_unsigned == 1
    with pytest.raises(ValueError, match="not a MAVLink message"):
        sg.message_ids(["HEARTBEET"])


def test_a_new_stream_more_than_a_minute_old_is_rejected():
    """A packet recorded two minutes ago, replayed to a receiver that has not heard its stream."""
    rx, s = _receiver()
    recorded, _ = _sender(clock=lambda: time.time() - 120.0)
    recent, _ = _sender(clock=lambda: time.time() - 30.0, sysid=254)
    assert _kinds(rx.parse_buffer(_setpoint(recorded) + _setpoint(recent))) == [sg.OLD_TIMESTAMP,
                                                                                 "SET_ATTITUDE_TARGET"]
    assert s.counters.rejected_old_timestamp == 1


def test_a_forged_future_timestamp_does_not_lock_out_the_real_sender():
    """pymavlink's own check stores a stream's timestamp before verifying the signature; ours does not."""
    genuine, _ = _sender()
    forger, _ = _sender(key=secrets.token_bytes(32), clock=lambda: time.time() + 3600.0)
    forged = _setpoint(forger)  # same stream (link 0, 255/190), wrong key, an hour ahead
    rx, s = _receiver()
    assert _kinds(rx.parse_buffer(forged + _setpoint(genuine))) == [sg.BAD_SIGNATURE, "SET_ATTITUDE_TARGET"]
    theirs = mav2.MAVLink(None, 1, 1)
    theirs.robust_parsing = True
    theirs.signing.secret_key = KEY
    kinds = [x.get_type() for x in theirs.parse_buffer(forged + _setpoint(genuine))]
    assert kinds == ["BAD_DATA", "BAD_DATA"]  # the weakness the replacement check exists for


def test_the_stream_table_is_bounded():
    rx, s = _receiver(max_streams=4)
    packets = [_setpoint(_sender(sysid=10 + i)[0]) for i in range(6)]
    assert _kinds(rx.parse_buffer(b"".join(packets))) == ["SET_ATTITUDE_TARGET"] * 4 + [sg.TOO_MANY_STREAMS] * 2
    assert s.streams == 4 and s.counters.rejected_too_many_streams == 2


def test_outgoing_timestamps_rise_by_packet_follow_the_clock_and_survive_a_clock_step():
    now = [1.7e9]
    m, s = _sender(clock=lambda: now[0])
    stamps = []
    for _ in range(3):
        stamps.append(int.from_bytes(_setpoint(m)[-12:-6], "little"))
    assert stamps[0] == sg.timestamp_now(lambda: now[0]) and stamps == [stamps[0], stamps[0] + 1, stamps[0] + 2]
    now[0] += 10.0
    assert int.from_bytes(_setpoint(m)[-12:-6], "little") == stamps[0] + 10 * sg.TIMESTAMP_UNITS_PER_S
    now[0] -= 3600.0  # the host clock steps back an hour: timestamps keep rising
    later = int.from_bytes(_setpoint(m)[-12:-6], "little")
    assert later == stamps[0] + 10 * sg.TIMESTAMP_UNITS_PER_S + 1
    rx, _ = _receiver()
    rx.parse_buffer(_setpoint(_sender(clock=lambda: now[0] + 7200.0)[0]))
    assert rx.signing.timestamp >= sg.timestamp_now(lambda: now[0] + 7200.0)  # a verified later stamp is adopted


def test_a_parser_reset_keeps_replay_protection():
    """The GCS parser starts a fresh pymavlink codec after a truncated datagram; the streams live in LinkSigning."""
    s = sg.LinkSigning(KEY)
    a, b = mav2.MAVLink(None, 1, 1), mav2.MAVLink(None, 1, 1)
    for m in (a, b):
        m.robust_parsing = True
        s.attach(m)
    pkt = _setpoint(_sender()[0])
    assert _kinds(a.parse_buffer(pkt)) == ["SET_ATTITUDE_TARGET"]
    assert _kinds(b.parse_buffer(pkt)) == [sg.REPLAY]


# ---------------------------------------------------------------- what may be logged


def test_loggable_packet_strips_the_signature_and_never_passes_setup_signing():
    m, _ = _sender()
    signed = _setpoint(m)
    clean = sg.loggable_packet(signed)
    assert len(clean) == len(signed) - sg.SIGNATURE_BLOCK_BYTES and not clean[2] & mav2.MAVLINK_IFLAG_SIGNED
    plain = mav2.MAVLink(None, 1, 1)
    a, b = plain.parse_buffer(clean)[0], plain.parse_buffer(signed)[0]
    assert a.get_type() == "SET_ATTITUDE_TARGET" and a.to_dict() == b.to_dict()
    m.setup_signing_send(1, 1, list(KEY), 123)
    assert sg.loggable_packet(m.file.packets[-1]) is None
    unsigned, _ = _sender(key=None)
    p = _setpoint(unsigned)
    assert sg.loggable_packet(p) == p


def test_tlog_holds_neither_the_key_nor_signatures(tmp_path):
    m, _ = _sender()
    path = tmp_path / "x.tlog"
    with TlogWriter(path, epoch_offset_s=1.7e9) as w:
        for i in range(20):
            w.write(_setpoint(m), i * 0.01)
        m.setup_signing_send(1, 1, list(KEY), 5)
        w.write(m.file.packets[-1], 0.5)
        assert w.packets == 20 and w.withheld == 1
    data = path.read_bytes()
    assert KEY not in data and KEY.hex().encode() not in data
    assert not any(p[-6:] in data for p in m.file.packets)  # no signature block was written
    conn = mavutil.mavlink_connection(str(path), dialect="common")
    got = []
    while (msg := conn.recv_match()) is not None:
        got.append(msg)
    assert len(got) == 20 and {x.get_type() for x in got} == {"SET_ATTITUDE_TARGET"}
    assert all(not x.get_header().incompat_flags & mav2.MAVLINK_IFLAG_SIGNED for x in got)
