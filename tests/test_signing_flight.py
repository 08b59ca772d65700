"""Signing with the whole controller: a signed flight ignores spoofed packets in both directions, a key
mismatch is one clear error at connect, and `gcs sitl` with signing on at both ends flies and hits without
the key reaching any file it writes."""

from __future__ import annotations

import json
import os
import re
import secrets
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import yaml  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav2  # noqa: E402

from gcs.cli.main import main  # noqa: E402
from gcs.config import config_with  # noqa: E402
from gcs.io.mavlink import SIGNING_DIAGNOSIS_S  # noqa: E402
from gcs.mission.controller import Mode  # noqa: E402
from sim_bridge.config import default_sitl_config  # noqa: E402
from sim_bridge.vehicle_link import parse_address  # noqa: E402
from support.fly_process import arena_config, sent_commands  # noqa: E402
from support.lockstep_rig import Rig, hovering  # noqa: E402
from support.signing import KEY, PacketSink, write_key  # noqa: E402

OTHER_KEY = bytes(range(101, 133))



def _signed_cfg(tmp_path, gcs_key: bytes | None = KEY, sim_key: bytes | None = KEY):
    kw = {}
    if gcs_key is not None:
        kw["mavlink__signing_key_file"] = write_key(tmp_path / "gcs.key", gcs_key)
    if sim_key is not None:
        kw["sim__link__signing_key_file"] = write_key(tmp_path / "vehicle.key", sim_key)
    return config_with(default_sitl_config(), **kw)


def _spoof(rig, signed: bool) -> dict:
    """One second of hover with an unsigned spoofer on the network: zero-thrust full-roll setpoints to the
    vehicle and 'disarmed, manual' heartbeats from 'system 1' to the GCS, each sent after the real ones."""
    attacker = rig.net.endpoint(("127.0.0.1", 0))
    fake_gcs = mav2.MAVLink(PacketSink(), 255, 190)
    fake_vehicle = mav2.MAVLink(PacketSink(), 1, 1)
    gcs_address = parse_address(rig.cfg.sim.link.gcs_address)
    seen = dict(min_throttle=1.0, max_err_m=0.0, armed_seen_false=False, problems=set(), modes=set())
    hp = np.array(rig.cfg.arena.hover_point_m)
    for k in range(200):
        rig.run(0.005)
        fake_gcs.set_attitude_target_send(0, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], 6.0, 0.0, 0.0, 0.0)
        attacker.sendto(fake_gcs.file.packets[-1], rig.world.mavlink_address)
        if k % 20 == 0:
            fake_vehicle.heartbeat_send(mav2.MAV_TYPE_QUADROTOR, mav2.MAV_AUTOPILOT_PX4, 0, 0,
                                        mav2.MAV_STATE_STANDBY)
            attacker.sendto(fake_vehicle.file.packets[-1], gcs_address)
        rig.world.step_until(rig.t + 0.001)  # the vehicle reads what is waiting
        sp = rig.world.autopilot.setpoint
        seen["min_throttle"] = min(seen["min_throttle"], sp.throttle)
        seen["max_err_m"] = max(seen["max_err_m"], float(np.linalg.norm(rig.world.vehicle.position_m - hp)))
        seen["armed_seen_false"] |= not rig.link.poll(rig.t).armed
        seen["problems"].add(rig.link.signing_problem(rig.t))
        seen["modes"].add(rig.loop.controller.mode)
    attacker.close()
    return seen


def test_a_signed_flight_ignores_spoofs_in_both_directions(tmp_path):
    rig = Rig(cfg=_signed_cfg(tmp_path))
    try:
        hovering(rig)
        seen = _spoof(rig, signed=True)
        assert seen["min_throttle"] > 0.3  # the vehicle never took a spoofed zero-thrust setpoint
        assert seen["max_err_m"] < 0.02 and seen["modes"] == {Mode.HOVER}
        assert not seen["armed_seen_false"]  # the GCS never believed the spoofed 'disarmed' heartbeat
        assert seen["problems"] == {None}  # a spoofer beside a good vehicle is no key mismatch
        assert rig.world.link.signing.counters.rejected_unsigned == 200
        assert rig.link.signing.counters.rejected_unsigned == 10
        assert rig.link.state.counters.signature_rejected == 10
        assert rig.world.link.signing.counters.accepted_signed > 200  # the GCS's own packets, all signed
    finally:
        rig.close()


