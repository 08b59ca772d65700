"""Statistics in bounded memory, for things that grow with flight time.

:class:`QuantileSketch`: streaming quantiles with a deterministic relative-error
bound (a log-bucketed histogram, the DDSketch of Masson, Rim and Lee, VLDB 2019).
A value x is counted in bucket ``i = ceil(log_gamma |x|)``, which holds
(gamma^(i-1), gamma^i]; the bucket stands for ``2 gamma^i / (gamma + 1)``, which
is within ``alpha = (gamma - 1) / (gamma + 1)`` of every value in it, relatively.
A quantile is read as numpy.percentile's default (linear interpolation between
the two order statistics around rank q (n - 1)) with each order statistic
replaced by its bucket's value, so for data of one sign

    |estimate - numpy.percentile(data, q)| <= alpha * |numpy.percentile(data, q)|

(up to float rounding; values with |x| < min_abs count as 0, an absolute error
below min_abs). Memory: one counter per occupied bucket, log(max/min)/log(gamma)
of them (about 230 per decade at alpha = 0.5%), capped at max_buckets by merging
the lowest buckets (which only coarsens the low quantiles). Count, sum, sum of
squares, min, max and the last value are exact.

:class:`RecentLog`: the last N items of an event stream and how many there were.
"""

from __future__ import annotations

import collections
import math
from typing import Iterable, TypeVar

T = TypeVar("T")


