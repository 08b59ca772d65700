"""`gcs plot LOG --out PNG`: planned versus flown paths and the ball (paper Figs. 3 and 4)."""

from __future__ import annotations

import argparse
import sys

import numpy as np


def plot_flight(log_path: str, out_png: str, throw: int = 1) -> None:
    """Draw throw number ``throw`` of a per-tick flight log into ``out_png``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gcs.log import intercept_runs, read_flight_log

    segments = intercept_runs(read_flight_log(log_path))
    if not segments:
        raise ValueError(f"{log_path}: no interception in this log")
    seg = segments[min(max(throw, 1), len(segments)) - 1]
    t0 = seg[0]["t_s"]
    flown = np.array([r["p"] for r in seg if r.get("p")])
    ball = np.array([r["ball"] for r in seg if r.get("ball")])
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 5))
    for i, r in enumerate(seg[:: max(1, len(seg) // 12)]):
        path = (r.get("plan") or {}).get("path")
        if path:
            p = np.array(path)
            ax1.plot(p[:, 0], p[:, 2], "k:", lw=0.8, label="planned" if i == 0 else None)
    if len(flown):
        ax1.plot(flown[:, 0], flown[:, 2], "r-", lw=2, label="flown")
        ax1.plot(flown[0, 0], flown[0, 2], "rx", ms=10)
    if len(ball):
        ax1.plot(ball[:, 0], ball[:, 2], "b.", ms=3, label="ball (estimate)")
    targets = np.array([r["target"] for r in seg if r.get("target")])
    if len(targets):
        ax1.plot(targets[:, 0], targets[:, 2], "c.", ms=4, label="predicted interception point")
    ax1.set_xlabel("x [m]"); ax1.set_ylabel("z [m]"); ax1.set_aspect("equal", "datalim"); ax1.legend()
    ax1.set_title(f"throw {throw}: planned vs flown (x-z)")
    det = next((r for r in seg if r.get("candidates")), None)
    cands = det["candidates"] if det else None
    if cands:
        c = np.array([x["p"] for x in cands])
        ok = np.array([x["feasible"] for x in cands])
        ax2.plot(c[~ok, 0], c[~ok, 1], "o", mfc="none", color="gray", label="candidate, infeasible")
        ax2.plot(c[ok, 0], c[ok, 1], "bo", ms=4, label="candidate, feasible")
        for k, path in enumerate(_candidate_paths(det, cands)):
            ax2.plot(path[:, 0], path[:, 1], "k:", lw=0.8, label="candidate plans" if k == 0 else None)
    if len(flown):
        ax2.plot(flown[:, 0], flown[:, 1], "r-", lw=2, label="flown")
        ax2.plot(flown[0, 0], flown[0, 1], "rx", ms=10)
    ax2.set_xlabel("x [m]"); ax2.set_ylabel("y [m]"); ax2.set_aspect("equal", "datalim"); ax2.legend()
    ax2.set_title(f"candidates at detection (t0 = {t0:.2f} s), top view")
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)


def _candidate_paths(det: dict, cands: list, every: int = 4) -> list:
    """Planned paths for some feasible candidates (paper Fig. 3), replanned from the logged state."""
    from gcs.config import default_config
    from gcs.planning import VehicleLimits, Volume, plan_interception

    if not (det.get("p") and det.get("v") and det.get("a")):
        return []
    cfg = default_config()
    lim, vol = VehicleLimits.from_config(cfg.vehicle, cfg.mission.cz_margin), Volume.from_config(cfg.arena)
    paths = []
    feas = [c for c in cands if c["feasible"]]
    for c in feas[::every]:
        plan = plan_interception(det["p"], det["v"], det["a"], c["p"], c["t"] - det["t_s"], lim, vol)
        if plan.ok:
            paths.append(plan.sample(np.linspace(0.0, c["t"] - det["t_s"], 30))[0])
    return paths


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="gcs plot", description=__doc__.splitlines()[0])
    p.add_argument("log", help="per-tick flight log (JSON lines) from gcs fly / gcs sitl --log")
    p.add_argument("--out", default="flight.png", help="PNG to write (default flight.png)")
    p.add_argument("--throw", type=int, default=1, help="which interception to draw (default 1)")
    a = p.parse_args(argv)
    try:
        plot_flight(a.log, a.out, a.throw)
    except ImportError:
        print("gcs plot: needs matplotlib: pip install -e '.[plot]'", file=sys.stderr)
        return 2
    except (OSError, ValueError) as exc:
        print(f"gcs plot: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {a.out}")
    return 0
