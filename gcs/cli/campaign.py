"""`gcs campaign`: lockstep SITL over every named profile in configs/, one summary table.

Each profile is a YAML file in ``configs/`` (an arena behaviour or a mocap
rate, the hard throw envelope); each run is exactly ``gcs sitl --lockstep
--profile NAME --throws N --seed S``. The runs are tasks of ``gcs.harness.runner``: on
a process pool over every core by default (``--workers``, ``--engine ray --address``),
one flight per run unless ``--chunk K`` splits each run into flights of K throws
(chunk i seeded from (seed, i)); the JSON results are the same for any engine and
worker count. Each finished task is kept in ``--out``/tasks; ``--resume`` reads those
instead of flying them again (after a Ctrl-C).
``--strategies`` adds the four interception-time strategies on ``sim_hard``
(its ``middle`` run is the profile's own). ``--bursts`` adds the burst profiles
(BURST_PROFILES: several balls a throw, each ball a throw of the count; also by
name with ``--only``), whose per-ball and per-burst figures are a second table.
Hits are the simulator's. Prints a Markdown table (docs/results.md's) and writes
one JSON summary per run plus ``campaign.json`` to ``--out``. The campaign
targets (HIT_TARGET: 99 % of attempted, 97 % on the hard profiles; BURST_TARGET:
every ball hit in 95 % of the bursts truth feasible as one chain) are
printed next to the figures; the command reports them and never fails on them.
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

from gcs.cli.sitl import AUTOPILOTS, autopilot_settings, profile_path, write_json
from gcs.config import ConfigError, config_with, config_with_settings
from gcs.harness import runner
from gcs.harness.bursts import describe as describe_bursts
from gcs.harness.lockstep import run_lockstep
from gcs.mission.timing import STRATEGIES
from sim_bridge.config import load_sitl_config

#: profile -> throws per run (>= 100 seeded throws per profile, 200 on the hard ones)
PROFILES: dict[str, int] = {
    "default": 100,
    "arena_untracked_after_landing": 100,
    "arena_hand_visible": 100,
    "arena_appears_mid_flight": 100,
    "arena_occlusions": 100,
    "mocap_100hz": 100,
    "mocap_240hz": 100,
    "mocap_360hz": 100,
    "sim_hard": 200,
    "arena_markers_hard": 200,
}
#: burst profile -> balls per run (200 pairs); not in the default set, whose figures are single balls: --bursts
BURST_PROFILES: dict[str, int] = {
    "bursts": 400,
}
HIT_TARGET = {"sim_hard": 0.97, "arena_markers_hard": 0.97}  # hits among attempted; 0.99 elsewhere
BURST_TARGET = {"bursts": 0.95}  # bursts with every ball hit, among those truth feasible as one chain
DETECTION_TICK_TARGET_MS = 2.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--only", help="comma-separated profile names (default: all of " + ", ".join(PROFILES) + ")")
    p.add_argument("--throws", type=int, default=None, help="throws per run instead of the profile's count")
    p.add_argument("--seed", type=int, default=1, help="thrower seed of every run (default 1)")
    p.add_argument("--strategies", action="store_true",
                   help="also run sim_hard with each interception-time strategy (the table in docs/results.md)")
    p.add_argument("--bursts", action="store_true",
                   help="also run the burst profiles (" + ", ".join(BURST_PROFILES) + "): several balls a throw, "
                        "per-ball and per-burst figures")
    p.add_argument("--out", default="runs/campaign", help="folder for the JSON summaries (default runs/campaign)")
    p.add_argument("--quiet", action="store_true", help="no per-throw lines")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override a config field in every run (repeatable), e.g. --set mission.finish=arrive_hold")
    p.add_argument("--autopilot", choices=AUTOPILOTS, default=None,
                   help="fly every run with this autopilot on both sides (sim.autopilot.kind and mavlink.autopilot; "
                        "default: each profile's, PX4)")
    add_engine_arguments(p)


def add_engine_arguments(p: argparse.ArgumentParser, resume: bool = True) -> None:
    """--engine, --workers, --address, --chunk (and --resume): how a campaign's tasks are run."""
    p.add_argument("--engine", choices=runner.ENGINES, default="local",
                   help="local: this machine (a process pool); ray: a Ray cluster (the [cluster] extra)")
    p.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: every core; 1: in this process, one task after another)")
    p.add_argument("--address", default=None, help="with --engine ray: the cluster to join (default: a local one)")
    p.add_argument("--chunk", type=int, default=None, metavar="K",
                   help="fly each run as flights of K consecutive throws, each from take-off, chunk i seeded from "
                        "(seed, i), chunk 0 with the seed itself (default: one flight per run)")
    if resume:
        p.add_argument("--resume", action="store_true",
                       help="read the tasks already kept in --out/tasks instead of flying them again")


