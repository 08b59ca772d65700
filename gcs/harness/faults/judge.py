"""The judgement of each stated reaction: what a watch must have seen for the reaction to be met.

One function per reaction of ``sim_bridge.faults`` (keyed by its key in :data:`JUDGES`); a fault
kind judges with its reaction's function unless it says otherwise (``kinds.FaultKind.judge``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable

from gcs.harness.faults.records import Verdict
from sim_bridge import faults as F

if TYPE_CHECKING:
    from gcs.harness.faults.watch import Watch

COUNTING = (F.COUNTED.key, F.NONFINITE_BODY.key, F.REFUSED.key, F.OTHER_SYSTEM_IGNORED.key,
            F.OVERSIZED_SKIPPED.key, F.OVERSIZED_JUNK.key, F.SIGNING_REJECTS.key)
"""Reactions judged by a receiver's counter growing by at least the faulty datagrams."""
NEEDS_COUNTERS = COUNTING + (F.RENUMBER_ACCEPTED.key,)
"""Reactions whose watch reads the counters every tick."""


def rides_through(w: "Watch") -> Verdict:
    if w.adverse:
        return Verdict(False, "did not ride through: " + w.adverse_text())
    ok, txt = w.back_to_normal()
    return Verdict(ok, "rode through" + ("" if ok else "; " + txt))


def counted(w: "Watch") -> Verdict:
    inj = w.inj
    names, need = w.kind.expected_count(inj)
    got = inj.detail.get("counted", 0)
    if w.adverse:
        return Verdict(False, f"counted {got}/{need}, but: " + w.adverse_text())
    if w.first_counted_at is None:
        return Verdict(False, f"counted only {got} of {need} ({', '.join(names)})")
    if inj.reaction == F.SIGNING_REJECTS.key and w.obeyed:
        return Verdict(False, f"counted {got}, but {w.obeyed} spoofed setpoint(s) reached the autopilot")
    extra = ""
    if inj.reaction == F.REFUSED.key:
        extra = f", {inj.detail.get('commands_refused', 0)} command(s) refused"
    return Verdict(True, f"counted {got} >= {need} ({', '.join(n.split('.', 1)[1] for n in names)}){extra}",
                   max(w.first_counted_at - inj.end_s, 0.0))


def clock_rebased(w: "Watch") -> Verdict:
    steps = [t for t, e in w.events if e.startswith("host clock stepped")]
    if not steps:
        return Verdict(False, "no clock step logged")
    if w.adverse:
        return Verdict(False, "clock step logged, but: " + w.adverse_text(), steps[0] - w.inj.start_s)
    return Verdict(True, f"re-based and logged ({w.inj.detail.get('step_s', 0):+.3f} s)", steps[0] - w.inj.start_s)


def renumber_accepted(w: "Watch") -> Verdict:
    if w.renumbered_at is None:
        return Verdict(False, "no frame accepted after the renumbering")
    after = w.renumbered_at - w.inj.start_s
    limit = 2.0 / w.cfg.sim.mocap.rate_hz + 2 * w.tick_s
    if w.adverse:
        return Verdict(False, "renumbering accepted, but: " + w.adverse_text(), after)
    ok = after <= limit
    return Verdict(ok, f"next frame accepted after {after:.3f} s" + ("" if ok else f" (> {limit:.3f} s)"), after)


def failsafe_resume(w: "Watch") -> Verdict:
    inj, c, tick = w.inj, w.cfg, w.tick_s
    if w.failsafe_at is None:
        return Verdict(False, "no FAILSAFE")
    ttr = w.failsafe_at - inj.start_s
    limit = w.stale_s() + 2 * tick
    if ttr > limit:
        return Verdict(False, f"FAILSAFE late: {ttr:.3f} s > {limit:.3f} s", ttr)
    if w.vehicle_failsafe_at is not None:
        return Verdict(False, f"FAILSAFE after {ttr:.3f} s, but the vehicle stopped flying our setpoints", ttr)
    if w.resumed_at is None:
        return Verdict(False, f"FAILSAFE after {ttr:.3f} s, never resumed", ttr)
    late = w.resumed_at - inj.end_s
    rlimit = 1.0 / c.sim.mocap.rate_hz + c.sim.mocap.latency_s + 2 * tick
    if late > rlimit:
        return Verdict(False, f"FAILSAFE after {ttr:.3f} s, resumed late ({late:.3f} s after the end)", ttr)
    ok, txt = w.back_to_normal()
    return Verdict(ok, f"FAILSAFE after {ttr:.3f} s, resumed {late:.3f} s after the end; {txt}", ttr)


def _failsafe_then_down(w: "Watch", lo: float, hi: float, land: str = "") -> Verdict:
    """FAILSAFE within [lo, hi] s of the start, then down and disarmed, then a new flight."""
    s0 = w.inj.start_s
    ttr = w.failsafe_at - s0
    if not lo <= ttr <= hi:
        return Verdict(False, f"FAILSAFE after {ttr:.3f} s, outside [{lo:.3f}, {hi:.3f}] s", ttr)
    if w.down_at is None:
        return Verdict(False, f"FAILSAFE after {ttr:.3f} s, but the vehicle never got down and disarmed", ttr)
    ok, txt = w.back_to_normal()
    return Verdict(ok, f"FAILSAFE after {ttr:.3f} s{land}, down and disarmed after {w.down_at - s0:.1f} s; "
                       f"new flight: {txt}", ttr)


