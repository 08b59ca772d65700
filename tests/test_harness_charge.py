"""Lockstep that charges compute time: a tick's command reaches the simulated vehicle as much later
on the virtual clock as the tick was charged (gcs.harness.charge); off, nothing is held."""

import json

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav2

from gcs.harness.charge import MEASURED, NO_CHARGE, Charger, ComputeCharge, charge_from_arg
from gcs.harness.lockstep import MAVLINK_UP, LockstepFlight
from sim_bridge.config import default_sitl_config


class _Arrivals:
    """The simulated vehicle's MAVLink endpoint: when (world time) each SET_ATTITUDE_TARGET was read,
    and the tick time it carries (time_boot_ms: the sending tick's clock, in whole ms)."""

    def __init__(self, inner, clock) -> None:
        self.inner, self.clock = inner, clock
        self.codec = mav2.MAVLink(None)
        self.seen: list[tuple[float, float]] = []  # (read at [s], sent at [s, ms resolution])

    @property
    def address(self):
        return self.inner.address

    def sendto(self, data, addr) -> None:
        self.inner.sendto(data, addr)

    def recvfrom(self):
        got = self.inner.recvfrom()
        if got is not None:
            for m in self.codec.parse_buffer(got[0]) or []:
                if m.get_type() == "SET_ATTITUDE_TARGET":
                    self.seen.append((self.clock(), m.time_boot_ms * 1e-3))
        return got

    def recvfrom_timestamped(self):
        got = self.recvfrom()
        return None if got is None else (got[0], got[1], None)

    def close(self) -> None:
        self.inner.close()


def _fly(charge: ComputeCharge, seconds: float = 3.0) -> tuple[LockstepFlight, _Arrivals, list[float]]:
    box: dict = {}

    def tap(name, transport):
        if name != MAVLINK_UP:
            return transport
        box["tap"] = _Arrivals(transport, lambda: box["flight"].world.t_s)
        return box["tap"]

    f = box["flight"] = LockstepFlight(default_sitl_config(), throws=0, seed=3, wrap=tap, charge=charge)
    ticks = []
    try:
        while f.t < seconds:
            f.tick()
            ticks.append(f.t)
    finally:
        f.close()
    return f, box["tap"], ticks


def _delays(tap: _Arrivals) -> np.ndarray:
    return np.array([read - sent for read, sent in tap.seen])


def test_uncharged_commands_arrive_at_their_tick():
    _, tap, ticks = _fly(NO_CHARGE)
    d = _delays(tap)
    assert len(d) > 100
    # read at the world step of the tick's own instant; the stamp is the tick time cut to whole ms
    assert d.min() >= -1e-9 and d.max() <= 1e-3 + 1e-9
    assert np.allclose(np.diff(ticks), 1.0 / default_sitl_config().controller.rate_hz)


def test_a_recorded_30_ms_charge_delays_every_command_by_30_ms():
    f, tap, ticks = _fly(ComputeCharge("recorded", (0.030,)))
    d = _delays(tap)
    assert len(d) > 50
    assert d.min() >= 0.030 - 1e-9 and d.max() <= 0.031 + 1e-9, (d.min(), d.max())
    # the loop was busy 30 ms a tick: the next tick waited for it (its frames queued meanwhile)
    assert np.diff(ticks).min() >= 0.030 - 1e-9
    s = f.charger.summary()
    assert s["ticks"] == len(ticks) and s["charged_ms"]["p50"] == pytest.approx(30.0, rel=0.01)
    assert s["ticks_late"] == len(ticks) - 1


def test_measured_charge_delays_commands_by_this_machine_s_compute():
    f, tap, _ = _fly(ComputeCharge(MEASURED), seconds=1.5)
    d = _delays(tap)
    assert len(d) > 50
    # each command leaves at its sendto's wall offset into the tick, rounded up to the physics step:
    # later than uncharged, and never later than the tick's whole (charged) time plus that step
    step = 1.0 / f.cfg.sim.vehicle.physics_rate_hz
    assert d.min() >= step - 1e-9
    assert d.max() <= f.charger.charged_max_s + 2 * step + 1e-3


def test_recorded_charges_are_drawn_with_the_seed():
    charge = ComputeCharge("recorded", (0.001, 0.002, 0.004))

    def draws(seed):
        c = Charger(charge, 1e-3, seed)
        out = []
        for k in range(50):
            c.begin(0.0)
            c.end(k * 0.005, 0.0)
            out.append(c.last_charge_s)
        return out

    assert draws(1) == draws(1) != draws(2)
    assert set(draws(1)) == {0.001, 0.002, 0.004}


def test_charge_argument(tmp_path):
    assert charge_from_arg("off") == NO_CHARGE and not NO_CHARGE.on
    assert charge_from_arg("measured").mode == MEASURED
    good = tmp_path / "lat.json"
    good.write_text(json.dumps([0.001, 0.0025, 0]))
    c = charge_from_arg(str(good))
    assert c.mode == "recorded" and c.samples_s == (0.001, 0.0025, 0.0) and c.source == str(good)
    for text, why in (("[]", "non-empty JSON list"), ('{"a": 1}', "non-empty JSON list"), ("[0.1, -0.002]", "item 1"),
                      ("[NaN]", "item 0"), ('[0.1, "x"]', "item 1"), ("[true]", "item 0"), ("[0.1", "not JSON")):
        bad = tmp_path / "bad.json"
        bad.write_text(text)
        with pytest.raises(ValueError, match=why):
            charge_from_arg(str(bad))
    with pytest.raises(ValueError, match="not off, measured or a readable file"):
        charge_from_arg(str(tmp_path / "absent.json"))
