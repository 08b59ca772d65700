"""A real-time sitl flight: sim-bridge in its own process, flown over loopback UDP as ``gcs fly`` would.

The simulator starts on free loopback ports (NatNet + MAVLink); the controller connects to it
exactly as on an arena and flies until the simulator has reported N throws. Hits are the
simulator's word: its JSON-lines results file, read as it grows.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from gcs.config import config_to_mapping, config_with
from gcs.io.natnet_client import NatNetClient, client_config_from
from gcs.io.signing import SigningMismatchError
from gcs.io.transport import free_udp_port
from gcs.loop import FlightLoop, run_realtime
from gcs.mission.controller import Controller, Mode
from gcs.streaming_stats import QuantileSketch
from gcs.harness.summary import flight_summary
from gcs.harness.tally import ThrowTally
from gcs.harness.truth import TruthCheck
from sim_bridge.config import SitlConfig


class ResultsReader:
    """Reads the simulator's JSON-lines results file as it grows (the hits are the simulator's word).

    Only the bytes added since the last read are read; a line still being written waits for its end."""

    def __init__(self, path: str, tally: ThrowTally) -> None:
        self.path, self.tally, self.offset = path, tally, 0

    def read(self) -> None:
        try:
            with open(self.path, "rb") as fh:
                fh.seek(self.offset)
                new = fh.read()
        except OSError:
            return
        end = new.rfind(b"\n") + 1
        self.offset += end
        for line in new[:end].splitlines():
            if line.strip():
                self.tally.add(json.loads(line))


def run_realtime_sitl(cfg: SitlConfig, throws: int, seed: int, timeout_s: float,
                      log_path: str | None, quiet: bool, wrap_log=lambda flight_log: flight_log) -> dict:
    """Start sim-bridge in its own process on free loopback ports and fly against it over UDP.

    ``wrap_log``: the sink the loop writes its records to, made from the JSON-lines log or None."""
    from gcs.io.mavlink import MavlinkLink
    from gcs.log import FlightLogWriter, TlogWriter, new_log_path

    mav_port = free_udp_port()
    mocap_port = free_udp_port()
    data_port = free_udp_port()  # multicast: the group's port, free on this host
    tmp = tempfile.mkdtemp(prefix="gcs-sitl-")
    results_path = os.path.join(tmp, "results.jsonl")
    cfg = config_with(cfg, sim__link__gcs_address=f"127.0.0.1:{mav_port}", sim__mocap__command_port=mocap_port,
                      sim__thrower__seed=seed, natnet__command_port=mocap_port, natnet__server_ip="127.0.0.1",
                      sim__mocap__data_port=data_port, natnet__data_port=data_port,
                      natnet__multicast_group=cfg.sim.mocap.multicast_group,
                      mavlink__url=f"udpin:127.0.0.1:{mav_port}", sim__link__results_file=results_path)
    sim_cfg_path = os.path.join(tmp, "sim.yaml")
    Path(sim_cfg_path).write_text(yaml.safe_dump(config_to_mapping(cfg)))
    cmd = [sys.executable, "-m", "sim_bridge", "--config", sim_cfg_path, "--throws", str(throws),
           "--duration", str(timeout_s + 10.0)]
    sim_log_path = os.path.join(tmp, "sim-bridge.log")
    with open(sim_log_path, "w") as sim_out:  # a file, not a pipe nobody reads: a long run cannot block on it
        sim = subprocess.Popen(cmd, stdout=sim_out, stderr=subprocess.STDOUT, text=True)
    link = natnet = tlog = None
    flight_log = wrap_log(FlightLogWriter.from_config(log_path, cfg.log) if log_path else None)
    tally: ThrowTally | None = None
    problem: list[str | None] = [None]
    try:
        link = MavlinkLink.from_config(cfg)  # key errors before any file is made
        link.tlog = tlog = TlogWriter(new_log_path(cfg.mavlink.tlog_dir, ".tlog", prefix="sitl"))
        natnet = NatNetClient(client_config_from(cfg.natnet))
        loop = FlightLoop(cfg, natnet, link, Controller(cfg, throws=throws), flight_log=flight_log)
        tally = ThrowTally(throws, quiet, loop.controller.throw_records_after, by_time=False,
                           omega_max_radps=cfg.vehicle.body_rate_max_radps, truth=TruthCheck(cfg))
        reader = ResultsReader(results_path, tally)
        last_check = [0.0]

        def should_stop() -> bool:
            now = time.monotonic()
            if now - last_check[0] < 0.2:
                return False
            last_check[0] = now
            reader.read()
            problem[0] = link.signing_problem(now)
            return (tally.received >= throws or sim.poll() is not None or loop.controller.mode is Mode.DONE
                    or problem[0] is not None)

        run_realtime(loop, timeout_s, should_stop,
                     on_tick=lambda out: tally.note_tick(out, loop.stats.replan_ms.last))
        if problem[0] is not None:
            raise SigningMismatchError(problem[0])
        reader.read()
        summary = flight_summary(tally, loop, cfg, "realtime", seed, QuantileSketch())
        summary["sim_exit_code"] = sim.poll()
        summary["sim_log"] = sim_log_path
        if summary["sim_exit_code"] not in (None, 0):
            print(f"gcs sitl: sim-bridge exited with code {summary['sim_exit_code']}:\n"
                  + Path(sim_log_path).read_text()[-2000:], file=sys.stderr)
        return summary
    finally:
        if flight_log is not None:
            flight_log.close()
        if link is not None:
            link.close()
        if tlog is not None:
            tlog.close()
        if natnet is not None:
            natnet.close()
        if sim.poll() is None:
            sim.send_signal(signal.SIGINT)
            try:
                sim.wait(5.0)
            except subprocess.TimeoutExpired:
                sim.kill()
                sim.wait()
