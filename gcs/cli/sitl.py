"""`gcs sitl`: fly N throws against the simulator, over loopback sockets or in lockstep.

Real time (default): starts ``sim-bridge`` as a separate process on free
loopback ports, connects to it over UDP (NatNet + MAVLink) exactly as
``gcs fly`` would, and flies until the simulator has reported N throws.
``--lockstep``: the same controller and simulator in one process on a
virtual clock over an in-memory network, as fast as the CPU allows.
Hits are counted by the simulator from true states, never by the controller.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from gcs.config import DEFAULT_CONFIG_PATH, ConfigError, config_to_mapping, config_with
from gcs.io.natnet_client import NatNetClient, client_config_from
from gcs.io.transport import MemoryNetwork, UdpTransport, free_udp_port
from gcs.loop import FlightLoop, percentiles, run_realtime
from gcs.mission.controller import Controller, Mode
from gcs.planning import warm_up
from sim_bridge.config import SitlConfig, load_sitl_config


HOVER_SETTLE_S = 1.0  # hover RMS counts samples once the linear hover law has held this long


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="YAML config (default: configs/default.yaml)")
    p.add_argument("--profile", help="a named profile: configs/NAME.yaml (instead of --config)")
    p.add_argument("--throws", type=int, default=5, help="number of throws to fly (default 5)")
    p.add_argument("--seed", type=int, default=None, help="thrower seed (default: config sim.thrower.seed)")
    p.add_argument("--json", dest="json_out", help="write the JSON summary here")
    p.add_argument("--plot", help="write a plot of the first attempted throw here (PNG; needs matplotlib)")
    p.add_argument("--log", help="write the per-tick flight log (JSON lines) here")
    p.add_argument("--lockstep", action="store_true", help="one process, virtual clock, as fast as possible")
    p.add_argument("--timeout", type=float, default=None,
                   help="give up after this many seconds of flight time (default: 30 + 15 per throw)")
    p.add_argument("--quiet", action="store_true", help="no per-throw lines")


def profile_path(name: str) -> Path:
    """configs/NAME.yaml (a named profile), with a clear error for a name that is not one."""
    path = DEFAULT_CONFIG_PATH.parent / f"{name}.yaml"
    if not path.is_file() or "/" in name or name.startswith("."):
        known = ", ".join(sorted(p.stem for p in DEFAULT_CONFIG_PATH.parent.glob("*.yaml")))
        raise SystemExit(f"gcs: no profile {name!r} (known: {known})")
    return path


def _check_args(a: argparse.Namespace) -> None:
    if a.throws < 1 or a.throws > 100000:
        raise SystemExit("gcs sitl: --throws must be between 1 and 100000")
    if a.seed is not None and not 0 <= a.seed < 2 ** 31:
        raise SystemExit("gcs sitl: --seed must be in [0, 2^31)")
    if a.timeout is not None and not (math.isfinite(a.timeout) and a.timeout > 0):
        raise SystemExit("gcs sitl: --timeout must be a positive number of seconds")




class _Campaign:
    """Collects the simulator's per-throw results, matches them with the controller's throw records."""

    def __init__(self, n: int, quiet: bool, controller: Controller, by_time: bool) -> None:
        self.n = n
        self.quiet = quiet
        self.controller = controller
        self.by_time = by_time  # lockstep: one clock, match by time; real time: two clocks, match by order
        self.results: list[dict] = []
        self.t0 = time.monotonic()
        # ticks that ran a step of an interception-time scan, and their peer: interception ticks without one;
        # "controller" is the controller's tick as the loop times it (wall), "loop" the whole loop tick
        # (lockstep only: wall and thread CPU time)
        self.ticks: dict[str, list[float]] = {k: [] for k in (
            "scan_controller", "scan_loop", "scan_loop_cpu", "intercept_controller", "intercept_loop",
            "intercept_loop_cpu")}

    def note_tick(self, out, controller_ms: float, loop_ms: float | None = None,
                  loop_cpu_ms: float | None = None) -> None:
        kind = "scan" if out.scan_step else ("intercept" if out.mode is Mode.INTERCEPT else None)
        if kind is None:
            return
        self.ticks[kind + "_controller"].append(controller_ms)
        if loop_ms is not None and loop_cpu_ms is not None:
            self.ticks[kind + "_loop"].append(loop_ms)
            self.ticks[kind + "_loop_cpu"].append(loop_cpu_ms)

    def records_per_throw(self) -> list[list]:
        """The controller's throw records that belong to each simulator throw."""
        recs = self.controller.throw_records
        out: list[list] = [[] for _ in self.results]
        if not self.by_time:
            for k, rec in enumerate(recs[:len(out)]):
                out[k].append(rec)
            return out
        rel = [r["release_time_s"] for r in self.results]
        for rec in recs:
            k = max((i for i, t in enumerate(rel) if t <= rec.detected_s), default=None)
            if k is not None:
                out[k].append(rec)
        return out

    @staticmethod
    def decision(recs: list) -> str:
        if not recs:
            return "not detected"
        return "accepted" if any(r.decision == "accepted" for r in recs) else recs[0].decision

    def add(self, r: dict) -> None:
        self.results.append(r)
        if not self.quiet:
            k = len(self.results)
            dec = self.decision(self.records_per_throw()[k - 1])
            hits = sum(x["hit"] for x in self.results)
            dist = f"closest {r['distance_m'] * 100:5.1f} cm"
            if r.get("entry_distance_m") is not None:
                dist += f" (entered {r['entry_distance_m'] * 100:.1f} cm)"
            print(f"throw {k:4d}/{self.n}: {'HIT ' if r['hit'] else 'miss'} {dist}  "
                  f"({dec}; drag {r['drag_per_m']:.3f} 1/m)   hits so far {hits}/{k}  "
                  f"[{time.monotonic() - self.t0:.0f} s]", flush=True)


