"""Many throws as independent tasks, on one core, a process pool or a Ray cluster; one deterministic result.

A *run* is what ``gcs sitl --lockstep`` flies once: a config (a profile, ``--set`` settings), a seed and
a number of throws, or a fault campaign. A *task* is a chunk of consecutive throws of a run, flown as its
own lockstep flight from take-off. Without chunking a run is one task: exactly today's single flight
(same seed, same results). With ``chunk_throws`` K, run throws ``[iK, (i+1)K)`` are chunk i: chunk 0
keeps the run's seed, chunk i > 0 flies with :func:`chunk_seed` (seed, i). A throw's meaning is
unchanged (the same thrower, arena and controller from a hover after take-off), only the flight before it
is shorter. Each task's result depends on the task alone, so where and when it runs changes nothing:
the merge (:func:`merge_run`) orders by task, then throw, and the results are identical for any engine
and worker count (wall-clock figures aside: :data:`TIMING_KEYS`).

Engines: ``local`` (one worker: in this process, in order; more: a spawn process pool) and ``ray``
(``ray.init(address=...)``; the optional ``[cluster]`` extra). Finished tasks can be kept in a
:class:`TaskStore` (one JSON file each), which a resumed campaign reads instead of flying them again.
"""

from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing
import os
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator, TextIO

import numpy as np

from gcs.harness.bursts import merge_figures as merge_burst_figures
from gcs.loop import percentiles

ENGINES = ("local", "ray")

TIMING_KEYS = frozenset({
    "wall_time_s", "detection_tick_ms", "intercept_tick_ms", "detection_loop_tick_ms", "detection_loop_tick_cpu_ms",
    "intercept_loop_tick_ms", "intercept_loop_tick_cpu_ms", "tick_latency_ms", "replan_ms", "task_timing"})
"""Summary keys measured on the wall clock (they differ between any two runs, on any engine)."""

_SUM_KEYS = ("throws", "detected", "not_detected", "feasible_at_detection", "attempted", "feasible_not_attempted",
             "refused", "lost_during_scan", "extra_detections", "stray_detections", "truth_feasible",
             "hits_among_truth_feasible", "truth_feasible_not_attempted", "truth_feasible_refused_first_look",
             "truth_feasible_lost_to_first_look", "truth_unknown", "hits", "hits_among_attempted")
_TICK_KEYS = ("detection_tick_ms", "intercept_tick_ms", "detection_loop_tick_ms", "detection_loop_tick_cpu_ms",
              "intercept_loop_tick_ms", "intercept_loop_tick_cpu_ms")
_RATE_TICKS = ("intercept_ticks", "planned_over_ticks", "flown_over_limit_ticks", "best_effort_ticks",
               "commanded_over_ticks", "arrival_ticks")


@dataclass(frozen=True)
class RunSpec:
    """One run: ``throws`` throws of the config at ``config_path`` with ``settings`` (``--set`` texts) and the
    run's ``seed``; ``fault_profile``: a fault campaign of that profile instead (never chunked);
    ``timeout_s``: flight time per task [s] (None: 30 + 15 per throw, faults 60 + 30 per throw)."""

    name: str
    config_path: str
    throws: int
    seed: int
    settings: tuple[str, ...] = ()
    fault_profile: str | None = None
    timeout_s: float | None = None


@dataclass(frozen=True)
class Task:
    """Chunk ``index`` of a run: its throws ``first_throw`` .. ``first_throw + throws - 1`` (0-based, in the
    run), flown as one flight with the thrower/arena seed ``seed``."""

    run: RunSpec
    index: int
    first_throw: int
    throws: int
    seed: int

    @property
    def task_id(self) -> str:
        return f"{self.run.name}.{self.index:04d}"


def chunk_seed(seed: int, index: int) -> int:
    """The seed of chunk ``index`` of a run seeded ``seed``: the run's own for chunk 0 (a run in one chunk is
    today's flight), else a SeedSequence draw from (seed, index), in [0, 2^31)."""
    if index == 0:
        return seed
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0]) & 0x7FFFFFFF


