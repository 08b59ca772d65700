"""The fault kinds: each carries its own injection and its own judgement, registered in :data:`KINDS`.

A kind is one way of breaking the system (a wire that drops everything, injected garbage, a
spoofed command, the vehicle rebooting, the host clock stepping). It starts the fault on the
:class:`Stage` (:meth:`FaultKind.inject`), ends it (:meth:`FaultKind.stop`), says which
counters must grow for a counting reaction (:meth:`FaultKind.expected_count`) and judges what
the watch saw against the stated reaction (:meth:`FaultKind.judge`, the reaction's judgement
from :mod:`gcs.harness.faults.judge` unless the kind says otherwise). The catalogue of faults
itself (what each is, its stated reactions, its window) is ``sim_bridge.faults``.
"""

from __future__ import annotations

import collections
import dataclasses
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from gcs.harness.faults.judge import JUDGES
from gcs.harness.faults.records import Injection, Verdict
from gcs.harness.faults.wires import Wires
from gcs.io.transport import MemoryNetwork, MemoryTransport
from sim_bridge import faults as F
from sim_bridge import impair
from sim_bridge.config import SitlConfig

if TYPE_CHECKING:
    from gcs.harness.faults.watch import Watch

#: For 'counted' reactions: the receiver's counters that must grow by (at least) one per faulty datagram.
COUNTERS = {
    ("mocap", F.DOWN): ("gcs.natnet.garbage_dropped",),
    ("mocap", F.UP): ("sim.natnet.garbage_dropped",),
    ("mavlink", F.DOWN): ("gcs.mavlink.garbage", "gcs.mavlink.bad_crc", "gcs.mavlink.truncated",
                          "gcs.mavlink.unknown"),
    ("mavlink", F.UP): ("sim.mavlink.garbage_dropped", "sim.mavlink.truncated_dropped",
                        "sim.mavlink.oversized_dropped"),
}


@dataclass
class Stage:
    """What injections act on, and the state they leave for the next: the wires, the world, the
    host-clock offset, Motive's frame numbering, the spoofing stations' encoders (their sequence
    numbers run on across injections)."""

    cfg: SitlConfig
    wires: Wires
    rng: np.random.Generator
    world: object
    clock_offset_s: float = 0.0
    """Added to the GCS's tick time (host clock steps)."""
    frame_offset: int = 0
    """Added to every frame number the GCS reads (after a jump or a Motive restart)."""
    nan_log: list = field(default_factory=list)
    """What the current non-finite rewrite changed."""
    spoof_gcs: object = None
    spoof_cmd: object = None
    spoof_vehicle: object = None
    network: MemoryNetwork | None = None
    """The flight's in-memory network (the spoofing command station listens on it for the vehicle's reply)."""
    spoof_cmd_inbox: MemoryTransport | None = None
    """The spoofing command station's endpoint, opened at its first command."""

    def __post_init__(self) -> None:
        self.spoof_gcs = impair.spoof_encoder(F.SPOOF_GCS_SYSTEM)
        self.spoof_cmd = impair.spoof_encoder(F.SPOOF_COMMAND_SYSTEM)
        self.spoof_vehicle = impair.spoof_encoder(F.SPOOF_VEHICLE_SYSTEM, 1)

    def close(self) -> None:
        if self.spoof_cmd_inbox is not None:
            self.spoof_cmd_inbox.close()
            self.spoof_cmd_inbox = None


class FaultKind:
    """One fault of the catalogue (by name): its injection, its end, its judgement."""

    watches_steps = False
    """True: :meth:`on_step` is called after every physics step while the fault is on."""

    def __init__(self, name: str) -> None:
        self.name = name

    @property
    def fault(self) -> F.Fault:
        return F.CATALOGUE[self.name]  # read each time: tests swap catalogue entries

    def inject(self, stage: Stage, inj: Injection, t: float, duration: float | None) -> None:
        raise NotImplementedError

    def stop(self, stage: Stage, inj: Injection, t: float) -> None:
        """End a windowed or for-good fault."""
        inj.end_s = t

    def expected_count(self, inj: Injection) -> tuple[tuple[str, ...], int]:
        """(counters, how much they must grow) for a counting reaction: the receiver's drop counters,
        one per injected datagram."""
        return COUNTERS[(self.fault.link, inj.direction)], inj.detail.get("injected", 0)

    def on_tick(self, watch: "Watch", counters: dict[str, int] | None, t: float) -> None:
        """Each tick while watched, before the watch's own observation."""

    def on_step(self, watch: "Watch", world) -> None:
        """Each physics step while the fault is on (when :attr:`watches_steps`)."""

    def judge(self, watch: "Watch") -> Verdict:
        return JUDGES[watch.inj.reaction](watch)