class QuantileSketch:
    """Streaming quantiles: O(buckets) memory, O(1) per value, relative error <= relative_accuracy."""

    def __init__(self, relative_accuracy: float = 0.005, min_abs: float = 1e-9, max_buckets: int = 4096) -> None:
        if not 0.0 < relative_accuracy < 1.0:
            raise ValueError(f"relative_accuracy must be in (0, 1), got {relative_accuracy!r}")
        if not (math.isfinite(min_abs) and min_abs > 0.0):
            raise ValueError(f"min_abs must be a positive number, got {min_abs!r}")
        if max_buckets < 2:
            raise ValueError(f"max_buckets must be >= 2, got {max_buckets!r}")
        self.alpha = float(relative_accuracy)
        self.gamma = (1.0 + self.alpha) / (1.0 - self.alpha)
        self._log_gamma = math.log(self.gamma)
        self.min_abs = float(min_abs)
        self.max_buckets = int(max_buckets)
        # bucket key k orders like the values: k > 0 positive (bucket index k - offset), 0 zero, k < 0 negative
        self._offset = 1 - math.floor(math.log(self.min_abs) / self._log_gamma)
        self._buckets: dict[int, int] = {}
        self.count = 0
        self.non_finite = 0
        """Values refused because they were NaN or infinite (not counted)."""
        self.collapsed = 0
        """Bucket merges done to stay within max_buckets (0: the error bound holds for every quantile)."""
        self.sum = 0.0
        self.sum_squares = 0.0
        self.min = math.inf
        self.max = -math.inf
        self.last: float | None = None

    # ------------------------------------------------------------------ adding

    def append(self, x: float) -> None:
        """Add one value (NaN/inf are counted in non_finite and otherwise ignored)."""
        x = float(x)
        if not math.isfinite(x):
            self.non_finite += 1
            return
        k = self._key(x)
        b = self._buckets
        b[k] = b.get(k, 0) + 1
        if len(b) > self.max_buckets:
            self._collapse()
        self.count += 1
        self.sum += x
        self.sum_squares += x * x
        if x < self.min:
            self.min = x
        if x > self.max:
            self.max = x
        self.last = x

    def extend(self, xs: Iterable[float]) -> None:
        for x in xs:
            self.append(x)

    def merge(self, other: "QuantileSketch") -> None:
        """Add everything another sketch with the same accuracy holds."""
        if (other.gamma, other.min_abs) != (self.gamma, self.min_abs):
            raise ValueError("only sketches of the same relative_accuracy and min_abs can be merged")
        for k, n in other._buckets.items():
            self._buckets[k] = self._buckets.get(k, 0) + n
        while len(self._buckets) > self.max_buckets:
            self._collapse()
        self.count += other.count
        self.non_finite += other.non_finite
        self.collapsed += other.collapsed
        self.sum += other.sum
        self.sum_squares += other.sum_squares
        self.min, self.max = min(self.min, other.min), max(self.max, other.max)
        if other.last is not None:
            self.last = other.last

    def _key(self, x: float) -> int:
        a = abs(x)
        if a < self.min_abs:
            return 0
        k = math.ceil(math.log(a) / self._log_gamma) + self._offset
        return k if x > 0 else -k

    def _value(self, k: int) -> float:
        if k == 0:
            return 0.0
        v = 2.0 * math.exp((abs(k) - self._offset) * self._log_gamma) / (self.gamma + 1.0)
        return v if k > 0 else -v

    def _collapse(self) -> None:
        lowest = min(self._buckets)
        n = self._buckets.pop(lowest)
        nxt = min(self._buckets)
        self._buckets[nxt] += n
        self.collapsed += 1

    # ------------------------------------------------------------------ reading

    def __len__(self) -> int:
        return self.count

    @property
    def buckets(self) -> int:
        """Occupied buckets (the memory in use is proportional to this)."""
        return len(self._buckets)

    @property
    def mean(self) -> float | None:
        return self.sum / self.count if self.count else None

    @property
    def rms(self) -> float | None:
        return math.sqrt(self.sum_squares / self.count) if self.count else None

    def quantile(self, q: float) -> float | None:
        """The q-quantile, q in [0, 1] (numpy.percentile(data, 100 q) within the error bound); None if empty."""
        if not 0.0 <= q <= 1.0:
            raise ValueError(f"q must be in [0, 1], got {q!r}")
        return self.quantiles((q,))[0]

    def quantiles(self, qs: Iterable[float]) -> list[float | None]:
        """Several quantiles in one pass over the buckets."""
        qs = list(qs)
        if not self.count:
            return [None] * len(qs)
        wanted: set[int] = set()
        ranks = []
        for q in qs:
            r = q * (self.count - 1)
            lo = int(math.floor(r))
            ranks.append((lo, r - lo))
            wanted.update((lo, min(lo + 1, self.count - 1)))
        values: dict[int, float] = {}
        order = sorted(wanted)
        i, seen = 0, 0
        for k in sorted(self._buckets):
            seen += self._buckets[k]
            while i < len(order) and order[i] < seen:
                values[order[i]] = self._value(k)
                i += 1
            if i == len(order):
                break
        out: list[float | None] = []
        for lo, frac in ranks:
            v = values[lo] + frac * (values[min(lo + 1, self.count - 1)] - values[lo])
            out.append(min(max(v, self.min), self.max))
        return out

    def percentiles(self, ps: Iterable[float] = (50, 99)) -> dict[str, float | None]:
        """{'p50': ..., 'p99': ...} for percents ps (the shape gcs.loop.percentiles returns)."""
        ps = list(ps)
        return {f"p{p:g}": v for p, v in zip(ps, self.quantiles(p / 100.0 for p in ps))}


class RecentLog(collections.deque):
    """The last ``maxlen`` items appended; ``total`` counts every append (so readers know what was dropped)."""

    def __init__(self, maxlen: int, items: Iterable[T] = ()) -> None:
        if maxlen < 1:
            raise ValueError(f"maxlen must be >= 1, got {maxlen!r}")
        super().__init__((), maxlen)
        self.total = 0
        for x in items:
            self.append(x)

    def append(self, item) -> None:  # type: ignore[override]
        self.total += 1
        super().append(item)

    def extend(self, items) -> None:  # type: ignore[override]
        for x in items:
            self.append(x)

    @property
    def dropped(self) -> int:
        """Items appended but no longer kept."""
        return self.total - len(self)
