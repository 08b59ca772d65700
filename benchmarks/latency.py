"""Benchmark: mocap frame to command, measured from outside the controller. Prints figures, asserts nothing.

    python benchmarks/latency.py [--rates 200 360] [--hover-s 15] [--peer-s 8] [--command-first on off]

The simulator runs in this process, in real time, over loopback UDP, with two
taps on its sockets: the time each NAT_FRAMEOFDATA's ``sendto`` returned, and
the kernel's receive timestamp (SO_TIMESTAMPNS) of each SET_ATTITUDE_TARGET
arriving at the vehicle's MAVLink socket, both on CLOCK_REALTIME. The
controller is ``gcs fly`` in its own process (ticking on mocap, as configured
by default), hovering; only frames sent once it has hovered for 2 s count.
It flies once per ``controller.command_first`` setting asked for (default:
on, the default, which answers a frame before the tick; and off, which sends
the tick's own command after the replan), in the same run.

Printed per mocap rate:

* outside: frame sendto -> arrival of the next SET_ATTITUDE_TARGET at the
  vehicle, p50/p99/max; and "unanswered": frames for which no command arrived
  before the next frame was sent (the controller was late or skipped it);
* inside: what ``gcs fly`` itself reports (kernel arrival stamp of the frame's
  datagram -> return of the command's sendto);
* the peer, measured the same way in the same run: an I/O floor that blocks
  on the NatNet socket, decodes each frame with the same codec and answers
  with a constant SET_ATTITUDE_TARGET (no estimation, no planning), and the
  ratio of the two medians.

Then where a hovering tick's time goes (lockstep, the collaborators of
``FlightLoop.tick`` timed in place), against a calibration loop, so figures
from machines of other speeds compare. On a shared machine run it with a real-time
priority (``chrt -f 20 python benchmarks/latency.py``): otherwise it measures
the scheduler's waits.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import socket
import struct
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np
import yaml

from gcs.config import config_to_mapping, config_with
from gcs.harness.part_times import PartTimes
from gcs.io.transport import UdpTransport, free_udp_port
from sim_bridge.config import SitlConfig, default_sitl_config

SET_ATTITUDE_TARGET = 82
FRAMEOFDATA = 7
HOVER_SETTLE_S = 2.0


def mavlink_msgid(data: bytes) -> int | None:
    if len(data) >= 10 and data[0] == 0xFD:
        return data[7] | (data[8] << 8) | (data[9] << 16)
    if len(data) >= 6 and data[0] == 0xFE:
        return data[5]
    return None


class SendTap:
    """The NatNet server's socket: records when each frame's sendto returned [ns, CLOCK_REALTIME]."""

    def __init__(self, inner: UdpTransport) -> None:
        self.inner = inner
        self.frames: list[tuple[int, int]] = []  # (t_ns, frame number)

    @property
    def address(self):
        return self.inner.address

    def sendto(self, data: bytes, addr) -> None:
        self.inner.sendto(data, addr)
        if len(data) >= 8 and data[0] == FRAMEOFDATA and data[1] == 0:
            self.frames.append((time.time_ns(), struct.unpack_from("<i", data, 4)[0]))

    def recvfrom(self):
        return self.inner.recvfrom()

    def close(self) -> None:
        self.inner.close()


class ArrivalTap:
    """The vehicle's MAVLink socket: records the kernel arrival stamp of each SET_ATTITUDE_TARGET."""

    def __init__(self, inner: UdpTransport) -> None:
        self.inner = inner
        self.commands: list[int] = []
        self.unstamped = 0

    @property
    def address(self):
        return self.inner.address

    def sendto(self, data: bytes, addr) -> None:
        self.inner.sendto(data, addr)

    def recvfrom(self):
        got = self.inner.recvfrom_timestamped()
        if got is None:
            return None
        data, addr, stamp = got
        if mavlink_msgid(data) == SET_ATTITUDE_TARGET:
            if stamp is None:
                self.unstamped += 1
                stamp = time.time_ns()
            self.commands.append(stamp)
        return data, addr

    def close(self) -> None:
        self.inner.close()


