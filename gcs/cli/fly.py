"""`gcs fly --config F`: fly a real PX4 or ArduPilot Copter vehicle in a NatNet (OptiTrack) arena.

Everything about the arena comes from the config: the MAVLink URL
(``mavlink.url``, any pymavlink connection string), the autopilot
(``mavlink.autopilot``, ``--autopilot`` overrides it; ``auto`` takes the one
the vehicle's HEARTBEAT names), the NatNet server address and ports, the
rigid-body names or ids, the mocap and NED axis mappings. Ctrl-C asks the
controller to land (a second Ctrl-C stops at once; the autopilot's own
link-loss failsafe then takes over).

Before anything is armed, a preflight waits for the vehicle, reads the
parameters of its autopilot's rule table (gcs/mission/preflight.py), prints
them beside the config's limits, and refuses with one sentence and exit code
3 when one rules the flight out; ``--skip-preflight`` flies anyway.
``--set-params`` writes the values that lift the refusals with an
unambiguous fix (ArduPilot: GUID_OPTIONS bit 3, ATC_ANGLE_BOOST 0, the GCS
system id), says each write, and judges again. A vehicle whose autopilot is
not the configured one (or changes) is refused, and an arming refusal is
printed with the autopilot's reasons.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time

from gcs.config import ConfigError, config_with, load_config
from gcs.io.vehicle import VehicleLink
from gcs.live.options import add_arguments as add_live_arguments, open_live

EXIT_PREFLIGHT_REFUSED = 3


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="gcs fly", description=__doc__.splitlines()[0])
    p.add_argument("--config", help="YAML config (default: configs/default.yaml)")
    p.add_argument("--throws", type=int, default=None, help="land after this many throws (default: config)")
    p.add_argument("--log", help="per-tick flight log (JSON lines); default runs/flight-<time>.jsonl")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--autopilot", choices=("auto", "px4", "ardupilot"), default=None,
                   help="the autopilot's dialect (default: mavlink.autopilot; auto = as the vehicle's HEARTBEAT says)")
    p.add_argument("--skip-preflight", action="store_true",
                   help="fly even when the autopilot's parameters rule the flight out (they are still read and shown)")
    add_live_arguments(p)
    p.add_argument("--set-params", action="store_true",
                   help="write the parameter values that lift the preflight's refusals where the fix is unambiguous "
                        "(each write is printed), then judge again")
    a = p.parse_args(argv)
    try:
        cfg = load_config(a.config)
        if a.autopilot is not None:
            cfg = config_with(cfg, mavlink__autopilot=a.autopilot)
    except ConfigError as exc:
        print(f"gcs fly: {exc}", file=sys.stderr)
        return 2
    if a.throws is not None and a.throws < 0:
        print("gcs fly: --throws must be >= 0", file=sys.stderr)
        return 2
    if a.duration is not None and not a.duration > 0:
        print("gcs fly: --duration must be > 0 s", file=sys.stderr)
        return 2
    live = open_live(cfg, a, "gcs fly")  # the server up (or refused) before anything is opened or armed
    from gcs.io.mavlink import MavlinkLink
    from gcs.io.signing import SigningKeyError, SigningMismatchError
    from gcs.log import FlightLogWriter, TlogWriter

    stamp = time.strftime("%Y%m%d-%H%M%S")
    os.makedirs(cfg.mavlink.tlog_dir, exist_ok=True)
    log_path = a.log or os.path.join(cfg.mavlink.tlog_dir, f"flight-{stamp}.jsonl")
    tlog_path = os.path.join(cfg.mavlink.tlog_dir, f"flight-{stamp}.tlog")
    try:
        link = MavlinkLink.from_config(cfg)  # a bad signing key is refused before any file is made
    except (OSError, SigningKeyError) as exc:
        print(f"gcs fly: cannot open the MAVLink link: {exc}", file=sys.stderr)
        return 2
    link.tlog = tlog = TlogWriter(tlog_path)
    print(f"gcs fly: MAVLink {cfg.mavlink.url} (autopilot: {cfg.mavlink.autopilot}), NatNet "
          f"{cfg.natnet.server_ip}:{cfg.natnet.command_port}, log {log_path}, tlog {tlog_path}", flush=True)
    try:
        passed = preflight(cfg, link, a.skip_preflight, a.set_params)
    except SigningMismatchError as exc:
        link.close()
        tlog.close()
        print(f"gcs fly: {exc}", file=sys.stderr)
        return 2
    if not passed:
        link.close()
        tlog.close()
        return EXIT_PREFLIGHT_REFUSED
    # Imported after the preflight: a refusal comes without loading the estimators and the planner.
    from gcs.io.natnet_client import NatNetClient, client_config_from
    from gcs.io.transport import UdpTransport
    from gcs.loop import FlightLoop, percentiles, run_realtime
    from gcs.mission.controller import Controller, Mode
    from gcs.planning import warm_up
    from gcs.planning.warm import warn_compiled_in_flight

    print(f"gcs fly: {warm_up()}", flush=True)  # compile the planner before anything arms, never in the loop
    try:
        natnet = NatNetClient(client_config_from(cfg.natnet), transport=UdpTransport((cfg.natnet.local_ip, 0)))
    except OSError as exc:
        link.close()
        tlog.close()
        print(f"gcs fly: cannot open the NatNet link: {exc}", file=sys.stderr)
        return 2
    flog = live.wrap(FlightLogWriter.from_config(log_path, cfg.log))
    controller = Controller(cfg, throws=a.throws)
    loop = FlightLoop(cfg, natnet, link, controller, flight_log=flog)
    interrupts = [0]

    def on_sigint(signum, frame):
        interrupts[0] += 1
        if interrupts[0] == 1:
            print("\ngcs fly: landing (Ctrl-C again to stop at once)", flush=True)
            controller.request_land()

    signal.signal(signal.SIGINT, on_sigint)
    last_mode = [None]
    said: dict[str, str | None] = {"vehicle mode": None, "arming": None, "autopilot": None}

    def say_once(what: str, text: str | None) -> None:
        """Print what the vehicle says when it changes (its mode, an arming refusal, its autopilot)."""
        if text is not None and text != said[what]:
            print(f"[{time.strftime('%H:%M:%S')}] {what}: {text}", flush=True)
        said[what] = text

    def on_tick(out):
        if out.mode is not last_mode[0]:
            print(f"[{time.strftime('%H:%M:%S')}] {out.mode.value}: {out.reason}", flush=True)
            last_mode[0] = out.mode
        if out.event:
            print(f"[{time.strftime('%H:%M:%S')}] {out.event}", flush=True)
        s = link.state
        if s.autopilot is not None:
            say_once("vehicle mode", s.mode_name or f"custom mode {s.custom_mode}, one {link.dialect.name} does "
                                                    f"not document: waiting for the setpoint mode")
        say_once("arming", link.arming_refusal())
        say_once("autopilot", link.autopilot_problem())

    problem: list[str | None] = [None]

    def should_stop() -> bool:
        problem[0] = link.signing_problem(time.monotonic())  # run_realtime's clock
        if problem[0] is None and not link.state.armed:  # on the ground a refused autopilot ends the run
            problem[0] = link.autopilot_problem()
        return interrupts[0] > 1 or controller.mode is Mode.DONE or problem[0] is not None

    try:
        run_realtime(loop, a.duration, should_stop, on_tick=on_tick)
    finally:
        flog.close()
        link.close()
        tlog.close()
        natnet.close()
    if problem[0] is not None:
        print(f"gcs fly: {problem[0]}", file=sys.stderr)
        return 2
    live.report("gcs fly")
    lat, rep = percentiles(loop.stats.latency_ms), percentiles(loop.stats.replan_ms)
    print(f"gcs fly: {loop.stats.ticks} ticks, {loop.stats.frames} frames ({loop.stats.answered_on_arrival} answered "
          f"on arrival, {loop.stats.off_rhythm} off the frame rhythm), latency p50 {lat['p50']} ms p99 {lat['p99']} ms, "
          f"replan p50 {rep['p50']} ms p99 {rep['p99']} ms; {controller.stats}")
    warn_compiled_in_flight("gcs fly")
    return 0


def preflight(cfg, link: VehicleLink, skip: bool, set_params: bool = False) -> bool:
    """Wait for the vehicle, read its autopilot's preflight parameters and print them beside the config's
    limits; with ``set_params`` write the unambiguous fixes of refusals and judge again. False when the
    flight is refused.

    Raises SigningMismatchError when signing is why the vehicle does not answer."""
    from gcs.io.mavlink import read_parameters, write_parameter
    from gcs.io.mavlink.autopilots import dialect_for
    from gcs.io.vehicle import AutopilotDialect
    from gcs.mission.preflight import check_parameters, fixes, refusal, rules_for, table

    pc = cfg.preflight
    arrived = read_parameters(link, (), link_wait_s=pc.link_wait_s)  # the vehicle's first heartbeat picks auto
    _raise_signing_problem(link)
    problem = link.autopilot_problem()
    if problem is not None:
        print(f"gcs fly: Refusing to arm: {problem}.", file=sys.stderr, flush=True)
        return False
    dialect = link.dialect
    if dialect is None:  # no heartbeat: the configured autopilot's rules, all unreported (auto: none known)
        configured = dialect_for(cfg.mavlink.autopilot)
        dialect = configured if isinstance(configured, AutopilotDialect) else None
    if not arrived.heartbeat:
        print(f"gcs fly: preflight: no HEARTBEAT from system {cfg.mavlink.target_system} within "
              f"{pc.link_wait_s:g} s", flush=True)
    if dialect is None:
        sentence = (f"refusing to arm: no vehicle answered, so its autopilot (mavlink.autopilot: "
                    f"{cfg.mavlink.autopilot}) and its parameters are unknown.")
        print(f"gcs fly: {sentence[0].upper()}{sentence[1:]}", file=sys.stderr, flush=True)
        return False
    rules = rules_for(dialect.key)

    def judge():
        print(f"gcs fly: preflight ({rules.autopilot}): reading {', '.join(rules.parameters)}", flush=True)
        got = read_parameters(link, rules.parameters, alternatives=rules.alternatives, link_wait_s=0.0,
                              timeout_s=pc.read_timeout_s, attempts=pc.read_attempts)  # the wait was above
        _raise_signing_problem(link)
        if got.heartbeat and got.missing:
            print(f"gcs fly: preflight: not reported after {got.attempts} request(s) of {pc.read_timeout_s:g} s: "
                  f"{', '.join(got.missing)}", flush=True)
        verdicts = check_parameters({name: p.value for name, p in got.values.items()}, cfg, rules)
        print(table(verdicts), flush=True)
        return got, verdicts

    got, verdicts = judge()
    if set_params and fixes(verdicts):
        for v in fixes(verdicts):
            p = got.values[v.name]
            done = write_parameter(link, v.name, v.fix, p.param_type, timeout_s=pc.read_timeout_s,
                                   attempts=pc.read_attempts)
            print(f"gcs fly: --set-params: {v.name} {p.value!r} -> {v.fix!r}: "
                  f"{'confirmed by the vehicle' if done is not None else 'NOT confirmed by the vehicle'}", flush=True)
        got, verdicts = judge()
    sentence = refusal(verdicts)
    if sentence is None:
        print("gcs fly: preflight passed", flush=True)
        return True
    if skip:
        print(f"gcs fly: --skip-preflight: flying although the preflight says: {sentence}", flush=True)
        return True
    hint = " (--skip-preflight flies anyway" + (", --set-params writes the fixes above)" if fixes(verdicts) else ")")
    print(f"gcs fly: {sentence[0].upper()}{sentence[1:]}{hint}", file=sys.stderr, flush=True)
    return False


def _raise_signing_problem(link: VehicleLink) -> None:
    """Raise SigningMismatchError when signing is why no heartbeat or parameter came."""
    problem = link.signing_problem(time.monotonic())  # read_parameters' clock
    if problem is not None:
        from gcs.io.signing import SigningMismatchError
        raise SigningMismatchError(problem)
