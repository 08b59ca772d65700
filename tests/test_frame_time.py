"""FrameClock: server exposure stamps mapped to the local clock, on seeded streams with latency,
positive jitter, stalls with bunched delivery, drift, restarts and missing stamps."""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.io.frame_time import DEFAULT_WINDOW_S, FrameClock, FrameTime

RATE_HZ = 200.0
LATENCY_S = 0.004  # min latency: exposure -> arrival of an undelayed frame
JITTER_MEAN_S = 0.001
SERVER0_S = 427_000.0  # Motive's clock runs from its PC's boot: large stamps
LOCAL0_S = 12.0


@dataclass
class Stream:
    exposure_local: list[float]  # true exposure, local clock
    server: list[float]  # the stamps, server clock
    arrival: list[float]
    delay: list[float]  # arrival - (exposure + LATENCY_S) >= 0: jitter plus stalls


def make_stream(seed: int, seconds: float, drift_ppm: float = 0.0, stalls=(), rate_hz: float = RATE_HZ) -> Stream:
    """Frames at `rate_hz`; arrival = exposure + latency + exponential jitter; during each stall
    (start_s, length_s) of local time nothing arrives, then the held frames arrive in a bunch 20 us
    apart, in order; the server clock runs (1 + drift) times the local one."""
    rng = random.Random(seed)
    n = int(seconds * rate_hz)
    e = [LOCAL0_S + k / rate_hz for k in range(n)]
    s = [SERVER0_S + (x - LOCAL0_S) * (1.0 + drift_ppm * 1e-6) for x in e]
    a = [x + LATENCY_S + rng.expovariate(1.0 / JITTER_MEAN_S) for x in e]
    for start, length in stalls:
        t0, t1 = LOCAL0_S + start, LOCAL0_S + start + length
        held = [k for k in range(n) if t0 <= a[k] < t1]
        for i, k in enumerate(held):
            a[k] = t1 + 20e-6 * i
    for k in range(1, n):  # UDP on one path: in order
        a[k] = max(a[k], a[k - 1])
    return Stream(e, s, a, [ak - ek - LATENCY_S for ak, ek in zip(a, e)])


def run(clock: FrameClock, stream: Stream) -> list[FrameTime]:
    return [clock.stamp(s, a) for s, a in zip(stream.server, stream.arrival)]


def errors(out: list[FrameTime], stream: Stream) -> list[float]:
    """Mapped time minus the arrival time an undelayed frame would have had."""
    return [o.t_s - (e + LATENCY_S) for o, e in zip(out, stream.exposure_local)]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_mapped_times_sit_on_the_undelayed_arrival(seed):
    stream = make_stream(seed, 20.0, stalls=[(3.0, 0.15), (7.5, 0.2), (12.0, 0.1), (15.25, 0.18)])
    clock = FrameClock()
    out = run(clock, stream)
    err = errors(out, stream)
    assert all(o.source == "exposure" and not o.reset for o in out) and clock.resets == 0
    assert all(o.t_s <= a for o, a in zip(out, stream.arrival))
    # never earlier than the undelayed arrival (to rounding of the large stamps), never later than the
    # smallest delay seen so far in the window
    assert min(err) > -1e-9
    for k, ek in enumerate(err):
        assert ek <= stream.delay[k] + 1e-9
    settled = int(DEFAULT_WINDOW_S * RATE_HZ)
    assert max(err[settled:]) < 0.2e-3, "beyond the jitter floor"
    # the stalls delayed frames by up to 200 ms; their mapped times did not move
    assert max(stream.delay) > 0.1


def test_bunched_frames_keep_their_true_spacing_in_order():
    stream = make_stream(7, 6.0, stalls=[(2.0, 0.2), (4.0, 0.1)])
    out = run(FrameClock(), stream)
    bunched = [k for k in range(1, len(out)) if stream.arrival[k] - stream.arrival[k - 1] < 50e-6]
    assert len(bunched) > 50  # the stalls did bunch frames
    for k in bunched:
        gap = out[k].t_s - out[k - 1].t_s
        assert gap == pytest.approx(1.0 / RATE_HZ, abs=1e-9)
        assert stream.arrival[k] - stream.arrival[k - 1] < 1e-4  # while they arrived 20 us apart
    ts = [o.t_s for o in out]
    assert ts == sorted(ts)


@pytest.mark.parametrize("drift_ppm", [50.0, -50.0])
def test_server_clock_drift_is_tracked(drift_ppm):
    stream = make_stream(11, 40.0, drift_ppm=drift_ppm, stalls=[(10.0, 0.15), (30.0, 0.2)])
    clock = FrameClock()
    out = run(clock, stream)
    err = errors(out, stream)
    settled = int(DEFAULT_WINDOW_S * RATE_HZ)
    # untracked, 50 ppm over 40 s would be 2 ms; the sliding envelope lags by at most drift * window
    bound = 0.2e-3 + abs(drift_ppm) * 1e-6 * DEFAULT_WINDOW_S
    assert max(abs(x) for x in err[settled:]) < bound
    assert clock.resets == 0
    assert all(o.t_s <= a for o, a in zip(out, stream.arrival))


