"""The runner: tasks seeded by themselves, one deterministic merge for any engine and worker count, resume.

Flights are real lockstep flights (a few throws each); everything else runs on stand-in task functions.
"""

import io
import json

import pytest

from gcs.cli import sweep
from gcs.cli.sitl import profile_path
from gcs.harness import runner
from gcs.harness.lockstep import run_lockstep
from sim_bridge.config import load_sitl_config


def _spec(name, throws=4, seed=1, profile="default", settings=()):
    return runner.RunSpec(name, str(profile_path(profile)), throws, seed, settings)


def test_tasks_cover_every_throw_once_and_chunk_zero_keeps_the_seed():
    runs = [_spec("a", throws=7, seed=5), _spec("b", throws=3, seed=5)]
    tasks = runner.plan_tasks(runs, chunk_throws=3)
    assert [(t.run.name, t.first_throw, t.throws) for t in tasks] == [
        ("a", 0, 3), ("a", 3, 3), ("a", 6, 1), ("b", 0, 3)]
    assert tasks[0].seed == 5 and len({t.seed for t in tasks[:3]}) == 3
    assert runner.chunk_seed(5, 2) == tasks[2].seed and 0 <= tasks[2].seed < 2 ** 31
    assert [t.seed for t in runner.plan_tasks(runs)] == [5, 5]  # unchunked: each run is its own flight
    with pytest.raises(ValueError):
        runner.plan_tasks([_spec("a"), _spec("a")])


def _fake(task):
    """A stand-in flight: results that depend on the task alone."""
    res = [dict(throw_index=k + 1, hit=(task.seed + k) % 3 != 0, distance_m=0.01 * ((task.seed + k) % 7),
                decision="accepted") for k in range(task.throws)]
    hits = sum(r["hit"] for r in res)
    return dict(throws=task.throws, hits=hits, attempted=task.throws, hits_among_attempted=hits, results=res,
                decisions=["accepted"] * task.throws, truth_feasible_per_throw=[True] * task.throws,
                throw_records=[], hit_radius_m=0.05, strategy="middle", wall_time_s=0.1,
                body_rates=dict(intercept_ticks=10, planned_over_ticks=0, flown_over_limit_ticks=0,
                                best_effort_ticks=0, commanded_over_ticks=1, arrival_ticks=0,
                                planned_max_radps=1.0 + task.index, commanded_max_radps=2.0 + task.index,
                                omega_max_radps=10.0))


def test_merge_orders_by_task_then_throw_whatever_the_finishing_order(tmp_path):
    runs = [_spec("a", throws=5)]
    parts = {t.index: _fake(t) for t in runner.plan_tasks(runs, 2)}
    forward = runner.merge_run(runs[0], 2, parts)
    backward = runner.merge_run(runs[0], 2, dict(reversed(list(parts.items()))))
    assert forward == backward
    assert [r["run_throw_index"] for r in forward["results"]] == [1, 2, 3, 4, 5]
    assert [r["task"] for r in forward["results"]] == [0, 0, 1, 1, 2]
    assert forward["hits"] == sum(p["hits"] for p in parts.values()) and forward["throws"] == 5
    assert forward["body_rates"]["commanded_max_radps"] == 4.0 and forward["body_rates"]["intercept_ticks"] == 30


def test_interrupt_keeps_finished_tasks_and_resume_flies_only_the_rest(tmp_path):
    runs = [_spec("a", throws=3), _spec("b", throws=3)]
    flown = []

    def stops_at_third(task):
        if len(flown) == 2:
            raise KeyboardInterrupt
        flown.append(task.task_id)
        return _fake(task)

    store = runner.TaskStore(tmp_path)
    opts = runner.EngineOptions("local", 1)
    with pytest.raises(runner.Interrupted) as exc:
        runner.run_campaign(runs, opts, chunk_throws=2, store=store, fn=stops_at_third)
    assert (exc.value.done, exc.value.total) == (2, 4)
    assert sorted(p.stem for p in store.folder.glob("*.json")) == ["a.0000", "a.0001"]
    flown_again = []

    def records(task):
        flown_again.append(task.task_id)
        return _fake(task)
    merged = runner.run_campaign(runs, opts, chunk_throws=2, store=store, resume=True, fn=records)
    assert flown_again == ["b.0000", "b.0001"]
    whole = runner.run_campaign(runs, opts, chunk_throws=2, fn=_fake)
    assert merged == whole
    with pytest.raises(ValueError, match="another task"):  # other chunking under the same names: refused
        runner.run_campaign(runs, opts, chunk_throws=3, store=store, resume=True, fn=_fake)
    assert "--resume" in runner.resume_hint(["campaign", "--out", "x"])


