"""``sim-bridge``: the simulated vehicle and arena on loopback, in real time.

    sim-bridge [--config F] [--duration S] [--throws N]

Prints where it listens, runs until Ctrl-C (SIGINT/SIGTERM) or the duration
limit, then closes its sockets and prints a summary of the throws.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys

from gcs.config import ConfigError
from sim_bridge.config import load_sitl_config


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sim-bridge", description="Simulated quadrocopter (PX4 or ArduPilot Copter), NatNet mocap and ball thrower")
    ap.add_argument("--config", default=None, help="YAML config (default: configs/default.yaml)")
    ap.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: run until Ctrl-C)")
    ap.add_argument("--throws", type=int, default=None,
                    help="automatic throws before stopping to throw (default: unlimited; 0 = none)")
    args = ap.parse_args(argv)
    try:
        cfg = load_sitl_config(args.config)
    except ConfigError as exc:
        print(f"sim-bridge: {exc}", file=sys.stderr)
        return 2
    if args.duration is not None and not args.duration > 0:
        print("sim-bridge: --duration must be > 0 s", file=sys.stderr)
        return 2
    if args.throws is not None and args.throws < 0:
        print("sim-bridge: --throws must be >= 0", file=sys.stderr)
        return 2

    from sim_bridge.world import World  # after argument errors, so --help stays fast

    logging.basicConfig(level=logging.WARNING, format="sim-bridge: %(message)s")  # signing rejections

    from gcs.io.signing import SigningKeyError

    try:
        world = World(cfg, max_throws=args.throws)
    except OSError as exc:
        print(f"sim-bridge: cannot bind: {exc}", file=sys.stderr)
        return 1
    except SigningKeyError as exc:
        print(f"sim-bridge: {exc}", file=sys.stderr)
        return 2

    stop = {"flag": False}

    def on_signal(signum, frame):  # noqa: ARG001
        stop["flag"] = True

    old_int = signal.signal(signal.SIGINT, on_signal)
    old_term = signal.signal(signal.SIGTERM, on_signal)
    try:
        mh, mp = world.mavlink_address
        nh, np_ = world.mocap_address
        gh, gp = world.link.peer
        print(f"sim-bridge: MAVLink 2 from {mh}:{mp} to {gh}:{gp} (system {cfg.sim.link.system_id})", flush=True)
        group = world.mocap.data_address
        print(f"sim-bridge: NatNet {cfg.sim.mocap.natnet_version[0]}.{cfg.sim.mocap.natnet_version[1]} "
              f"server on {nh}:{np_} at {cfg.sim.mocap.rate_hz:g} Hz"
              + (f", multicast to {group[0]}:{group[1]}" if group else ", unicast"), flush=True)
        world.on_result = lambda r: print(f"sim-bridge: {r.text}", flush=True)
        world.run_realtime(args.duration, should_stop=lambda: stop["flag"])
    finally:
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)
        world.close()
    print(f"sim-bridge: stopped at t={world.t_s:.1f} s; {world.results.total} throws, {world.hits} hits", flush=True)
    if world.link.signing is not None:
        c = world.link.signing.counters
        print(f"sim-bridge: signing: {c.accepted_signed} signed packets accepted, {c.accepted_unsigned} unsigned "
              f"allowlisted, {c.rejected} rejected (unsigned {c.rejected_unsigned}, bad signature "
              f"{c.rejected_bad_signature}, replay {c.rejected_replay}, old timestamp {c.rejected_old_timestamp}, "
              f"too many streams {c.rejected_too_many_streams})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