def _stats(xs: list) -> dict:
    return dict(n=len(xs), **percentiles(xs, (50, 90, 99)), max=(max(xs) if xs else None))


def _summary(camp: _Campaign, loop: FlightLoop, cfg: SitlConfig, mode: str, seed: int, hover_err: list) -> dict:
    res = camp.results
    n = len(res)
    per = camp.records_per_throw()
    dec = [camp.decision(r) for r in per]
    attempted_idx = [i for i in range(n) if dec[i] == "accepted"]
    feasible_idx = [i for i in range(n) if any(x.feasible for x in per[i])]
    hits_att = sum(1 for i in attempted_idx if res[i]["hit"])
    dist = [r["distance_m"] for r in res]
    he = np.asarray(hover_err, dtype=float)
    recs = loop.controller.throw_records
    ends: dict = {}
    for rec in recs:
        ends[rec.ended or "(not ended)"] = ends.get(rec.ended or "(not ended)", 0) + 1
    return dict(
        mode=mode, seed=seed, throws=n,
        detected=sum(1 for d in dec if d != "not detected"), not_detected=dec.count("not detected"),
        feasible_at_detection=len(feasible_idx), attempted=len(attempted_idx),
        feasible_not_attempted=len(set(feasible_idx) - set(attempted_idx)),
        refused=dec.count("refused"), lost_during_scan=dec.count("lost"),
        extra_detections=sum(max(0, len(x) - 1) for x in per),
        attempted_fraction=(len(attempted_idx) / n) if n else None,
        hits=sum(r["hit"] for r in res), hits_among_attempted=hits_att,
        hit_rate_among_attempted=(hits_att / len(attempted_idx)) if attempted_idx else None,
        closest_approach_m=dict(values=dist, **percentiles(dist, (50, 90, 99))),
        closest_approach_attempted_m=percentiles([dist[i] for i in attempted_idx], (50, 90, 99)),
        entry_distance_m=percentiles([r["entry_distance_m"] for r in res if r.get("entry_distance_m") is not None],
                                     (50,)),
        detection_tick_ms=_stats(camp.ticks["scan_controller"]),
        intercept_tick_ms=_stats(camp.ticks["intercept_controller"]),
        detection_loop_tick_ms=_stats(camp.ticks["scan_loop"]), detection_loop_tick_cpu_ms=_stats(camp.ticks["scan_loop_cpu"]),
        intercept_loop_tick_ms=_stats(camp.ticks["intercept_loop"]),
        intercept_loop_tick_cpu_ms=_stats(camp.ticks["intercept_loop_cpu"]),
        tick_latency_ms=percentiles(loop.stats.latency_ms), replan_ms=percentiles(loop.stats.replan_ms),
        hover_rms_m=(float(np.sqrt(np.mean(he ** 2))) if he.size else None),
        hover_samples=int(he.size),
        hit_radius_m=cfg.sim.thrower.hit_radius_m,
        strategy=cfg.mission.strategy,
        thrower=config_to_mapping(cfg.sim.thrower),
        mocap=config_to_mapping(cfg.sim.mocap),
        decisions=dec,
        throw_ends=ends,
        results=res,
        throw_records=[dataclasses.asdict(r) for r in recs],
        loop=dict(ticks=loop.stats.ticks, frames=loop.stats.frames, late_ticks=loop.stats.late_ticks,
                  skipped_ticks=loop.stats.skipped_ticks, send_errors=loop.stats.send_errors,
                  rejected_vehicle_poses=loop.stats.rejected_vehicle_poses,
                  invalid_tracking=loop.stats.invalid_tracking),
        ball_estimator=dict(tracks=loop.ball.tracks, expired=loop.ball.expired, outliers=loop.ball.outliers),
        controller=loop.controller.stats,
        events=[dict(t=t, event=e) for t, e in loop.stats.events][:2000],
        transitions=[dict(t=t, source=a, target=b, reason=r) for t, a, b, r in loop.controller.transitions],
    )


