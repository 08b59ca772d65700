"""Streaming quantiles against numpy.percentile (the oracle) on seeded data, and the bounded recent log."""

import math

import numpy as np
import pytest

from gcs.loop import LoopStats, percentiles
from gcs.streaming_stats import QuantileSketch, RecentLog

QS = (0, 1, 5, 25, 50, 75, 90, 99, 99.9, 100)


def _datasets(seed: int):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 30000))
    scale = float(rng.choice([1e-3, 1.0, 250.0]))
    kind = seed % 5
    if kind == 0:
        x = rng.lognormal(0.0, 1.5, n)
    elif kind == 1:
        x = rng.exponential(1.0, n)
    elif kind == 2:
        x = rng.uniform(0.5, 2.0, n)
    elif kind == 3:  # a tick-time-like mixture: a body and a far tail
        x = np.where(rng.random(n) < 0.98, rng.normal(1.0, 0.1, n) ** 2, rng.uniform(5.0, 50.0, n))
    else:  # few distinct values (ties)
        x = rng.integers(1, 6, n).astype(float)
    return x * scale


@pytest.mark.parametrize("seed", range(60))
def test_quantiles_within_the_stated_relative_error_of_numpy(seed):
    x = _datasets(seed)
    s = QuantileSketch(relative_accuracy=0.005)
    s.extend(x.tolist())
    for q, est in zip(QS, s.quantiles(q / 100 for q in QS)):
        exact = float(np.percentile(x, q))
        assert abs(est - exact) <= 0.005 * abs(exact) * (1 + 1e-9), (q, est, exact)
    assert s.count == x.size and s.min == x.min() and s.max == x.max() and s.last == x[-1]
    assert s.mean == pytest.approx(float(np.mean(x)), rel=1e-9)
    assert s.rms == pytest.approx(float(np.sqrt(np.mean(x ** 2))), rel=1e-9)


def test_a_coarser_sketch_is_coarser_but_still_within_its_bound():
    rng = np.random.default_rng(7)
    x = rng.lognormal(0.0, 1.0, 20000)
    errs = {}
    for alpha in (0.001, 0.01, 0.05):
        s = QuantileSketch(relative_accuracy=alpha)
        s.extend(x)
        rel = [abs(s.quantile(q / 100) - np.percentile(x, q)) / np.percentile(x, q) for q in QS]
        assert max(rel) <= alpha * (1 + 1e-9)
        errs[alpha] = max(rel)
    assert errs[0.001] < errs[0.05]  # the bound is not met by accident: accuracy follows alpha


def test_mixed_signs_and_zeros():
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.normal(0, 1, 5000), np.zeros(100), -rng.lognormal(0, 1, 100)])
    rng.shuffle(x)
    s = QuantileSketch(relative_accuracy=0.01, min_abs=1e-12)
    s.extend(x)
    for q in QS:
        lo, hi = np.percentile(x, q, method="lower"), np.percentile(x, q, method="higher")
        bound = 0.01 * max(abs(lo), abs(hi)) + 1e-12
        assert abs(s.quantile(q / 100) - np.percentile(x, q)) <= bound * (1 + 1e-9)


def test_memory_is_bounded_and_collapsing_keeps_the_high_quantiles():
    rng = np.random.default_rng(11)
    x = rng.lognormal(0.0, 1.0, 100_000)
    s = QuantileSketch()
    s.extend(x)
    assert s.buckets < 3000 and s.collapsed == 0  # ~230 buckets per decade at 0.5 %
    capped = QuantileSketch(max_buckets=400)  # the top 400 buckets span a factor e^4: from max ~70 down to ~1.3
    capped.extend(x)
    assert capped.buckets <= 400 and capped.collapsed > 0
    for q in (90, 99, 99.9):
        exact = np.percentile(x, q)
        assert abs(capped.quantile(q / 100) - exact) <= 0.005 * exact * (1 + 1e-9)
    assert capped.quantile(0.01) > np.percentile(x, 1) * 1.5  # the merged low end is coarse, as documented


def test_merge_is_the_same_as_one_sketch_of_everything():
    rng = np.random.default_rng(5)
    a, b = rng.exponential(1.0, 3000), rng.exponential(3.0, 5000)
    sa, sb, sab = QuantileSketch(), QuantileSketch(), QuantileSketch()
    sa.extend(a)
    sb.extend(b)
    sab.extend(np.concatenate([a, b]))
    sa.merge(sb)
    assert sa.quantiles([0.1, 0.5, 0.99]) == sab.quantiles([0.1, 0.5, 0.99])
    assert sa.count == sab.count and sa.max == sab.max
    with pytest.raises(ValueError):
        sa.merge(QuantileSketch(relative_accuracy=0.01))


def test_bad_values_are_counted_not_stored():
    s = QuantileSketch()
    assert s.quantile(0.5) is None and s.mean is None and s.rms is None and len(s) == 0
    for v in (math.nan, math.inf, -math.inf):
        s.append(v)
    assert s.count == 0 and s.non_finite == 3
    s.append(2.0)
    assert s.quantile(0.0) == 2.0 == s.quantile(1.0)  # clamped to the exact min and max
    with pytest.raises(ValueError):
        s.quantile(1.5)
    with pytest.raises(ValueError):
        QuantileSketch(relative_accuracy=0.0)


def test_loop_stats_keep_sketches_and_percentiles_reads_both():
    st = LoopStats()
    for v in range(1, 101):
        st.latency_ms.append(float(v))
    assert percentiles(st.latency_ms) .keys() == percentiles([1.0, 2.0]).keys() == {"p50", "p99"}
    assert percentiles(st.latency_ms)["p50"] == pytest.approx(50.5, rel=0.005)
    assert percentiles([]) == {"p50": None, "p99": None} == percentiles(QuantileSketch())
    for i in range(5000):
        st.events.append((float(i), "e"))
    assert len(st.events) == 1000 and st.events.total == 5000 and st.events[0] == (4000.0, "e")


def test_recent_log_counts_what_it_drops():
    r = RecentLog(3)
    r.extend(range(10))
    r.append(10)
    assert list(r) == [8, 9, 10] and r.total == 11 and r.dropped == 8
    with pytest.raises(ValueError):
        RecentLog(0)
