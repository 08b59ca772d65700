"""Benchmark: what --live and --mcap cost the loop. Prints figures, asserts nothing.

    python benchmarks/live_cost.py [--throws 2] [--rounds 2] [--modes off log live mcap live+mcap]

The same flight once per mode, the modes interleaved round by round so that the shared machine's
load falls on all of them alike:

* off: no flight-log sink (the loop builds no records); log: the JSON-lines flight log only;
  live: the WebSocket server with a viewer subscribed to every channel (a plain ``websockets``
  client in its own process, discarding what it gets); mcap: the MCAP recording; and their
  combinations (``gcs fly`` always writes the log: its case is log+live+mcap against log).
* real time: ``gcs sitl`` over loopback UDP against ``sim-bridge`` in its own process (the loop
  waits on the mocap socket between frames, as ``gcs fly`` does); per mode the frame-to-command
  latency (kernel arrival stamp of the frame to the return of the command's sendto) p50/p99 [ms]
  and the controller's replan p50/p99, each the median over the rounds of a flight's own figure
  (with the rounds' range of the p99), the p99 against the base mode's median of the same run, the
  records the live view dropped, and what the loop's side of the live view costs the tick itself:
  the wall time of each record's ``write`` (the record's pickle and the non-blocking send, after the
  command is out), p50/p99 [us]. The 1-minute load average is printed with each round: other
  work on the machine moves these figures more than the live view does.
* lockstep: one process on a virtual clock, as fast as the CPU allows: there the live view's
  process has work at every tick and competes with the flight for the machine's cores, the worst
  case for the tick; per mode the tick's wall time p50/p99 [ms] (``LockstepFlight.last_tick``).

The records the loop writes are decimated by ``FlightLoop(log_every=...)``, 1 (every tick) in
``gcs fly`` and ``gcs sitl``: the live view gets every tick (200 Hz by default) and draws the
ball's and the plan's scene at ``--scene-hz`` (the default of ``gcs fly`` and ``gcs sitl``
unless given).
On a shared machine run it with a real-time priority (``chrt -f 20 python benchmarks/live_cost.py``).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

from gcs.config import config_with
from gcs.harness.lockstep import run_lockstep
from gcs.harness.realtime import run_realtime_sitl
from gcs.log import FlightLogWriter
from gcs.planning import warm_up
from sim_bridge.config import load_sitl_config

MODES = ("off", "log", "live", "mcap", "live+mcap", "log+live+mcap")

VIEWER = textwrap.dedent("""
    import asyncio, json, os, sys
    import websockets

    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))  # a viewer, not part of the flight

    async def main(url):
        async with websockets.connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                                      max_size=None) as ws:
            subscribed = False
            async for msg in ws:
                if isinstance(msg, str) and not subscribed:
                    m = json.loads(msg)
                    if m["op"] == "advertise" and any(c["topic"] == "/log" for c in m["channels"]):
                        subs = [{"id": c["id"], "channelId": c["id"]} for c in m["channels"]]
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                        subscribed = True
                        print("subscribed", flush=True)

    try:
        asyncio.run(main(sys.argv[1]))
    except websockets.ConnectionClosed:
        pass