def _open_flight_log(path: str | None):
    if not path:
        return None
    from gcs.log import FlightLogWriter
    return FlightLogWriter(path)


def run_lockstep(cfg: SitlConfig, throws: int, seed: int, timeout_s: float, log_path: str | None,
                 quiet: bool) -> dict:
    """Controller and simulator in one process on a virtual clock."""
    from gcs.io.mavlink import MavlinkLink
    from gcs.log import TlogWriter, new_log_path
    from sim_bridge.vehicle_link import parse_address
    from sim_bridge.world import World

    net = MemoryNetwork()
    world = World(cfg, network=net, max_throws=throws, seed=seed, results_file="")
    gcs_addr = parse_address(cfg.sim.link.gcs_address)
    tlog = TlogWriter(new_log_path(cfg.mavlink.tlog_dir, ".tlog", prefix="sitl-lockstep"))
    link = MavlinkLink.from_config(cfg, transport=net.endpoint(gcs_addr), tlog=tlog, owns_transport=True)
    natnet = NatNetClient(client_config_from(cfg.natnet, server_host=cfg.sim.mocap.server_ip,
                                             command_port=world.mocap_address[1]),
                          transport=net.endpoint(("127.0.0.1", 0)))
    flight_log = _open_flight_log(log_path)
    loop = FlightLoop(cfg, natnet, link, Controller(cfg, throws=throws), flight_log=flight_log)
    camp = _Campaign(throws, quiet, loop.controller, by_time=True)
    world.on_result = lambda r: camp.add(_result_dict(r))
    hover_err: list = []
    dt = 1.0 / cfg.controller.rate_hz
    t = 0.0
    hp = np.asarray(cfg.arena.hover_point_m)
    steady_since = None
    try:
        while t < timeout_s:
            t += dt
            world.step_until(t)
            w0, c0 = time.perf_counter(), time.thread_time()
            out = loop.tick(t)
            camp.note_tick(out, loop.stats.replan_ms[-1], (time.perf_counter() - w0) * 1e3,
                           (time.thread_time() - c0) * 1e3)
            steady = out.mode is Mode.HOVER and "linear" in out.reason and world.phase == "idle"
            steady_since = (steady_since if steady_since is not None else t) if steady else None
            if steady and t - steady_since >= HOVER_SETTLE_S:
                # steady hover error from true states: between throws, once the hover law has held for 1 s
                hover_err.append(float(np.linalg.norm(world.vehicle.position_m - hp)))
            if len(camp.results) >= throws:
                break
    finally:
        if flight_log is not None:
            flight_log.close()
        link.close()
        tlog.close()
        natnet.close()
        world.close()
    summary = _summary(camp, loop, cfg, "lockstep", seed, hover_err)
    summary["sim"] = dict(ball_occlusions=world.ball_occlusions, ball_invalid_bursts=world.ball_invalid_bursts,
                          mocap_frames=world.mocap_frames_captured, mocap_frames_dropped=world.mocap_frames_dropped)
    return summary


