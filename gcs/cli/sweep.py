"""`gcs sweep`: a grid or random search over named design parameters, tuning and reporting seeds apart.

Each configuration is a set of ``--set SECTION.FIELD=VALUE`` settings (``gcs.config.config_with_settings``)
on top of each profile's own config; configuration ``c00`` is the profiles as they are (the baseline).
Phase 1 flies every configuration on every profile with every *tuning* seed; the Pareto front over hits
(more), margin (more) and peak body rate (less) is taken from those. Phase 2 flies the front's best
``--report-top`` configurations and the baseline again with the *reporting* seeds, which phase 1 never saw:
a configuration is recommended only where those held-out seeds confirm it (at least the baseline's hits,
then the larger margin). Every flight is a task of ``gcs.harness.runner`` (same engine options as ``gcs
campaign``; ``--resume`` reads the tasks already kept in ``--out``).

Figures per configuration (summed over its runs): hits among throws; margin = hit radius minus the median
closest approach of the attempted throws [m] (the larger, the more of the hit sphere is left); peak body
rate = the largest roll/pitch rate the flown interception plans asked for [rad/s] (the plans', not the
commands': the attitude feedback on top of them reaches the airframe's clamp, 12 rad/s in the simulator,
in every flight, which left the figure the same for every configuration). Output in ``--out``: sweep.csv,
sweep.md and pareto.png (with matplotlib: the ``[plot]`` extra).
"""

from __future__ import annotations

import argparse
import csv
import io
import itertools
import random
import statistics
import sys
from dataclasses import dataclass
from pathlib import Path

from gcs.cli.campaign import add_engine_arguments, engine_options, interrupted, task_fn
from gcs.cli.sitl import profile_path, write_json
from gcs.config import ConfigError, config_with_settings
from gcs.harness import runner
from sim_bridge.config import load_sitl_config


@dataclass(frozen=True)
class Param:
    """A design parameter: its config path (SECTION.FIELD) and the values tried (YAML texts)."""

    path: str
    values: tuple[str, ...]


@dataclass(frozen=True)
class Figures:
    """One configuration on one seed set, summed over profiles and seeds."""

    throws: int
    hits: int
    attempted: int
    hits_among_attempted: int
    margin_m: float | None
    peak_body_rate_radps: float

    @property
    def hit_fraction(self) -> float:
        return self.hits / self.throws if self.throws else 0.0


def parse_param(text: str) -> Param:
    """``section.field=v1,v2,...`` as a Param."""
    path, sep, values = text.partition("=")
    vals = tuple(v.strip() for v in values.split(",") if v.strip())
    if not sep or "." not in path or not vals:
        raise ValueError(f"--param {text!r}: expected section.field=value,value,..., e.g. "
                         f"controller.over_rate_factor=1.0,1.1,1.3")
    return Param(path.strip(), vals)


def parse_seeds(text: str) -> tuple[int, ...]:
    """``1,2,5-8`` as (1, 2, 5, 6, 7, 8)."""
    seeds: list[int] = []
    for part in text.split(","):
        lo, sep, hi = part.strip().partition("-")
        seeds += range(int(lo), int(hi) + 1) if sep else [int(lo)]
    return tuple(seeds)


def configurations(params: list[Param], random_count: int | None = None,
                   sample_seed: int = 0) -> list[tuple[str, ...]]:
    """The settings of each configuration: the baseline (no settings) first, then the whole grid, or
    ``random_count`` distinct grid points drawn with ``sample_seed`` (in grid order)."""
    grid = [tuple(f"{p.path}={v}" for p, v in zip(params, combo))
            for combo in itertools.product(*(p.values for p in params))] if params else []
    if random_count is not None and random_count < len(grid):
        picked = sorted(random.Random(sample_seed).sample(range(len(grid)), random_count))
        grid = [grid[i] for i in picked]
    return [()] + [g for g in grid if g]


def config_id(i: int) -> str:
    return f"c{i:02d}"


def figures(summaries: list[dict]) -> Figures:
    """A configuration's figures over its runs' summaries."""
    dist = [r["distance_m"] for s in summaries for r in s["results"] if r["decision"] == "accepted"]
    radius = summaries[0]["hit_radius_m"] if summaries else None
    return Figures(throws=sum(s["throws"] for s in summaries), hits=sum(s["hits"] for s in summaries),
                   attempted=sum(s["attempted"] for s in summaries),
                   hits_among_attempted=sum(s["hits_among_attempted"] for s in summaries),
                   margin_m=(radius - statistics.median(dist)) if dist and radius is not None else None,
                   peak_body_rate_radps=max((s["body_rates"]["planned_max_radps"] for s in summaries), default=0.0))


