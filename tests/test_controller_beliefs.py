"""What the controller learns expires: the pure tick on synthetic inputs (no simulator).

The hover law's integral is a learnt acceleration offset, fed forward into planned
flight. It may learn only while the vehicle flies our setpoints, it is forgotten
when control is regained, and a vehicle seen outside the flight volume drops it.
"""

import numpy as np
import pytest

from gcs.config import default_config
from gcs.mission.controller import Controller, Mode, TickInput, VehicleEstimate

DT = 0.005


def _estimate(t, p, v=(0.0, 0.0, 0.0)):
    return VehicleEstimate(t, np.array(p, dtype=float), np.array(v, dtype=float), np.zeros(3), np.eye(3))


class Driver:
    """Ticks a Controller with a vehicle estimate the test chooses."""

    def __init__(self):
        self.cfg = default_config()
        self.c = Controller(self.cfg, throws=0)
        self.t = 0.0
        self.hover = np.array(self.cfg.arena.hover_point_m, dtype=float)

    def tick(self, p, armed=True, offboard=True, link=True, v=(0.0, 0.0, 0.0)):
        self.t += DT
        return self.c.tick(TickInput(self.t, _estimate(self.t, p, v), True, link, armed, offboard))

    def to_takeoff(self):
        """WAIT -> PRESTREAM -> OFFBOARD -> ARM -> TAKEOFF on the ground, as the autopilot confirms."""
        ground = self.hover * np.array([1.0, 1.0, 0.0])
        for _ in range(int(self.cfg.mavlink.setpoint_prestream_s / DT) + 5):
            self.tick(ground, armed=False, offboard=False)
        self.tick(ground, armed=False, offboard=True)
        out = self.tick(ground, armed=True, offboard=True)
        assert self.c.mode is Mode.TAKEOFF, self.c.mode
        return out


BELOW = np.array([0.0, 0.0, 0.03])  # under the hover point: the linear law, its output not clipped


def _thrusts_below_the_hover_point(d, n, **kw):
    """Thrust commands with the vehicle held BELOW the hover point, all from the linear law."""
    outs = [d.tick(d.hover - BELOW, **kw) for _ in range(n)]
    assert all("linear law" in o.reason for o in outs[1:]), outs[-1].reason
    return [o.thrust_mps2 for o in outs]


def test_the_offset_learns_only_while_our_setpoints_are_flown():
    d = Driver()
    d.to_takeoff()
    flown = _thrusts_below_the_hover_point(d, 100)
    assert flown[-1] > flown[1] + 0.3, "the integral did not act"  # the error is integrated: thrust grows
    # the vehicle leaves offboard (its own failsafe): the hover command is still streamed, but learns nothing
    ignored = _thrusts_below_the_hover_point(d, 100, offboard=False)
    assert d.c.mode is Mode.OFFBOARD
    assert max(ignored) - min(ignored) < 1e-9
    # control regained: what was learnt before the gap is forgotten, the command is a fresh law's
    d.tick(d.hover - BELOW, offboard=True)
    fresh = Driver()
    fresh.to_takeoff()
    again = d.tick(d.hover - BELOW).thrust_mps2
    first = fresh.tick(fresh.hover - BELOW).thrust_mps2
    assert again == pytest.approx(first, abs=0.05) and again < flown[-1] - 0.3


def test_a_vehicle_outside_the_volume_drops_the_offset_and_is_flown_back():
    d = Driver()
    d.to_takeoff()
    _thrusts_below_the_hover_point(d, 200)
    hi = np.asarray(d.c.flight_volume.hi)
    above = np.array([d.hover[0], d.hover[1], hi[2] + 0.3])
    out = d.tick(above, v=(0.0, 0.0, 0.5))
    assert "outside the flight volume by 0.30 m" in out.event
    assert out.thrust_mps2 < d.cfg.vehicle.g_mps2  # braking the climb, then descending
    assert "outside" not in d.tick(above, v=(0.0, 0.0, 0.4)).event  # said once per excursion
    inside = d.tick(d.hover)
    assert "outside" not in inside.event
    # the drop is seen in the command: back at the hover point the law starts from no offset
    fresh = Driver()
    fresh.to_takeoff()
    for _ in range(3):
        a, b = d.tick(d.hover).thrust_mps2, fresh.tick(fresh.hover).thrust_mps2
    assert a == pytest.approx(b, abs=0.05)


