"""Per-ball and per-burst figures of a run whose thrower throws bursts (``sim.thrower.burst`` > 1).

Counted as each burst is decided, so they cover every ball however many results are kept. A burst
is *complete* when it has as many balls as the thrower throws (the last burst of a run can be cut
short by the number of throws); the per-burst figures count complete bursts only. A burst's truth
comes two ways: every ball truth feasible alone (``gcs.harness.truth.TruthCheck``, each from the
vehicle's true state at that ball's own reaction point), and a chain through every ball feasible
(``BurstTruthCheck``, the results' ``burst_truth_feasible``): the campaign's target counts the latter.
"""

from __future__ import annotations

from typing import Iterable, Sequence

BALL_KEYS = ("thrown", "detected", "attempted", "hits", "truth_feasible", "hits_among_truth_feasible",
             "truth_unknown")
BURST_KEYS = ("bursts", "complete_bursts", "bursts_all_hit", "bursts_all_truth_feasible",
              "bursts_all_hit_among_all_truth_feasible", "bursts_truth_unknown", "bursts_chain_truth_feasible",
              "bursts_all_hit_among_chain_truth_feasible", "bursts_chain_truth_unknown", "no_ball_detections")


class BurstCounts:
    """The figures of ``balls_per_burst``-ball bursts, fed one decided burst at a time."""

    def __init__(self, balls_per_burst: int) -> None:
        if balls_per_burst < 2:
            raise ValueError(f"BurstCounts: a burst has at least 2 balls, got {balls_per_burst}")
        self.balls_per_burst = balls_per_burst
        self.per_ball = [dict.fromkeys(BALL_KEYS, 0) for _ in range(balls_per_burst)]
        self.burst = dict.fromkeys(BURST_KEYS, 0)
        self.hits_per_burst = [0] * (balls_per_burst + 1)  # complete bursts by how many of their balls were hit

    def add_burst(self, balls: Sequence[dict], no_ball_detections: int = 0) -> None:
        """One burst's decided results (``ball_in_burst``, ``hit``, ``decision``, ``truth_feasible``, and
        ``burst_truth_feasible`` when the burst was checked as a chain); ``no_ball_detections``: its
        records whose track no ball's true path explains (``gcs.harness.matching.NO_BALL``)."""
        for r in balls:
            c = self.per_ball[int(r["ball_in_burst"]) - 1]
            tf = r["truth_feasible"]
            c["thrown"] += 1
            c["detected"] += r["decision"] != "not detected"
            c["attempted"] += r["decision"] == "accepted"
            c["hits"] += bool(r["hit"])
            c["truth_feasible"] += tf is True
            c["hits_among_truth_feasible"] += tf is True and bool(r["hit"])
            c["truth_unknown"] += tf is None
        b = self.burst
        b["bursts"] += 1
        b["no_ball_detections"] += no_ball_detections
        if len(balls) != self.balls_per_burst:
            return
        hits = sum(bool(r["hit"]) for r in balls)
        all_tf = all(r["truth_feasible"] is True for r in balls)
        b["complete_bursts"] += 1
        b["bursts_all_hit"] += hits == len(balls)
        b["bursts_all_truth_feasible"] += all_tf
        b["bursts_all_hit_among_all_truth_feasible"] += all_tf and hits == len(balls)
        b["bursts_truth_unknown"] += any(r["truth_feasible"] is None for r in balls)
        chain = balls[0].get("burst_truth_feasible")
        b["bursts_chain_truth_feasible"] += chain is True
        b["bursts_all_hit_among_chain_truth_feasible"] += chain is True and hits == len(balls)
        b["bursts_chain_truth_unknown"] += chain is None
        self.hits_per_burst[hits] += 1

    def figures(self) -> dict:
        """JSON-ready: the burst counts, the balls, complete bursts by hits and one entry per ball index."""
        balls = sum(c["thrown"] for c in self.per_ball)
        return dict(balls_per_burst=self.balls_per_burst, balls=balls,
                    balls_hit=sum(c["hits"] for c in self.per_ball), **self.burst,
                    complete_bursts_by_hits=list(self.hits_per_burst),
                    per_ball=[dict(ball=i + 1, **c) for i, c in enumerate(self.per_ball)])


def merge_figures(parts: Iterable[dict | None]) -> dict | None:
    """The figures of several flights of one run (chunks) summed; None when none has any."""
    parts = [p for p in parts if p is not None]
    if not parts:
        return None
    n = parts[0]["balls_per_burst"]
    if any(p["balls_per_burst"] != n for p in parts):
        raise ValueError("merge_figures: the flights throw bursts of different sizes")
    m = dict(balls_per_burst=n, **{k: sum(p[k] for p in parts) for k in ("balls", "balls_hit") + BURST_KEYS})
    m["complete_bursts_by_hits"] = [sum(p["complete_bursts_by_hits"][h] for p in parts) for h in range(n + 1)]
    m["per_ball"] = [dict(ball=i + 1, **{k: sum(p["per_ball"][i][k] for p in parts) for k in BALL_KEYS})
                     for i in range(n)]
    return m


def describe(f: dict) -> list[str]:
    """The figures as text lines (``gcs sitl`` and ``gcs campaign``): the bursts, then one per ball index."""
    hit, n = f["bursts_all_hit"], f["complete_bursts"]
    alone, n_alone = f["bursts_all_hit_among_all_truth_feasible"], f["bursts_all_truth_feasible"]
    chain, n_chain = f["bursts_all_hit_among_chain_truth_feasible"], f["bursts_chain_truth_feasible"]
    unknown = f", {f['bursts_chain_truth_unknown']} unknown" if f["bursts_chain_truth_unknown"] else ""
    by_hits = ", ".join(f"{h}: {c}" for h, c in enumerate(f["complete_bursts_by_hits"]))
    no_ball = f"; {f['no_ball_detections']} records near no ball" if f["no_ball_detections"] else ""
    lines = [f"bursts of {f['balls_per_burst']}: {f['balls_hit']}/{f['balls']} balls hit; every ball hit in "
             f"{hit} of {n} complete bursts ({_share(hit, n)}); in {chain} of {n_chain} truth feasible as one "
             f"chain ({_share(chain, n_chain)}{unknown}); in {alone} of {n_alone} whose every ball is truth "
             f"feasible alone ({_share(alone, n_alone)}); complete bursts by balls hit {by_hits}{no_ball}"]
    for c in f["per_ball"]:
        unknown = f", {c['truth_unknown']} unknown" if c["truth_unknown"] else ""
        lines.append(f"  ball {c['ball']}: {c['hits']}/{c['thrown']} hit, {c['detected']} detected, "
                     f"{c['attempted']} attempted; truth feasible alone {c['truth_feasible']} (hits among them "
                     f"{c['hits_among_truth_feasible']}{unknown})")
    return lines


def _share(k: int, n: int) -> str:
    return f"{100 * k / n:.1f}%" if n else "n/a"