def pareto_front(figs: dict[str, Figures]) -> list[str]:
    """The configurations no other beats: at least as many hits, as large a margin and as low a peak rate,
    better in one (a missing margin counts as the worst)."""
    def key(f: Figures):
        return (f.hit_fraction, -1e9 if f.margin_m is None else f.margin_m, -f.peak_body_rate_radps)

    def dominates(a, b):
        return all(x >= y for x, y in zip(a, b)) and a != b
    keys = {c: key(f) for c, f in figs.items()}
    return [c for c in figs if not any(dominates(keys[o], keys[c]) for o in figs if o != c)]


def rank_key(f: Figures):
    """Best first: more hits, then the larger margin, then the lower peak rate."""
    return (-f.hit_fraction, -(f.margin_m if f.margin_m is not None else -1e9), f.peak_body_rate_radps)


def recommend(report: dict[str, Figures], baseline: str) -> str:
    """The configuration the reporting seeds confirm: best by :func:`rank_key` among those with at least
    the baseline's hits there; the baseline when none beats it."""
    base = report[baseline]
    ok = [c for c, f in report.items() if f.hits >= base.hits]
    return min(ok, key=lambda c: (rank_key(report[c]), c))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--param", action="append", default=[], metavar="SECTION.FIELD=V1,V2,...",
                   help="a design parameter and its values (repeatable), e.g. mission.strategy=middle,earliest")
    p.add_argument("--random", type=int, default=None, metavar="N",
                   help="N configurations drawn from the grid instead of all of it")
    p.add_argument("--sample-seed", type=int, default=0, help="the draw of --random (default 0)")
    p.add_argument("--profiles", default="sim_hard", help="comma-separated profile names (default sim_hard)")
    p.add_argument("--throws", type=int, default=100, help="throws per profile and seed (default 100)")
    p.add_argument("--tune-seeds", default="1", help="seeds the configurations are chosen on, e.g. 1-3 (default 1)")
    p.add_argument("--report-seeds", default="1001",
                   help="held-out seeds the chosen configurations are reported on (default 1001)")
    p.add_argument("--report-top", type=int, default=3,
                   help="configurations of the Pareto front flown again on the reporting seeds (default 3)")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="a setting of every configuration (repeatable)")
    p.add_argument("--out", default="runs/sweep", help="folder of the tasks and the tables (default runs/sweep)")
    p.add_argument("--no-plot", action="store_true", help="no pareto.png")
    add_engine_arguments(p)


def _runs(phase: str, configs: dict[str, tuple[str, ...]], profiles: list[str], seeds: tuple[int, ...],
          throws: int, common: tuple[str, ...]) -> dict[str, list[runner.RunSpec]]:
    """The runs of each configuration in a phase."""
    return {c: [runner.RunSpec(f"{phase}-{c}-{prof}-s{seed}", str(profile_path(prof)), throws, seed,
                               common + settings)
                for prof in profiles for seed in seeds]
            for c, settings in configs.items()}


def table_rows(configs: dict[str, tuple[str, ...]], tune: dict[str, Figures], report: dict[str, Figures],
               front: list[str], chosen: str) -> list[dict]:
    rows = []
    for c in sorted(configs, key=lambda c: (rank_key(tune[c]), c)):
        row = dict(config=c, settings=" ".join(configs[c]) or "(profile defaults)", pareto=c in front,
                   recommended=c == chosen)
        for phase, figs in (("tune", tune), ("report", report)):
            f = figs.get(c)
            row.update({f"{phase}_throws": f.throws if f else None, f"{phase}_hits": f.hits if f else None,
                        f"{phase}_hit_fraction": round(f.hit_fraction, 4) if f else None,
                        f"{phase}_hits_among_attempted": f"{f.hits_among_attempted}/{f.attempted}" if f else None,
                        f"{phase}_margin_m": None if not f or f.margin_m is None else round(f.margin_m, 4),
                        f"{phase}_peak_body_rate_radps": round(f.peak_body_rate_radps, 3) if f else None})
        rows.append(row)
    return rows