def test_plans_keep_the_margin_inside_the_volume():
    """Plans keep arena.plan_margin_m inside the flight volume; a vehicle that tracking error carried
    into the margin is planned back inside it without leaving the flight volume."""
    d = Driver()
    d.to_takeoff()
    margin = d.cfg.arena.plan_margin_m
    assert margin > 0
    lo, hi = np.asarray(d.c.flight_volume.lo), np.asarray(d.c.flight_volume.hi)
    assert np.allclose(d.c.plan_volume.hi, hi - margin) and np.allclose(d.c.plan_volume.lo, lo + margin)
    p = np.array([hi[0] - 0.4 * margin, d.hover[1], hi[2] - 0.4 * margin])  # in the margin, at rest
    out = d.tick(p)
    assert out.plan is not None and out.plan.ok, out.reason
    ts = np.linspace(0.0, out.plan.time_to_rest, 400)
    path = np.array([out.plan.sample(t)[0] for t in ts])
    assert np.all(path <= hi) and np.all(path >= lo - [0, 0, np.inf])
    assert d.c.plan_volume.contains(path[-1])


def test_an_interception_ends_coming_to_rest_at_the_quickest_stop_inside_the_planning_volume():
    """Not at the rest point of the throw's last plan (a best effort's weak axis may rest metres away):
    the recovery's goal is where braking from the state at the end ends, clipped to the planning volume."""
    from gcs.planning import stopping_point
    d = Driver()
    d.to_takeoff()
    for p, v in [((0.48, -0.08, 2.27), (0.62, 0.65, 1.73)), ((2.5, 0.0, 3.3), (4.0, 0.0, 3.0))]:
        d.t += DT
        inp = TickInput(d.t, _estimate(d.t, p, v), True, True, True, True)
        a0 = d.c.hover_law.a0(inp.vehicle)  # plans start from the reference's acceleration (DESIGN 10)
        out = d.c.recovery.stop_intercept(inp, "interception time passed; coming to rest")
        assert d.c.mode is Mode.RECOVER
        want = np.clip(stopping_point(p, v, a0, d.c.limits), d.c.plan_volume.lo, d.c.plan_volume.hi)
        assert np.allclose(d.c.recovery.state.rest_point, want) and np.allclose(out.target_m, want)
    assert np.allclose(want[[0, 2]], [d.c.plan_volume.hi[0], d.c.plan_volume.hi[2]])  # braking past the walls: at them


def test_while_the_vehicle_flies_its_own_failsafe_the_streamed_setpoint_is_the_bounded_hover_law():
    """While the vehicle flies a failsafe of its own (offboard lost: PX4 lands on its own), the hover
    command is still streamed, and the vehicle flies it the moment it switches back. As to-rest plans,
    each started from the last one's acceleration reference that nobody flew, it had wound up to full
    thrust and a roll rate of 6-8 rad/s within 0.3 s (PX4 fault campaign: a 1 s uplink loss, then 0.8 m
    out of the volume). It must be a law of the measured state alone, bounded, learning nothing."""
    away = np.array([-0.15, 0.7, 0.8])  # where the autopilot's own landing holds it, 0.8 m from the hover point
    d = Driver()
    d.to_takeoff()
    for _ in range(40):  # flying our plans towards the hover point
        assert "linear law" not in d.tick(d.hover - np.array([0.0, 0.0, 0.6])).reason
    streamed = [d.tick(away, offboard=False) for _ in range(200)]  # 1 s of the vehicle's own failsafe
    assert d.c.mode is Mode.OFFBOARD and all(o.send for o in streamed)
    assert all("linear law" in o.reason for o in streamed)
    thrusts = [o.thrust_mps2 for o in streamed]
    rates = [float(np.max(np.abs(o.body_rates_flu_radps[:2]))) for o in streamed]
    # nothing changes while the state does not: the command is the same at every tick...
    assert max(thrusts) - min(thrusts) < 1e-6 and max(rates) - min(rates) < 1e-6
    # ...the one a controller that never flew streams from that state...
    fresh = Driver()
    fresh.to_takeoff()
    first = fresh.tick(away, offboard=False)
    assert thrusts[-1] == pytest.approx(first.thrust_mps2, abs=1e-6)
    assert np.allclose(streamed[-1].body_rates_flu_radps, first.body_rates_flu_radps, atol=1e-6)
    # ...and bounded: the linear law's acceleration clip, the rate limit
    assert thrusts[-1] <= d.cfg.vehicle.g_mps2 + 4.0 + 1e-9 and rates[-1] <= d.cfg.vehicle.body_rate_max_radps