# --------------------------------------------------------------------------- on a wire


class WireKind(FaultKind):
    """A fault on one link and direction: an impairment of the receiving wire (or datagrams queued on it).

    ``settings``: the ``sim_bridge.impair.Impairment`` the wire gets for the fault's window."""

    def __init__(self, name: str, **settings) -> None:
        super().__init__(name)
        self.settings = settings
        impair.Impairment(**settings)  # a setting it does not have fails here, not at the first injection

    def inject(self, stage: Stage, inj: Injection, t: float, duration: float | None) -> None:
        wire = stage.wires.get(self.fault.link, inj.direction)
        inj.detail["_wire"] = wire
        inj.detail["_wire_base"] = dataclasses.asdict(wire.counters)
        wire.impairment = self.impairment(stage, inj, wire, t, duration)
        if duration is not None and duration == 0.0:
            wire.clear()
            inj.end_s = t

    def impairment(self, stage: Stage, inj: Injection, wire: impair.ImpairedTransport, t: float,
                   duration: float | None) -> impair.Impairment:
        """The wire's impairment for the window (a kind may queue datagrams on the wire first)."""
        return impair.Impairment(**self.settings)

    def stop(self, stage: Stage, inj: Injection, t: float) -> None:
        """The wire goes back to normal (what it holds still arrives); its counters' growth recorded."""
        wire = inj.detail["_wire"]
        wire.clear()
        base = inj.detail["_wire_base"]
        now = dataclasses.asdict(wire.counters)
        inj.detail["wire"] = {k: now[k] - base[k] for k in now if now[k] != base[k]}
        inj.detail["rewritten"] = inj.detail["wire"].get("rewritten", 0)
        self.note_stop(stage, inj)
        inj.end_s = t

    def note_stop(self, stage: Stage, inj: Injection) -> None:
        """What the kind records of its window when it ends."""


class Loss(WireKind):
    """Every datagram lost (for a window or for good)."""

    def __init__(self, name: str) -> None:
        super().__init__(name, loss=True)

    def judge(self, watch: "Watch") -> Verdict:
        inj = watch.inj
        if inj.reaction == F.FAILSAFE_RESUME.key and inj.end_s is not None \
                and inj.end_s - inj.start_s < watch.stale_s() - watch.tick_s:
            inj.reaction = F.RIDES_THROUGH.key  # shorter than the bridge in the air: flown on prediction
        if inj.reaction == F.VEHICLE_FAILSAFE_RETAKE.key and inj.end_s is not None \
                and inj.end_s - inj.start_s < watch.autopilot.uplink_timeout_s(watch.cfg) - watch.tick_s:
            inj.reaction = F.RIDES_THROUGH.key  # shorter than the autopilot's timeout: it flies our last setpoint
        return JUDGES[inj.reaction](watch)


class Injected(WireKind):
    """INJECTED_PER_WINDOW made-up datagrams spread over the window (after the wire's last real one)."""

    def make(self, sample: bytes, rng: np.random.Generator) -> bytes:
        raise NotImplementedError

    def impairment(self, stage, inj, wire, t, duration) -> impair.Impairment:
        d = duration or 0.0
        made = 0
        for k in range(F.INJECTED_PER_WINDOW):
            at = t + d * k / max(F.INJECTED_PER_WINDOW - 1, 1)
            sample = wire.recent[-1] if wire.recent else b"\x00\x00\x00\x00"
            wire.inject(self.make(sample, stage.rng), at)
            made += 1
        inj.detail["injected"] = made
        return super().impairment(stage, inj, wire, t, duration)


