"""Logs: the MAVLink telemetry log (.tlog) and the per-tick flight log (JSON lines).

.tlog: pymavlink logs nothing on UDP links by itself, so :class:`TlogWriter`
is handed every packet :class:`gcs.io.mavlink.MavlinkLink` sends or receives.
The format is the one QGroundControl, MAVProxy and ``mavlogdump.py`` use: for
each packet an 8-byte big-endian unsigned timestamp [microseconds since the
Unix epoch], then the raw MAVLink packet bytes, nothing else. Signed packets
are written without their signature and SETUP_SIGNING never (it carries a
key; see :func:`gcs.io.signing.loggable_packet`).

Flight log: one JSON object per controller tick (see :class:`TickRecord` for
the keys), so a run can be plotted and compared afterwards without the tlog.
It rotates by size (``log.flight_log_max_mb``): the full file becomes
``<log>.1``, the previous ``.1`` becomes ``.2`` and so on, ``log.flight_log_keep``
of them are kept; a record is never split across files.
NaN and infinities are written as ``null`` (JSON has no NaN); numpy arrays as
lists. :func:`read_flight_log` tolerates a truncated last line (the process
was killed mid-write).
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import os
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Callable, Mapping, Sequence

import numpy as np

from gcs.io.signing import loggable_packet

# =========================================================================== .tlog

_TLOG_STAMP = struct.Struct(">Q")


class _LogFile:
    """Flush, close and context-manager behaviour shared by the log writers (they own ``self._f``)."""

    _f: Any

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class TlogWriter(_LogFile):
    """Appends MAVLink packets to a .tlog file.

    Timestamps come from the caller's clock ``t_s`` (the controller's ``now_s``,
    virtual in lockstep runs) shifted to Unix time by ``epoch_offset_s``. When
    that is None, the offset is fixed at the first packet so that the first
    record carries the wall-clock time and later ones follow the injected clock.
    """

    def __init__(self, path: str | os.PathLike[str], epoch_offset_s: float | None = None,
                 flush_period_s: float = 1.0) -> None:
        if epoch_offset_s is not None and not math.isfinite(epoch_offset_s):
            raise ValueError(f"epoch_offset_s (s) must be finite, got {epoch_offset_s!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[bytes] | None = open(self.path, "wb")
        self._offset_s = epoch_offset_s
        self._flush_period_s = float(flush_period_s)
        self._last_flush_s: float | None = None
        self._last_usec = 0
        self.packets = 0
        """Packets written so far."""
        self.withheld = 0
        """Packets not written: SETUP_SIGNING, or signed packets of messages the dialect does not know."""

    @property
    def closed(self) -> bool:
        return self._f is None

    def write(self, packet: bytes | bytearray, t_s: float) -> None:
        """Append one raw MAVLink packet received or sent at time t_s [s, caller's clock]."""
        if self._f is None or not packet:
            return
        clean = loggable_packet(packet)
        if clean is None:
            self.withheld += 1
            return
        packet = clean
        if math.isfinite(t_s):
            if self._offset_s is None:
                self._offset_s = time.time() - t_s
            usec = max(0, int(round((t_s + self._offset_s) * 1e6)))
        else:  # a broken clock must not lose the packet: reuse the last stamp
            usec = self._last_usec
        self._last_usec = usec
        self._f.write(_TLOG_STAMP.pack(usec))
        self._f.write(bytes(packet))
        self.packets += 1
        if self._last_flush_s is None:
            self._last_flush_s = t_s
        elif math.isfinite(t_s) and t_s - self._last_flush_s >= self._flush_period_s:
            self._f.flush()
            self._last_flush_s = t_s



def new_log_path(folder: str | os.PathLike[str], suffix: str, prefix: str = "gcs",
                 wall_time_s: float | None = None) -> Path:
    """A fresh file name ``<folder>/<prefix>-YYYYmmdd-HHMMSS[-n]<suffix>`` (folder created).

    Use with ``cfg.mavlink.tlog_dir`` and ".tlog" / ".jsonl"."""
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(time.time() if wall_time_s is None else wall_time_s))
    p = d / f"{prefix}-{stamp}{suffix}"
    n = 1
    while p.exists():
        p = d / f"{prefix}-{stamp}-{n}{suffix}"
        n += 1
    return p


