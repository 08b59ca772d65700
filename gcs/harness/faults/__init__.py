"""The fault campaign (``gcs sitl --lockstep --faults PROFILE``): faults injected into a lockstep flight.

The controller and the simulator fly in one process on the virtual clock (as
``gcs sitl --lockstep``), with an :class:`~sim_bridge.impair.ImpairedTransport`
on the receiving side of each of the four endpoints, so each link can be
impaired in each direction. A :class:`~.director.Director` injects the
profile's faults one at a time, at seeded random moments of seeded random
phases (on the ground, taking off, hovering, mid-interception, recovering),
each by its kind (:mod:`.kinds`: one class per fault kind, its injection and
its judgement), and a :class:`~.watch.Watch` per injection notes what it sees
(controller transitions and events, link and client counters, the simulated
autopilot, the true vehicle state) for the kind to judge against the fault's
stated reaction (:mod:`.judge`: one judgement per reaction). Faults "for good" last
until the vehicle is down and disarmed; then the campaign repairs them and
the controller starts a new flight, as after any landing.

Judged from the simulator's truth: departures from the flight volume (true
position against ``arena.volume_min_m`` / ``volume_max_m``, with the
profile's margin; below the volume's floor only while on the ground, taking
off from it, landing or in FAILSAFE), hard touch-downs, and hits. Throws lost
to a fault: a throw not hit while the fault was active at some time from
``attribution_before_release_s`` before its release to its end, or released
while the fault's reaction was still under way; among them, those whose
fault had ended before the release are the ones the target says must not
exist (no hit lost to a fault that ended before the interception began).
"""

from gcs.harness.faults.campaign import Campaign, run_fault_campaign, with_fresh_signing_key
from gcs.harness.faults.records import Injection

__all__ = ["Campaign", "Injection", "run_fault_campaign", "with_fresh_signing_key"]