class Garbage(Injected):
    def make(self, sample: bytes, rng: np.random.Generator) -> bytes:
        return impair.garbage(rng)


class Truncated(Injected):
    def make(self, sample: bytes, rng: np.random.Generator) -> bytes:
        return impair.truncated(sample, rng)


class Oversized(Injected):
    def make(self, sample: bytes, rng: np.random.Generator) -> bytes:
        return impair.oversized(sample, rng)

    def expected_count(self, inj: Injection) -> tuple[tuple[str, ...], int]:
        if inj.reaction == F.OVERSIZED_SKIPPED.key:  # NatNet reads up to the declared size, skips the rest
            if inj.direction == F.DOWN:
                return ("gcs.natnet.datagrams_with_skipped_bytes",), inj.detail.get("injected", 0)
            return ("sim.natnet.skipped_bytes",), inj.detail.get("injected", 0)  # bytes: at least one per datagram
        return super().expected_count(inj)


class NonFinite(WireKind):
    """NaN or an infinity written into a numeric field of some of the datagrams."""

    def impairment(self, stage, inj, wire, t, duration) -> impair.Impairment:
        stage.nan_log = []
        if self.fault.link == "mocap":
            rewrite = impair.natnet_non_finite(tuple(stage.cfg.sim.mocap.natnet_version), stage.rng, stage.nan_log)
        else:
            rewrite = impair.mavlink_non_finite(stage.rng, stage.nan_log)
        return impair.Impairment(rewrite=rewrite, rewrite_probability=F.IMPAIR_PROBABILITY)

    def note_stop(self, stage: Stage, inj: Injection) -> None:
        log = stage.nan_log
        if self.fault.link == "mavlink":
            types = collections.Counter(x[0] for x in log)
            inj.detail["setpoints_rewritten"] = types.get("SET_ATTITUDE_TARGET", 0)
            inj.detail["commands_rewritten"] = types.get("COMMAND_LONG", 0)
            inj.detail["fields"] = sorted({f"{a}.{b}" for a, b, _ in log})
        else:
            inj.detail["fields"] = sorted({a for a, _ in log})
            inj.detail["bodies_rewritten"] = sum(1 for a, _ in log if a.startswith("body"))

    def expected_count(self, inj: Injection) -> tuple[tuple[str, ...], int]:
        d = inj.detail
        if inj.reaction == F.REFUSED.key:
            return ("sim.mavlink.setpoints_refused",), d.get("setpoints_rewritten", 0)
        if inj.reaction == F.NONFINITE_BODY.key:
            return ("gcs.natnet.nonfinite_bodies_dropped",), d.get("bodies_rewritten", 0)
        return ("gcs.mavlink.non_finite",), d.get("rewritten", 0)


class BallHidden(WireKind):
    """The ball's rigid body sent untracked, or left out of the frames."""

    def impairment(self, stage, inj, wire, t, duration) -> impair.Impairment:
        bodies = dict(stage.world.mocap.config.bodies)
        if "ball" not in bodies:
            raise ValueError(f"fault {self.name} acts on the ball rigid body, but this flight streams the ball as a "
                             f"marker (sim.mocap.ball_as: marker): fly it with ball_as rigid_body")
        return impair.Impairment(rewrite=impair.natnet_hide_body(tuple(stage.cfg.sim.mocap.natnet_version),
                                                                 bodies["ball"], absent=self.name == "ball_absent"))


