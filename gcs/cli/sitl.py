"""`gcs sitl`: fly N throws against the simulator, over loopback sockets or in lockstep.

Real time (default): starts ``sim-bridge`` as a separate process on free
loopback ports, connects to it over UDP (NatNet + MAVLink) exactly as
``gcs fly`` would, and flies until the simulator has reported N throws.
``--lockstep``: the same controller and simulator in one process on a
virtual clock over an in-memory network, as fast as the CPU allows.
Hits are counted by the simulator from true states, never by the controller.
Each throw is also checked for truth feasibility: from the true ball and
vehicle state TRUTH_REACTION_S after release (``sim_bridge.world``), does the
product's interception-time scan find a flyable plan within the full vehicle
limits and the planning volume (``gcs.harness.truth.TruthCheck``)? That separates
throws no controller could take from throws ours did not.
Memory does not grow with the number of throws: the summary aggregates every
throw and lists the latest ``gcs.harness.tally.RESULTS_KEPT`` of them.
The flights themselves are the harness's (``gcs.harness``): this module parses,
calls it and prints.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from pathlib import Path
from typing import Callable

from gcs.config import DEFAULT_CONFIG_PATH, ConfigError, config_with_settings
from gcs.harness import runner
from gcs.harness.bursts import describe as describe_bursts
from gcs.harness.charge import charge_from_arg
from gcs.harness.lockstep import run_lockstep
from gcs.harness.realtime import run_realtime_sitl
from gcs.io.signing import SigningKeyError, SigningMismatchError
from gcs.live.options import add_arguments as add_live_arguments, open_live
from gcs.planning import warm_up
from gcs.planning.warm import warn_compiled_in_flight
from sim_bridge.config import load_sitl_config


AUTOPILOTS = ("px4", "ardupilot")


def autopilot_settings(autopilot: str | None) -> tuple[str, ...]:
    """The settings that fly ``autopilot`` on both sides: the simulator's personality and the ground
    station's dialect (none: the config's own)."""
    if autopilot is None:
        return ()
    if autopilot not in AUTOPILOTS:
        raise ValueError(f"autopilot must be one of {AUTOPILOTS}, got {autopilot!r}")
    return (f"sim.autopilot.kind={autopilot}", f"mavlink.autopilot={autopilot}")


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
    p.add_argument("--autopilot", choices=AUTOPILOTS, default=None,
                   help="fly this autopilot on both sides: the simulator's personality (sim.autopilot.kind) and "
                        "the ground station's dialect (mavlink.autopilot); default: the config's")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="with --lockstep: override a config field (repeatable), e.g. --set mission.finish=arrive_hold")
    p.add_argument("--faults", metavar="PROFILE",
                   help="with --lockstep: inject the faults of this profile (configs/faults_*.yaml) and report "
                        "per fault whether its stated reaction was seen (no .tlog is written)")
    p.add_argument("--charge-compute", default="off", metavar="off|measured|FILE",
                   help="with --lockstep: charge each tick's compute time to the virtual clock, so its command "
                        "reaches the simulated vehicle that much later: measured (this machine's wall time, "
                        "not reproducible) or FILE, a recorded latency distribution (a JSON list of seconds, "
                        "sampled with the seed); default off")
    from gcs.cli.campaign import add_engine_arguments
    add_engine_arguments(p)  # with --lockstep: the runner's tasks (gcs.harness.runner)
    p.add_argument("--out", default="runs/sitl-tasks",
                   help="with --chunk, --engine ray or --resume: folder of the finished tasks (default runs/sitl-tasks)")
    add_live_arguments(p)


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
    if a.faults and not a.lockstep:
        raise SystemExit("gcs sitl: --faults needs --lockstep (faults are injected on the virtual clock)")
    if a.faults and (a.live or a.mcap):
        raise SystemExit("gcs sitl: --live and --mcap fly without --faults")
    if a.charge_compute != "off" and (not a.lockstep or a.faults):
        raise SystemExit("gcs sitl: --charge-compute needs --lockstep (and no --faults): it charges the virtual "
                         "clock")
    if _on_runner(a):
        if not a.lockstep:
            raise SystemExit("gcs sitl: --chunk, --engine ray and --resume need --lockstep")
        if a.log or a.plot or a.live or a.mcap or a.charge_compute != "off":
            raise SystemExit("gcs sitl: --log, --plot, --live, --mcap and --charge-compute fly one flight in this "
                             "process: leave out --chunk, --engine ray and --resume")


def _on_runner(a: argparse.Namespace) -> bool:
    """Fly as the runner's tasks (else one flight in this process, as without these flags)."""
    return a.engine == "ray" or a.chunk is not None or a.resume