def test_without_signing_the_same_spoofs_take_hold(lockstep_rig):
    """The control: the identical spoof against an unsigned pair reaches both ends."""
    hovering(lockstep_rig)
    seen = _spoof(lockstep_rig, signed=False)
    assert seen["min_throttle"] == 0.0 and seen["armed_seen_false"]
    assert seen["modes"] != {Mode.HOVER}


@pytest.mark.parametrize("gcs_key, sim_key, needles", [
    (KEY, OTHER_KEY, ("does not share our key", "failed verification with the signing key from")),
    (KEY, None, ("sends unsigned packets", "signing is off at the vehicle")),
    (None, KEY, ("signs its packets and has answered none of our unsigned commands",
                 "mavlink.signing_key_file is empty")),
], ids=["other-key", "vehicle-unsigned", "gcs-unsigned"])
def test_a_key_mismatch_is_one_clear_error_at_connect(tmp_path, gcs_key, sim_key, needles):
    cfg_path = tmp_path / "c.yaml"
    data = {"mavlink": {}, "sim": {"link": {}}}
    if gcs_key is not None:
        data["mavlink"]["signing_key_file"] = write_key(tmp_path / "gcs.key", gcs_key)
    if sim_key is not None:
        data["sim"]["link"]["signing_key_file"] = write_key(tmp_path / "vehicle.key", sim_key)
    cfg_path.write_text(yaml.safe_dump(data))
    r = subprocess.run([sys.executable, "-m", "gcs.cli.main", "sitl", "--lockstep", "--config", str(cfg_path),
                        "--throws", "1", "--timeout", "30"], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 2, r.stdout[-2000:] + r.stderr[-2000:]
    # the warm-up's progress lines come whenever loading the kernels takes over a second (a cold cache, a
    # loaded machine): not part of what the mismatch says
    lines = [ln for ln in r.stderr.splitlines() if not ln.startswith("planner warm-up: ")]
    ours = [ln for ln in lines if not ln.startswith("sim_bridge.vehicle_link: signing: ")]
    assert len(ours) == 1 and ours[0].startswith("gcs sitl: MAVLink signing: the vehicle (system 1)"), r.stderr
    assert len(lines) <= 5  # the simulated vehicle's own log of what it refused stays short
    for n in needles:
        assert n in ours[0]
    seconds = float(re.search(r" in (\d+\.\d) s", ours[0]).group(1))
    assert SIGNING_DIAGNOSIS_S <= seconds < SIGNING_DIAGNOSIS_S + 0.1  # said as soon as it is sure
    assert KEY.hex() not in r.stderr + r.stdout and OTHER_KEY.hex() not in r.stderr + r.stdout
    assert "throw " not in r.stdout  # it never flew


def test_a_bad_key_file_stops_before_anything_is_written(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "short.key").write_text("abcd\n")
    cfg_path = tmp_path / "c.yaml"
    cfg_path.write_text(yaml.safe_dump({"mavlink": {"signing_key_file": str(tmp_path / "short.key")}}))
    assert main(["sitl", "--lockstep", "--config", str(cfg_path), "--throws", "1"]) == 2
    err = capsys.readouterr().err
    assert "must hold one key of 64 hexadecimal characters" in err and "holds 4 characters" in err
    assert not list(tmp_path.glob("runs/*.tlog"))


def _assert_no_key_in(tmp_path, extra_text: str = "") -> int:
    """Search every file written under tmp_path (but the key files) for the key, raw and as hex."""
    checked = 0
    for p in tmp_path.rglob("*"):
        if p.is_file() and not p.name.endswith(".key"):
            data = p.read_bytes()
            assert KEY not in data and KEY.hex().encode() not in data and KEY.hex().upper().encode() not in data, p
            checked += 1
    assert KEY.hex() not in extra_text
    return checked


def _assert_tlog_unsigned(tmp_path) -> None:
    tlogs = list((tmp_path / "runs").glob("*.tlog"))
    assert len(tlogs) == 1
    conn = mavutil.mavlink_connection(str(tlogs[0]), dialect="common")
    kinds, n = set(), 0
    while (m := conn.recv_match()) is not None:
        assert not m.get_header().incompat_flags & mav2.MAVLINK_IFLAG_SIGNED
        kinds.add((m.get_srcSystem(), m.get_type()))
        n += 1
    assert n > 1000 and {(1, "HEARTBEAT"), (255, "SET_ATTITUDE_TARGET"), (1, "STATUSTEXT")} <= kinds


def test_gcs_sitl_lockstep_signed_at_both_ends_flies_hits_and_keeps_the_key_out_of_its_files(tmp_path):
    cfg_path = tmp_path / "c.yaml"
    cfg_path.write_text(yaml.safe_dump({"mavlink": {"signing_key_file": write_key(tmp_path / "gcs.key")},
                                        "sim": {"link": {"signing_key_file": write_key(tmp_path / "v.key")}}}))
    out = tmp_path / "s.json"
    r = subprocess.run([sys.executable, "-m", "gcs.cli.main", "sitl", "--lockstep", "--config", str(cfg_path),
                        "--throws", "2", "--seed", "2", "--json", str(out), "--log", str(tmp_path / "f.jsonl")],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    s = json.loads(out.read_text())
    assert s["throws"] == 2 and s["hits"] >= 1, s["results"]
    sv, sg_ = s["signing"]["vehicle"], s["signing"]["gcs"]
    assert sv["accepted_signed"] > 1000 and sv["rejected"] == 0 and sv["accepted_unsigned"] == 0
    assert sg_["accepted_signed"] > 1000 and sg_["rejected"] == 0
    assert _assert_no_key_in(tmp_path, r.stdout + r.stderr) >= 3  # summary, flight log, tlog
    _assert_tlog_unsigned(tmp_path)


@pytest.mark.realtime
def test_gcs_sitl_realtime_signed_at_both_ends_flies_and_hits(tmp_path):
    """Over real UDP: sim-bridge in its own process with its key, gcs with its copy."""
    key = secrets.token_bytes(32)
    cfg_path = tmp_path / "c.yaml"
    cfg_path.write_text(yaml.safe_dump({"mavlink": {"signing_key_file": write_key(tmp_path / "gcs.key", key)},
                                        "sim": {"link": {"signing_key_file": write_key(tmp_path / "v.key", key)}}}))
    out = tmp_path / "s.json"
    r = subprocess.run([sys.executable, "-m", "gcs.cli.main", "sitl", "--config", str(cfg_path), "--throws", "2",
                        "--seed", "1", "--json", str(out), "--timeout", "90"],
                       capture_output=True, text=True, timeout=180, cwd=tmp_path)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    s = json.loads(out.read_text())
    assert s["mode"] == "realtime" and s["throws"] == 2 and s["hits"] >= 1, s["results"]
    assert s["signing"]["gcs"]["accepted_signed"] > 500 and s["signing"]["gcs"]["rejected"] == 0
    sim_log = open(s["sim_log"]).read()
    assert ", 0 rejected (" in sim_log and "signed packets accepted" in sim_log, sim_log
    for p in list(tmp_path.rglob("*")) + [Path(s["sim_log"])]:
        if p.is_file() and not p.name.endswith(".key"):
            assert key not in p.read_bytes() and key.hex().encode() not in p.read_bytes(), p
    tlogs = list((tmp_path / "runs").glob("*.tlog"))
    assert tlogs and tlogs[0].stat().st_size > 1000


@pytest.mark.parametrize("gcs_key, sim_key, needle", [
    (KEY, OTHER_KEY, "does not share our key"),
    (None, KEY, "has answered none of our unsigned commands or parameter requests"),
], ids=["other-key", "gcs-unsigned"])
def test_gcs_fly_against_a_sim_bridge_with_another_key_says_so_before_arming(tmp_path, gcs_key, sim_key, needle,
                                                                            sim_bridge):
    """Over real UDP, the preflight is where gcs fly first needs the vehicle: the mismatch is its one error."""
    kw = dict(preflight__link_wait_s=3.0)
    if gcs_key is not None:
        kw["mavlink__signing_key_file"] = write_key(tmp_path / "gcs.key", gcs_key)
    kw["sim__link__signing_key_file"] = write_key(tmp_path / "vehicle.key", sim_key)
    path, cfg = arena_config(tmp_path, **kw)
    sim_bridge(path)
    r = subprocess.run([sys.executable, "-m", "gcs.cli.main", "fly", "--config", str(path), "--duration", "20"],
                       capture_output=True, text=True, timeout=90)
    assert r.returncode == 2, r.stdout[-2000:] + r.stderr[-2000:]
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and err[0].startswith("gcs fly: MAVLink signing: the vehicle (system 1)"), r.stderr
    assert needle in err[0] and KEY.hex() not in r.stdout + r.stderr
    cmds = sent_commands(tmp_path / "runs")
    assert 400 not in cmds and 176 not in cmds  # nothing armed, no mode asked for
    _assert_no_key_in(tmp_path)
