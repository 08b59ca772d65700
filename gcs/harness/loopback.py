"""The simulator on real loopback UDP, stepped on its virtual clock, with a plain pymavlink GCS.

:class:`LoopbackRig` is the simulator seen from outside, as any offboard ground station sees it:
a World on real sockets, a pymavlink GCS (mavutil, udpin) and, if asked, our NatNet client. It
checks sim-bridge's PX4 semantics, signing and mocap stream over UDP without our controller in
between (that flight is :class:`gcs.harness.lockstep.LockstepFlight`).
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from sim_bridge.config import sitl_config_from_mapping  # noqa: E402
from gcs.io.natnet_client import NatNetClient, NatNetClientConfig  # noqa: E402
from sim_bridge.quad import QuadInput, QuadState  # noqa: E402
from sim_bridge.world import World  # noqa: E402
from gcs.io.transport import free_udp_port  # noqa: E402

#: sim.mocap without noise, dropped or invalid frames, its command port the OS's choice
QUIET_MOCAP = {"position_noise_m": 0.0, "ball_noise_m": 0.0, "attitude_noise_rad": 0.0,
               "drop_probability": 0.0, "invalid_probability": 0.0, "command_port": 0}


def merge(a: dict, b: dict) -> dict:
    """``a`` with ``b`` laid over it, nested mappings merged (config overrides)."""
    out = dict(a)
    for k, v in b.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


class LoopbackRig:
    """World + pymavlink GCS on loopback. Everything is closed by close()."""

    def __init__(self, overrides: dict | None = None, mocap: bool = False, **world_kw) -> None:
        port = free_udp_port()
        data = merge({"sim": {"mocap": dict(QUIET_MOCAP), "link": {"gcs_address": f"127.0.0.1:{port}"}}},
                     overrides or {})
        self.cfg = sitl_config_from_mapping(data)
        self.gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                              source_component=190, dialect="common")
        try:
            self.world = World(self.cfg, **world_kw)
        except Exception:
            self.gcs.close()
            raise
        self.msgs: list[tuple[float, object]] = []
        self.natnet: NatNetClient | None = None
        self.frames: list = []
        if mocap:
            host, mport = self.world.mocap_address
            self.natnet = NatNetClient(NatNetClientConfig(server_host=host, command_port=mport))
        self.sysid = self.cfg.sim.link.system_id
        self.step(0.01)  # first HEARTBEAT: the udpin GCS learns the vehicle's address

    # ------------------------------------------------------------------ plumbing

    def pump(self) -> None:
        while True:
            m = self.gcs.recv_msg()
            if m is None:
                break
            if m.get_type() != "BAD_DATA":
                self.msgs.append((self.world.t_s, m))
        if self.natnet is not None:
            self.frames.extend(self.natnet.poll(self.world.t_s))

    def step(self, seconds: float) -> None:
        """Run the world; read what arrived every 20 ms (a socket buffer holds ~200 datagrams)."""
        end = self.world.t_s + seconds
        half_step = 0.5 * self.world.dt_s  # durations off the physics grid round to the nearest step
        while self.world.t_s < end - half_step:
            self.world.step_until(min(end, self.world.t_s + 0.02) + half_step)
            self.pump()

    def of_type(self, kind: str, since_s: float = -1.0) -> list:
        return [m for t, m in self.msgs if m.get_type() == kind and t >= since_s]

    def texts(self, since_s: float = -1.0) -> list[str]:
        return [m.text for m in self.of_type("STATUSTEXT", since_s)]

    def last(self, kind: str):
        found = self.of_type(kind)
        return found[-1] if found else None

    # ------------------------------------------------------------------ GCS actions

    def setpoint(self, rates_frd=(0.0, 0.0, 0.0), thrust: float | None = None, type_mask: int = 128,
                 target: int | None = None) -> None:
        th = self.world.params.hover_throttle if thrust is None else thrust
        self.gcs.mav.set_attitude_target_send(int(self.world.t_s * 1000), self.sysid if target is None else target,
                                              1, type_mask, [1.0, 0.0, 0.0, 0.0], *map(float, rates_frd), float(th))

    def stream(self, seconds: float, rates_frd=(0.0, 0.0, 0.0), thrust: float | None = None,
               rate_hz: float = 50.0) -> None:
        """Send setpoints at rate_hz while the world runs for `seconds`."""
        n = int(round(seconds * rate_hz))
        for _ in range(n):
            self.setpoint(rates_frd, thrust)
            self.step(1.0 / rate_hz)

    def command(self, cmd: int, *params: float, target: int | None = None, wait_s: float = 0.02,
                keep_streaming: bool = True):
        """COMMAND_LONG; returns the COMMAND_ACK for it (None if none came)."""
        p = list(params) + [0.0] * (7 - len(params))
        since = self.world.t_s
        self.gcs.mav.command_long_send(self.sysid if target is None else target, 1, cmd, 0, *p)
        if keep_streaming:
            self.setpoint()  # keep the stream alive meanwhile
        self.step(wait_s)
        acks = [m for m in self.of_type("COMMAND_ACK", since) if m.command == cmd]
        return acks[-1] if acks else None

    # ------------------------------------------------------------------ PARAM protocol

    def _param_values(self, since: float) -> list:
        """PARAM_VALUEs read after since (strictly: the last pump before a request is stamped since)."""
        return [m for t, m in self.msgs if m.get_type() == "PARAM_VALUE" and t > since]

    def param_read(self, name: str = "", index: int = -1, wait_s: float = 0.02):
        """PARAM_REQUEST_READ by name (index -1) or by index; the PARAM_VALUE answer or None."""
        since = self.world.t_s
        self.gcs.mav.param_request_read_send(self.sysid, 1, name.encode(), index)
        self.step(wait_s)
        got = self._param_values(since)
        return got[-1] if got else None

    def param_list(self, wait_s: float = 0.05) -> list:
        since = self.world.t_s
        self.gcs.mav.param_request_list_send(self.sysid, 1)
        self.step(wait_s)
        return self._param_values(since)

    def param_set(self, name: str, value: float, param_type: int, wait_s: float = 0.02):
        """PARAM_SET with value already in the float field's encoding; the PARAM_VALUE answer or None."""
        since = self.world.t_s
        self.gcs.mav.param_set_send(self.sysid, 1, name.encode(), value, param_type)
        self.step(wait_s)
        got = [m for m in self._param_values(since) if m.param_id == name]
        return got[-1] if got else None

    def go_offboard_and_arm(self) -> None:
        """Stream setpoints for 1 s, then offboard and arm; raises RuntimeError if either is not accepted."""
        self.stream(1.0)
        for name, cmd, params in (("offboard", 176, (1, 6)), ("arm", 400, (1,))):
            ack = self.command(cmd, *params)
            if ack is None or ack.result != 0:
                raise RuntimeError(f"the vehicle did not accept {name}: {ack}")

    def hover_at(self, position_m=(0.0, 0.0, 1.5)) -> None:
        """Teleport the (armed, offboard) vehicle into a hover with the true hover input."""
        w = self.world
        w.place_vehicle(QuadState.hovering(position_m, w.params.g_mps2), QuadInput((0, 0, 0), w.params.hover_throttle))

    def close(self) -> None:
        try:
            if self.natnet is not None:
                self.natnet.close()
        finally:
            try:
                self.world.close()
            finally:
                self.gcs.close()
