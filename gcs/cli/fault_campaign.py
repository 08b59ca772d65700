"""`gcs faults`: fault-campaign summaries summed into one table; how ``gcs sitl --faults`` prints one.

The campaign itself is the harness's (``gcs.harness.faults``): this module only prints.
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path


def print_summary(s: dict) -> None:
    print(f"fault campaign {s['profile']} (seed {s['seed']}): {s['injected']} faults injected, "
          f"{s['reactions_met']} met their stated reaction, {s['reactions_not_met']} did not; "
          f"crashes {s['crashes']['software']} software + {s['crashes']['hard_touchdowns']} hard touch-downs; "
          f"departures {s['departures']}; {s['throws']} throws, {s['hits']} hits, "
          f"{s['throws_lost_to_faults']} lost to faults, {s['hits_lost_after_fault_ended']} lost after a fault "
          f"had ended; {s['flights']} flights; {s['flight_time_s']:.0f} s flown")
    for key, e in s["faults"].items():
        ttr = e["time_to_react_worst_s"]
        print(f"  {key:34s} {e['injected']:4d} injected, {e['met']:4d} met"
              + (f", worst reaction {ttr:.3f} s" if ttr is not None else "")
              + (f", LEFT THE VOLUME {e['departures']}x" if e["left_volume"] else "")
              + (f", {e['throws_lost']} throws lost" if e["throws_lost"] else "")
              + ("" if not e["not_met_seen"] else f"   NOT MET e.g. {e['not_met_seen'][0]}"))
    for d in s["departure_records"]:
        print(f"  left the volume at t {d['t']:.2f}-{d['last_s']:.2f} s, up to {100 * d['depth_m']:.1f} cm out "
              f"(at {', '.join(f'{x:.2f}' for x in d['worst_position_m'])} m; fault {d['fault']})")


# =========================================================================== `gcs faults`: the combined table


def combined_table(summaries: list[dict]) -> str:
    """Per fault and direction, summed over campaign summaries: the campaign table in docs/results.md."""
    rows: dict[str, dict] = {}
    for s in summaries:
        for key, e in s["faults"].items():
            r = rows.setdefault(key, dict(injected=0, met=0, ttr=None, departures=0, touchdowns=0, lost=0,
                                          phases=collections.Counter(), profiles=set()))
            r["injected"] += e["injected"]
            r["met"] += e["met"]
            if e["time_to_react_worst_s"] is not None:
                r["ttr"] = e["time_to_react_worst_s"] if r["ttr"] is None else max(r["ttr"], e["time_to_react_worst_s"])
            r["departures"] += e["departures"]
            r["touchdowns"] += e["hard_touchdowns"]
            r["lost"] += e["throws_lost"]
            r["phases"].update(e["phases"])
            r["profiles"].add(s["profile"])
    lines = ["| fault / direction | injected | reaction met | worst time to react [s] | left the volume | "
             "throws lost | moments (takeoff/hover/intercept/recover/ground) |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for key in sorted(rows):
        r = rows[key]
        ph = r["phases"]
        moments = "/".join(str(ph.get(p, 0)) for p in ("takeoff", "hover", "intercept", "recover", "ground"))
        ttr = "n/a" if r["ttr"] is None else f"{r['ttr']:.3f}"
        lines.append(f"| `{key}` | {r['injected']} | {r['met']} | {ttr} | {r['departures']} | {r['lost']} | "
                     f"{moments} |")
    tot = dict(injected=sum(s["injected"] for s in summaries), met=sum(s["reactions_met"] for s in summaries),
               throws=sum(s["throws"] for s in summaries), hits=sum(s["hits"] for s in summaries),
               crashes=sum(s["crashes"]["software"] + s["crashes"]["hard_touchdowns"] for s in summaries),
               departures=sum(s["departures"] for s in summaries),
               lost=sum(s["throws_lost_to_faults"] for s in summaries),
               after=sum(s["hits_lost_after_fault_ended"] for s in summaries),
               flown=sum(s["flight_time_s"] for s in summaries))
    lines.append(f"| **total** ({len(summaries)} campaigns) | {tot['injected']} | {tot['met']} | | "
                 f"{tot['departures']} | {tot['lost']} | |")
    lines.append("")
    lines.append(f"{tot['throws']} throws, {tot['hits']} hits; crashes (exceptions + hard touch-downs) "
                 f"{tot['crashes']}; departures from the flight volume {tot['departures']}; hits lost to a fault "
                 f"that had ended before the release {tot['after']}; {tot['flown']:.0f} s flown.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="gcs faults", description="sum fault-campaign summaries (gcs sitl --faults "
                                                                "--json) into one Markdown table")
    p.add_argument("summaries", nargs="+", help="JSON summaries written by gcs sitl --lockstep --faults")
    a = p.parse_args(argv)
    summaries = []
    for x in a.summaries:
        try:
            s = json.loads(Path(x).read_text())
        except (OSError, ValueError) as e:
            p.error(f"{x}: cannot read a JSON summary ({e})")
        if not isinstance(s, dict) or s.get("mode") != "lockstep-faults":
            p.error(f"{x}: not a fault-campaign summary (write one with gcs sitl --lockstep --faults ... --json)")
        summaries.append(s)
    print(combined_table(summaries))
    return 0