def plan_tasks(runs: Iterable[RunSpec], chunk_throws: int | None = None) -> list[Task]:
    """The tasks of the runs, in run order then chunk order; ``chunk_throws`` None: one task per run."""
    tasks: list[Task] = []
    names: set[str] = set()
    for run in runs:
        if run.name in names:
            raise ValueError(f"two runs are named {run.name!r}")
        names.add(run.name)
        size = run.throws if chunk_throws is None or run.fault_profile is not None else chunk_throws
        if size < 1:
            raise ValueError("chunk_throws must be at least 1")
        for i, first in enumerate(range(0, run.throws, size)):
            tasks.append(Task(run, i, first, min(size, run.throws - first), chunk_seed(run.seed, i)))
    return tasks


# ---------------------------------------------------------------------------------------------------- one task

_warmed = False


def run_task(task: Task, quiet: bool = True) -> dict:
    """Fly one task; its JSON summary as plain JSON types (the same bytes from any process or host)."""
    global _warmed
    from gcs.config import config_with_settings
    from gcs.harness.lockstep import run_lockstep
    from gcs.planning import warm_up
    from gcs.planning.warm import warn_compiled_in_flight
    from sim_bridge.config import load_sitl_config

    if not _warmed:
        warm_up()  # planner kernels compiled or loaded before anything flies, once per process
        _warmed = True
    run = task.run
    cfg = config_with_settings(load_sitl_config(run.config_path), run.settings)
    t0 = time.monotonic()
    if run.fault_profile is not None:
        from gcs.harness.faults import run_fault_campaign
        from sim_bridge.faults import load_fault_profile
        timeout = run.timeout_s if run.timeout_s is not None else 60.0 + 30.0 * task.throws
        summary = run_fault_campaign(cfg, load_fault_profile(run.fault_profile), Path(run.fault_profile).stem,
                                     task.throws, task.seed, timeout, None, quiet)
    else:
        timeout = run.timeout_s if run.timeout_s is not None else 30.0 + 15.0 * task.throws
        summary = run_lockstep(cfg, task.throws, task.seed, timeout, None, quiet)
    summary["wall_time_s"] = time.monotonic() - t0
    warn_compiled_in_flight(f"task {run.name} #{task.index}")
    return json_ready(summary)


def json_ready(data: dict) -> dict:
    """``data`` through JSON (numpy numbers as Python's, tuples as lists): what every engine returns."""
    return json.loads(json.dumps(data, default=json_default))


def json_default(o):
    """json.dumps' ``default`` for summaries: numpy numbers and arrays as Python's, anything else as its str."""
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


# ---------------------------------------------------------------------------------------------------- the store