@pytest.mark.parametrize("first_stamp", [0.005, 0.0], ids=["small", "zero"])
def test_server_restart_rebases_within_one_frame(first_stamp):
    stream = make_stream(5, 6.0)
    k0 = 600  # Motive restarts: stamps start again near zero
    for k in range(k0, len(stream.server)):
        stream.server[k] = first_stamp + (k - k0) / RATE_HZ
    clock = FrameClock()
    out = run(clock, stream)
    first = k0 if first_stamp > 0 else k0 + 1  # a zero stamp is unusable: that frame is timed by its arrival
    if first_stamp == 0.0:
        assert out[k0].source == "arrival" and out[k0].t_s == stream.arrival[k0]
    assert out[first].reset and "went back" in out[first].reason
    assert out[first].t_s == pytest.approx(stream.arrival[first], abs=1e-9)
    assert clock.resets == 1 and sum(o.reset for o in out) == 1
    err = errors(out, stream)
    for k in range(first, len(out)):  # from the restart on, within that frame's delay at worst
        assert -1e-9 < err[k] <= stream.delay[first] + 1e-9
    assert max(err[first + int(DEFAULT_WINDOW_S * RATE_HZ):]) < 0.2e-3
    ts = [o.t_s for o in out[first:]]
    assert ts == sorted(ts)


def test_a_jump_of_server_time_rebases():
    stream = make_stream(9, 4.0)
    for k in range(400, len(stream.server)):
        stream.server[k] += 10.0  # server stamps skip ahead
    clock = FrameClock()
    out = run(clock, stream)
    assert out[400].reset and "jumped" in out[400].reason and out[400].t_s == stream.arrival[400]
    assert clock.resets == 1
    assert max(errors(out, stream)[400 + int(DEFAULT_WINDOW_S * RATE_HZ):]) < 0.2e-3


def test_a_stall_longer_than_the_jump_bound_heals_at_the_first_undelayed_frame():
    stream = make_stream(13, 6.0, stalls=[(1.5, 0.0)])
    # everything between 2.0 and 2.7 s arrives at 2.7 s: 700 ms late at first
    t1 = LOCAL0_S + 2.7
    held = [k for k in range(len(stream.arrival)) if LOCAL0_S + 2.0 <= stream.arrival[k] < t1]
    for i, k in enumerate(held):
        stream.arrival[k] = t1 + 20e-6 * i
    out = run(FrameClock(), stream)
    assert all(o.t_s <= a + 1e-12 for o, a in zip(out, stream.arrival))
    after = held[-1] + 1
    err = errors(out, stream)
    assert err[after] <= (stream.arrival[after] - stream.exposure_local[after] - LATENCY_S) + 1e-9
    assert max(err[after + int(DEFAULT_WINDOW_S * RATE_HZ):]) < 0.2e-3


@pytest.mark.parametrize("bad", [None, math.nan, math.inf, -math.inf, 0.0, -1.0])
def test_missing_stamps_fall_back_to_arrival_and_say_why(bad):
    clock = FrameClock()
    arrivals = [1.0 + 0.005 * k for k in range(10)]
    out = [clock.stamp(bad, a) for a in arrivals]
    assert [o.t_s for o in out] == arrivals
    assert all(o.source == "arrival" and not o.reset and o.reason for o in out)
    assert clock.fallback_reason == out[-1].reason and clock.fallbacks == 10 and clock.stamped == 0
    assert clock.offset_s is None
    # stamps come back: the clock uses them, and says the fallback is over
    back = clock.stamp(500.0, 1.06)
    assert back.source == "exposure" and back.t_s == pytest.approx(1.06) and clock.fallback_reason is None
    assert clock.stamp(500.005, 1.0651).t_s == pytest.approx(1.065, abs=1e-9)  # 0.1 ms later: a delayed frame


def test_arguments_are_checked():
    with pytest.raises(ValueError, match="window_s"):
        FrameClock(window_s=0.0)
    with pytest.raises(ValueError, match="jump_s"):
        FrameClock(jump_s=math.nan)
    with pytest.raises(ValueError, match="arrival_s"):
        FrameClock().stamp(1.0, math.inf)
    assert FrameClock().stamp("soon", 1.0).source == "arrival"  # type: ignore[arg-type]


def test_reset_forgets_the_offset():
    clock = FrameClock()
    clock.stamp(100.0, 5.0)
    assert clock.offset_s == pytest.approx(-95.0)
    clock.reset()
    assert clock.offset_s is None
    assert clock.stamp(3.0, 2.0).t_s == 2.0  # earlier than before the reset: allowed after one


@settings(max_examples=300, deadline=None)
@given(
    start=st.floats(min_value=1.0, max_value=1e6),
    steps=st.lists(st.tuples(
        st.one_of(st.floats(min_value=-0.05, max_value=0.05), st.floats(min_value=-2.0, max_value=2.0),
                  st.sampled_from([None, math.nan, 0.0, "zero"])),
        st.floats(min_value=0.0, max_value=0.3)),
        min_size=1, max_size=200),
)
def test_property_output_never_after_arrival_and_non_decreasing_between_resets(start, steps):
    clock = FrameClock()
    server, arrival, last = start, 0.0, None
    for ds, da in steps:
        arrival += da
        if ds is None or ds == "zero" or (isinstance(ds, float) and math.isnan(ds)):
            stamp = None if ds is None else (0.0 if ds == "zero" else math.nan)
        else:
            server += ds
            stamp = server
        out = clock.stamp(stamp, arrival)
        assert math.isfinite(out.t_s)
        assert out.t_s <= arrival
        if last is not None and not out.reset:
            assert out.t_s >= last
        last = out.t_s
