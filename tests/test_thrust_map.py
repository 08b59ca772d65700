"""ThrustMap: the one place thrust is scaled (linear and quadratic, clipping, round trip)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.config import ThrustMapConfig, config_from_mapping
from gcs.io.thrust_map import ThrustMap


def test_from_config_default_and_override():
    cfg = config_from_mapping({"vehicle": {"thrust_map": {"kind": "quadratic", "a_full_mps2": 25.0}}})
    tm = ThrustMap.from_config(cfg.vehicle.thrust_map)
    assert tm == ThrustMap("quadratic", 25.0)
    assert ThrustMap.from_config(ThrustMapConfig()) == ThrustMap("linear", 20.0)


def test_linear_values():
    tm = ThrustMap("linear", 20.0)
    assert tm.throttle(0.0) == 0.0
    assert tm.throttle(9.81) == pytest.approx(9.81 / 20.0)
    assert tm.throttle(20.0) == 1.0
    assert tm.accel(0.5) == pytest.approx(10.0)


def test_quadratic_values():
    tm = ThrustMap("quadratic", 20.0)
    assert tm.throttle(5.0) == pytest.approx(0.5)
    assert tm.accel(0.5) == pytest.approx(5.0)
    assert tm.throttle(20.0) == 1.0


@pytest.mark.parametrize("kind", ["linear", "quadratic"])
def test_clipping_flagged(kind):
    tm = ThrustMap(kind, 20.0)
    assert tm.throttle_clipped(25.0) == (1.0, True)
    assert tm.throttle_clipped(-1.0) == (0.0, True)
    thr, clipped = tm.throttle_clipped(10.0)
    assert not clipped and 0.0 < thr < 1.0
    assert tm.throttle_clipped(20.0) == (1.0, False)
    assert tm.throttle_clipped(0.0) == (0.0, False)


@pytest.mark.parametrize("kind", ["linear", "quadratic"])
@settings(max_examples=300, deadline=None)
@given(a=st.floats(0.0, 60.0), a_full=st.floats(1.0, 200.0))
def test_round_trip(kind, a, a_full):
    tm = ThrustMap(kind, a_full)
    thr, clipped = tm.throttle_clipped(a)
    assert 0.0 <= thr <= 1.0
    assert clipped == (a > a_full)
    assert tm.accel(thr) == pytest.approx(min(a, a_full), rel=1e-12, abs=1e-12)
    # and the other way round
    assert tm.throttle(tm.accel(thr)) == pytest.approx(thr, rel=1e-12, abs=1e-12)


def test_monotone_and_array_accel():
    for kind in ("linear", "quadratic"):
        tm = ThrustMap(kind, 18.0)
        thr = np.linspace(0.0, 1.0, 101)
        a = tm.accel(thr)
        assert isinstance(a, np.ndarray) and a.shape == thr.shape
        assert np.all(np.diff(a) > 0)
        assert isinstance(tm.accel(0.3), float)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, "3", None, True])
def test_rejects_bad_thrust(bad):
    with pytest.raises(ValueError):
        ThrustMap("linear", 20.0).throttle(bad)


@pytest.mark.parametrize("bad", [math.nan, -0.1, 1.1, [0.5, math.inf]])
def test_rejects_bad_throttle(bad):
    with pytest.raises(ValueError):
        ThrustMap("quadratic", 20.0).accel(bad)


@pytest.mark.parametrize("kind, a_full", [("cubic", 20.0), ("linear", 0.0), ("linear", -3.0),
                                          ("linear", math.nan), ("linear", math.inf), ("linear", "20")])
def test_rejects_bad_map(kind, a_full):
    with pytest.raises(ValueError):
        ThrustMap(kind, a_full)
