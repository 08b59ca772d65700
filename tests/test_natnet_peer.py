"""An independent NatNet client reads our server: the PyPI ``natnet`` package (python-natnet-client,
which follows OptiTrack's NatNetClient.py), over real loopback sockets, unicast and multicast.

What it needs from a server, and so what these tests check: it connects with a ``"Ping\\0"`` hello,
ends its model-definition requests and keep-alives with a NUL it counts in the payload size, decodes
frames and model definitions by the version NAT_SERVERINFO announces, reads unicast frames on its
command socket, and in multicast binds the group's port and joins the group on its local address.
The in-process server covers every bitstream the server speaks; the `sim-bridge` process (real-time
tests) covers the product as a user starts it."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest

natnet_pypi = pytest.importorskip("natnet", reason="the PyPI natnet client (test extra) is not installed")

from gcs.io import natnet as nn  # noqa: E402
from gcs.io.transport import free_udp_port  # noqa: E402
from sim_bridge.mocap_server import BodyPose, MocapServer, MocapServerConfig  # noqa: E402

GROUP = "239.255.42.99"
RATE_HZ = 100.0


class ServerThread:
    """Runs a MocapServer in real time: services requests and streams two bodies at `rate_hz`."""

    def __init__(self, server: MocapServer, rate_hz: float) -> None:
        self.server = server
        self.period = 1.0 / rate_hz
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        t0 = time.monotonic()
        k = 0
        while not self._stop.is_set():
            now = time.monotonic() - t0
            self.server.service(now)
            while k * self.period <= now:
                t = k * self.period
                self.server.send_frame([BodyPose("vehicle", (0.1, 1.0 + 0.001 * k, -0.5)),
                                        BodyPose("ball", (2.0, 0.5, 3.0), tracking_valid=k % 2 == 0)], t)
                k += 1
            time.sleep(0.0005)

    def __enter__(self) -> "ServerThread":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.server.close()


def read_with_pypi_client(command_port: int, multicast: bool, data_port: int, seconds: float = 1.2):
    """Connect the PyPI client, ask for model definitions, collect frames for `seconds` of wall time."""
    descriptions, frames = [], []
    client = natnet_pypi.NatNetClient(server_ip_address="127.0.0.1", local_ip_address="127.0.0.1",
                                      multicast_address=GROUP, command_port=command_port, data_port=data_port,
                                      use_multicast=multicast)
    client.on_data_description_received_event.handlers.append(descriptions.append)
    client.on_data_frame_received_event.handlers.append(lambda f: frames.append((time.monotonic(), f)))
    with client:  # connect(): NAT_CONNECT, wait for NAT_SERVERINFO
        info = client.server_info
        client.request_modeldef()
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end or not descriptions:
            client.update_sync()
            time.sleep(0.002)
            if time.monotonic() > t_end + 3.0:
                break
    return info, descriptions, frames


def check_stream(info, descriptions, frames, version, rate_hz):
    assert (info.nat_net_protocol_version.major, info.nat_net_protocol_version.minor) == version
    assert descriptions, "no model definitions reached the client"
    names = {d.name: d.id_num for d in descriptions[-1].rigid_bodies}
    assert names == {"vehicle": 1, "ball": 2}
    assert frames, "no frames reached the client"
    numbers = [f.prefix.frame_number for _, f in frames]
    assert numbers == list(range(numbers[0], numbers[0] + len(numbers)))  # none lost, none repeated
    stamps = [f.suffix.timestamp for _, f in frames]
    gaps = {round(b - a, 9) for a, b in zip(stamps, stamps[1:])}
    assert gaps == {round(1.0 / rate_hz, 9)}, "server timestamps are not spaced at the configured rate"
    arrivals = [t for t, _ in frames]
    rate = (len(arrivals) - 1) / (arrivals[-1] - arrivals[0])
    assert 0.5 * rate_hz < rate < 1.5 * rate_hz, f"frames arrived at {rate:.1f} Hz, configured {rate_hz} Hz"
    assert all({b.id_num for b in f.rigid_bodies} == {1, 2} for _, f in frames)


@pytest.mark.parametrize("version", nn.ENCODABLE_VERSIONS, ids=lambda v: f"{v[0]}.{v[1]}")
@pytest.mark.parametrize("multicast", [False, True], ids=["unicast", "multicast"])
def test_pypi_client_reads_our_server(version, multicast):
    data_port = free_udp_port()
    server = MocapServer(MocapServerConfig(command_port=0, version=version, frame_rate_hz=RATE_HZ,
                                           multicast_group=GROUP if multicast else None, data_port=data_port,
                                           multicast_ttl=0))
    with ServerThread(server, RATE_HZ):
        info, descriptions, frames = read_with_pypi_client(server.port, multicast, data_port)
        counters = server.counters
    check_stream(info, descriptions, frames, version, RATE_HZ)
    bodies = {b.id_num: b for b in frames[-1][1].rigid_bodies}
    assert bodies[1].pos[0] == pytest.approx(0.1) and bodies[2].pos == pytest.approx((2.0, 0.5, 3.0))
    assert {f.rigid_bodies[1].tracking_valid for _, f in frames} == {True, False}
    assert counters.connects >= 1 and counters.modeldef_requests >= 1 and counters.garbage_dropped == 0
    assert counters.skipped_bytes >= counters.modeldef_requests  # its requests' NUL, accepted and counted
    if not multicast:
        assert counters.keepalives >= 1


@pytest.mark.realtime
@pytest.mark.parametrize("transport", ["unicast", "multicast"])
def test_pypi_client_reads_sim_bridge(tmp_path, transport):
    """The product as a user starts it: `sim-bridge --config ...`, read by the PyPI client."""
    cmd_port, data_port, mav_port = free_udp_port(), free_udp_port(), free_udp_port()
    cfg = tmp_path / "sim.yaml"
    cfg.write_text(
        "sim:\n  mocap:\n"
        f"    command_port: {cmd_port}\n    rate_hz: {RATE_HZ}\n    drop_probability: 0.0\n"
        f"    transport: {transport}\n    data_port: {data_port}\n    multicast_ttl: 0\n"
        "    ball_as: rigid_body\n"  # the two-body stream check_stream reads (the ball as a marker: test_sim_markers)
        f"  link:\n    gcs_address: \"127.0.0.1:{mav_port}\"\n")
    proc = subprocess.Popen([sys.executable, "-m", "sim_bridge", "--config", str(cfg), "--duration", "20",
                             "--throws", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert "MAVLink" in proc.stdout.readline()
        line = proc.stdout.readline()
        assert f"NatNet 4.1 server on 127.0.0.1:{cmd_port}" in line
        assert (f"multicast to {GROUP}:{data_port}" in line) == (transport == "multicast")
        info, descriptions, frames = read_with_pypi_client(cmd_port, transport == "multicast", data_port, 2.0)
    finally:
        proc.terminate()
        try:
            proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
    check_stream(info, descriptions, frames, (4, 1), RATE_HZ)
