"""run_realtime's scheduling, over real loopback sockets: ticking on mocap wakes on the datagram
(unicast, and multicast once the group is joined), ticks on the idle deadline when mocap is silent,
and refuses, rather than silently falling back, when there is no socket to wait on. The loop here is
a stand-in that only reads the NatNet client (the flight loop's tick is tested elsewhere)."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import pytest

from gcs.config import config_with
from gcs.io.natnet_client import NatNetClient, NatNetClientConfig
from gcs.io.transport import MemoryNetwork, free_udp_port
from gcs.loop import LoopStats, run_realtime
from sim_bridge.config import default_sitl_config
from sim_bridge.mocap_server import BodyPose, MocapServer, MocapServerConfig


@dataclass
class ReadingLoop:
    """What run_realtime needs of a FlightLoop: cfg, natnet, stats, tick(now)."""

    cfg: object
    natnet: NatNetClient
    server: MocapServer
    stats: LoopStats = field(default_factory=LoopStats)
    ticks: list = field(default_factory=list)  # (monotonic time, frame numbers read)

    def tick(self, now_s: float):
        self.server.service(now_s)
        got = self.natnet.poll(now_s)
        self.ticks.append((time.monotonic(), [f.frame_number for f in got]))
        self.stats.ticks += 1
        return None


def make_loop(rate_hz: float, multicast: bool):
    cfg = config_with(default_sitl_config(), controller__tick_source="mocap", controller__rate_hz=rate_hz)
    port = free_udp_port()
    server = MocapServer(MocapServerConfig(command_port=0, multicast_group="239.255.42.99" if multicast else None,
                                           data_port=port, multicast_ttl=0))
    client = NatNetClient(NatNetClientConfig(command_port=server.port, bodies={"vehicle": 1}, data_port=port))
    return ReadingLoop(cfg, client, server)


@pytest.mark.parametrize("multicast", [False, True], ids=["unicast", "multicast"])
def test_ticking_on_mocap_wakes_on_the_datagram(multicast):
    loop = make_loop(rate_hz=10.0, multicast=multicast)  # idle deadline: 0.2 s
    try:
        connected = threading.Event()
        sent_at = []

        def stream():
            assert connected.wait(5.0)
            for k in range(5):
                time.sleep(0.05)
                sent_at.append(time.monotonic())
                loop.server.send_frame([BodyPose("vehicle", (0.0, 1.0, 0.0))], t_s=0.05 * k)

        t = threading.Thread(target=stream, daemon=True)
        t.start()
        ticks_before = [0]

        def should_stop():
            if not connected.is_set() and loop.natnet.connected and (not multicast or loop.natnet.multicast_address):
                ticks_before[0] = len(loop.ticks)
                connected.set()
            return len(sent_at) == 5 and sum(len(fr) for _, fr in loop.ticks) >= 5

        run_realtime(loop, 10.0, should_stop)
        t.join(5.0)
    finally:
        loop.natnet.close()
        loop.server.close()
    frame_ticks = [(when, fr) for when, fr in loop.ticks[ticks_before[0]:] if fr]
    # each frame its own tick (a 10 Hz fixed-rate loop would read two of these 50 ms-spaced frames per tick)
    assert [fr for _, fr in frame_ticks] == [[1], [2], [3], [4], [5]]
    waits = [when - sent for (when, _), sent in zip(frame_ticks, sent_at)]
    # the loop ticked on the datagram, not on its 0.2 s idle deadline (which would give waits up to 0.2 s)
    assert max(waits) < 0.05, waits
    assert (loop.natnet.multicast_address is not None) == multicast


def test_silent_mocap_ticks_on_the_idle_deadline():
    loop = make_loop(rate_hz=100.0, multicast=False)  # idle deadline: 20 ms
    try:
        run_realtime(loop, 0.3, lambda: False)
    finally:
        loop.natnet.close()
        loop.server.close()
    # the server answers the handshake but streams nothing: ticks come from the deadline (the first
    # datagrams, server info and model definitions, wake the loop too)
    assert loop.stats.mocap_timeouts >= 5 and loop.stats.ticks <= loop.stats.mocap_timeouts + 4
    assert loop.stats.ticks < 0.3 / 0.02 + 5


def test_ticking_on_mocap_without_a_socket_refuses_to_fall_back():
    net = MemoryNetwork()
    cfg = config_with(default_sitl_config(), controller__tick_source="mocap")
    server = MocapServer(MocapServerConfig(), transport=net.endpoint(("127.0.0.1", 1510)))
    loop = ReadingLoop(cfg, NatNetClient(NatNetClientConfig(), transport=net.endpoint(("127.0.0.1", 0))), server)
    with pytest.raises(RuntimeError, match="tick_source is mocap"):
        run_realtime(loop, 0.1, lambda: False)
    assert loop.ticks == []
