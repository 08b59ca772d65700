"""`gcs sitl` bookkeeping that must not grow with the number of throws: results paired with decisions,
counted in full, kept for the latest RESULTS_KEPT; the simulator's results file read incrementally."""

import json

from gcs.cli.sitl import RESULTS_KEPT, _Campaign, _ResultsReader


def _result(i: int, hit: bool, d: float = 0.05) -> dict:
    return dict(throw_index=i, hit=hit, distance_m=d, time_s=float(i), drag_per_m=0.1, release_time_s=0.0,
                aim_point_m=[0.0, 0.0, 1.5])


def test_results_are_paired_with_decisions_in_order():
    c = _Campaign(3, quiet=True)
    c.note_event("throw 1 accepted: middle of 12 feasible")
    c.add(_result(1, True))
    c.add(_result(2, False, 0.4))  # never detected: no decision came
    c.note_event("throw 3 refused: no feasible interception time")
    c.note_event("FAILSAFE: vehicle heartbeat lost")  # not a decision
    c.add(_result(3, False, 0.9))
    assert [r["decision"] for r in c.results] == ["accepted", "not detected", "refused"]
    assert (c.hits, c.attempted, c.hits_among_attempted, c.results.total) == (1, 1, 1, 3)


def test_a_long_campaign_keeps_the_latest_results_and_counts_them_all():
    c = _Campaign(5000, quiet=True)
    for i in range(5000):
        c.note_event(f"throw {i + 1} accepted: x")
        c.add(_result(i + 1, i % 4 != 0, 0.01 + (i % 100) / 1000))
    assert len(c.results) == RESULTS_KEPT and c.results.total == 5000
    assert c.results[0]["throw_index"] == 5000 - RESULTS_KEPT + 1
    assert (c.hits, c.attempted, c.hits_among_attempted) == (3750, 5000, 3750)
    assert c.miss_distance_m.count == 5000 and abs(c.miss_distance_m.quantile(0.5) - 0.0595) < 0.0006


def test_results_file_is_read_incrementally(tmp_path):
    path = tmp_path / "r.jsonl"
    c = _Campaign(4, quiet=True)
    reader = _ResultsReader(str(path), c)
    reader.read()  # no file yet: nothing, no error
    lines = [json.dumps(_result(i, True)) for i in range(1, 5)]
    path.write_text(lines[0] + "\n" + lines[1] + "\n" + lines[2][:10])  # the third is being written
    reader.read()
    assert c.results.total == 2
    with open(path, "a") as fh:
        fh.write(lines[2][10:] + "\n" + lines[3] + "\n")
    reader.read()
    reader.read()
    assert [r["throw_index"] for r in c.results] == [1, 2, 3, 4]
    assert reader.offset == path.stat().st_size