def bench_config(rate_hz: float, command_first: bool = True) -> SitlConfig:
    mocap_port, gcs_port = free_udp_port(), free_udp_port()
    return config_with(
        default_sitl_config(), controller__command_first=command_first,
        sim__mocap__rate_hz=rate_hz, sim__mocap__drop_probability=0.0, sim__mocap__invalid_probability=0.0,
        sim__mocap__command_port=mocap_port, natnet__command_port=mocap_port,
        sim__link__gcs_address=f"127.0.0.1:{gcs_port}", mavlink__url=f"udpin:127.0.0.1:{gcs_port}",
        mavlink__tlog_dir=tempfile.mkdtemp(prefix="gcs-latency-"))


def run_sim(cfg: SitlConfig, controller_cmd: list[str], duration_s: float, need_hover: bool) -> dict:
    """Run the world against `controller_cmd` (a process); return the taps' records and the controller's output."""
    from sim_bridge.vehicle_link import parse_address
    from sim_bridge.world import World

    sm, sl = cfg.sim.mocap, cfg.sim.link
    mocap = SendTap(UdpTransport((sm.server_ip, sm.command_port)))
    vehicle = ArrivalTap(UdpTransport(parse_address(sl.bind_address)))
    world = World(cfg, mavlink_transport=vehicle, mocap_transport=mocap, max_throws=0, results_file="")
    hover_point = np.asarray(cfg.arena.hover_point_m)
    hovering: list[tuple[int, bool]] = []
    proc = subprocess.Popen(controller_cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    next_sample = [0]

    def should_stop() -> bool:
        now = time.time_ns()
        if now >= next_sample[0]:  # every 10 ms: the taps, not this, carry the timing
            next_sample[0] = now + 10_000_000
            s, ap = world.vehicle, world.autopilot
            ok = (ap.armed and not s.on_floor and float(np.linalg.norm(s.position_m - hover_point)) < 0.3
                  and float(np.linalg.norm(s.velocity_mps)) < 0.3)
            hovering.append((now, ok))
        return proc.poll() is not None

    try:
        world.run_realtime(duration_s + 20.0, should_stop=should_stop)
    finally:
        if proc.poll() is None:
            proc.terminate()
        out = proc.communicate(timeout=20)[0]
        world.close()
        mocap.close()
        vehicle.close()
    return dict(frames=mocap.frames, commands=vehicle.commands, hovering=hovering if need_hover else None,
                output=out, unstamped=vehicle.unstamped)


def hover_windows(hovering: list[tuple[int, bool]]) -> list[tuple[int, int]]:
    """[start, end) intervals [ns] in which the vehicle had hovered for HOVER_SETTLE_S already."""
    out, since = [], None
    for t, ok in hovering:
        if ok and since is None:
            since = t
        elif not ok and since is not None:
            if t - since > HOVER_SETTLE_S * 1e9:
                out.append((since + int(HOVER_SETTLE_S * 1e9), t))
            since = None
    if since is not None and hovering and hovering[-1][0] - since > HOVER_SETTLE_S * 1e9:
        out.append((since + int(HOVER_SETTLE_S * 1e9), hovering[-1][0]))
    return out


def outside_figures(rec: dict, windows: list[tuple[int, int]] | None) -> dict:
    sends = np.array([t for t, _ in rec["frames"]], dtype=np.int64)
    cmds = np.sort(np.array(rec["commands"], dtype=np.int64))
    if len(sends) < 2 or len(cmds) == 0:
        return dict(n=0)
    idx = np.searchsorted(cmds, sends, side="right")  # first command after each frame's sendto
    keep = idx < len(cmds)
    keep[-1] = False  # the last frame has no "next frame" to compare with
    if windows is not None:
        inside = np.zeros(len(sends), dtype=bool)
        for a, b in windows:
            inside |= (sends >= a) & (sends < b)
        keep &= inside
    i = np.nonzero(keep)[0]
    if len(i) == 0:
        return dict(n=0)
    lat_ms = (cmds[idx[i]] - sends[i]) * 1e-6
    unanswered = int(np.sum(cmds[idx[i]] >= sends[i + 1]))
    return dict(n=int(len(i)), p50=float(np.percentile(lat_ms, 50)), p99=float(np.percentile(lat_ms, 99)),
                max=float(lat_ms.max()), unanswered=unanswered)


def gcs_fly_figures(output: str) -> dict:
    m = re.search(r"latency p50 ([0-9.]+|None) ms p99 ([0-9.]+|None) ms, replan p50 ([0-9.]+|None) ms p99 ([0-9.]+|None)", output)
    if not m:
        return {}
    vals = [None if v == "None" else float(v) for v in m.groups()]
    return dict(p50=vals[0], p99=vals[1], replan_p50=vals[2], replan_p99=vals[3])


def fmt(x) -> str:
    return "n/a" if x is None else f"{x:.3f}"


# ---------------------------------------------------------------- the I/O-floor peer


def floor_peer(natnet_port: int, gcs_port: int, duration_s: float) -> None:
    """Block on the NatNet socket; answer every frame with a constant SET_ATTITUDE_TARGET."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mav2

    from gcs.io import natnet as nn

    mav_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mav_sock.bind(("127.0.0.1", gcs_port))
    mav_sock.settimeout(10.0)
    vehicle = mav_sock.recvfrom(65535)[1]  # the first telemetry says where the vehicle is
    codec = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
    nat = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    nat.bind(("127.0.0.1", 0))
    server = ("127.0.0.1", natnet_port)
    nat.sendto(nn.encode(nn.ConnectRequest()), server)
    nat.settimeout(5.0)
    version = None
    while version is None:
        msg = nn.decode(nat.recv(65535))
        if isinstance(msg, nn.ServerInfo):
            version = msg.protocol_version
    t_end = time.monotonic() + duration_s
    last_keepalive = time.monotonic()
    while time.monotonic() < t_end:
        data = nat.recv(65535)
        if nn.peek_message_id(data) != nn.MessageId.FRAMEOFDATA:
            continue
        frame = nn.decode(data, version)
        msg = codec.set_attitude_target_encode(frame.frame_number & 0xFFFFFFFF, 1, 1, 128, [1.0, 0.0, 0.0, 0.0],
                                               0.0, 0.0, 0.0, 0.5)
        mav_sock.sendto(msg.pack(codec), vehicle)
        if time.monotonic() - last_keepalive > 1.0:
            nat.sendto(nn.encode(nn.KeepAlive()), server)
            last_keepalive = time.monotonic()


class _StampedEndpoint:
    """The link's transport, recording when each SET_ATTITUDE_TARGET's sendto returned (perf_counter)."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.sent_at: float | None = None

    @property
    def address(self):
        return self.inner.address

    def sendto(self, data: bytes, addr) -> None:
        self.inner.sendto(data, addr)
        if mavlink_msgid(data) == SET_ATTITUDE_TARGET:
            self.sent_at = time.perf_counter()

    def recvfrom(self):
        return self.inner.recvfrom()

    def recvfrom_timestamped(self):
        return self.inner.recvfrom_timestamped()

    def close(self) -> None:
        self.inner.close()


BEFORE_SEND = ("NatNet receive", "NatNet decode + handle", "pose conversion + bookkeeping", "vehicle estimator update",
               "ball estimator update", "state prediction", "ball prediction + tick input",
               "controller (hover law / replan)", "MAVLink encode + sendto")
AFTER_SEND = ("tlog write", "vehicle estimator note_command", "MAVLink poll", "heartbeat", "flight log write",
              "rest after the command")
FIRST = ("NatNet receive", "NatNet peek (the vehicle's body)", "answer: attitude + command law",
         "MAVLink encode + sendto")
"""With controller.command_first, what comes before the sendto; the rest of BEFORE_SEND follows it."""


def after_send(command_first: bool) -> tuple[str, ...]:
    return AFTER_SEND + (tuple(k for k in BEFORE_SEND if k not in FIRST) if command_first else ())


def tick_phases(n: int = 600, throws: int = 0, seed: int = 1, command_first: bool = True) -> dict[str, tuple[float, float]]:
    """Where a tick's time goes: the real FlightLoop.tick in lockstep with the simulator (in-memory
    network, virtual clock, flight log and tlog on as in ``gcs fly``), its collaborators timed in place.

    throws = 0: ``n`` hovering ticks (the linear hover law). throws > 0: the ticks spent in INTERCEPT
    over that many throws (the replan). Medians of (wall, thread CPU) [ms] per part; "to the sendto"
    is the tick's start to the return of the command's sendto (the critical path), "whole tick" all of it.
    """
    from gcs.harness.lockstep import MAVLINK_DOWN, LockstepFlight
    from gcs.mission.controller import Mode

    tmp = tempfile.mkdtemp(prefix="gcs-phases-")
    cfg = config_with(default_sitl_config(), controller__command_first=command_first, mavlink__tlog_dir=tmp)
    stamped: list[_StampedEndpoint] = []

    def stamp(name, transport):
        if name != MAVLINK_DOWN:
            return transport
        stamped.append(_StampedEndpoint(transport))
        return stamped[-1]

    flight = LockstepFlight(cfg, throws, seed, wrap=stamp, tlog_prefix="phases",
                            log_path=os.path.join(tmp, "flight.jsonl"))
    endpoint, world, loop, natnet, link = stamped[0], flight.world, flight.loop, flight.natnet, flight.link
    tlog, log = flight.tlog, flight.flight_log
    times = PartTimes()
    wall, cpu = times.wall, times.cpu
    parts = [("NatNet receive", natnet, "receive"), ("NatNet peek (the vehicle's body)", natnet, "peek"),
             ("NatNet decode + handle", natnet, "take"), ("answer: attitude + command law", loop, "_answer"),
             ("pose conversion + bookkeeping", loop, "_ingest"),
             ("vehicle estimator update", loop.vehicle, "update_pose"), ("ball estimator update", loop.ball, "update"),
             ("ball prediction + tick input", loop, "_tick_input"), ("state prediction", loop.vehicle, "state_at"),
             ("controller (hover law / replan)", loop.controller, "tick"),
             ("MAVLink encode + sendto", link, "send_attitude_target"), ("tlog write", tlog, "write"),
             ("vehicle estimator note_command", loop.vehicle, "note_command"), ("MAVLink poll", link, "poll"),
             ("heartbeat", link, "send_heartbeat"), ("flight log write", log, "write")]
    times.wrap(parts)
    rows: list[dict[str, tuple[float, float]]] = []
    settled = None
    while flight.t < 60.0 + 20.0 * throws:
        times.clear()
        endpoint.sent_at = None
        out = flight.tick()
        t, timing = flight.t, flight.last_tick
        w0, w1, cpu_s = timing.wall_start_s, timing.wall_start_s + timing.wall_s, timing.cpu_s
        if throws:
            take = out.mode is Mode.INTERCEPT
        else:
            hovering = out.mode is Mode.HOVER and "linear" in out.reason
            settled = (settled if settled is not None else t) if hovering else None
            take = settled is not None and t - settled > 2.0
        if throws and world.results.total >= throws:
            break
        if not take or endpoint.sent_at is None:
            continue
        row = {k: (wall.get(k, 0.0), cpu.get(k, 0.0)) for k, _, _ in parts}
        send_w = endpoint.sent_at - w0
        row["to the sendto"] = (send_w, math.nan)
        row["whole tick"] = (w1 - w0, cpu_s)
        row["rest after the command"] = (w1 - endpoint.sent_at - sum(
            row[k][0] for k in after_send(cfg.controller.command_first) if k in row and k != "tlog write"), math.nan)
        rows.append(row)
        if len(rows) >= n:
            break
    flight.close()
    if not rows:
        return {}
    out = {}
    for k in rows[0]:
        out[k] = (float(np.median([r[k][0] for r in rows])) * 1e3, float(np.median([r[k][1] for r in rows])) * 1e3)
    out["ticks measured"] = (float(len(rows)), math.nan)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[200.0, 360.0], help="mocap rates [Hz]")
    ap.add_argument("--hover-s", type=float, default=15.0, help="hover time measured per rate [s]")
    ap.add_argument("--peer-s", type=float, default=8.0, help="I/O-floor peer time per rate [s]")
    ap.add_argument("--peer", nargs=3, type=float, metavar=("NATNET_PORT", "GCS_PORT", "SECONDS"), help=argparse.SUPPRESS)
    ap.add_argument("--command-first", nargs="+", choices=("on", "off"), default=["on", "off"],
                    help="controller.command_first settings to fly (default: both)")
    ap.add_argument("--json", help="also write the figures here")
    ap.add_argument("--phase-throws", type=int, default=3, help="throws for the intercepting breakdown (0: none)")
    ap.add_argument("--phases-only", action="store_true", help="only the lockstep breakdown (no real-time runs)")
    a = ap.parse_args()
    if a.peer:
        floor_peer(int(a.peer[0]), int(a.peer[1]), a.peer[2])
        return
    if not a.phases_only:
        # Fill the on-disk kernel cache first: on a cold cache gcs fly's own warm-up takes ~40 s,
        # longer than the take-off budget below, and the first run would hover 0 s.
        from gcs.planning import warm_up
        print(f"benchmark: {warm_up()}", flush=True)
    results = []
    runs = [(rate, cf == "on") for rate in a.rates for cf in a.command_first]
    for rate, command_first in ([] if a.phases_only else runs):
        cfg = bench_config(rate, command_first)
        tmp = Path(cfg.mavlink.tlog_dir)
        cfg_path = tmp / "bench.yaml"
        cfg_path.write_text(yaml.safe_dump(config_to_mapping(cfg)))
        takeoff_s = 12.0
        fly = [sys.executable, "-m", "gcs.cli.main", "fly", "--config", str(cfg_path), "--throws", "0",
               "--duration", str(takeoff_s + a.hover_s), "--log", str(tmp / "flight.jsonl")]
        rec = run_sim(cfg, fly, takeoff_s + a.hover_s, need_hover=True)
        windows = hover_windows(rec["hovering"])
        ours = outside_figures(rec, windows)
        inside = gcs_fly_figures(rec["output"])
        cfg_peer = bench_config(rate)
        peer_cmd = [sys.executable, __file__, "--peer", str(cfg_peer.sim.mocap.command_port),
                    cfg_peer.mavlink.url.rsplit(":", 1)[1], str(a.peer_s)]
        peer = outside_figures(run_sim(cfg_peer, peer_cmd, a.peer_s, need_hover=False), None)
        hover_s = sum(b - c for c, b in windows) * 1e-9
        ratio = ours["p50"] / peer["p50"] if ours.get("n") and peer.get("n") else None
        print(f"mocap {rate:g} Hz, controller.command_first {'on' if command_first else 'off'}, gcs fly hovering "
              f"{hover_s:.1f} s ({ours.get('n', 0)} frames):")
        print(f"  outside (frame sendto -> SET_ATTITUDE_TARGET at the vehicle): p50 {fmt(ours.get('p50'))} ms, "
              f"p99 {fmt(ours.get('p99'))} ms, max {fmt(ours.get('max'))} ms; "
              f"unanswered before the next frame: {ours.get('unanswered', 'n/a')}")
        print(f"  inside (gcs fly: kernel arrival stamp -> command sendto): p50 {fmt(inside.get('p50'))} ms, "
              f"p99 {fmt(inside.get('p99'))} ms; replan p50 {fmt(inside.get('replan_p50'))} ms, "
              f"p99 {fmt(inside.get('replan_p99'))} ms")
        print(f"  I/O-floor peer (block, decode, answer; {peer.get('n', 0)} frames): p50 {fmt(peer.get('p50'))} ms, "
              f"p99 {fmt(peer.get('p99'))} ms; gcs / peer median ratio {fmt(ratio)}", flush=True)
        if not ours.get("n"):
            print("  (no hover measured; gcs fly said:)\n" + rec["output"][-2000:])
        results.append(dict(rate_hz=rate, command_first=command_first, hover_s=hover_s, outside=ours, inside=inside, peer=peer, ratio=ratio))
    calib = min(timeit.repeat("sum(range(1000))", number=2000, repeat=5)) / 2000 * 1e6
    phases = {}
    for label, throws in (("hovering", 0), ("intercepting", a.phase_throws)):
        if label == "intercepting" and not throws:
            continue
        ph = tick_phases(throws=throws)
        phases[label] = ph
        print(f"{label} tick, lockstep, command first, medians of wall / thread CPU time [ms] over "
              f"{ph.pop('ticks measured')[0]:.0f} "
              f"ticks (this machine: sum(range(1000)) takes {calib:.1f} us; load {os.getloadavg()[0]:.1f}):")
        for name, (w, c) in ph.items():
            if name in ("to the sendto", "whole tick"):
                print(f"  {name:40s} {w:6.3f}{'' if math.isnan(c) else f' / {c:6.3f}'}")
            else:
                print(f"  {name:40s} {w:6.3f}{'' if math.isnan(c) else f' / {c:6.3f}'}"
                      f"{'   (after the command)' if name in after_send(True) else ''}")
    off = tick_phases(command_first=False)
    phases["hovering, command first off"] = off
    print(f"hovering tick, lockstep, command first off: to the sendto {off['to the sendto'][0]:.3f} ms, "
          f"whole tick {off['whole tick'][0]:.3f} ms")
    if a.json:
        Path(a.json).write_text(json.dumps(dict(rates=results, tick_phases_ms=phases, calibration_us=calib,
                                                load=os.getloadavg()), indent=1))


if __name__ == "__main__":
    main()