class _ResultsReader:
    """Reads the simulator's JSON-lines results file as it grows (the hits are the simulator's word)."""

    def __init__(self, path: str, camp: _Campaign) -> None:
        self.path, self.camp, self.seen = path, camp, 0

    def read(self) -> None:
        try:
            lines = Path(self.path).read_text().splitlines()
        except OSError:
            return
        for line in lines[self.seen:]:
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                break  # a line still being written
            self.seen += 1
            self.camp.add(rec)


def _result_dict(r) -> dict:
    d = dataclasses.asdict(r) if dataclasses.is_dataclass(r) else dict(r)
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}



def run_realtime_sitl(cfg: SitlConfig, config_path: str | None, throws: int, seed: int, timeout_s: float,
                      log_path: str | None, quiet: bool) -> dict:
    """Start sim-bridge in its own process on free loopback ports and fly against it over UDP."""
    from gcs.io.mavlink import MavlinkLink
    from gcs.log import TlogWriter, new_log_path

    mav_port = free_udp_port()
    mocap_port = free_udp_port()
    tmp = tempfile.mkdtemp(prefix="gcs-sitl-")
    results_path = os.path.join(tmp, "results.jsonl")
    cfg = config_with(cfg, sim__link__gcs_address=f"127.0.0.1:{mav_port}", sim__mocap__command_port=mocap_port,
                sim__thrower__seed=seed, natnet__command_port=mocap_port, natnet__server_ip="127.0.0.1",
                mavlink__url=f"udpin:127.0.0.1:{mav_port}", sim__link__results_file=results_path)
    sim_cfg_path = os.path.join(tmp, "sim.yaml")
    Path(sim_cfg_path).write_text(yaml.safe_dump(config_to_mapping(cfg)))
    cmd = [sys.executable, "-m", "sim_bridge", "--config", sim_cfg_path, "--throws", str(throws),
           "--duration", str(timeout_s + 10.0)]
    sim = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    link = natnet = tlog = None
    flight_log = _open_flight_log(log_path)
    camp: _Campaign | None = None
    try:
        tlog = TlogWriter(new_log_path(cfg.mavlink.tlog_dir, ".tlog", prefix="sitl"))
        link = MavlinkLink.from_config(cfg, tlog=tlog)
        natnet = NatNetClient(client_config_from(cfg.natnet), transport=UdpTransport(("127.0.0.1", 0)))
        loop = FlightLoop(cfg, natnet, link, Controller(cfg, throws=throws), flight_log=flight_log)
        camp = _Campaign(throws, quiet, loop.controller, by_time=False)
        reader = _ResultsReader(results_path, camp)
        last_check = [0.0]

        def should_stop() -> bool:
            now = time.monotonic()
            if now - last_check[0] < 0.2:
                return False
            last_check[0] = now
            reader.read()
            return len(camp.results) >= throws or sim.poll() is not None or loop.controller.mode is Mode.DONE

        run_realtime(loop, timeout_s, should_stop,
                     on_tick=lambda out: camp.note_tick(out, loop.stats.replan_ms[-1]))
        reader.read()
        summary = _summary(camp, loop, cfg, "realtime", seed, [])
        summary["sim_exit_code"] = sim.poll()
        return summary
    finally:
        if flight_log is not None:
            flight_log.close()
        if link is not None:
            link.close()
        if tlog is not None:
            tlog.close()
        if natnet is not None:
            natnet.close()
        if sim.poll() is None:
            sim.send_signal(signal.SIGINT)
            try:
                sim.wait(5.0)
            except subprocess.TimeoutExpired:
                sim.kill()
                sim.wait()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="gcs sitl", description=__doc__.splitlines()[0])
    add_arguments(p)
    a = p.parse_args(argv)
    _check_args(a)
    if a.profile and a.config:
        raise SystemExit("gcs sitl: --profile and --config are exclusive")
    try:
        cfg = load_sitl_config(profile_path(a.profile) if a.profile else a.config)
    except ConfigError as exc:
        print(f"gcs sitl: {exc}", file=sys.stderr)
        return 2
    seed = cfg.sim.thrower.seed if a.seed is None else a.seed
    timeout = a.timeout if a.timeout is not None else 30.0 + 15.0 * a.throws
    warm_up()  # planner kernels compiled (or loaded) before flying, never inside a tick
    t0 = time.monotonic()
    if a.lockstep:
        summary = run_lockstep(cfg, a.throws, seed, timeout, a.log, a.quiet)
    else:
        summary = run_realtime_sitl(cfg, a.config, a.throws, seed, timeout, a.log, a.quiet)
    summary["wall_time_s"] = time.monotonic() - t0
    _print_summary(summary)
    if a.json_out:
        write_json(Path(a.json_out), summary)
    if a.plot:
        if not a.log:
            print("gcs sitl: --plot needs --log to draw from; skipping the plot", file=sys.stderr)
        else:
            from gcs.cli.plot import plot_flight
            plot_flight(a.log, a.plot)
            print(f"plot written to {a.plot}")
    return 0 if summary["throws"] >= a.throws else 1


