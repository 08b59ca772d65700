"""MAVSDK (PyPI ``mavsdk`` >= 4, the native binding) flies sim-bridge, as a user's script would.

MAVSDK 4 is a ctypes binding around MAVSDK's C++ library (``mavsdk/lib/libcmavsdk.so``
in the wheel; no ``mavsdk_server``, no gRPC). It listens with
``udpin://127.0.0.1:PORT`` and answers whoever sends; sim-bridge sends to
``sim.link.gcs_address``, as PX4 SITL sends to its offboard port.

The order is MAVSDK's documented offboard flow: arm (on the ground, in Hold),
set a setpoint, start offboard at once. PX4's code asks only for a setpoint
younger than COM_OF_LOSS_T (not the second of setpoints its documentation
speaks of), and so does the simulator: the flow is run several times and every
try must succeed. Then the vehicle climbs, rolls right, lands and disarms.
What is asserted is the simulator's true state, recorded in its own thread, and
what MAVSDK itself decodes (parameters, flight modes): an independent peer.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import AttitudeRate, Offboard
from mavsdk.plugins.param import Param
from mavsdk.plugins.telemetry import FlightMode, Telemetry

from gcs.io import frames
from gcs.io.transport import free_udp_port
from sim_bridge.config import sitl_config_from_mapping
from sim_bridge.world import World

pytestmark = pytest.mark.realtime

#: How often the documented flow (arm, set a setpoint, start offboard) is run; every try must succeed.
FLOW_TRIES = 5

#: A light simulator (250 Hz physics, few mocap frames: MAVSDK does not read them), so that it keeps up with
#: real time on a busy machine.
SIM = {"vehicle": {"physics_rate_hz": 250.0},
       "mocap": {"position_noise_m": 0.0, "ball_noise_m": 0.0, "attitude_noise_rad": 0.0, "drop_probability": 0.0,
                 "invalid_probability": 0.0, "command_port": 0, "rate_hz": 10.0},
       "link": {"attitude_rate_hz": 50.0, "position_rate_hz": 25.0, "target_rate_hz": 10.0}}


class Recorder:
    """Runs the world in real time in a thread and keeps its true state after every physics step.

    (run_realtime steps in batches when its thread was held up; recording inside the step keeps
    every state the test thread may have seen.)"""

    def __init__(self, world: World) -> None:
        self.world = world
        self.rows: list[tuple[float, object, bool, str]] = []
        self._stop = threading.Event()
        self._step = world.step
        world.step = self._record_step  # type: ignore[method-assign]  # step_until calls self.step()
        self._thread = threading.Thread(target=world.run_realtime,
                                        kwargs=dict(duration_s=120.0, should_stop=self._stop.is_set), daemon=True)

    def _record_step(self) -> None:
        self._step()
        w = self.world
        self.rows.append((w.t_s, w.vehicle, w.autopilot.armed, w.autopilot.mode.name))

    def __enter__(self) -> "Recorder":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(10.0)

    def since(self, t_s: float) -> list:
        return [r for r in list(self.rows) if r[0] >= t_s]

    def wait_for(self, what, timeout_s: float, why: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not what():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out ({timeout_s} s) waiting for {why}")
            time.sleep(0.01)


def roll_frd_rad(state, ned_from_arena) -> float:
    return frames.euler_rpy_from_matrix(frames.R_ned_frd_from_arena_flu(state.R_arena_flu, ned_from_arena))[0]


def test_mavsdk_arms_flies_offboard_rates_and_lands_the_simulator():
    port = free_udp_port()
    cfg = sitl_config_from_mapping({"sim": {**SIM, "link": {**SIM["link"], "gcs_address": f"127.0.0.1:{port}"}}})
    world = World(cfg, max_throws=0)
    hover = world.params.hover_throttle
    M = world.ned_from_arena
    conf = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    try:
        with Recorder(world) as rec, Mavsdk(conf) as mavsdk:
            mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = mavsdk.first_autopilot(10.0)
            assert system is not None, "MAVSDK found no autopilot"
            action, offboard, param, telemetry = Action(system), Offboard(system), Param(system), Telemetry(system)

            # MAVSDK decodes the parameters itself (bytewise integers for PX4).
            assert param.get_param_int("COM_OBL_RC_ACT") == cfg.sim.autopilot.com_obl_rc_act
            assert param.get_param_int("EKF2_EV_CTRL") == cfg.sim.autopilot.ekf2_ev_ctrl
            assert param.get_param_float("MC_ROLLRATE_MAX") == pytest.approx(cfg.sim.autopilot.mc_rollrate_max_degps)
            assert param.get_param_float("COM_OF_LOSS_T") == pytest.approx(cfg.sim.autopilot.com_of_loss_t_s)
            rec.wait_for(lambda: telemetry.flight_mode() == FlightMode.HOLD, 5.0, "MAVSDK to see Hold")

            for attempt in range(FLOW_TRIES):
                action.arm()  # on the ground in Hold, as MAVSDK's example does it
                assert world.autopilot.armed and world.vehicle.on_floor
                offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.0))
                offboard.start()  # at once: raises OffboardError (a COMMAND_DENIED) if refused
                rec.wait_for(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 3.0,
                             f"MAVSDK to see Offboard (try {attempt + 1})")
                assert world.autopilot.mode.name == "OFFBOARD"
                if attempt < FLOW_TRIES - 1:
                    offboard.stop()  # back to Hold, disarmed, for the next try
                    action.disarm()
                    rec.wait_for(lambda: not telemetry.armed(), 3.0, f"MAVSDK to see it disarmed (try {attempt + 1})")
            t_climb = world.t_s

            offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 1.2 * hover))
            rec.wait_for(lambda: world.vehicle.position_m[2] > 0.8, 5.0, "the climb")
            offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.8 * hover))  # brake the climb
            rec.wait_for(lambda: world.vehicle.velocity_mps[2] < 0.2, 5.0, "the climb to stop")
            offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, hover))
            t_roll = world.t_s
            offboard.set_attitude_rate(AttitudeRate(30.0, 0.0, 0.0, hover / math.cos(math.radians(10.0))))
            rec.wait_for(lambda: roll_frd_rad(world.vehicle, M) > math.radians(12.0), 3.0, "the roll")
            offboard.set_attitude_rate(AttitudeRate(-30.0, 0.0, 0.0, hover))
            rec.wait_for(lambda: roll_frd_rad(world.vehicle, M) < math.radians(2.0), 3.0, "levelling")
            offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, hover))
            t_land = world.t_s

            action.land()
            rec.wait_for(lambda: telemetry.flight_mode() == FlightMode.LAND, 3.0, "MAVSDK to see Land")
            rec.wait_for(lambda: world.vehicle.on_floor, 15.0, "touch-down")
            action.disarm()
            rec.wait_for(lambda: not telemetry.armed(), 3.0, "MAVSDK to see the vehicle disarmed")
            t_end = world.t_s
    finally:
        world.close()

    climb = rec.since(t_climb)
    peak = max(float(s.position_m[2]) for _, s, _, _ in climb)
    assert peak > 0.8, peak  # climbed
    roll = [(t, s) for t, s, _, _ in rec.since(t_roll) if t < t_land]
    max_roll = max(roll_frd_rad(s, M) for _, s in roll)
    assert math.radians(12.0) < max_roll < math.radians(25.0)
    # Rolled right: the right wing went down (body +y FLU = left wing points up) and it drifted right (east,
    # arena -y; the vehicle faces arena +x = north).
    t_max, s_max = max(roll, key=lambda r: roll_frd_rad(r[1], M))
    assert s_max.R_arena_flu[2, 1] > math.sin(math.radians(10.0))
    after = [s for t, s in roll if t > t_max]
    assert after and min(float(s.velocity_mps[1]) for s in after) < -0.05
    ned_v = frames.ned_from_arena(after[-1].velocity_mps, M)
    assert ned_v[1] > 0.05  # NED east
    # Landed and disarmed, in Land mode, by the true state.
    t_last, s_last, armed_last, mode_last = rec.since(t_end)[-1]
    assert s_last.on_floor and not armed_last and s_last.position_m[2] < 0.05
    assert {m for t, _, _, m in rec.since(t_land) if t > t_land + 0.1} <= {"LAND", "OFFBOARD"}
    assert any(m == "LAND" for _, _, _, m in rec.since(t_land))
    assert float(np.linalg.norm(s_last.velocity_mps)) < 0.05