class Renumber(WireKind):
    """Motive's frame numbers jump forward, or start again (Motive restarted): for good."""

    def impairment(self, stage, inj, wire, t, duration) -> impair.Impairment:
        before = stage.frame_offset
        if self.name == "mocap_frames_jump":
            stage.frame_offset += int(stage.rng.integers(*F.FRAME_JUMP))
        else:
            # Motive restarted: its next frame is numbered 1-100, whatever came before
            stage.frame_offset = int(stage.rng.integers(*F.FRAME_RESTART_AT)) - (_server_frame_number(stage.world) + 1)
        wire.persistent_rewrite = impair.natnet_renumber(stage.frame_offset)
        inj.detail["frame_delta"] = stage.frame_offset - before
        return super().impairment(stage, inj, wire, t, duration)

    def on_tick(self, watch: "Watch", counters: dict[str, int] | None, t: float) -> None:
        if counters is not None and watch.renumbered_at is None \
                and counters["gcs.natnet.frames_received"] > watch.base["gcs.natnet.frames_received"]:
            watch.renumbered_at = t


def _server_frame_number(world) -> int:
    """The number of the NatNet server's last frame (before the campaign's renumbering): it numbers
    the frames it withholds (lost on the wire) too."""
    c = world.mocap.counters
    return int(c.frames_sent + c.frames_withheld)


class Spoof(WireKind):
    """Datagrams from another system; with signing on, the receiver rejects them unsigned."""

    def expected_count(self, inj: Injection) -> tuple[tuple[str, ...], int]:
        if inj.direction == F.UP:
            return ("sim.mavlink.signature_rejected",), inj.detail.get("injected", 0)
        return ("gcs.mavlink.signature_rejected", "gcs.mavlink.other_system"), inj.detail.get("injected", 0)


SPOOF_COMMAND_ADDRESS = ("127.0.0.1", 14999)
"""Where the spoofing command station sends from, and reads the vehicle's replies."""


class SpoofDisarm(Spoof):
    """A disarm from another system; the vehicle's answer is read from its COMMAND_ACK to that system
    (PX4 DENIED with a text, ArduPilot FAILED without one: AP_Arming_Copter::disarm in the air)."""

    def impairment(self, stage, inj, wire, t, duration) -> impair.Impairment:
        if stage.network is not None:
            if stage.spoof_cmd_inbox is None:
                stage.spoof_cmd_inbox = stage.network.endpoint(SPOOF_COMMAND_ADDRESS)
            while stage.spoof_cmd_inbox.recvfrom() is not None:  # what an earlier spoof's answer left
                pass
            inj.detail["_replies"] = (mavlink2.MAVLink(None), stage.spoof_cmd_inbox)
        wire.inject(impair.spoof_disarm(stage.spoof_cmd, stage.cfg.sim.link.system_id,
                                        force=self.name.endswith("forced")), t, src=SPOOF_COMMAND_ADDRESS)
        inj.detail["injected"] = 1
        return super().impairment(stage, inj, wire, t, duration)

    def on_tick(self, watch: "Watch", counters: dict[str, int] | None, t: float) -> None:
        replies = watch.inj.detail.get("_replies")
        if replies is None:
            return
        parser, inbox = replies
        while (got := inbox.recvfrom()) is not None:
            for msg in parser.parse_buffer(got[0]) or ():
                if msg.get_type() == "COMMAND_ACK" and msg.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
                    watch.inj.detail["ack_result"] = mavlink2.enums["MAV_RESULT"][msg.result].name
                    if msg.result != mavlink2.MAV_RESULT_ACCEPTED and watch.denied_at is None:
                        watch.denied_at = t


class SpoofSetpoint(Spoof):
    """A second ground station streams idle setpoints; unsigned, the autopilot obeys each until ours."""

    watches_steps = True

    def impairment(self, stage, inj, wire, t, duration) -> impair.Impairment:
        n = int(round((duration or 0.0) * F.SPOOF_SETPOINT_RATE_HZ))
        # the other station's clock is not ours: each of its setpoints lands anywhere in its period
        for k in range(n):
            at = t + (k + float(stage.rng.uniform(0.0, 1.0))) / F.SPOOF_SETPOINT_RATE_HZ
            wire.inject(impair.spoof_setpoint(stage.spoof_gcs, stage.cfg.sim.link.system_id,
                                              int(at * 1000), 0.0), at, src=("127.0.0.1", 14998))
        inj.detail["injected"] = n
        return super().impairment(stage, inj, wire, t, duration)

    def on_step(self, watch: "Watch", world) -> None:
        sp = world.autopilot.setpoint
        if sp is not None and sp is not watch.spoof_seen and sp.throttle == 0.0 \
                and all(x == 0.0 for x in sp.rates_flu_radps):
            watch.spoof_seen = sp
            watch.obeyed += 1
            if watch.obeyed_at is None:
                watch.obeyed_at = world.t_s