def write_json(path: Path, data: dict) -> None:
    """A summary as JSON (numpy numbers included), its folder made if needed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1, default=_json_default))


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _print_summary(s: dict) -> None:
    att = s["attempted"]
    rate = s["hit_rate_among_attempted"]
    dt = s["detection_tick_ms"]
    print(f"summary ({s['mode']}, seed {s['seed']}, {s['strategy']}): {s['throws']} throws, {s['detected']} detected, "
          f"{s['feasible_at_detection']} feasible at detection, {att} attempted "
          f"({100 * (s['attempted_fraction'] or 0):.0f}%), {s['hits']} hits; "
          f"hits among attempted {s['hits_among_attempted']}/{att}"
          + (f" = {100 * rate:.1f}%" if rate is not None else "")
          + f"; closest approach p50 {_fmt(s['closest_approach_attempted_m']['p50'], 100)} cm (attempted)"
          + f"; detection ticks (controller) p50/p99 {_fmt(dt['p50'])}/{_fmt(dt['p99'])} ms, interception ticks "
          + f"{_fmt(s['intercept_tick_ms']['p50'])}/{_fmt(s['intercept_tick_ms']['p99'])} ms"
          + f"; tick latency p50/p99 {_fmt(s['tick_latency_ms']['p50'])}/{_fmt(s['tick_latency_ms']['p99'])} ms"
          + f"; replan p50/p99 {_fmt(s['replan_ms']['p50'])}/{_fmt(s['replan_ms']['p99'])} ms"
          + (f"; hover RMS {_fmt(s['hover_rms_m'], 1000)} mm" if s.get("hover_rms_m") is not None else ""))


def _fmt(x, scale: float = 1.0) -> str:
    return "n/a" if x is None else f"{x * scale:.2f}"
