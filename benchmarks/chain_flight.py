"""A flown double interception, drawn like the paper's Fig. 3: the chains planned, the flown path, both balls.

Reads a per-tick flight log of a burst flight (``gcs sitl --lockstep --profile bursts --log LOG``) and
draws a flown chain (by default the one flown for the most ticks; the ticks with a ``chain`` record, from the first until the last ball of
the chain is intercepted): every few ticks the chain planned then (dotted, from the vehicle's state at
that tick to rest), the interception points (crosses), the flown path (red) and each ball's predicted
position along the flight (dots, one colour per throw), in x-z and x-y.

    gcs sitl --lockstep --profile bursts --throws 2 --seed 1 --quiet --log runs/bursts.jsonl
    python benchmarks/chain_flight.py runs/bursts.jsonl --out docs/double_interception_flown.png
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def plot_chain_flight(log_path: str, out_png: str, which: int = 1, every: int = 8) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gcs.log import intercept_runs, read_flight_log

    # the flight's chains: from a tick that flew a chain to the end of the interception of its last ball
    segs = intercept_runs(read_flight_log(log_path), starts=lambda r: bool(r.get("chain")))
    if not segs:
        raise ValueError(f"{log_path}: no chain flown in this log")
    if which < 1:  # the chain flown for the most ticks
        seg = max(segs, key=lambda sg: sum(1 for r in sg if r.get("chain")))
    else:
        seg = segs[min(which, len(segs)) - 1]
    fig, axes = plt.subplots(1, 2, figsize=(13, 5))
    chains = [r for r in seg if r.get("chain")]
    for ax, (i, j, name) in zip(axes, ((0, 2, "z"), (0, 1, "y"))):
        for k, r in enumerate(chains[::every]):
            path = np.array(r["chain"]["path"])
            ax.plot(path[:, i], path[:, j], ":", color="0.45", lw=0.9, label="chains planned" if k == 0 else None)
            tg = np.array(r["chain"]["targets"])
            ax.plot(tg[:, i], tg[:, j], "x", color="0.3", ms=5, label="interceptions planned" if k == 0 else None)
        flown = np.array([r["p"] for r in seg if r.get("p")])
        ax.plot(flown[:, i], flown[:, j], "r-", lw=2.0, label="flown")
        by_throw: dict[int, list] = {}
        mine = {int(x.split()[-1]) for x in chains[0]["chain"]["labels"]}
        for r in seg:
            for b in r.get("balls", []):
                if b["throw"] in mine:
                    by_throw.setdefault(b["throw"], []).append(b["p"])
        for n, (tid, pts) in enumerate(sorted(by_throw.items())):
            p = np.array(pts)
            ax.plot(p[::3, i], p[::3, j], ".", ms=3, color=f"C{n}", label=f"ball (throw {tid})")
        ax.set_xlabel("x [m]")
        ax.set_ylabel(f"{name} [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, lw=0.3)
    axes[0].legend(fontsize=8, loc="best")
    first = chains[0]["chain"]
    fig.suptitle(f"a flown chain of {len(first['labels'])} ({', '.join(first['labels'])}): {len(chains)} ticks "
                 f"flew a chain, every {every}th drawn", fontsize=10)
    fig.tight_layout()
    fig.savefig(out_png, dpi=120)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log")
    ap.add_argument("--out", required=True)
    ap.add_argument("--chain", type=int, default=0,
                    help="which flown chain of the log (1 = the first; default: the one flown for the most ticks)")
    ap.add_argument("--every", type=int, default=8, help="draw the chain planned every this many ticks")
    a = ap.parse_args(argv)
    plot_chain_flight(a.log, a.out, a.chain, a.every)
    return 0


if __name__ == "__main__":
    sys.exit(main())
