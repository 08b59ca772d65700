"""Benchmark: what MAVLink signing costs per packet, against the same codec unsigned. Prints figures, asserts nothing.

    python benchmarks/signing.py [--n N]

Packs N SET_ATTITUDE_TARGET messages (the 200 Hz setpoint) with pymavlink's codec, unsigned and signed by
gcs.io.signing.LinkSigning, then parses them, unsigned and verified; the medians of 5 repetitions.
"""

from __future__ import annotations

import argparse
import secrets
import statistics
import time

from pymavlink.dialects.v20 import common as mav2

from gcs.io.signing import LinkSigning, loggable_packet


class _Sink:
    def __init__(self) -> None:
        self.packets: list[bytes] = []

    def write(self, b) -> None:
        self.packets.append(bytes(b))


def _pack(n: int, signing: LinkSigning | None) -> tuple[float, list[bytes]]:
    m = mav2.MAVLink(_Sink(), 255, 190)
    if signing is not None:
        signing.attach(m)
    t0 = time.perf_counter()
    for i in range(n):
        m.set_attitude_target_send(i, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3, 0.5)
    return (time.perf_counter() - t0) / n, m.file.packets


def _parse(packets: list[bytes], signing: LinkSigning | None) -> float:
    m = mav2.MAVLink(None, 1, 1)
    m.robust_parsing = True
    if signing is not None:
        signing.attach(m)
    t0 = time.perf_counter()
    for p in packets:
        m.parse_buffer(p)
    return (time.perf_counter() - t0) / len(packets)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000)
    a = ap.parse_args()
    key = secrets.token_bytes(32)
    rows: dict[str, list[float]] = {k: [] for k in ("pack", "pack_signed", "parse", "parse_verified", "strip")}
    for _ in range(5):
        t, plain = _pack(a.n, None)
        rows["pack"].append(t)
        t, signed = _pack(a.n, LinkSigning(key))
        rows["pack_signed"].append(t)
        rows["parse"].append(_parse(plain, None))
        rows["parse_verified"].append(_parse(signed, LinkSigning(key)))
        t0 = time.perf_counter()
        for p in signed:
            loggable_packet(p)
        rows["strip"].append((time.perf_counter() - t0) / len(signed))
    med = {k: statistics.median(v) * 1e6 for k, v in rows.items()}
    print(f"per packet (median of 5 x {a.n}): pack {med['pack']:.1f} us, signed {med['pack_signed']:.1f} us "
          f"(x{med['pack_signed'] / med['pack']:.2f}); parse {med['parse']:.1f} us, verified "
          f"{med['parse_verified']:.1f} us (x{med['parse_verified'] / med['parse']:.2f}); tlog strip "
          f"{med['strip']:.1f} us")
    extra = (med["pack_signed"] - med["pack"]) * 400 + (med["parse_verified"] - med["parse"]) * 400
    print(f"at 400 packets/s each way that is {extra / 1e4:.2f} % of one core")


if __name__ == "__main__":
    main()