def engine_options(a: argparse.Namespace, prog: str) -> runner.EngineOptions:
    """The engine options of parsed --engine/--workers/--address/--chunk, checked."""
    if a.workers is not None and a.workers < 1:
        raise SystemExit(f"{prog}: --workers must be at least 1")
    if a.chunk is not None and a.chunk < 1:
        raise SystemExit(f"{prog}: --chunk must be at least 1")
    if a.address and a.engine != "ray":
        raise SystemExit(f"{prog}: --address joins a Ray cluster: it needs --engine ray")
    return runner.EngineOptions(a.engine, a.workers, a.address)


def task_fn(options: runner.EngineOptions, quiet: bool):
    """run_task with per-throw lines only where they cannot interleave: one local worker, in this process."""
    serial = options.engine == "local" and options.workers == 1
    return functools.partial(runner.run_task, quiet=quiet or not serial)


def interrupted(prog: str, exc: runner.Interrupted) -> int:
    """Ctrl-C: what was kept and the command that goes on from there."""
    kept = f"kept in {exc.store.folder}" if exc.store is not None else "not kept (no --out)"
    print(f"\n{prog}: {exc}; the finished tasks are {kept}. Resume with:\n  {runner.resume_hint(sys.argv[1:])}",
          file=sys.stderr)
    return 130


def plan_runs(only: str | None, strategies: bool, bursts: bool = False) -> list[tuple[str, str | None]]:
    """(profile, strategy override or None) in the order they run."""
    names = list(PROFILES) if not only else [n.strip() for n in only.split(",") if n.strip()]
    if bursts:
        names += [n for n in BURST_PROFILES if n not in names]
    for n in names:
        profile_path(n)  # a clear error for an unknown name, before anything runs
    runs: list[tuple[str, str | None]] = [(n, None) for n in names]
    if strategies:
        runs += [("sim_hard", s) for s in STRATEGIES if s != "middle"]
    return runs


def throws_of(profile: str) -> int:
    """A profile's throws per run (balls, for a burst profile); 100 for a profile not listed."""
    return PROFILES.get(profile, BURST_PROFILES.get(profile, 100))


def run_one(profile: str, strategy: str | None, throws: int, seed: int, quiet: bool,
            settings: tuple[str, ...] = ()) -> dict:
    """One lockstep run of a profile (optionally with another strategy, and ``--set`` settings); the
    sitl JSON summary."""
    cfg = config_with_settings(load_sitl_config(profile_path(profile)), settings)
    if strategy is not None:
        cfg = config_with(cfg, mission__strategy=strategy)
    t0 = time.monotonic()
    s = run_lockstep(cfg, throws, seed, 30.0 + 15.0 * throws, None, quiet)
    s["wall_time_s"] = time.monotonic() - t0
    s["profile"] = profile
    return s


def row(s: dict) -> dict:
    """The campaign table's figures for one run summary."""
    rate = s["hit_rate_among_attempted"]
    target = HIT_TARGET.get(s["profile"], 0.99)
    dt = s["detection_tick_ms"]
    return dict(profile=s["profile"], strategy=s["strategy"], throws=s["throws"], detected=s["detected"],
                truth_feasible=s.get("truth_feasible"), hits_among_truth_feasible=s.get("hits_among_truth_feasible"),
                truth_feasible_not_attempted=s.get("truth_feasible_not_attempted"),
                truth_feasible_refused_first_look=s.get("truth_feasible_refused_first_look"),
                feasible_at_detection=s["feasible_at_detection"], attempted=s["attempted"],
                feasible_not_attempted=s["feasible_not_attempted"], hits_among_attempted=s["hits_among_attempted"],
                hit_rate_among_attempted=rate, hit_target=target,
                hit_target_met=rate is not None and rate >= target,
                closest_approach_median_m=s["closest_approach_attempted_m"]["p50"],
                detection_tick_p50_ms=dt["p50"], detection_tick_p99_ms=dt["p99"],
                intercept_tick_p50_ms=s["intercept_tick_ms"]["p50"], intercept_tick_p99_ms=s["intercept_tick_ms"]["p99"],
                detection_loop_tick_cpu_p99_ms=s["detection_loop_tick_cpu_ms"]["p99"],
                intercept_loop_tick_cpu_p99_ms=s["intercept_loop_tick_cpu_ms"]["p99"],
                wall_time_s=s.get("wall_time_s"), **burst_row(s))


