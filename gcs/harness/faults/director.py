"""The director of the fault campaign: which fault next, in which direction, phase and moment (seeded).

Faults are chosen by their shares of the profile, each at a moment of a phase (on the ground,
taking off, hovering, mid-interception, recovering) that it is allowed at; the least used phase
is waited for, a ground-only fault asks for a landing. The kinds start and stop them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gcs.harness.faults.kinds import KINDS, Stage
from gcs.harness.faults.records import PREFLIGHT, Injection
from gcs.harness.faults.wires import Wires
from gcs.io.transport import MemoryNetwork
from gcs.mission.controller import Mode
from sim_bridge import faults as F
from sim_bridge.config import SitlConfig

PHASE_DELAY_MAX_S = {"ground": 1.5, "takeoff": 2.0, "hover": 2.5, "intercept": 0.4, "recover": 0.5}
"""An injection waits a uniform [0, this] into its phase (halved each time the phase ends first)."""
PHASE_WAIT_MAX_S = 60.0
"""A planned injection whose phase has not come for this long is planned again."""


@dataclass
class Planned:
    entry: int
    fault: str
    direction: str
    phase: str
    delay_s: float
    since_s: float


class Director:
    """Chooses the next fault, its direction, phase and moment (seeded), and starts and stops it."""

    def __init__(self, profile: F.FaultProfile, cfg: SitlConfig, wires: Wires, rng: np.random.Generator,
                 world, network: MemoryNetwork | None = None) -> None:
        self.profile = profile
        self.cfg = cfg
        self.rng = rng
        self.entries = profile.faults
        w = np.array([e.weight for e in self.entries], dtype=float)
        self.share = w / w.sum()
        self.counts = [0] * len(self.entries)
        self.turn = [0] * len(self.entries)
        self.signed = signing_on(cfg)
        self.planned: Planned | None = None
        self.quiet_until = float(rng.uniform(*profile.gap_s)) + 1.0
        self.stage = Stage(cfg, wires, rng, world, network=network)
        """What the injections act on (the kinds draw from the director's generator)."""
        self.want_landing = False
        self.phase_counts = dict.fromkeys(F.PHASES, 0)
        self._phase = "ground"
        self._phase_since = 0.0
        self._phase_delay_max = dict(PHASE_DELAY_MAX_S)

    # ------------------------------------------------------------------ phases

    def phase_of(self, mode: Mode, on_floor: bool, from_ground: bool) -> str | None:
        if mode in PREFLIGHT and on_floor:
            return "ground"
        if mode is Mode.TAKEOFF and from_ground:
            return "takeoff"
        return {Mode.HOVER: "hover", Mode.INTERCEPT: "intercept", Mode.RECOVER: "recover"}.get(mode)

    def note_phase(self, t: float, phase: str | None) -> None:
        if phase != self._phase:
            if self.planned is not None and self._phase == self.planned.phase:
                # the phase ended before the delay passed: next time wait less
                self._phase_delay_max[self._phase] *= 0.5
                self.planned.delay_s = float(self.rng.uniform(0.0, self._phase_delay_max[self._phase]))
            self._phase = phase
            self._phase_since = t

    # ------------------------------------------------------------------ planning

    def _next_entry(self, phase: str | None) -> int | None:
        """The entry furthest behind its share among those injectable at ``phase`` (None: any)."""
        n = sum(self.counts) + 1
        best, best_deficit = None, -math.inf
        for i, e in enumerate(self.entries):
            if not self._usable(e) or (phase is not None and phase not in e.allowed_phases):
                continue
            deficit = self.share[i] * n - self.counts[i]
            if deficit > best_deficit + 1e-12:
                best, best_deficit = i, deficit
        return best

    def _usable(self, e: F.FaultEntry) -> bool:
        f = F.CATALOGUE[e.fault]
        return any(self._has_reaction(f, d) for d in e.directions)

    def _has_reaction(self, f: F.Fault, d: str) -> bool:
        try:
            f.reaction(d, self.signed)
            return True
        except KeyError:
            return False

    def plan(self, t: float, on_ground: bool) -> None:
        """Choose the next injection (seeded). Phase: the current one, which comes soonest, unless it
        is ahead of the least used one; else the least used (waited for). On the ground: ground and
        take-off; flying: hover, intercept, recover. Fault: the one furthest behind its share among
        those allowed at the phase; one that only the ground allows, once a whole injection behind,
        asks for a landing (the operator lands, a new flight starts)."""
        flying = ("hover", "intercept", "recover")
        cands = ("ground", "takeoff") if on_ground else flying
        pc = self.phase_counts
        slack = max(2.0, 0.05 * sum(pc.values()))
        order = sorted(cands, key=lambda p: (pc[p], cands.index(p)))
        if self._phase in cands and pc[self._phase] <= pc[order[0]] + slack:
            order.insert(0, self._phase)
        i = phase = None
        behind = self._next_entry(None)
        if behind is None:
            raise RuntimeError("fault profile: no fault can be injected with this flight config "
                               "(signing-only faults without signing?)")
        e = self.entries[behind]
        n = sum(self.counts) + 1
        if not on_ground and not set(e.allowed_phases) & set(flying) and self.share[behind] * n - self.counts[behind] >= 1.0:
            i, phase = behind, e.allowed_phases[0]
        else:
            for phase in order:
                i = self._next_entry(phase)
                if i is not None:
                    break
        if i is None:  # nothing for these phases (e.g. a ground-only profile while flying)
            i, phase = behind, e.allowed_phases[0]
        e = self.entries[i]
        f = F.CATALOGUE[e.fault]
        dirs = [d for d in e.directions if self._has_reaction(f, d)]
        direction = dirs[self.turn[i] % len(dirs)]
        self.turn[i] += 1
        self.planned = Planned(i, e.fault, direction, phase,
                               float(self.rng.uniform(0.0, self._phase_delay_max[phase])), t)
        self.want_landing = phase in ("ground", "takeoff") and not on_ground

    def due(self, t: float) -> bool:
        p = self.planned
        if p is None or self._phase != p.phase:
            return False
        return t - self._phase_since >= p.delay_s

    # ------------------------------------------------------------------ starting and stopping

    def start(self, t: float, index: int) -> Injection:
        """Start the planned injection now (its window drawn, then its kind's injection)."""
        p = self.planned
        if p is None:
            raise RuntimeError("no injection planned")
        self.planned = None
        self.want_landing = False
        self._phase_delay_max = dict(PHASE_DELAY_MAX_S)
        self.counts[p.entry] += 1
        self.phase_counts[p.phase] += 1
        f = F.CATALOGUE[p.fault]
        reaction = f.reaction(p.direction, self.signed)
        inj = Injection(index, p.fault, p.direction, p.phase, reaction.key, t)
        duration = None if f.duration_s is None else float(self.rng.uniform(*f.duration_s))
        inj.detail["duration_s"] = duration
        KINDS[p.fault].inject(self.stage, inj, t, duration)
        return inj

    def stop(self, inj: Injection, t: float) -> None:
        """End a windowed or for-good fault (its kind's end)."""
        KINDS[inj.fault].stop(self.stage, inj, t)


def signing_on(cfg: SitlConfig) -> bool:
    """Whether this flight runs MAVLink signing on both ends (the spoofs' stated reactions differ)."""
    return bool(cfg.mavlink.signing_key_file and cfg.sim.link.signing_key_file)