""")


class Sinks:
    """The flight-log sink of one mode, its viewer process, and what it dropped."""

    def __init__(self, mode: str, cfg, folder: Path, scene_hz: float | None = None) -> None:
        self.parts = set(mode.split("+")) - {"off"}
        self.folder = folder
        self.live = None
        self.viewer: subprocess.Popen | None = None
        if self.parts & {"live", "mcap"}:
            from gcs.live.outputs import LiveOutputs
            mcap = folder / f"{mode}-{time.monotonic_ns()}.mcap" if "mcap" in self.parts else None
            rate = () if scene_hz is None else (scene_hz,)
            self.live = LiveOutputs.open(cfg, "127.0.0.1:0" if "live" in self.parts else None, mcap, *rate)
        if "live" in self.parts:
            self.viewer = subprocess.Popen([sys.executable, "-c", VIEWER, self.live.url], stdout=subprocess.PIPE,
                                           text=True)
            if self.viewer.stdout.readline().strip() != "subscribed":
                raise RuntimeError("the viewer did not subscribe")
            time.sleep(0.5)  # the server takes the subscription

    def wrap(self, flight_log):
        if "log" in self.parts:
            flight_log = FlightLogWriter(self.folder / f"log-{time.monotonic_ns()}.jsonl")
        if self.live is None:
            return flight_log
        send = self.live.write
        self.write_us: list[float] = []

        def timed_write(record) -> None:  # the tick's share of the live view, as the loop pays it
            t0 = time.perf_counter()
            send(record)
            self.write_us.append((time.perf_counter() - t0) * 1e6)

        self.live.write = timed_write
        return self.live.wrap(flight_log)

    def dropped(self) -> int:
        return self.live.records.dropped if self.live is not None else 0

    def finish(self) -> None:
        if self.viewer is not None:
            self.viewer.wait(10)  # it leaves when the server stops (the flight's end closed the sink)


def realtime(mode: str, cfg, throws: int, seed: int, folder: Path, scene_hz: float | None) -> tuple:
    """One real-time flight: latency p50, p99, replan p50, p99 [ms] (the summary's), records dropped,
    the write times [us]."""
    sinks = Sinks(mode, cfg, folder, scene_hz)
    s = run_realtime_sitl(cfg, throws, seed, 30.0 + 15.0 * throws, None, True, wrap_log=sinks.wrap)
    sinks.finish()
    lat, rep = s["tick_latency_ms"], s["replan_ms"]
    return lat["p50"], lat["p99"], rep["p50"], rep["p99"], sinks.dropped(), getattr(sinks, "write_us", [])


def lockstep(mode: str, cfg, throws: int, seed: int, folder: Path, scene_hz: float | None) -> tuple[list[float], int]:
    sinks = Sinks(mode, cfg, folder, scene_hz)
    ticks: list[float] = []
    run_lockstep(cfg, throws, seed, 30.0 + 15.0 * throws, None, True,
                 on_tick=lambda t, wall_s, cpu_s, loop, world: ticks.append(wall_s * 1e3), wrap_log=sinks.wrap)
    sinks.finish()
    return ticks, sinks.dropped()


def pct(xs: list[float]) -> tuple[float, float]:
    return (float(np.percentile(xs, 50)), float(np.percentile(xs, 99))) if xs else (float("nan"), float("nan"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--throws", type=int, default=2, help="throws per real-time flight (default 2)")
    ap.add_argument("--lockstep-throws", type=int, default=1, help="throws per lockstep flight (0: none)")
    ap.add_argument("--rounds", type=int, default=2, help="flights per mode, interleaved (default 2)")
    ap.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--scene-hz", type=float, default=None,
                    help="the live view's scene rate (default: that of gcs fly and gcs sitl)")
    a = ap.parse_args()
    print(f"live_cost: {warm_up()}", flush=True)
    folder = Path(tempfile.mkdtemp(prefix="gcs-live-cost-"))
    cfg = config_with(load_sitl_config(None), mavlink__tlog_dir=str(folder))
    rt: dict[str, list] = {m: [] for m in a.modes}
    ls: dict[str, list] = {m: [[], 0] for m in a.modes}
    loads = [os.getloadavg()[0]]
    for r in range(a.rounds):
        for mode in a.modes:
            f = realtime(mode, cfg, a.throws, a.seed + r, folder, a.scene_hz)
            rt[mode].append(f)
            loads.append(os.getloadavg()[0])
            print(f"  round {r + 1} real time {mode}: latency p50 {f[0]:.3f} ms p99 {f[1]:.3f} ms "
                  f"(load {loads[-1]:.2f})", flush=True)
            if a.lockstep_throws:
                ticks, dropped = lockstep(mode, cfg, a.lockstep_throws, a.seed + r, folder, a.scene_hz)
                ls[mode][0] += ticks
                ls[mode][1] += dropped
    def base_of(mode: str) -> str:
        """What a mode is compared with: the log alone for a mode with the log, else no sink."""
        if "log" in mode.split("+") and mode != "log" and "log" in a.modes:
            return "log"
        return "off" if "off" in a.modes else a.modes[0]

    print(f"\nreal time, {a.rounds} x {a.throws} throws a mode (1-minute load average {min(loads):.2f}-"
          f"{max(loads):.2f}): frame to command sendto [ms], replan [ms]; medians of the rounds")
    print(f"  {'mode':14s} {'p50':>7s} {'p99':>7s} {'p99 rounds':>13s} {'p99 vs':>15s} {'replan p50':>10s} "
          f"{'p99':>7s} {'dropped':>8s} {'write p50/p99 [us]':>19s}")
    for mode in a.modes:
        p50, p99, r50, r99 = (float(np.median([f[i] for f in rt[mode]])) for i in range(4))
        b99 = float(np.median([f[1] for f in rt[base_of(mode)]]))
        spread = f"{min(f[1] for f in rt[mode]):.2f}-{max(f[1] for f in rt[mode]):.2f}"
        dropped = sum(f[4] for f in rt[mode])
        w = [x for f in rt[mode] for x in f[5]]
        writes = f"{pct(w)[0]:.1f}/{pct(w)[1]:.1f}" if w else "-"
        print(f"  {mode:14s} {p50:7.3f} {p99:7.3f} {spread:>13s} {base_of(mode):>6s} {100 * (p99 / b99 - 1):+7.1f}% "
              f"{r50:10.3f} {r99:7.3f} {dropped:8d} {writes:>19s}")
    if a.lockstep_throws:
        print(f"\nlockstep, {a.rounds} x {a.lockstep_throws} throws a mode: the loop tick's wall time [ms]")
        print(f"  {'mode':14s} {'ticks':>7s} {'p50':>7s} {'p99':>7s} {'p99 vs':>15s} {'dropped':>8s}")
        for mode in a.modes:
            ticks, dropped = ls[mode]
            p50, p99 = pct(ticks)
            b99 = pct(ls[base_of(mode)][0])[1]
            print(f"  {mode:14s} {len(ticks):7d} {p50:7.3f} {p99:7.3f} {base_of(mode):>6s} "
                  f"{100 * (p99 / b99 - 1):+7.1f}% {dropped:8d}")


if __name__ == "__main__":
    sys.exit(main())