class TaskStore:
    """Finished tasks as ``DIR/tasks/TASK_ID.json`` ({"task": ..., "summary": ...}), written as each one ends."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder) / "tasks"

    def path(self, task: Task) -> Path:
        return self.folder / f"{task.task_id}.json"

    def load(self, task: Task) -> dict | None:
        """The stored summary of ``task``, None if there is none; a file of another task under its name
        (other settings, seed or chunking) is an error, not a result."""
        p = self.path(task)
        if not p.is_file():
            return None
        data = json.loads(p.read_text())
        if data.get("task") != json_ready(dataclasses.asdict(task)):
            raise ValueError(f"{p} holds another task (other throws, seed, settings or chunking): resume with the "
                             f"command that wrote it, or use another --out")
        return data["summary"]

    def save(self, task: Task, summary: dict) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        tmp = self.path(task).with_suffix(".part")
        tmp.write_text(json.dumps(dict(task=dataclasses.asdict(task), summary=summary), default=json_default))
        tmp.replace(self.path(task))  # whole or absent, also when interrupted mid-write


# ---------------------------------------------------------------------------------------------------- engines

@dataclass(frozen=True)
class EngineOptions:
    """``engine``: local or ray; ``workers``: local processes (None: every core this process may use);
    ``address``: the Ray cluster to join (None: a local one)."""

    engine: str = "local"
    workers: int | None = None
    address: str | None = None


def default_workers() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


TaskFn = Callable[[Task], dict]


def execute(tasks: list[Task], options: EngineOptions, fn: TaskFn = run_task) -> Iterator[tuple[Task, dict]]:
    """Run the tasks; (task, summary) as each finishes (in order with one local worker, else as they end)."""
    if not tasks:
        return
    if options.engine == "ray":
        yield from _execute_ray(tasks, options, fn)
        return
    if options.engine != "local":
        raise ValueError(f"unknown engine {options.engine!r} (one of {', '.join(ENGINES)})")
    workers = min(options.workers or default_workers(), len(tasks))
    if workers <= 1:
        for t in tasks:
            yield t, fn(t)
        return
    # spawn: a clean interpreter per worker (no inherited threads or sockets); each loads the cached kernels once
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        pending = {pool.submit(fn, t): t for t in tasks}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in sorted(done, key=lambda f: pending[f].task_id):
                    t = pending.pop(fut)
                    yield t, fut.result()
        finally:
            for fut in pending:
                fut.cancel()


def _execute_ray(tasks: list[Task], options: EngineOptions, fn: TaskFn) -> Iterator[tuple[Task, dict]]:
    try:
        import ray
    except ImportError:
        raise SystemExit("gcs: --engine ray needs Ray: pip install 'interception-gcs[cluster]'") from None
    if not ray.is_initialized():
        ray.init(address=options.address, log_to_driver=False)
    remote = ray.remote(fn)
    pending = {remote.remote(t): t for t in tasks}
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                t = pending.pop(ref)
                yield t, ray.get(ref)
    finally:
        for ref in pending:
            ray.cancel(ref)


# ---------------------------------------------------------------------------------------------------- progress

class Progress:
    """A bar over the throws with an ETA (from the throws flown in this session), on ``stream``: redrawn in
    place on a terminal, one line per finished task otherwise."""

    def __init__(self, total_throws: int, total_tasks: int, stream: TextIO | None = None,
                 clock: Callable[[], float] = time.monotonic, width: int = 30) -> None:
        self.total, self.total_tasks = total_throws, total_tasks
        self.stream = sys.stderr if stream is None else stream
        self.clock, self.width = clock, width
        self.t0 = clock()
        self.done = self.tasks_done = self.flown = 0
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def add(self, throws: int, flown: bool = True) -> None:
        """A task of ``throws`` throws finished (``flown`` False: read from the store)."""
        self.done += throws
        self.tasks_done += 1
        self.flown += throws if flown else 0
        self.stream.write(("\r" if self.tty else "") + self.line() + ("" if self.tty else "\n"))
        self.stream.flush()

    def line(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * round(frac * self.width)
        return (f"[{bar:-<{self.width}}] {100 * frac:3.0f}% {self.done}/{self.total} throws, "
                f"{self.tasks_done}/{self.total_tasks} tasks, ETA {format_eta(self.eta_s())}")

    def eta_s(self) -> float | None:
        """Seconds left at the rate flown so far; None before a task was flown here."""
        if self.flown == 0:
            return None if self.done < self.total else 0.0
        return (self.clock() - self.t0) / self.flown * (self.total - self.done)

    def message(self, text: str) -> None:
        """A line of its own (a finished profile), the bar drawn again under it on a terminal."""
        self.stream.write(("\r\033[K" if self.tty else "") + text + "\n")
        if self.tty:
            self.stream.write(self.line())
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def format_eta(seconds: float | None) -> str:
    if seconds is None or not math.isfinite(seconds):
        return "--:--"
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


# ---------------------------------------------------------------------------------------------------- campaign

class Interrupted(Exception):
    """Ctrl-C during a campaign: ``done`` of ``total`` tasks finished (kept in the store, if there is one)."""

    def __init__(self, done: int, total: int, store: TaskStore | None) -> None:
        super().__init__(f"interrupted after {done} of {total} tasks")
        self.done, self.total, self.store = done, total, store


def run_campaign(runs: list[RunSpec], options: EngineOptions, *, chunk_throws: int | None = None,
                 store: TaskStore | None = None, resume: bool = False, progress: Progress | None | bool = None,
                 on_run: Callable[[RunSpec, dict], None] | None = None, fn: TaskFn = run_task) -> dict[str, dict]:
    """Every run's merged summary by run name, in run order. ``resume``: tasks found in ``store`` are read,
    not flown. ``progress`` True: a bar on stderr. ``on_run(run, merged)`` as each run's last task ends.
    Ctrl-C raises :class:`Interrupted` once the finished tasks are stored."""
    tasks = plan_tasks(runs, chunk_throws)
    by_run: dict[str, dict[int, dict]] = {r.name: {} for r in runs}
    needed = {r.name: sum(1 for t in tasks if t.run.name == r.name) for r in runs}
    bar = Progress(sum(r.throws for r in runs), len(tasks)) if progress is True else (progress or None)
    run_of = {r.name: r for r in runs}

    def finished(task: Task, summary: dict, flown: bool) -> None:
        by_run[task.run.name][task.index] = summary
        if bar is not None:
            bar.add(task.throws, flown)
        if len(by_run[task.run.name]) == needed[task.run.name] and on_run is not None:
            on_run(task.run, merge_run(task.run, chunk_throws, by_run[task.run.name]))

    todo = []
    for t in tasks:
        kept = store.load(t) if (resume and store is not None) else None
        if kept is None:
            todo.append(t)
        else:
            finished(t, kept, False)
    try:
        for t, summary in execute(todo, options, fn):
            if store is not None:
                store.save(t, summary)
            finished(t, summary, True)
    except KeyboardInterrupt:
        raise Interrupted(sum(len(v) for v in by_run.values()), len(tasks), store) from None
    finally:
        if bar is not None:
            bar.close()
    return {name: merge_run(run_of[name], chunk_throws, parts) for name, parts in by_run.items()}


# ---------------------------------------------------------------------------------------------------- the merge

def merge_run(run: RunSpec, chunk_throws: int | None, parts: dict[int, dict]) -> dict:
    """One run's summary from its tasks' (by chunk index). A run of one task is that task's summary as it
    is; more are merged: counts summed, per-throw lists joined in task order (each result tagged with its
    ``task`` and ``run_throw_index``), distances' percentiles recomputed from the throws, body-rate tick
    counts summed and maxima taken; a tick-time figure is the median of the tasks' p50 and the largest of
    their p90/p99/max (an upper bound of the pooled one). ``tasks`` lists each chunk's seed and throws."""
    if len(parts) == 1:
        return dict(parts[0])
    order = [parts[i] for i in sorted(parts)]
    first = order[0]
    m: dict = dict(mode="lockstep", seed=run.seed, chunk_throws=chunk_throws, strategy=first.get("strategy"),
                   hit_radius_m=first.get("hit_radius_m"), truth_reaction_s=first.get("truth_reaction_s"))
    for k in _SUM_KEYS:
        if k in first:
            m[k] = sum(p[k] for p in order)
    tasks = plan_tasks([run], chunk_throws)
    m["tasks"] = [dict(index=t.index, seed=t.seed, first_throw=t.first_throw, throws=t.throws) for t in tasks]
    results = []
    for t, p in zip(tasks, order):
        for r in p["results"]:
            results.append(dict(r, task=t.index, run_throw_index=t.first_throw + r["throw_index"]))
    m["results"], m["results_kept"] = results, len(results)
    m["decisions"] = [d for p in order for d in p["decisions"]]
    m["truth_feasible_per_throw"] = [x for p in order for x in p["truth_feasible_per_throw"]]
    m["throw_records"] = [dict(x, task=i) for i, p in enumerate(order) for x in p["throw_records"]]
    att, n = m.get("attempted", 0), m["throws"]
    m["attempted_fraction"] = att / n if n else None
    m["hit_rate_among_attempted"] = m["hits_among_attempted"] / att if att else None
    dist = [r["distance_m"] for r in results]
    m["closest_approach_m"] = dict(values=dist, **percentiles(dist, (50, 90, 99)))
    m["closest_approach_attempted_m"] = percentiles([r["distance_m"] for r in results if r["decision"] == "accepted"],
                                                    (50, 90, 99))
    m["throw_ends"] = _sum_counters(p.get("throw_ends", {}) for p in order)
    m["body_rates"] = _merge_rates([p["body_rates"] for p in order])
    m["bursts"] = merge_burst_figures([p.get("bursts") for p in order])
    for k in _TICK_KEYS + ("tick_latency_ms", "replan_ms"):
        if k in first:
            m[k] = _merge_ticks([p[k] for p in order])
    for k in ("loop", "controller", "ball_estimator", "sim"):
        if isinstance(first.get(k), dict):
            m[k] = _merge_numbers([p[k] for p in order])
    for k in ("thrower", "mocap", "ball_source", "signing"):
        m[k] = first.get(k)
    m["wall_time_s"] = sum(p.get("wall_time_s", 0.0) for p in order)
    m["hover_rms_m"] = _pooled_rms([(p.get("hover_rms_m"), p.get("hover_samples", 0)) for p in order])
    m["hover_samples"] = sum(p.get("hover_samples", 0) for p in order)
    return m


