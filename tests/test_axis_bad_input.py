"""Bad input to the per-axis planner: a ValueError naming the argument; extreme finite input: an answer in bounded time."""

from __future__ import annotations

import math
import re
import signal
from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.planning import intercept, reachable_interval, to_rest, to_rest_duration

GOOD = dict(q0=1.0, v0=-2.0, a0=0.5, q_f=3.0, q_hat=1.1, t_hat=0.2, a_lo=-4.0, a_hi=6.0, j_max=50.0)
SIGNATURES = {
    to_rest: ("q0", "v0", "a0", "q_f", "a_lo", "a_hi", "j_max"),
    to_rest_duration: ("q0", "v0", "a0", "q_f", "a_lo", "a_hi", "j_max"),
    reachable_interval: ("q0", "v0", "a0", "t_hat", "a_lo", "a_hi", "j_max"),
    intercept: ("q0", "v0", "a0", "q_hat", "t_hat", "a_lo", "a_hi", "j_max"),
}
VECTORISED = (to_rest_duration, reachable_interval)
CASES = [(f, name) for f, names in SIGNATURES.items() for name in names]


def call(f, **override):
    args = [override.get(n, GOOD[n]) for n in SIGNATURES[f]]
    return f(*args)


def raises_naming(name):
    # the argument's name as a word of the message (so "a0" is not satisfied by "a_lo")
    return pytest.raises(ValueError, match=rf"(?<![A-Za-z0-9_]){re.escape(name)}(?![A-Za-z0-9_])")


def test_good_arguments_are_accepted():
    for f in SIGNATURES:
        call(f)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize("f,name", CASES, ids=[f"{f.__name__}-{n}" for f, n in CASES])
def test_non_finite_argument_is_named(f, name, bad):
    with raises_naming(name):
        call(f, **{name: bad})


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize(
    "f,name", [c for c in CASES if c[0] in VECTORISED], ids=[f"{f.__name__}-{n}" for f, n in CASES if f in VECTORISED]
)
def test_non_finite_element_of_an_array_is_named(f, name, bad):
    arr = np.full(5, GOOD[name])
    arr[3] = bad
    with raises_naming(name):
        call(f, **{name: arr})


BAD_BOUNDS = [("a_lo", 0.0), ("a_lo", 1.0), ("a_lo", 1e-300), ("a_hi", 0.0), ("a_hi", -1.0), ("a_hi", -1e-300)]
BAD_JERK = [("j_max", 0.0), ("j_max", -5.0), ("j_max", -1e-300)]
BAD_TIME = [("t_hat", -1e-9), ("t_hat", -1.0)]


@pytest.mark.parametrize("name,value", BAD_BOUNDS + BAD_JERK)
@pytest.mark.parametrize("f", list(SIGNATURES), ids=[f.__name__ for f in SIGNATURES])
def test_bad_bounds_are_named(f, name, value):
    with raises_naming(name):
        call(f, **{name: value})


@pytest.mark.parametrize("name,value", BAD_BOUNDS + BAD_JERK + BAD_TIME)
@pytest.mark.parametrize("f", VECTORISED, ids=[f.__name__ for f in VECTORISED])
def test_bad_bound_in_an_array_is_named(f, name, value):
    if name not in SIGNATURES[f]:
        pytest.skip("not an argument of this function")
    arr = np.full(4, GOOD[name])
    arr[2] = value
    with raises_naming(name):
        call(f, **{name: arr})


@pytest.mark.parametrize("name,value", BAD_TIME)
@pytest.mark.parametrize("f", [reachable_interval, intercept], ids=["reachable_interval", "intercept"])
def test_negative_t_hat_is_named(f, name, value):
    with raises_naming(name):
        call(f, **{name: value})


def test_boundary_values_are_accepted():
    # t_hat = 0 and tiny but valid bounds are not errors
    assert intercept(0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 1.0, 1.0) is not None
    lo, hi = reachable_interval(0.0, 0.0, 0.0, 0.0, -1.0, 1.0, 1.0)
    assert float(lo) == float(hi) == 0.0


# --------------------------------------------------------------------------- extreme finite input


class CallTimeout(Exception):
    pass


@contextmanager
def time_limit(seconds: float):
    """Abort a call that does not return (an infinite loop) instead of hanging the suite."""

    def handler(signum, frame):
        raise CallTimeout(f"call did not return within {seconds} s")

    old = signal.signal(signal.SIGALRM, handler)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def magnitude(lo_exp=-6, hi_exp=6):
    return st.floats(min_value=lo_exp, max_value=hi_exp).map(lambda e: 10.0**e)


