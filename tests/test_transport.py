"""Both transports deliver datagrams with the sender's address."""

from gcs.io.transport import MemoryNetwork, UdpTransport
import time


def _exchange(a, b):
    a.sendto(b"ping", b.address)
    for _ in range(200):
        got = b.recvfrom()
        if got:
            break
        time.sleep(0.001)
    assert got == (b"ping", a.address)
    assert b.recvfrom() is None


def test_udp_loopback():
    a, b = UdpTransport(), UdpTransport()
    try:
        assert a.address[0] == "127.0.0.1" and a.address[1] > 0
        _exchange(a, b)
        _exchange(b, a)
    finally:
        a.close(); b.close()


def test_memory_network():
    net = MemoryNetwork()
    a, b = net.endpoint(), net.endpoint(("127.0.0.1", 1510))
    _exchange(a, b)
    b.close()
    a.sendto(b"lost", ("127.0.0.1", 1510))  # like UDP: no error, no delivery
    assert a.recvfrom() is None
