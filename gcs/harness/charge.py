"""Lockstep that charges compute time: a tick's sends leave when its compute would have ended.

On the virtual clock a tick takes no time: the command it sends reaches the simulated vehicle at
the tick's own instant, however long the planner ran. Charging puts that time back. While a tick
runs, everything the GCS sends (MAVLink and NatNet) is held (:class:`HeldSends`), then released
on the virtual clock at the tick's time plus its charge, rounded up to the physics grid so the
world reads it at its first step at or after that instant; the next tick cannot start before the
charged tick ended (its frames wait, as they do behind a slow tick in real time). Two charges:

* ``measured``: each send at its own wall-clock offset from the tick's start
  (``time.perf_counter``; with command first the answer leaves before the replan), the tick busy
  for its whole wall time. Not reproducible: it is this machine's speed, now.
* ``recorded``: a latency distribution (a JSON list of seconds, e.g. frame to command as ``gcs
  fly`` measured it), one sample a tick drawn with the flight's seed; every send of the tick
  leaves that much later, and the tick is busy for as long.

``off`` (the default) holds nothing: the flight is the uncharged lockstep, bit for bit.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from gcs.io.transport import Address, DatagramTransport
from gcs.streaming_stats import QuantileSketch

OFF, MEASURED, RECORDED = "off", "measured", "recorded"


@dataclass(frozen=True)
class ComputeCharge:
    """How a lockstep tick's compute time is charged to the virtual clock."""

    mode: str = OFF
    """off, measured or recorded."""
    samples_s: tuple[float, ...] = ()
    """recorded: the latency distribution [s] a tick's charge is drawn from."""
    source: str = ""
    """recorded: the file the distribution came from (for the summary)."""

    @property
    def on(self) -> bool:
        return self.mode != OFF


NO_CHARGE = ComputeCharge()


def charge_from_arg(arg: str) -> ComputeCharge:
    """``off``, ``measured`` or the path of a JSON list of seconds (a recorded distribution).
    Raises ValueError naming what is wrong with the file."""
    if arg == OFF:
        return NO_CHARGE
    if arg == MEASURED:
        return ComputeCharge(MEASURED)
    try:
        data = json.loads(Path(arg).read_text())
    except OSError as exc:
        raise ValueError(f"--charge-compute {arg}: not off, measured or a readable file ({exc.strerror})") from None
    except ValueError as exc:
        raise ValueError(f"--charge-compute {arg}: not JSON ({exc})") from None
    if not isinstance(data, list) or not data:
        raise ValueError(f"--charge-compute {arg}: expected a non-empty JSON list of seconds")
    samples = []
    for i, x in enumerate(data):
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) or not 0.0 <= x <= 1.0:
            raise ValueError(f"--charge-compute {arg}: item {i} is {x!r}, expected seconds in [0, 1]")
        samples.append(float(x))
    return ComputeCharge(RECORDED, tuple(samples), str(arg))


class HeldSends:
    """A GCS endpoint whose sends wait while a charged tick runs, stamped with their wall-clock time."""

    def __init__(self, inner: DatagramTransport, wall: Callable[[], float] = time.perf_counter) -> None:
        self.inner = inner
        self.wall = wall
        self.holding = False
        self.held: list[tuple[float, bytes, Address]] = []
        """(wall time of the send [s], datagram, destination) since the tick began."""

    @property
    def address(self) -> Address:
        return self.inner.address

    def sendto(self, data: bytes, addr: Address) -> None:
        if self.holding:
            self.held.append((self.wall(), bytes(data), addr))
        else:
            self.inner.sendto(data, addr)

    def recvfrom(self) -> tuple[bytes, Address] | None:
        return self.inner.recvfrom()

    def recvfrom_timestamped(self) -> tuple[bytes, Address, int | None] | None:
        return self.inner.recvfrom_timestamped()  # type: ignore[attr-defined]

    def close(self) -> None:
        self.inner.close()


@dataclass(frozen=True)
class Release:
    """A held datagram and when it leaves [s, virtual]."""

    at_s: float
    order: int
    endpoint: HeldSends
    data: bytes
    addr: Address

    def deliver(self) -> None:
        """Send it now, past the hold."""
        self.endpoint.inner.sendto(self.data, self.addr)


class Charger:
    """Holds a tick's sends, charges the tick, hands back what is due and when the next tick may run."""

    def __init__(self, charge: ComputeCharge, physics_dt_s: float, seed: int) -> None:
        if not charge.on:
            raise ValueError("a Charger charges: build none for charge 'off'")
        self.charge = charge
        self.physics_dt_s = physics_dt_s
        self.rng = np.random.default_rng([seed, 0xC4A6])
        self._samples = np.asarray(charge.samples_s, dtype=float)
        self.endpoints: list[HeldSends] = []
        self.pending: list[Release] = []
        self.busy_until_s = -math.inf
        """The virtual time the last charged tick ended (the next tick runs no earlier)."""
        self.charged_ms = QuantileSketch()
        """The ticks' charges (their busy times) [ms], bounded in memory."""
        self.charged_max_s = 0.0
        self.last_charge_s: float | None = None
        self.ticks_late = 0
        """Ticks that began after their grid time because the tick before was still busy."""
        self._order = 0
        self._wall0 = 0.0

    def hold(self, inner: DatagramTransport) -> HeldSends:
        ep = HeldSends(inner)
        self.endpoints.append(ep)
        return ep

    def on_grid(self, t_s: float) -> float:
        """t_s rounded up to the physics grid: the first world step at or after it."""
        return math.ceil(t_s / self.physics_dt_s - 1e-6) * self.physics_dt_s

    def begin(self, wall0_s: float) -> None:
        self._wall0 = wall0_s
        for ep in self.endpoints:
            ep.holding = True

    def end(self, t_s: float, wall1_s: float) -> None:
        """The tick at t_s [s, virtual] ended at wall1_s: its sends scheduled, its busy time charged."""
        sample = float(self.rng.choice(self._samples)) if self.charge.mode == RECORDED else None
        busy = (wall1_s - self._wall0) if sample is None else sample
        for ep in self.endpoints:
            ep.holding = False
            for wall, data, addr in ep.held:
                delay = (wall - self._wall0) if sample is None else sample
                self.pending.append(Release(self.on_grid(t_s + delay), self._order, ep, data, addr))
                self._order += 1
            ep.held.clear()
        self.pending.sort(key=lambda r: (r.at_s, r.order))
        self.charged_ms.append(busy * 1e3)
        self.charged_max_s = max(self.charged_max_s, busy)
        self.last_charge_s = busy
        self.busy_until_s = self.on_grid(t_s + busy)

    def due(self, t_s: float) -> list[Release]:
        """The held sends due by t_s [s, virtual], in order (taken off the pending list)."""
        n = 0
        while n < len(self.pending) and self.pending[n].at_s <= t_s + 1e-9:
            n += 1
        out, self.pending = self.pending[:n], self.pending[n:]
        return out

    def summary(self) -> dict:
        """For the sitl summary: the charge, how much was charged [ms] and how often a tick ran late."""
        n = self.charged_ms.count
        return dict(mode=self.charge.mode, source=self.charge.source or None, ticks=n,
                    charged_ms=dict(self.charged_ms.percentiles((50, 90, 99)),
                                    max=self.charged_max_s * 1e3 if n else None), ticks_late=self.ticks_late)
