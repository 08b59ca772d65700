"""`sim-bridge` in real time: it says where it listens, talks MAVLink, stops on SIGINT and at --duration."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time

from pymavlink.dialects.v20 import common as mav2


def _config(tmp_path, gcs_port: int) -> str:
    p = tmp_path / "sim.yaml"
    p.write_text(f"sim:\n  mocap:\n    command_port: 0\n  link:\n    gcs_address: \"127.0.0.1:{gcs_port}\"\n")
    return str(p)


def _gcs_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.2)
    return s


def test_duration_limit_and_heartbeat(tmp_path):
    gcs = _gcs_socket()
    try:
        t0 = time.monotonic()
        proc = subprocess.Popen([sys.executable, "-m", "sim_bridge", "--config", _config(tmp_path, gcs.getsockname()[1]),
                                 "--duration", "1.5", "--throws", "0"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            dec = mav2.MAVLink(None)
            got = []
            while time.monotonic() - t0 < 6.0 and not any(m.get_type() == "HEARTBEAT" for m in got):
                try:
                    got += dec.parse_buffer(gcs.recv(4096)) or []
                except socket.timeout:
                    pass
            assert any(m.get_type() == "HEARTBEAT" and m.autopilot == mav2.MAV_AUTOPILOT_PX4 for m in got)
            out, err = proc.communicate(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == 0, err
        assert "MAVLink 2 from 127.0.0.1:" in out and "NatNet 4.1 server on 127.0.0.1:" in out
        assert "stopped at t=1." in out
    finally:
        gcs.close()


def test_sigint_stops_cleanly(tmp_path):
    gcs = _gcs_socket()
    try:
        proc = subprocess.Popen([sys.executable, "-m", "sim_bridge", "--config", _config(tmp_path, gcs.getsockname()[1])],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert "MAVLink" in proc.stdout.readline()
            assert "NatNet" in proc.stdout.readline()
            time.sleep(0.3)
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=5)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == 0, err
        assert "stopped at" in out and "Traceback" not in err
    finally:
        gcs.close()


def test_bad_config_is_reported_not_raised(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("sim:\n  mocap:\n    rate_hz: -5\n")
    r = subprocess.run([sys.executable, "-m", "sim_bridge", "--config", str(p), "--duration", "1"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "sim.mocap.rate_hz" in r.stderr