def failsafe_land(w: "Watch") -> Verdict:
    if w.failsafe_at is None:
        return Verdict(False, "no FAILSAFE")
    land = "" if w.land_mode_at is None else f", LAND after {w.land_mode_at - w.failsafe_at:.2f} s"
    return _failsafe_then_down(w, 0.0, w.stale_s() + 2 * w.tick_s, land)


def server_timeout_land(w: "Watch") -> Verdict:
    if w.failsafe_at is None:
        return Verdict(False, "no FAILSAFE")
    timeout = 5.0  # MocapServerConfig.client_timeout_s (the sim's Motive)
    tick = w.tick_s
    land = "" if w.land_mode_at is None else f", LAND after {w.land_mode_at - w.failsafe_at:.2f} s"
    return _failsafe_then_down(w, timeout - 1.0 - tick,
                               timeout + w.stale_s() + 2 * tick + 1.0 / w.cfg.sim.mocap.rate_hz, land)


def heartbeat_failsafe_land(w: "Watch") -> Verdict:
    if w.failsafe_at is None:
        return Verdict(False, "no FAILSAFE")
    hb = w.cfg.mavlink.heartbeat_timeout_s
    return _failsafe_then_down(w, hb - 1.0 - w.tick_s, hb + 2 * w.tick_s)


def vehicle_failsafe(w: "Watch") -> Verdict:
    """The vehicle's own uplink-loss reaction (PX4: out of Offboard; ArduPilot: levelled in GUIDED_NOGPS):
    it lands, or our setpoints are flown again."""
    inj, ap = w.inj, w.autopilot
    if w.vehicle_failsafe_at is None:
        return Verdict(False, f"the vehicle never stopped flying our setpoints ({ap.name}, {ap.setpoint_mode})")
    ttr = w.vehicle_failsafe_at - inj.start_s
    limit = ap.uplink_timeout_s(w.cfg) + 2 * w.tick_s
    if ttr > limit:
        return Verdict(False, f"vehicle failsafe late: {ttr:.3f} s > {limit:.3f} s", ttr)
    if inj.reaction == F.VEHICLE_FAILSAFE_LANDS.key:
        if w.down_at is None:
            return Verdict(False, f"vehicle failsafe after {ttr:.3f} s, never down and disarmed", ttr)
        how = f"down and disarmed after {w.down_at - inj.start_s:.1f} s"
    elif w.retaken_at is not None:
        how = f"our setpoints flown again {w.retaken_at - inj.end_s:.2f} s after the end"
    elif w.down_at is not None:
        how = f"touched down and disarmed before our setpoints were flown again ({w.down_at - inj.start_s:.1f} s)"
    else:
        return Verdict(False, f"vehicle failsafe after {ttr:.3f} s, neither taken back nor down", ttr)
    ok, txt = w.back_to_normal()
    return Verdict(ok, f"vehicle failsafe after {ttr:.3f} s, {how}; {txt}", ttr)


def denied_in_air(w: "Watch") -> Verdict:
    if w.adverse:
        return Verdict(False, "not denied: " + w.adverse_text())
    if w.denied_at is None:
        got = w.inj.detail.get("ack_result")
        return Verdict(False, "no refusal seen" + (f" (COMMAND_ACK {got})" if got else " (no COMMAND_ACK)"))
    return Verdict(True, f"refused, COMMAND_ACK {w.inj.detail['ack_result']} (not landed)", w.denied_at - w.inj.start_s)


def obeyed_unsigned(w: "Watch") -> Verdict:
    if w.adverse:
        return Verdict(False, f"obeyed {w.obeyed} spoofed setpoints and: " + w.adverse_text())
    if not w.obeyed:
        return Verdict(False, "no spoofed setpoint reached the autopilot")
    ok, _ = w.back_to_normal()
    return Verdict(ok, f"obeyed {w.obeyed} spoofed setpoint(s), each until our next; rode through",
                   (w.obeyed_at - w.inj.start_s) if w.obeyed_at is not None else None)


def reboot_restart(w: "Watch") -> Verdict:
    restarts = [t for t, e in w.events if e.startswith("vehicle restarted")]
    boot_end = w.inj.start_s + w.inj.detail.get("boot_s", 0.0)
    if not restarts:
        return Verdict(False, "the GCS did not see the restart")
    ok, txt = w.back_to_normal()
    return Verdict(ok, f"restart seen {restarts[0] - boot_end:.3f} s after the boot; {txt}", restarts[0] - boot_end)


JUDGES: dict[str, Callable[["Watch"], Verdict]] = {
    F.RIDES_THROUGH.key: rides_through, F.BALL_LOST_RIDES.key: rides_through,
    **{key: counted for key in COUNTING},
    F.CLOCK_REBASED.key: clock_rebased, F.RENUMBER_ACCEPTED.key: renumber_accepted,
    F.FAILSAFE_RESUME.key: failsafe_resume, F.FAILSAFE_LAND.key: failsafe_land,
    F.SERVER_TIMEOUT_LAND.key: server_timeout_land, F.HEARTBEAT_FAILSAFE_LAND.key: heartbeat_failsafe_land,
    F.VEHICLE_FAILSAFE_RETAKE.key: vehicle_failsafe, F.VEHICLE_FAILSAFE_LANDS.key: vehicle_failsafe,
    F.DENIED_IN_AIR.key: denied_in_air, F.OBEYED_UNSIGNED.key: obeyed_unsigned,
    F.REBOOT_RESTART.key: reboot_restart,
}
"""Every stated reaction's judgement, by its key."""
_STATED = {r.key for f in F.CATALOGUE.values() for r in f.reactions.values()}
if not _STATED <= set(JUDGES):
    raise ImportError(f"stated reactions without a judgement: {sorted(_STATED - set(JUDGES))}")