class SpoofHeartbeat(Spoof):
    def impairment(self, stage, inj, wire, t, duration) -> impair.Impairment:
        n = int(round((duration or 0.0) * F.SPOOF_HEARTBEAT_RATE_HZ))
        for k in range(n):
            wire.inject(impair.spoof_heartbeat(stage.spoof_vehicle), t + k / F.SPOOF_HEARTBEAT_RATE_HZ,
                        src=("127.0.0.1", 14997))
        inj.detail["injected"] = n
        return super().impairment(stage, inj, wire, t, duration)

    def expected_count(self, inj: Injection) -> tuple[tuple[str, ...], int]:
        if inj.reaction == F.SIGNING_REJECTS.key:
            return super().expected_count(inj)
        return ("gcs.mavlink.other_system",), inj.detail.get("injected", 0)


# --------------------------------------------------------------------------- off the wires


class VehicleReboot(FaultKind):
    def inject(self, stage: Stage, inj: Injection, t: float, duration: float | None) -> None:
        boot = float(stage.rng.uniform(*F.BOOT_S))
        inj.detail["boot_s"] = boot
        stage.world.reboot_vehicle(boot)
        inj.end_s = t


class ClockStep(FaultKind):
    """The GCS's host clock steps (log-uniform size), forward or back."""

    def inject(self, stage: Stage, inj: Injection, t: float, duration: float | None) -> None:
        forward = self.name.endswith("forward")
        lo, hi = F.CLOCK_STEP_FORWARD_S if forward else F.CLOCK_STEP_BACK_S
        step = float(np.exp(stage.rng.uniform(math.log(lo), math.log(hi))))
        step = step if forward else -step
        stage.clock_offset_s += step
        inj.detail["step_s"] = step
        inj.end_s = t


_NET = dict(burst_loss=dict(burst_loss=F.BURST_LOSS_FRACTION), delay_jitter=dict(delay_max_s=F.DELAY_MAX_S),
            reorder=dict(reorder=F.IMPAIR_PROBABILITY), duplicates=dict(duplicate=F.IMPAIR_PROBABILITY))
"""The network impairments by kind: a wire's Impairment settings, nothing else."""

KINDS: dict[str, FaultKind] = {k.name: k for k in (
    Loss("mocap_loss_50ms"), Loss("mocap_loss_200ms"), Loss("mocap_loss_1s"), Loss("mocap_loss_for_good"),
    BallHidden("ball_untracked"), BallHidden("ball_absent"),
    Renumber("mocap_frames_jump"), Renumber("mocap_frames_restart"),
    *(WireKind(f"{link}_{kind}", **settings) for link in ("mocap", "mavlink") for kind, settings in _NET.items()),
    Garbage("mocap_garbage"), Truncated("mocap_truncated"), Oversized("mocap_oversized"), NonFinite("mocap_non_finite"),
    Loss("mavlink_loss_300ms"), Loss("mavlink_loss_1s"), Loss("mavlink_loss_for_good"),
    Garbage("mavlink_garbage"), Truncated("mavlink_truncated"), Oversized("mavlink_oversized"),
    NonFinite("mavlink_non_finite"),
    SpoofDisarm("spoof_disarm"), SpoofDisarm("spoof_disarm_forced"), SpoofSetpoint("spoof_setpoint"),
    SpoofHeartbeat("spoof_heartbeat"),
    VehicleReboot("vehicle_reboot"), ClockStep("clock_step_forward"), ClockStep("clock_step_back"),
)}
"""Every fault of the catalogue, by name, with its kind."""
if set(KINDS) != set(F.CATALOGUE):
    raise ImportError(f"fault kinds and the catalogue differ: {sorted(set(KINDS) ^ set(F.CATALOGUE))}")