# =========================================================================== flight log

Vec3 = Sequence[float] | np.ndarray


@dataclass(frozen=True)
class VehicleEstimateLog:
    """Vehicle state estimate, arena frame (z up)."""

    p_m: Vec3
    v_mps: Vec3
    a_mps2: Vec3


@dataclass(frozen=True)
class BallEstimateLog:
    """Ball state estimate, arena frame; drag k of dv/dt = -g e_z - k|v|v [1/m]."""

    p_m: Vec3
    v_mps: Vec3
    drag_per_m: float = math.nan


@dataclass(frozen=True)
class PlanLog:
    """What the planner decided this tick (arena frame).

    path_t_s / path_m: the planned position sampled at ~20 times (see :func:`sample_path`)."""

    status: str
    t_hat_s: float = math.nan
    target_m: Vec3 | None = None
    c_x: float = math.nan
    c_z: float = math.nan
    time_to_rest_s: float = math.nan
    path_t_s: Sequence[float] | np.ndarray = ()
    path_m: Sequence[Vec3] | np.ndarray = ()


@dataclass(frozen=True)
class CommandLog:
    """The command sent this tick: thrust [m/s^2], body rates FLU [rad/s], and what the thrust map made of it."""

    thrust_mps2: float
    body_rates_flu_radps: Vec3
    throttle: float = math.nan
    throttle_clipped: bool = False


@dataclass(frozen=True)
class TimingsLog:
    """tick_latency_ms: mocap frame in to command out; replan_ms: time in the planner."""

    tick_latency_ms: float = math.nan
    replan_ms: float = math.nan


@dataclass(frozen=True)
class TickRecord:
    """One line of the flight log.

    JSON keys: t_s, state, reason, vehicle{p_m, v_mps, a_mps2},
    ball{p_m, v_mps, drag_per_m} | null, plan{status, t_hat_s, target_m, c_x,
    c_z, time_to_rest_s, path_t_s, path_m} | null, command{thrust_mps2,
    body_rates_flu_radps, throttle, throttle_clipped} | null,
    timings{tick_latency_ms, replan_ms}, extra{...}."""

    t_s: float
    state: str
    reason: str = ""
    vehicle: VehicleEstimateLog | None = None
    ball: BallEstimateLog | None = None
    plan: PlanLog | None = None
    command: CommandLog | None = None
    timings: TimingsLog = TimingsLog()
    extra: Mapping[str, Any] = dataclasses.field(default_factory=dict)


def sample_path(position_at: Callable[[np.ndarray], np.ndarray], t_start_s: float, t_end_s: float,
                n: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """n evenly spaced times in [t_start_s, t_end_s] and positions (n, 3) [m] from a vectorised sampler."""
    if n < 2:
        raise ValueError("n must be >= 2")
    if not (math.isfinite(t_start_s) and math.isfinite(t_end_s)) or t_end_s < t_start_s:
        raise ValueError(f"bad time span [{t_start_s!r}, {t_end_s!r}] s")
    t = np.linspace(t_start_s, t_end_s, n)
    return t, np.asarray(position_at(t), dtype=float).reshape(n, -1)


def to_jsonable(obj: Any) -> Any:
    """Plain JSON types: dataclasses -> dicts, arrays -> lists, NaN/inf -> None, enums -> names."""
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, (int, np.integer)) and not isinstance(obj, np.bool_):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        return x if math.isfinite(x) else None
    if isinstance(obj, enum.Enum):
        return obj.name
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, np.ndarray):
        return [to_jsonable(x) for x in obj.tolist()] if obj.ndim else to_jsonable(obj.item())
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(x) for x in obj]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"flight log cannot store {type(obj).__name__}: {obj!r}")


def _json_line(record: TickRecord | Mapping[str, Any]) -> str:
    """One record as a JSON line (ASCII: len = bytes), as ``json.dumps(to_jsonable(record))``.

    A dict with string keys whose values json takes as they are (str, int, float, bool, None, lists,
    tuples, dicts; no NaN) goes to json's C encoder directly: a tick's record, without walking it in
    Python first. Anything else (NaN, numpy scalars or arrays, enums, dataclasses) takes the walk."""
    if type(record) is dict and all(type(k) is str for k in record):
        try:
            return json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n"
        except (TypeError, ValueError):
            pass
    data = to_jsonable(record)
    if not isinstance(data, dict):
        raise TypeError("a flight-log record must be a TickRecord or a mapping")
    return json.dumps(data, allow_nan=False, separators=(",", ":")) + "\n"