def test_progress_bar_eta_from_the_throws_flown():
    now = [0.0]
    out = io.StringIO()
    bar = runner.Progress(10, 5, stream=out, clock=lambda: now[0])
    bar.add(2, flown=False)  # read from the store: no rate yet
    assert bar.eta_s() is None and "--:--" in out.getvalue()
    now[0] = 8.0
    bar.add(4)  # 4 throws in 8 s, 4 left
    assert bar.eta_s() == pytest.approx(8.0) and "ETA 0:08" in out.getvalue().splitlines()[-1]
    assert runner.format_eta(3725) == "1:02:05"


def test_results_are_identical_for_one_and_two_workers_and_chunk_zero_is_the_single_flight():
    runs = [_spec("default", throws=2, profile="default"), _spec("hard", throws=1, profile="sim_hard")]
    one = runner.run_campaign(runs, runner.EngineOptions("local", 1), chunk_throws=1)
    two = runner.run_campaign(runs, runner.EngineOptions("local", 2), chunk_throws=1)
    view = {k: runner.deterministic_view(v) for k, v in one.items()}
    assert json.dumps(view, sort_keys=True) == json.dumps(
        {k: runner.deterministic_view(v) for k, v in two.items()}, sort_keys=True)
    assert [m["throws"] for m in one.values()] == [2, 1]
    assert [r["task"] for r in one["default"]["results"]] == [0, 1]  # merged in task order
    # chunk 0 is today's flight of its throws from the run's own seed
    cfg = load_sitl_config(profile_path("default"))
    direct = runner.json_ready(run_lockstep(cfg, 1, 1, 60.0, None, True))
    assert one["default"]["results"][:1] == [dict(r, task=0, run_throw_index=r["throw_index"])
                                            for r in direct["results"]]


def test_ray_local_cluster_gives_the_local_json():
    """Only with the [cluster] extra: a local Ray cluster listens on every interface, so Ray is not in the
    [test] extra that CI installs (docs/sweep.md)."""
    ray = pytest.importorskip("ray", reason="ray is not installed (the [cluster] extra)")
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        runs = [_spec("default", throws=2)]
        local = runner.run_campaign(runs, runner.EngineOptions("local", 1), chunk_throws=1)
        remote = runner.run_campaign(runs, runner.EngineOptions("ray"), chunk_throws=1)
        assert runner.deterministic_view(local["default"]) == runner.deterministic_view(remote["default"])
    finally:
        ray.shutdown()


def test_sweep_configurations_front_and_recommendation():
    params = [sweep.parse_param("mission.strategy=middle,earliest"),
              sweep.parse_param("controller.over_rate_factor=1.0,1.1,1.3")]
    grid = sweep.configurations(params)
    assert grid[0] == () and len(grid) == 7 and len(set(grid)) == 7
    drawn = sweep.configurations(params, random_count=3, sample_seed=4)
    assert drawn == sweep.configurations(params, random_count=3, sample_seed=4) and len(drawn) == 4
    assert set(drawn[1:]) <= set(grid[1:])
    assert sweep.parse_seeds("1,3-5") == (1, 3, 4, 5)
    with pytest.raises(ValueError):
        sweep.parse_param("over_rate_factor")
    F = sweep.Figures
    figs = {"c00": F(10, 8, 10, 8, 0.02, 9.0), "c01": F(10, 9, 10, 9, 0.01, 9.5),
            "c02": F(10, 7, 10, 7, 0.01, 9.6), "c03": F(10, 8, 10, 8, 0.03, 8.0)}
    assert sweep.pareto_front(figs) == ["c01", "c03"]  # c02 is beaten by all; c00 by c03
    assert sweep.recommend(figs, "c00") == "c01"
    assert sweep.recommend({"c00": figs["c00"], "c02": figs["c02"]}, "c00") == "c00"


def test_sweep_figures_take_the_peak_rate_the_plans_asked_for():
    """The commanded rates carry the attitude feedback and reach the airframe's clamp (12 rad/s in the
    simulator) in every flight: the sweep's peak body rate is the flown plans' own, the largest over
    the runs."""
    def summary(planned, hits, dists):
        return dict(throws=len(dists), hits=hits, attempted=len(dists), hits_among_attempted=hits, hit_radius_m=0.1,
                    results=[dict(decision="accepted", distance_m=d) for d in dists],
                    body_rates=dict(planned_max_radps=planned, commanded_max_radps=12.0))
    f = sweep.figures([summary(8.5, 2, [0.01, 0.03]), summary(9.2, 1, [0.02])])
    assert f.peak_body_rate_radps == 9.2 and f.hits == 3 and f.throws == 3
    assert f.margin_m == pytest.approx(0.1 - 0.02)