def _run_tasks(a: argparse.Namespace, config_path: str | None, seed: int) -> dict | None:
    """The run as tasks of gcs.harness.runner; its merged summary (None: interrupted, said so)."""
    from gcs.cli.campaign import engine_options, interrupted, task_fn
    options = engine_options(a, "gcs sitl")
    spec = runner.RunSpec(Path(config_path or DEFAULT_CONFIG_PATH).stem, str(config_path or DEFAULT_CONFIG_PATH),
                          a.throws, seed, tuple(a.settings) + autopilot_settings(a.autopilot), a.faults or None,
                          a.timeout)
    try:
        return runner.run_campaign([spec], options, chunk_throws=a.chunk, store=runner.TaskStore(a.out),
                                   resume=a.resume, progress=True, fn=task_fn(options, a.quiet))[spec.name]
    except runner.Interrupted as exc:
        interrupted("gcs sitl", exc)
        return None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="gcs sitl", description=__doc__.splitlines()[0])
    add_arguments(p)
    a = p.parse_args(argv)
    _check_args(a)
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")  # e.g. the vehicle's rejections
    if a.profile and a.config:
        raise SystemExit("gcs sitl: --profile and --config are exclusive")
    profile = None
    try:
        config_path = str(profile_path(a.profile)) if a.profile else a.config
        if a.faults:
            from sim_bridge.faults import load_fault_profile, profile_config_path, resolve_profile
            a.faults = resolve_profile(a.faults)  # a shipped profile by name, from any folder
            profile = load_fault_profile(a.faults)
            named = profile_config_path(a.faults, profile)
            if config_path and named is not None:
                # said, not silent: the profile's stated reactions and times are for the flight config it names
                print(f"gcs sitl: warning: {config_path} replaces the flight config {named} that the fault profile "
                      f"{a.faults} names", file=sys.stderr)
            config_path = config_path or named
        cfg = load_sitl_config(config_path)
        if a.settings:
            if not a.lockstep:
                raise ConfigError("--set needs --lockstep (the real-time simulator reads the config file: put the "
                                  "setting there)")
            cfg = config_with_settings(cfg, a.settings)
        if a.autopilot:
            # the real-time simulator reads the config this process writes for it, so this holds there too
            cfg = config_with_settings(cfg, list(autopilot_settings(a.autopilot)))
    except ConfigError as exc:
        print(f"gcs sitl: {exc}", file=sys.stderr)
        return 2
    try:
        charge = charge_from_arg(a.charge_compute)
    except ValueError as exc:
        print(f"gcs sitl: {exc}", file=sys.stderr)
        return 2
    seed = cfg.sim.thrower.seed if a.seed is None else a.seed
    timeout = a.timeout if a.timeout is not None else 30.0 + 15.0 * a.throws
    live = open_live(cfg, a, "gcs sitl")  # the server up (or refused) before anything flies
    print(f"gcs sitl: {warm_up()}", flush=True)  # compile the planner before anything flies, never in the loop
    t0 = time.monotonic()
    show: Callable[[dict], None] = _print_summary
    try:
        if _on_runner(a):
            summary = _run_tasks(a, config_path, seed)
            if summary is None:
                return 130
            if profile is not None:
                from gcs.cli.fault_campaign import print_summary
                show = print_summary
        elif profile is not None:
            from gcs.cli.fault_campaign import print_summary
            from gcs.harness.faults import run_fault_campaign
            show = print_summary
            timeout = a.timeout if a.timeout is not None else 60.0 + 30.0 * a.throws
            summary = run_fault_campaign(cfg, profile, Path(a.faults).stem, a.throws, seed, timeout, a.log, a.quiet)
        elif a.lockstep:
            summary = run_lockstep(cfg, a.throws, seed, timeout, a.log, a.quiet, charge=charge, wrap_log=live.wrap)
        else:
            summary = run_realtime_sitl(cfg, a.throws, seed, timeout, a.log, a.quiet, wrap_log=live.wrap)
    except (SigningKeyError, SigningMismatchError) as exc:
        print(f"gcs sitl: {exc}", file=sys.stderr)
        return 2
    summary["wall_time_s"] = time.monotonic() - t0
    live.report("gcs sitl")
    show(summary)
    warn_compiled_in_flight("gcs sitl")
    if a.json_out:
        write_json(Path(a.json_out), summary)
    if profile is not None:
        return 0 if summary["throws"] >= a.throws and not summary["crashes"]["software"] else 1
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
    path.write_text(json.dumps(data, indent=1, default=runner.json_default))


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
          + f"; frame {_LATENCY_FROM.get(s['tick_latency_ms'].get('clock'), 'read')} to command sendto p50/p99 "
            f"{_fmt(s['tick_latency_ms']['p50'])}/{_fmt(s['tick_latency_ms']['p99'])} ms"
          + f" ({s['loop']['answered_on_arrival']} of {s['loop']['frames']} frames answered on arrival, "
            f"{s['loop']['off_rhythm']} off the frame rhythm, {s['loop']['frames_coalesced']} shared a tick)"
          + f"; replan p50/p99 {_fmt(s['replan_ms']['p50'])}/{_fmt(s['replan_ms']['p99'])} ms"
          + (f"; hover RMS {_fmt(s['hover_rms_m'], 1000)} mm" if s.get("hover_rms_m") is not None else ""))
    if "truth_feasible" in s:
        tf = s["truth_feasible"]
        print(f"truth ({s['truth_reaction_s']:.2f} s after release, true states, full limits): {tf} of "
              f"{s['throws']} throws feasible"
              + (f" ({s['truth_unknown']} unknown)" if s.get("truth_unknown") else "")
              + f"; hits among them {s['hits_among_truth_feasible']}/{tf}; not attempted "
              f"{s['truth_feasible_not_attempted']} (refused at the first look {s['truth_feasible_refused_first_look']}, "
              f"of them never judged again {s['truth_feasible_lost_to_first_look']})")
    if s.get("bursts") is not None:
        print("\n".join(describe_bursts(s["bursts"])))
    if "compute_charge" in s:
        c = s["compute_charge"]
        ms = c["charged_ms"]
        print(f"compute charged ({c['mode']}{', ' + c['source'] if c['source'] else ''}): {c['ticks']} ticks, "
              f"p50/p99/max {_fmt(ms['p50'])}/{_fmt(ms['p99'])}/{_fmt(ms['max'])} ms; {c['ticks_late']} ticks "
              f"began late behind a busy one")
    b = s["body_rates"]
    print(f"body rates while intercepting (limit {b['omega_max_radps']:.1f} rad/s, {b['intercept_ticks']} ticks): "
          f"plan over the limit {100 * b['planned_over_fraction']:.1f}% (worst {b['planned_max_radps']:.2f}), "
          f"command over it {100 * b['commanded_over_fraction']:.1f}% (worst {b['commanded_max_radps']:.2f}); "
          f"best effort {100 * b['best_effort_fraction']:.1f}%; on an arrival (mission.finish) "
          f"{100 * b['arrival_fraction']:.1f}%")


_LATENCY_FROM = {"kernel arrival": "arrival (kernel timestamp)", "read": "read"}


def _fmt(x, scale: float = 1.0) -> str:
    return "n/a" if x is None else f"{x * scale:.2f}"
