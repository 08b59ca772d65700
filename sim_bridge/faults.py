"""The fault catalogue and the fault profiles of the campaign (``gcs sitl --lockstep --faults``).

Each :class:`Fault` is one thing that goes wrong, on one link (mocap, MAVLink,
the vehicle itself, the host clock), in one or both directions ("down":
arena or vehicle to the GCS; "up": GCS to arena or vehicle), with the moments
it may be injected at and one *stated reaction* per direction: what the
system must do about it. The campaign (``gcs.harness.faults``) injects
faults at seeded random moments, watches what happens and reports, per
fault, whether the stated reaction was seen.

A profile (``configs/faults_*.yaml``, schema :class:`FaultProfile`) says which
faults to inject, in what proportions and where the observation and
attribution windows end. It is read with the project's config loader, so
every field has its unit and range and a bad file names the field.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from gcs.config import CONFIGS_DIR, ConfigError, load_config, setting

DOWN = "down"
UP = "up"
PHASES = ("ground", "takeoff", "hover", "intercept", "recover")
"""Moments a fault may be injected at: on the ground before take-off, taking off, hovering (a
ball may be in the hand), mid-interception, coming to rest after an interception."""
FLYING = ("takeoff", "hover", "intercept", "recover")
AIRBORNE = ("hover", "intercept", "recover")


@dataclass(frozen=True)
class Reaction:
    """A stated reaction: a key the campaign checks, and the sentence the README prints."""

    key: str
    text: str


R = Reaction
RIDES_THROUGH = R("rides_through", "rides through: no failsafe, no mode change, the vehicle stays in offboard")
FAILSAFE_RESUME = R("failsafe_resume",
                    "FAILSAFE within natnet.stale_timeout_s + 2 ticks (in the air natnet.prediction_bridge_s: "
                    "flown on prediction until then, and a shorter loss rides through; holds on the "
                    "dead-reckoned state); "
                    "resumes within 2 ticks of the track's return")
FAILSAFE_LAND = R("failsafe_land",
                  "FAILSAFE within natnet.stale_timeout_s + 2 ticks (natnet.prediction_bridge_s in the air); LAND "
                  "command after "
                  "mission.failsafe_land_after_s without a track; the autopilot lands and disarms; a new "
                  "flight starts when mocap is back")
SERVER_TIMEOUT_LAND = R("server_timeout_land",
                        "rides through until Motive (the sim's server) forgets the silent client "
                        "(5 s client timeout); then as mocap lost for good: FAILSAFE, LAND, disarmed")
VEHICLE_FAILSAFE_RETAKE = R("vehicle_failsafe_retake",
                            "the vehicle's offboard-loss failsafe (COM_OBL_RC_ACT: Land) within COM_OF_LOSS_T "
                            "(sim.autopilot.com_of_loss_t_s, 0.1 s in the campaign's flight); back in offboard "
                            "when the setpoints return (PX4's failsafe framework), the GCS streaming the hover "
                            "command meanwhile; the flight resumes (or, if the vehicle touched down and disarmed "
                            "first, a new flight starts)")
VEHICLE_FAILSAFE_LANDS = R("vehicle_failsafe_lands",
                           "the vehicle's offboard-loss failsafe (COM_OBL_RC_ACT: Land) within COM_OF_LOSS_T lands "
                           "it, COM_DISARM_LAND disarms it; a new flight starts when the link is back")
HEARTBEAT_FAILSAFE_LAND = R("heartbeat_failsafe_land",
                            "rides through until mavlink.heartbeat_timeout_s; then FAILSAFE: descends where it is "
                            "on the mocap track and disarms on the ground; a new flight starts when the heartbeat "
                            "is back")
COUNTED = R("counted", "dropped and counted by the receiver; no mode change")
OVERSIZED_SKIPPED = R("oversized_skipped",
                      "read up to the message's declared size, the junk after it skipped and counted (NatNet "
                      "never refuses a valid packet: a newer Motive may append data); the padded copy of an old "
                      "frame or request changes nothing; no mode change")
OVERSIZED_JUNK = R("oversized_junk", "the packet at its head is read (a copy of one already read), the junk after "
                                     "it counted as garbage; no mode change")
NONFINITE_BODY = R("nonfinite_body_dropped",
                   "the body with the non-finite value is left out of its frame and counted "
                   "(nonfinite_bodies_dropped), the rest of the frame is used; a non-finite frame timestamp "
                   "is not used (arrival times fall back to the read time); no mode change")
REFUSED = R("refused", "refused by the vehicle at its edge (setpoint dropped and counted, command DENIED); "
                       "no mode change")
DENIED_IN_AIR = R("denied_in_air", "DENIED by the vehicle (not landed; PX4 obeys a non-forced disarm only on "
                                   "the ground); no mode change")
SIGNING_REJECTS = R("signing_rejects", "rejected by the receiver's signing check (unsigned) and counted; never "
                                       "obeyed; no mode change")
OBEYED_UNSIGNED = R("obeyed_unsigned", "obeyed by the vehicle (PX4 without signing takes any system's "
                                       "setpoints): each acts until our next setpoint; the flight rides through")
OTHER_SYSTEM_IGNORED = R("other_system_ignored", "ignored by the GCS (counted as another system); no mode change")
REBOOT_RESTART = R("reboot_restart", "the GCS sees the vehicle restart (boot clock back, disarmed, hold), "
                                     "repeats the pre-flight and takes off")
CLOCK_REBASED = R("clock_rebased", "the loop re-bases its clock (one tick assumed), logs the step; no failsafe")
RENUMBER_ACCEPTED = R("renumber_accepted", "frames accepted under the new numbering within 2 frames; no failsafe")
BALL_LOST_RIDES = R("ball_lost_rides", "no failsafe: an interception under way flies on the prediction and "
                                       "ends by its interception time; the vehicle comes back to rest")


@dataclass(frozen=True)
class Fault:
    """One fault of the catalogue."""

    name: str
    link: str
    """'mocap', 'mavlink', 'vehicle' or 'host'."""
    what: str
    reactions: dict
    """direction ('down' / 'up', or 'host' / 'vehicle') -> Reaction; with signing on, 'signed:<dir>'
    overrides (only the spoofs differ)."""
    duration_s: tuple[float, float] | None
    """Uniform range of the window [s]; (0, 0) = one instant; None = for good (until the campaign
    repairs it, once the vehicle is down and disarmed)."""
    phases: tuple[str, ...] = FLYING

    @property
    def directions(self) -> tuple[str, ...]:
        """The link directions it has a stated reaction for (with signing on or off)."""
        out: list[str] = []
        for d in self.reactions:
            base = d.split(":", 1)[1] if d.startswith("signed:") else d
            if base not in out:
                out.append(base)
        return tuple(out)

    def reaction(self, direction: str, signed: bool) -> Reaction:
        if signed and f"signed:{direction}" in self.reactions:
            return self.reactions[f"signed:{direction}"]
        return self.reactions[direction]


def _both(r: Reaction, up: Reaction | None = None) -> dict:
    return {DOWN: r, UP: up or r}


_NET = (2.0, 2.0)  # network impairment windows [s]: below the 3 s heartbeat timeout (two heartbeats)
_BURST = (0.3, 0.3)  # injected-datagram windows [s]

CATALOGUE: dict[str, Fault] = {f.name: f for f in (
    Fault("mocap_loss_50ms", "mocap", "every datagram lost for 50 ms", _both(RIDES_THROUGH), (0.05, 0.05)),
    Fault("mocap_loss_200ms", "mocap", "every datagram lost for 200 ms", _both(FAILSAFE_RESUME, RIDES_THROUGH),
          (0.2, 0.2)),
    Fault("mocap_loss_1s", "mocap", "every datagram lost for 1 s", _both(FAILSAFE_RESUME, RIDES_THROUGH),
          (1.0, 1.0)),
    Fault("mocap_loss_for_good", "mocap", "every datagram lost until the vehicle is down",
          _both(FAILSAFE_LAND, SERVER_TIMEOUT_LAND), None),
    Fault("ball_untracked", "mocap", "the ball body sent with tracking-valid cleared (50-500 ms)",
          {DOWN: BALL_LOST_RIDES}, (0.05, 0.5), AIRBORNE),
    Fault("ball_absent", "mocap", "the ball body left out of the frames (50-500 ms)",
          {DOWN: BALL_LOST_RIDES}, (0.05, 0.5), AIRBORNE),
    Fault("mocap_frames_jump", "mocap", "frame numbers jump forward by 2 to 100000 (and stay so)",
          {DOWN: RENUMBER_ACCEPTED}, (0.0, 0.0)),
    Fault("mocap_frames_restart", "mocap", "frame numbers start again from 1-100 (Motive restarted)",
          {DOWN: RENUMBER_ACCEPTED}, (0.0, 0.0)),
    Fault("mocap_burst_loss", "mocap", "20% of datagrams lost in bursts (mean 4, at most 10) for 2 s",
          _both(RIDES_THROUGH), _NET),
    Fault("mocap_delay_jitter", "mocap", "each datagram delayed 0-50 ms (so reordered) for 2 s",
          _both(RIDES_THROUGH), _NET),
    Fault("mocap_reorder", "mocap", "20% of datagrams overtaken by the next one for 2 s", _both(RIDES_THROUGH), _NET),
    Fault("mocap_duplicates", "mocap", "20% of datagrams delivered twice for 2 s", _both(RIDES_THROUGH), _NET),
    Fault("mocap_garbage", "mocap", "10 random-byte datagrams within 0.3 s", _both(COUNTED), _BURST),
    Fault("mocap_truncated", "mocap", "10 real datagrams cut short within 0.3 s", _both(COUNTED), _BURST),
    Fault("mocap_oversized", "mocap", "10 real datagrams padded to 4-64 KB within 0.3 s", _both(OVERSIZED_SKIPPED),
          _BURST),
    Fault("mocap_non_finite", "mocap", "NaN/+inf/-inf in one numeric field (body position, quaternion, mean "
                                       "error, frame timestamp) of 20% of frames for 1 s",
          {DOWN: NONFINITE_BODY}, (1.0, 1.0)),
    Fault("mavlink_loss_300ms", "mavlink", "every datagram lost for 0.3 s",
          _both(RIDES_THROUGH, VEHICLE_FAILSAFE_RETAKE), (0.3, 0.3)),
    Fault("mavlink_loss_1s", "mavlink", "every datagram lost for 1 s", _both(RIDES_THROUGH, VEHICLE_FAILSAFE_RETAKE),
          (1.0, 1.0)),
    Fault("mavlink_loss_for_good", "mavlink", "every datagram lost until the vehicle is down",
          _both(HEARTBEAT_FAILSAFE_LAND, VEHICLE_FAILSAFE_LANDS), None),
    Fault("mavlink_burst_loss", "mavlink", "20% of datagrams lost in bursts (mean 4, at most 10) for 2 s",
          _both(RIDES_THROUGH), _NET),
    Fault("mavlink_delay_jitter", "mavlink", "each datagram delayed 0-50 ms (so reordered) for 2 s",
          _both(RIDES_THROUGH), _NET),
    Fault("mavlink_reorder", "mavlink", "20% of datagrams overtaken by the next one for 2 s",
          _both(RIDES_THROUGH), _NET),
    Fault("mavlink_duplicates", "mavlink", "20% of datagrams delivered twice for 2 s", _both(RIDES_THROUGH), _NET),
    Fault("mavlink_garbage", "mavlink", "10 random-byte datagrams within 0.3 s", _both(COUNTED), _BURST),
    Fault("mavlink_truncated", "mavlink", "10 real datagrams cut short within 0.3 s", _both(COUNTED), _BURST),
    Fault("mavlink_oversized", "mavlink", "10 real datagrams padded to 4-64 KB within 0.3 s",
          _both(OVERSIZED_JUNK, COUNTED), _BURST),
    Fault("mavlink_non_finite", "mavlink", "NaN/+inf/-inf in one used float field of 20% of the messages that "
                                           "carry floats (telemetry down; setpoints and commands up) for 1 s",
          _both(COUNTED, REFUSED), (1.0, 1.0)),
    Fault("spoof_disarm", "mavlink", "COMMAND_LONG disarm (not forced) from system 200 to the vehicle",
          {UP: DENIED_IN_AIR, f"signed:{UP}": SIGNING_REJECTS}, (0.0, 0.0), AIRBORNE),
    Fault("spoof_disarm_forced", "mavlink", "COMMAND_LONG disarm with PX4's force magic (21196) from system 200; "
                                            "only with signing on (without, PX4 and the sim obey it in the air)",
          {f"signed:{UP}": SIGNING_REJECTS}, (0.0, 0.0), AIRBORNE),
    Fault("spoof_setpoint", "mavlink", "a second ground station (system 254) streams SET_ATTITUDE_TARGET "
                                       "(idle thrust, zero rates) at 50 Hz for 0.5 s",
          {UP: OBEYED_UNSIGNED, f"signed:{UP}": SIGNING_REJECTS}, (0.5, 0.5)),
    Fault("spoof_heartbeat", "mavlink", "another vehicle (system 2) sends HEARTBEATs (disarmed, hold) at 10 Hz "
                                        "for 0.5 s", {DOWN: OTHER_SYSTEM_IGNORED, f"signed:{DOWN}": SIGNING_REJECTS},
          (0.5, 0.5)),
    Fault("vehicle_reboot", "vehicle", "the autopilot restarts (silent 1-3 s, then disarmed, hold, sequence "
                                       "and boot clock from zero); on the ground only",
          {"vehicle": REBOOT_RESTART}, (0.0, 0.0), ("ground",)),
    Fault("clock_step_forward", "host", "the GCS tick time steps forward by 2-60 s", {"host": CLOCK_REBASED},
          (0.0, 0.0)),
    Fault("clock_step_back", "host", "the GCS tick time steps back by 5 ms to 60 s", {"host": CLOCK_REBASED},
          (0.0, 0.0)),
)}
FAULT_NAMES = tuple(CATALOGUE)

#: Datagrams injected per window by the garbage / truncated / oversized faults.
INJECTED_PER_WINDOW = 10
#: Probability per datagram for the burst-free impairments (reorder, duplicates, NaN rewrite).
IMPAIR_PROBABILITY = 0.2
BURST_LOSS_FRACTION = 0.2
DELAY_MAX_S = 0.05
SPOOF_SETPOINT_RATE_HZ = 50.0
SPOOF_HEARTBEAT_RATE_HZ = 10.0
SPOOF_GCS_SYSTEM = 254
SPOOF_COMMAND_SYSTEM = 200
SPOOF_VEHICLE_SYSTEM = 2
BOOT_S = (1.0, 3.0)
CLOCK_STEP_FORWARD_S = (2.0, 60.0)
CLOCK_STEP_BACK_S = (0.005, 60.0)
FRAME_JUMP = (2, 100000)
FRAME_RESTART_AT = (1, 100)


# --------------------------------------------------------------------------- profiles


@dataclass(frozen=True)
class FaultEntry:
    """One fault of a profile and its share of the injections."""

    fault: str = setting("mocap_loss_200ms", choices=FAULT_NAMES, doc="a fault of the catalogue (README: failsafes)")
    direction: str = setting("both", choices=("both", DOWN, UP),
                             doc="link direction: down (to the GCS), up (from the GCS), both (alternate); "
                                 "faults of the vehicle or the host clock have none: leave both")
    weight: float = setting(1.0, "", 0.0, 1000.0, lo_open=True, doc="share of the profile's injections")
    phases: tuple[str, ...] = setting((), choices=PHASES,
                                      doc="moments it may be injected at (empty = the fault's own)")

    def validate(self, path: str) -> None:
        f = CATALOGUE[self.fault]
        if self.direction != "both" and self.direction not in f.directions:
            raise ConfigError(f"{path}.direction: {self.fault} has no direction {self.direction!r} "
                              f"(it has {', '.join(f.directions)})")
        extra = sorted(set(self.phases) - set(f.phases))
        if extra:
            raise ConfigError(f"{path}.phases: {self.fault} cannot be injected at {extra[0]!r} "
                              f"(allowed: {', '.join(f.phases)})")

    @property
    def directions(self) -> tuple[str, ...]:
        dirs = CATALOGUE[self.fault].directions
        return dirs if self.direction == "both" else (self.direction,)

    @property
    def allowed_phases(self) -> tuple[str, ...]:
        return self.phases or CATALOGUE[self.fault].phases


@dataclass(frozen=True)
class FaultProfile:
    """A fault profile: which faults the campaign injects, and how it watches and attributes."""

    foreign_sections: ClassVar[tuple[str, ...]] = ()

    description: str = setting("", doc="what the profile is for")
    config: str = setting("", doc="flight config (whole-file YAML) to fly with, relative to the profile file; "
                                  "'' = configs/default.yaml; gcs sitl --config overrides it")
    signing: bool = setting(False, doc="fly with MAVLink 2 signing on both ends: the campaign makes a fresh random "
                                       "key in a private temporary file (never in the repository or the summary) "
                                       "and points mavlink.signing_key_file and sim.link.signing_key_file at it")
    faults: tuple[FaultEntry, ...] = setting((), doc="the faults and their shares")
    gap_s: tuple[float, float] = setting((0.1, 0.5), "s", 0.0, 60.0,
                                         doc="quiet time (uniform range) after one fault's observation ends and "
                                             "before the next fault is armed")
    settle_s: float = setting(0.3, "s", 0.0, 10.0,
                              doc="a reaction is complete once the flight is back to normal for this long")
    observe_s: float = setting(15.0, "s", 1.0, 120.0,
                               doc="longest wait for a reaction to complete after its fault ended")
    down_timeout_s: float = setting(40.0, "s", 5.0, 600.0,
                                    doc="a fault for good must have the vehicle down and disarmed within this")
    repair_after_s: float = setting(1.0, "s", 0.0, 60.0,
                                    doc="a fault for good is repaired this long after the vehicle is down and "
                                        "disarmed (then a new flight starts)")
    attribution_before_release_s: float = setting(1.0, "s", 0.0, 10.0,
                                                  doc="a throw not hit is lost to a fault active from this long "
                                                      "before its release to its end")
    volume_margin_m: float = setting(0.0, "m", 0.0, 1.0,
                                     doc="the true position may pass the flight volume by this before it counts "
                                         "as a departure")
    hard_touchdown_mps: float = setting(1.0, "m/s", 0.1, 10.0, lo_open=True,
                                        doc="a touch-down faster than this (true vertical speed) counts as a crash")

    def validate(self, path: str) -> None:
        if not self.faults:
            raise ConfigError(f"{path}.faults: a profile needs at least one fault")
        if self.gap_s[0] > self.gap_s[1]:
            raise ConfigError(f"{path}.gap_s (s) must be [low, high] with low <= high, got {list(self.gap_s)}")


def resolve_profile(arg: str) -> str:
    """A fault profile argument as a file: ``arg`` itself when it is one, else the shipped profile it names
    (``faults_mocap``, ``faults_mocap.yaml`` or ``configs/faults_mocap.yaml`` from another folder, as an
    installed package has no configs/ of the user's), else ``arg`` unchanged (for the loader's error)."""
    p = Path(arg)
    if p.is_file() or p.is_absolute() or (p.parent != Path(".") and p.parent != Path("configs")):
        return arg
    shipped = CONFIGS_DIR / (p.name if p.suffix == ".yaml" else p.name + ".yaml")
    return str(shipped) if shipped.is_file() else arg


def load_fault_profile(path: str | Path) -> FaultProfile:
    """Load and validate a fault profile (``configs/faults_*.yaml``)."""
    return load_config(path, FaultProfile)


def profile_config_path(profile_path: str | Path, profile: FaultProfile) -> Path | None:
    """The flight config a profile names, resolved next to the profile (None: the default config)."""
    if not profile.config:
        return None
    p = Path(profile.config)
    return p if p.is_absolute() else Path(profile_path).resolve().parent / p


# --------------------------------------------------------------------------- the README's table

DETECTED_BY = {
    "rides_through": "controller transitions, simulated autopilot mode",
    "failsafe_resume": "controller transitions (FAILSAFE in and out), autopilot mode",
    "failsafe_land": "controller transitions, autopilot mode (LAND), true state (on the floor, disarmed)",
    "server_timeout_land": "controller transitions, autopilot mode, true state",
    "vehicle_failsafe_retake": "simulated autopilot mode, controller transitions",
    "vehicle_failsafe_lands": "simulated autopilot mode, true state",
    "heartbeat_failsafe_land": "controller transitions, true state",
    "counted": "the receiver's counters (GCS: NatNet garbage_dropped, MAVLink garbage/bad_crc/truncated/"
               "unknown, non_finite; sim: NatNet garbage_dropped, MAVLink garbage/truncated/oversized_dropped)",
    "nonfinite_body_dropped": "GCS NatNet nonfinite_bodies_dropped counter",
    "oversized_skipped": "GCS NatNet datagrams_with_skipped_bytes (and stale_frames_dropped); sim NatNet skipped_bytes",
    "oversized_junk": "GCS MAVLink garbage/bad_crc/truncated/unknown counters",
    "refused": "sim MAVLink setpoints_refused, the autopilot's refusal texts",
    "denied_in_air": "the autopilot's COMMAND_ACK to the spoofing station (not ACCEPTED: PX4 DENIED, ArduPilot "
                     "FAILED), autopilot armed",
    "signing_rejects": "signature_rejected counters (sim vehicle link up, GCS link down), the autopilot's setpoint "
                       "and armed state",
    "obeyed_unsigned": "the autopilot's current setpoint after each step",
    "other_system_ignored": "GCS MAVLink other_system counter",
    "reboot_restart": "GCS event 'vehicle restarted' (time_boot_ms went back), controller transitions",
    "clock_rebased": "GCS loop event 'host clock stepped', clock_steps counter",
    "renumber_accepted": "GCS NatNet frames_received after the jump",
    "ball_lost_rides": "controller transitions",
}

CONFIG_VALUES = {
    "rides_through": "natnet.stale_timeout_s, mavlink.heartbeat_timeout_s, sim.autopilot.com_of_loss_t_s",
    "failsafe_resume": "natnet.stale_timeout_s, natnet.prediction_bridge_s, controller.rate_hz",
    "failsafe_land": "natnet.stale_timeout_s, natnet.prediction_bridge_s, mission.failsafe_land_after_s",
    "server_timeout_land": "the server's client timeout (5 s), natnet.stale_timeout_s, mission.failsafe_land_after_s",
    "vehicle_failsafe_retake": "sim.autopilot.com_of_loss_t_s (COM_OF_LOSS_T), sim.autopilot.com_obl_rc_act",
    "vehicle_failsafe_lands": "sim.autopilot.com_of_loss_t_s, com_obl_rc_act, com_disarm_land_s",
    "heartbeat_failsafe_land": "mavlink.heartbeat_timeout_s",
    "counted": "",
    "nonfinite_body_dropped": "",
    "oversized_skipped": "",
    "oversized_junk": "",
    "refused": "",
    "denied_in_air": "",
    "signing_rejects": "mavlink.signing_key_file, sim.link.signing_key_file (profile: signing)",
    "obeyed_unsigned": "",
    "other_system_ignored": "mavlink.target_system",
    "reboot_restart": "mavlink.setpoint_prestream_s",
    "clock_rebased": "controller.clock_jump_s",
    "renumber_accepted": "",
    "ball_lost_rides": "ball.reinit_after_s",
}


def failsafe_table() -> str:
    """The README's table of failsafes: each fault and direction, its one stated reaction, how the
    campaign sees it and the config values involved (generated, so it cannot drift from the code)."""
    lines = ["| fault | link, direction | what is injected | stated reaction | how it is detected | config values |",
             "| --- | --- | --- | --- | --- | --- |"]
    for f in CATALOGUE.values():
        for d, r in f.reactions.items():
            signed = d.startswith("signed:")
            direction = d.split(":", 1)[1] if signed else d
            where = f.link if direction in ("host", "vehicle") else f"{f.link}, {direction}"
            if signed:
                where += " (signing on)"
            lines.append(f"| `{f.name}` | {where} | {f.what} | {r.text} | {DETECTED_BY[r.key]} | "
                         f"{CONFIG_VALUES[r.key]} |")
    return "\n".join(lines)