class FlightLogWriter(_LogFile):
    """Writes one JSON line per tick (:class:`TickRecord` or any mapping with at least ``t_s``).

    max_bytes: rotate before a record would take the file past this size (0 = never);
    keep: rotated files kept (``<path>.1`` newest ... ``<path>.<keep>`` oldest)."""

    def __init__(self, path: str | os.PathLike[str], flush_every: int = 50, max_bytes: int = 0,
                 keep: int = 5) -> None:
        if max_bytes < 0 or keep < 1:
            raise ValueError(f"max_bytes must be >= 0 and keep >= 1, got {max_bytes!r}, {keep!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[str] | None = open(self.path, "w", encoding="utf-8")
        self._flush_every = max(1, int(flush_every))
        self.max_bytes = int(max_bytes)
        self.keep = int(keep)
        self._size = 0
        self.records = 0
        self.rotations = 0

    @classmethod
    def from_config(cls, path: str | os.PathLike[str], log_config: Any) -> "FlightLogWriter":
        """With the rotation of a ``gcs.config.LogConfig`` (``cfg.log``)."""
        return cls(path, max_bytes=int(log_config.flight_log_max_mb * 1e6), keep=log_config.flight_log_keep)

    def write(self, record: TickRecord | Mapping[str, Any]) -> None:
        if self._f is None:
            return
        line = _json_line(record)
        if self.max_bytes and self._size and self._size + len(line) > self.max_bytes:
            self._rotate()
        self._f.write(line)
        self._size += len(line)
        self.records += 1
        if self.records % self._flush_every == 0:
            self._f.flush()

    def rotated_path(self, n: int) -> Path:
        """The n-th rotated file (1 = the newest)."""
        return self.path.with_name(f"{self.path.name}.{n}")

    def _rotate(self) -> None:
        assert self._f is not None
        self._f.close()
        self.rotated_path(self.keep).unlink(missing_ok=True)
        for n in range(self.keep - 1, 0, -1):
            if self.rotated_path(n).exists():
                self.rotated_path(n).replace(self.rotated_path(n + 1))
        self.path.replace(self.rotated_path(1))
        self._f = open(self.path, "w", encoding="utf-8")
        self._size = 0
        self.rotations += 1



def read_flight_log(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """All records of a flight log, in order.

    An unparseable *last* line is a write cut short and is dropped; an
    unparseable line anywhere else means a damaged file and raises ValueError
    with its line number."""
    lines = Path(path).read_bytes().split(b"\n")
    # index of the last non-empty line
    last = max((i for i, ln in enumerate(lines) if ln.strip()), default=-1)
    out: list[dict[str, Any]] = []
    for i, raw in enumerate(lines):
        if not raw.strip():
            continue
        try:
            rec = json.loads(raw.decode("utf-8"))
            if not isinstance(rec, dict):
                raise ValueError("not an object")
        except (ValueError, UnicodeDecodeError) as exc:
            if i == last:
                break
            raise ValueError(f"{path}: line {i + 1} is not a flight-log record: {exc}") from None
        out.append(rec)
    return out


def intercept_runs(records: Sequence[Mapping[str, Any]],
                   starts: Callable[[Mapping[str, Any]], bool] | None = None) -> list[list[Mapping[str, Any]]]:
    """A flight log's runs of consecutive ``mode == "intercept"`` records (one per interception, or per
    chain), in order; with ``starts``, a run begins only at a record for which it is true (a chain's:
    its first tick that flew one) and then goes on to the end of the interception."""
    out: list[list[Mapping[str, Any]]] = []
    cur: list[Mapping[str, Any]] = []
    for r in records:
        if r.get("mode") == "intercept" and (cur or starts is None or starts(r)):
            cur.append(r)
        elif cur:
            out.append(cur)
            cur = []
    if cur:
        out.append(cur)
    return out