signed = st.one_of(st.just(0.0), st.tuples(st.sampled_from([-1.0, 1.0]), magnitude()).map(lambda t: t[0] * t[1]))


@st.composite
def extreme_problem(draw):
    a_lo = -draw(magnitude())
    a_hi = draw(magnitude())
    j_max = draw(magnitude())
    q0 = draw(signed)
    q_f = draw(st.one_of(st.just(q0), signed))
    v0 = draw(signed)
    where = draw(st.sampled_from(["in", "above", "below", "lo", "hi"]))
    u = draw(st.floats(0.0, 1.0))
    a0 = {
        "in": a_lo + u * (a_hi - a_lo),
        "above": a_hi + draw(magnitude()),
        "below": a_lo - draw(magnitude()),
        "lo": a_lo,
        "hi": a_hi,
    }[where]
    t_hat = draw(st.one_of(st.just(0.0), magnitude()))
    frac = draw(st.floats(0.0, 1.0))
    return q0, v0, a0, q_f, a_lo, a_hi, j_max, t_hat, frac


@pytest.fixture(scope="module")
def compiled_planner():
    """Compile the planner's kernels first, as `gcs fly` does before arming: a cold numba cache
    makes the first call take seconds of compilation, which is not what the bound is about."""
    from gcs.planning.warm import warm_up

    return warm_up()


# No hypothesis deadline: wall-clock per example on a shared 2-core machine measures the machine.
# The bound that matters is `time_limit`: a call that does not return within 5 s (a loop that does
# not terminate on extreme input) fails the example.
@settings(
    max_examples=250,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
@given(problem=extreme_problem())
def test_extreme_finite_input_returns_in_bounded_time(compiled_planner, problem):
    q0, v0, a0, q_f, a_lo, a_hi, J, t_hat, frac = problem
    with time_limit(5.0):
        m = to_rest(q0, v0, a0, q_f, a_lo, a_hi, J)
        assert math.isfinite(m.duration) and m.duration >= 0
        assert all(math.isfinite(x) for x in m.switch_times + m.jerks)
        d = to_rest_duration(q0, v0, a0, q_f, a_lo, a_hi, J)
        assert math.isfinite(float(d))
        lo, hi = (float(x) for x in reachable_interval(q0, v0, a0, t_hat, a_lo, a_hi, J))
        assert math.isfinite(lo) and math.isfinite(hi) and lo <= hi
        q_hat = lo + frac * (hi - lo)
        mi = intercept(q0, v0, a0, q_hat, t_hat, a_lo, a_hi, J)
        assert mi is not None
        assert math.isfinite(mi.duration) and mi.duration >= 0
        lo_e, hi_e = mi.extrema()
        assert math.isfinite(lo_e) and math.isfinite(hi_e)


def test_axis_maneuver_is_an_immutable_value():
    from gcs.planning import AxisManeuver

    m = to_rest(0.0, 1.0, 0.5, 2.0, -4.0, 6.0, 50.0)
    same = AxisManeuver(m.q0, m.v0, m.a0, list(m.jerks), np.array(m.switch_times))
    assert same == m and hash(same) == hash(m) and repr(same) == repr(m)
    assert AxisManeuver(m.q0 + 1.0, m.v0, m.a0, m.jerks, m.switch_times) != m
    assert m.duration == m.switch_times[-1] and len(m.jerks) == len(m.switch_times) <= 6
    for name in ("q0", "v0", "a0", "jerks", "switch_times", "duration", "anything"):
        with pytest.raises(AttributeError):
            setattr(m, name, 1.0)
    with pytest.raises(ValueError, match="switch times"):
        AxisManeuver(0.0, 0.0, 0.0, (1.0, -1.0), (0.5,))
    with pytest.raises(ValueError, match="at most 6"):
        AxisManeuver(0.0, 0.0, 0.0, (1.0,) * 7, tuple(0.1 * k for k in range(1, 8)))
    rest = AxisManeuver(2.0, 0.0, 0.0, (), ())
    assert rest.duration == 0.0 and rest.sample(1.0) == (2.0, 0.0, 0.0, 0.0)


def test_a_sequence_for_a_number_is_a_type_error():
    with pytest.raises(TypeError, match="real numbers"):
        to_rest([1.0], 0.0, 0.0, 1.0, -1.0, 1.0, 1.0)
    with pytest.raises(TypeError, match="real numbers"):
        intercept(0.0, 0.0, 0.0, 0.1, (0.5,), -1.0, 1.0, 1.0)