def burst_row(s: dict) -> dict:
    """The per-ball and per-burst figures of a run that threw bursts (``bursts``: None otherwise),
    with the burst target: every ball hit among the bursts truth feasible as one chain."""
    f = s.get("bursts")
    if f is None:
        return dict(bursts=None)
    target = BURST_TARGET.get(s["profile"], BURST_TARGET["bursts"])
    n, k = f["bursts_chain_truth_feasible"], f["bursts_all_hit_among_chain_truth_feasible"]
    return dict(bursts=f, burst_target=target, burst_target_met=bool(n) and k / n >= target)


def table(rows: list[dict]) -> str:
    """Markdown: one line per run."""
    head = ("| profile | strategy | throws | detected | truth feasible (hits / not attempted) | feasible at detection "
            "| attempted | hits among attempted "
            "| median closest approach | detection ticks p50 / p99 | interception ticks p50 / p99 |\n"
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n")
    lines = []
    for r in rows:
        rate = r["hit_rate_among_attempted"]
        ca = r["closest_approach_median_m"]
        lines.append(
            f"| {r['profile']} | {r['strategy']} | {r['throws']} | {r['detected']} | {_truth(r)} "
            f"| {r['feasible_at_detection']} "
            f"| {r['attempted']} | {r['hits_among_attempted']}/{r['attempted']}"
            + (f" = {100 * rate:.1f}%" if rate is not None else "")
            + f" | {'n/a' if ca is None else f'{100 * ca:.1f} cm'} "
            f"| {_ms(r['detection_tick_p50_ms'])} / {_ms(r['detection_tick_p99_ms'])} ms "
            f"| {_ms(r['intercept_tick_p50_ms'])} / {_ms(r['intercept_tick_p99_ms'])} ms |")
    return head + "\n".join(lines)


def burst_table(rows: list[dict]) -> str:
    """Markdown: one line per run that threw bursts (empty without one)."""
    rows = [r for r in rows if r.get("bursts") is not None]
    if not rows:
        return ""
    n = max(r["bursts"]["balls_per_burst"] for r in rows)
    balls = " | ".join(f"ball {i + 1}: hit / detected / truth feasible alone" for i in range(n))
    head = ("| profile | strategy | balls | balls hit | complete bursts | every ball hit | every ball hit, among "
            "the bursts truth feasible as a chain | every ball hit, among those with every ball truth feasible alone "
            f"| {balls} |\n| --- | --- | --- | --- | --- | --- | --- | --- | " + " | ".join("---" for _ in range(n))
            + " |\n")
    lines = []
    for r in rows:
        f = r["bursts"]
        balls = [f"{c['hits']}/{c['thrown']} / {c['detected']} / {c['truth_feasible']}" for c in f["per_ball"]]
        balls += [""] * (n - len(balls))
        lines.append(f"| {r['profile']} | {r['strategy']} | {f['balls']} | {f['balls_hit']} | {f['complete_bursts']} "
                     f"| {_frac(f['bursts_all_hit'], f['complete_bursts'])} "
                     f"| {_frac(f['bursts_all_hit_among_chain_truth_feasible'], f['bursts_chain_truth_feasible'])} "
                     f"| {_frac(f['bursts_all_hit_among_all_truth_feasible'], f['bursts_all_truth_feasible'])} "
                     f"| " + " | ".join(balls) + " |")
    return head + "\n".join(lines)


def _frac(k: int, n: int) -> str:
    return f"{k}/{n}" + (f" = {100 * k / n:.1f}%" if n else "")


def _truth(r: dict) -> str:
    """Truth-feasible throws, with the hits and the not attempted among them."""
    if r.get("truth_feasible") is None:
        return "n/a"
    return f"{r['truth_feasible']} ({r['hits_among_truth_feasible']} / {r['truth_feasible_not_attempted']})"


def _ms(x) -> str:
    return "n/a" if x is None else f"{x:.2f}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="gcs campaign", description=__doc__.splitlines()[0])
    add_arguments(p)
    a = p.parse_args(argv)
    if a.throws is not None and not 1 <= a.throws <= 100000:
        raise SystemExit("gcs campaign: --throws must be between 1 and 100000")
    if not 0 <= a.seed < 2 ** 31:
        raise SystemExit("gcs campaign: --seed must be in [0, 2^31)")
    runs = plan_runs(a.only, a.strategies, a.bursts)
    options = engine_options(a, "gcs campaign")
    out = Path(a.out)
    specs, profile_of = [], {}
    for profile, strategy in runs:
        n = a.throws if a.throws is not None else throws_of(profile)
        name = profile + (f"-{strategy}" if strategy else "")
        settings = (tuple(a.settings) + autopilot_settings(a.autopilot)
                    + ((f"mission.strategy={strategy}",) if strategy else ()))
        try:
            config_with_settings(load_sitl_config(profile_path(profile)), settings)  # a bad --set before any flight
        except ConfigError as exc:
            print(f"gcs campaign: {profile}: {exc}", file=sys.stderr)
            return 2
        specs.append(runner.RunSpec(name, str(profile_path(profile)), n, a.seed, settings))
        profile_of[name] = profile
        print(f"== {name}: {n} throws, seed {a.seed}", flush=True)
    bar = runner.Progress(sum(r.throws for r in specs), len(runner.plan_tasks(specs, a.chunk)))

    def finished(run: runner.RunSpec, s: dict) -> None:
        s["profile"] = profile_of[run.name]
        write_json(out / f"{run.name}.json", s)
        r = row(s)
        bar.message(f"   {run.name}: {r['hits_among_attempted']}/{r['attempted']} hits among attempted, "
                    f"{r['truth_feasible']} truth feasible ({r['truth_feasible_not_attempted']} of them not "
                    f"attempted), {r['feasible_at_detection']} feasible at detection, {r['detected']}/{r['throws']} "
                    f"detected, {r['wall_time_s']:.0f} s")
        if r["bursts"] is not None:
            for line in describe_bursts(r["bursts"]):
                bar.message(f"   {run.name}: {line.strip()}")

    try:
        merged = runner.run_campaign(specs, options, chunk_throws=a.chunk, store=runner.TaskStore(out),
                                     resume=a.resume, progress=bar, on_run=finished,
                                     fn=task_fn(options, a.quiet))
    except runner.Interrupted as exc:
        return interrupted("gcs campaign", exc)
    rows = [row(dict(merged[r.name], profile=profile_of[r.name])) for r in specs]
    write_json(out / "campaign.json", dict(seed=a.seed, settings=list(a.settings), rows=rows,
                                           targets=dict(hits_among_attempted=HIT_TARGET, default_hit_target=0.99,
                                                        detection_tick_p99_ms=DETECTION_TICK_TARGET_MS,
                                                        bursts_all_hit_among_all_truth_feasible=BURST_TARGET)))
    print(table(rows))
    bursts = burst_table(rows)
    if bursts:
        print("\nper ball and per burst (truth feasible alone: each ball from its own reaction point; as a chain: "
              "every ball, from the first one's)\n" + bursts)
    missed = [r for r in rows if not r["hit_target_met"] or r["feasible_not_attempted"]]
    for r in missed:
        print(f"target missed: {r['profile']} ({r['strategy']}): hits among attempted "
              f"{r['hits_among_attempted']}/{r['attempted']} (target {100 * r['hit_target']:.0f}%), "
              f"{r['feasible_not_attempted']} feasible throws not attempted")
    for r in rows:
        if r["bursts"] is not None and not r["burst_target_met"]:
            f = r["bursts"]
            print(f"target missed: {r['profile']} ({r['strategy']}): every ball hit in "
                  f"{_frac(f['bursts_all_hit_among_chain_truth_feasible'], f['bursts_chain_truth_feasible'])} of the "
                  f"bursts truth feasible as one chain (target {100 * r['burst_target']:.0f}%)")
    return 0