def to_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def to_markdown(rows: list[dict]) -> str:
    cols = list(rows[0])
    lines = ["| " + " | ".join(cols) + " |", "|" + " --- |" * len(cols)]
    lines += ["| " + " | ".join("" if r[k] is None else str(r[k]) for k in cols) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def plot_pareto(tune: dict[str, Figures], front: list[str], path: Path) -> bool:
    """Hits against margin, coloured by peak body rate, the front ringed; False without matplotlib."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    cs = [c for c, f in tune.items() if f.margin_m is not None]
    fig, ax = plt.subplots(figsize=(7, 5))
    sc = ax.scatter([100 * tune[c].margin_m for c in cs], [100 * tune[c].hit_fraction for c in cs],
                    c=[tune[c].peak_body_rate_radps for c in cs], cmap="viridis", s=60)
    for c in cs:
        ax.annotate(c, (100 * tune[c].margin_m, 100 * tune[c].hit_fraction), fontsize=8,
                    xytext=(4, 4), textcoords="offset points")
        if c in front:
            ax.scatter([100 * tune[c].margin_m], [100 * tune[c].hit_fraction], s=160, facecolors="none",
                       edgecolors="red")
    fig.colorbar(sc, label="peak body rate of the flown plans [rad/s]")
    ax.set_xlabel("margin: hit radius - median closest approach [cm]")
    ax.set_ylabel("hits [% of throws]")
    ax.set_title("gcs sweep on the tuning seeds (red rings: Pareto front)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="gcs sweep", description=__doc__.splitlines()[0])
    add_arguments(p)
    a = p.parse_args(argv)
    options = engine_options(a, "gcs sweep")
    try:
        params = [parse_param(t) for t in a.param]
        tune_seeds, report_seeds = parse_seeds(a.tune_seeds), parse_seeds(a.report_seeds)
    except ValueError as exc:
        print(f"gcs sweep: {exc}", file=sys.stderr)
        return 2
    if set(tune_seeds) & set(report_seeds):
        print(f"gcs sweep: tuning and reporting seeds must differ (both have "
              f"{sorted(set(tune_seeds) & set(report_seeds))})", file=sys.stderr)
        return 2
    if a.throws < 1 or a.report_top < 0:
        raise SystemExit("gcs sweep: --throws must be at least 1 and --report-top at least 0")
    profiles = [n.strip() for n in a.profiles.split(",") if n.strip()]
    configs = {config_id(i): s for i, s in enumerate(configurations(params, a.random, a.sample_seed))}
    common = tuple(a.settings)
    try:
        for prof in profiles:
            for s in configs.values():
                config_with_settings(load_sitl_config(profile_path(prof)), common + s)  # every setting checked first
    except ConfigError as exc:
        print(f"gcs sweep: {exc}", file=sys.stderr)
        return 2
    out, store = Path(a.out), runner.TaskStore(a.out)
    fn = task_fn(options, quiet=True)
    print(f"gcs sweep: {len(configs)} configurations x {len(profiles)} profiles x {len(tune_seeds)} tuning seeds x "
          f"{a.throws} throws; then the best {a.report_top} and the baseline on {len(report_seeds)} reporting seeds",
          flush=True)

    def phase(name: str, chosen: dict[str, tuple[str, ...]], seeds: tuple[int, ...]) -> dict[str, Figures]:
        runs = _runs(name, chosen, profiles, seeds, a.throws, common)
        specs = [r for rs in runs.values() for r in rs]
        merged = runner.run_campaign(specs, options, chunk_throws=a.chunk, store=store, resume=a.resume,
                                     progress=True, fn=fn)
        return {c: figures([merged[r.name] for r in rs]) for c, rs in runs.items()}

    try:
        tune = phase("tune", configs, tune_seeds)
        front = pareto_front(tune)
        best = sorted(front, key=lambda c: (rank_key(tune[c]), c))[:a.report_top]
        again = {c: configs[c] for c in configs if c in best or c == "c00"}
        report = phase("report", again, report_seeds)
    except runner.Interrupted as exc:
        return interrupted("gcs sweep", exc)
    chosen = recommend(report, "c00")
    rows = table_rows(configs, tune, report, front, chosen)
    (out / "sweep.csv").write_text(to_csv(rows))
    (out / "sweep.md").write_text(to_markdown(rows))
    write_json(out / "sweep.json", dict(params=[p.__dict__ for p in params], profiles=profiles, throws=a.throws,
                                        tune_seeds=tune_seeds, report_seeds=report_seeds, settings=list(common),
                                        rows=rows, pareto=front, recommended=chosen))
    print(to_markdown(rows))
    if not a.no_plot:
        drawn = plot_pareto(tune, front, out / "pareto.png")
        print("gcs sweep: " + (f"wrote {out / 'pareto.png'}" if drawn else "no plot (matplotlib missing: the [plot] extra)"))
    print(f"gcs sweep: recommended {chosen} ({' '.join(configs[chosen]) or 'the profile defaults'}), confirmed on the "
          f"reporting seeds {','.join(map(str, report_seeds))}; tables in {out}")
    return 0