def _sum_counters(dicts: Iterable[dict]) -> dict:
    out: dict = {}
    for d in dicts:
        for k, v in d.items():
            out[k] = out.get(k, 0) + v
    return dict(sorted(out.items()))


def _merge_rates(parts: list[dict]) -> dict:
    r = {k: sum(p[k] for p in parts) for k in _RATE_TICKS}
    r["planned_max_radps"] = max(p["planned_max_radps"] for p in parts)
    r["commanded_max_radps"] = max(p["commanded_max_radps"] for p in parts)
    r["omega_max_radps"] = parts[0]["omega_max_radps"]
    n = max(r["intercept_ticks"], 1)
    for k in ("planned_over", "commanded_over", "best_effort", "flown_over_limit", "arrival"):
        r[k + "_fraction"] = r[k + "_ticks"] / n
    return r


def _merge_ticks(parts: list[dict]) -> dict:
    def vals(k):
        return [p[k] for p in parts if p.get(k) is not None]
    out = dict(parts[0])  # keys that are no figures (the latency's clock) as the first task has them
    if "n" in out:
        out["n"] = sum(p["n"] for p in parts)
    p50 = vals("p50")
    out["p50"] = float(np.median(p50)) if p50 else None
    for k in ("p90", "p99", "max"):
        if k in out:
            v = vals(k)
            out[k] = max(v) if v else None
    return out


def _merge_numbers(parts: list[dict]) -> dict:
    """Counters of the tasks: integers summed, real numbers the largest (maxima), anything else the first's."""
    out = {}
    for k, v in parts[0].items():
        vs = [p.get(k) for p in parts]
        if all(isinstance(x, int) and not isinstance(x, bool) for x in vs):
            out[k] = sum(vs)
        elif all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in vs):
            out[k] = max(vs)
        else:
            out[k] = v
    return out


def _pooled_rms(parts: list[tuple[float | None, int]]) -> float | None:
    num = sum(rms * rms * n for rms, n in parts if rms is not None and n)
    den = sum(n for rms, n in parts if rms is not None and n)
    return math.sqrt(num / den) if den else None


def deterministic_view(summary: dict) -> dict:
    """A summary without its wall-clock figures (:data:`TIMING_KEYS`): what must be identical between engines."""
    return {k: v for k, v in summary.items() if k not in TIMING_KEYS}


def resume_hint(argv: list[str]) -> str:
    """The command line that resumes an interrupted one."""
    args = [a for a in argv if a != "--resume"]
    return "gcs " + " ".join(args + ["--resume"])
