"""`gcs sitl` bookkeeping that must not grow with the number of throws: results paired with the
controller's throw records, counted in full, kept for the latest RESULTS_KEPT; the simulator's results
file read incrementally."""

import dataclasses
import json

from gcs.harness.realtime import ResultsReader
from gcs.harness.tally import RESULTS_KEPT, ThrowTally
from gcs.mission.controller import THROWS_KEPT, ThrowRecord
from gcs.streaming_stats import RecentLog


def _result(i: int, hit: bool, d: float = 0.05, release_s: float | None = None) -> dict:
    return dict(throw_index=i, hit=hit, distance_m=d, time_s=float(i), drag_per_m=0.1,
                release_time_s=float(i) if release_s is None else release_s, aim_point_m=[0.0, 0.0, 1.5])


def _record(tid: int, t: float, decision: str = "accepted", feasible: bool = True) -> ThrowRecord:
    return ThrowRecord(tid, t, decision, "x", feasible, feasible, 0.5 if feasible else None, 3)


class _Records:
    """Controller.throw_records_after over a bounded log, as the controller keeps it."""

    def __init__(self) -> None:
        self.log: RecentLog = RecentLog(THROWS_KEPT)

    def after(self, count: int) -> tuple[list, int]:
        new = min(self.log.total - count, len(self.log))
        return (list(self.log)[len(self.log) - new:] if new > 0 else []), self.log.total


def test_lockstep_results_are_paired_with_records_by_release_time():
    recs = _Records()
    c = ThrowTally(5, quiet=True, records=recs.after, by_time=True)
    recs.log.append(_record(0, 0.5, "refused", feasible=False))  # before the first release: stray
    recs.log.append(_record(1, 1.02))
    c.add(_result(1, True))
    c.add(_result(2, False, 0.4))  # never detected: no record
    recs.log.append(_record(3, 3.01, "refused", feasible=False))
    c.add(_result(3, False, 0.9))
    recs.log.append(_record(3, 3.5, "refused", feasible=False))  # after throw 3's result: an extra detection
    recs.log.append(_record(4, 4.01, "refused", feasible=True))  # feasible at detection, not flown
    c.add(_result(4, False, 0.7))
    recs.log.append(_record(5, 5.01))
    c.add(_result(5, False, 0.8))  # the ball landed during the scan: "lost" is written after the result
    recs.log.append(dataclasses.replace(_record(5, 5.01, "lost", feasible=False)))
    assert c.received == 5 and c.results.total == 4  # the last throw waits for its records
    c.finish()
    assert [r["decision"] for r in c.results] == ["accepted", "not detected", "refused", "refused", "accepted"]
    assert (c.hits, c.attempted, c.hits_among_attempted, c.results.total) == (1, 2, 1, 5)
    assert (c.feasible, c.feasible_not_attempted, c.extra_detections, c.stray_detections) == (3, 1, 2, 1)
    assert c.closest_attempted_m.count == 2 and c.closest_m.count == 5


def test_a_record_written_after_its_throw_s_result_counts_for_that_throw():
    """Lockstep: the simulator reports a landing inside world.step_until, before the tick in which the
    controller records the scan it was running as "lost"."""
    recs = _Records()
    c = ThrowTally(2, quiet=True, records=recs.after, by_time=True)
    c.add(_result(1, False, 0.9))
    recs.log.append(_record(1, 1.2, "lost", feasible=False))
    recs.log.append(_record(2, 2.02))
    c.add(_result(2, True))
    c.finish()
    assert [r["decision"] for r in c.results] == ["lost", "accepted"]
    assert c.extra_detections == 0 and c.decisions["lost"] == 1


def test_real_time_results_are_paired_with_records_in_order():
    recs = _Records()
    c = ThrowTally(3, quiet=True, records=recs.after, by_time=False)
    recs.log.append(_record(1, 100.0))  # another clock: the times say nothing about the release
    recs.log.append(_record(2, 101.0, "refused", feasible=False))
    c.add(_result(1, True, release_s=0.0))
    c.add(_result(2, False, release_s=0.0))
    c.add(_result(3, False, release_s=0.0))
    c.finish()
    assert [r["decision"] for r in c.results] == ["accepted", "refused", "not detected"]


def test_a_long_campaign_keeps_the_latest_results_and_counts_them_all():
    recs = _Records()
    c = ThrowTally(5000, quiet=True, records=recs.after, by_time=True)
    for i in range(5000):
        recs.log.append(_record(i + 1, i + 1.01))
        c.add(_result(i + 1, i % 4 != 0, 0.01 + (i % 100) / 1000))
    c.finish()
    assert len(c.results) == RESULTS_KEPT and c.results.total == 5000
    assert c.results[0]["throw_index"] == 5000 - RESULTS_KEPT + 1
    assert (c.hits, c.attempted, c.hits_among_attempted) == (3750, 5000, 3750)
    assert c.closest_m.count == 5000 and abs(c.closest_m.quantile(0.5) - 0.0595) < 0.0006


def test_records_read_past_the_controller_s_bound_are_not_read_twice():
    recs = _Records()
    c = ThrowTally(2, quiet=True, records=recs.after, by_time=True)
    for k in range(THROWS_KEPT + 50):  # more records than the controller keeps, all before one result
        recs.log.append(_record(1, 1.0 + 1e-4 * k, "refused", feasible=False))
    c.add(_result(1, False, release_s=1.0))
    recs.log.append(_record(2, 3.01))
    c.add(_result(2, True, release_s=3.0))
    c.finish()
    assert [r["decision"] for r in c.results] == ["refused", "accepted"]
    assert c.extra_detections == THROWS_KEPT - 1  # the kept ones of throw 1, each read once


def test_results_file_is_read_incrementally(tmp_path):
    path = tmp_path / "r.jsonl"
    c = ThrowTally(4, quiet=True)
    reader = ResultsReader(str(path), c)
    reader.read()  # no file yet: nothing, no error
    lines = [json.dumps(_result(i, True)) for i in range(1, 5)]
    path.write_text(lines[0] + "\n" + lines[1] + "\n" + lines[2][:10])  # the third is being written
    reader.read()
    assert c.received == 2
    with open(path, "a") as fh:
        fh.write(lines[2][10:] + "\n" + lines[3] + "\n")
    reader.read()
    reader.read()
    c.finish()
    assert [r["throw_index"] for r in c.results] == [1, 2, 3, 4]
    assert reader.offset == path.stat().st_size
