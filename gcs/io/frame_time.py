"""Frame time: a mocap frame's own exposure stamp, mapped to the local (loop) clock.

Pure: no I/O, no clock of its own, no logging; times go in, times come out.
The caller (the loop) logs what `FrameTime.reason` and `FrameClock.fallback_reason`
say, once per change.

Why: a frame's arrival time includes the network and the server's send path, and
delivery stalls of 100-200 ms followed by a bunch of frames happen (DESIGN.md
section 11). The server's mid-exposure stamp stays truthful through them. With

    arrival = exposure + min_latency + delay,   delay >= 0,

the offset local - server (`arrival - exposure`) is bounded below by
`min_latency + (local clock - server clock)`. `FrameClock` estimates that lower
envelope as the minimum of `arrival - server` over the frames of the last
`window_s` seconds of server time (a monotonic deque: O(1) per frame), so

    t_s = server_s + offset  ~  the arrival time the frame would have had without delay.

Bunched frames keep their exposure spacing (to float rounding), in order. Clock
drift (tens of ppm) is followed because the window slides: the estimate lags by
at most drift * window_s (50 ppm over 1 s: 50 us), far below a frame period.

Guarantees per stamp:
* `t_s <= arrival_s` (a frame cannot be exposed after it arrived);
* `t_s` is non-decreasing from one frame to the next, except on a reset, as long
  as the caller's arrivals are non-decreasing (arrivals going back win: `t_s`
  never passes its own arrival);
* a reset (server time going backwards, e.g. Motive restarted; or
  `arrival - server` jumping by more than `jump_s` either way from the
  envelope) re-bases the offset on that very frame (`t_s = arrival_s`), counts
  it (`resets`) and says why (`FrameTime.reason`);
* no usable stamp (None, non-finite, <= 0): `t_s = arrival_s` (kept
  non-decreasing), `source = "arrival"`, and `fallback_reason` says why.

A delay longer than `jump_s` (a stall of more than 0.5 s by default) cannot be
told from a clock jump: it re-bases on the delayed frame, and the envelope comes
back down as soon as an undelayed frame arrives (its lower value replaces the
minimum at once); the times of the frames in between are held non-decreasing.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Literal

DEFAULT_WINDOW_S = 1.0
"""Sliding window of the lower envelope [s of server time]: longer than the longest stall to ride
through (100-200 ms), short enough that drift * window stays far below a frame period."""

DEFAULT_JUMP_S = 0.5
"""`arrival - server` this far [s] from the envelope is a clock jump, not a delay: re-base."""

Source = Literal["exposure", "arrival"]


@dataclass(frozen=True, slots=True)
class FrameTime:
    """A frame's time on the local clock."""

    t_s: float
    """Local (loop) clock [s]: the exposure mapped through the offset, or the arrival."""
    source: Source
    """"exposure": from the server's stamp; "arrival": the stamp was unusable (see `reason`)."""
    reset: bool = False
    """The offset was re-based on this frame (the stamps jumped or went back)."""
    reason: str | None = None
    """Why, on a reset or a fallback to arrival; None otherwise."""


class FrameClock:
    """Maps one stream's server stamps to the local clock (module docstring).

    One instance per stream (per server session is not needed: a restart is
    detected and re-based). Not thread-safe; cheap (a few float operations per
    frame)."""

    def __init__(self, window_s: float = DEFAULT_WINDOW_S, jump_s: float = DEFAULT_JUMP_S) -> None:
        if not (math.isfinite(window_s) and window_s > 0):
            raise ValueError(f"FrameClock window_s must be a finite number of seconds > 0, got {window_s!r}")
        if not (math.isfinite(jump_s) and jump_s > 0):
            raise ValueError(f"FrameClock jump_s must be a finite number of seconds > 0, got {jump_s!r}")
        self.window_s = float(window_s)
        self.jump_s = float(jump_s)
        self._env: deque[tuple[float, float]] = deque()  # (server_s, arrival - server), increasing offsets
        self._last_server_s: float | None = None
        self._last_t_s: float | None = None
        self._resets = 0
        self._fallbacks = 0
        self._stamped = 0
        self._fallback_reason: str | None = None

    # -- state --------------------------------------------------------------

    @property
    def offset_s(self) -> float | None:
        """Current estimate of local - server [s] (the lower envelope), None before a stamped frame."""
        return self._env[0][1] if self._env else None

    @property
    def resets(self) -> int:
        """Times the offset was re-based because the stamps jumped or went back."""
        return self._resets

    @property
    def fallbacks(self) -> int:
        """Frames timed by their arrival because their stamp was unusable."""
        return self._fallbacks

    @property
    def stamped(self) -> int:
        """Frames timed by their exposure stamp."""
        return self._stamped

    @property
    def fallback_reason(self) -> str | None:
        """Why the latest frame was timed by its arrival; None when it used its stamp. The caller
        logs it when it changes."""
        return self._fallback_reason

    def reset(self) -> None:
        """Forget the offset and the history (e.g. the client reconnected to another server)."""
        self._env.clear()
        self._last_server_s = None
        self._last_t_s = None

    # -- per frame ------------------------------------------------------------

    def stamp(self, server_s: float | None, arrival_s: float) -> FrameTime:
        """The local time of a frame exposed at `server_s` [s, server clock] that arrived at
        `arrival_s` [s, local clock]; frames in arrival order."""
        if not math.isfinite(arrival_s):
            raise ValueError(f"FrameClock.stamp: arrival_s must be a finite local time [s], got {arrival_s!r}")
        why = _unusable(server_s)
        if why is not None:
            return self._by_arrival(arrival_s, why)
        assert server_s is not None
        server_s = float(server_s)
        d = arrival_s - server_s
        env = self._env
        reason = None
        last_server = self._last_server_s
        if last_server is not None and server_s < last_server:
            reason = f"server time went back {last_server - server_s:.6f} s (server restarted?)"
        elif env and abs(d - env[0][1]) > self.jump_s:
            reason = f"arrival - server time jumped {d - env[0][1]:+.6f} s"
        if reason is not None:
            env.clear()
            self._resets += 1
        # slide the window, then push d keeping the deque's offsets increasing: its head is the minimum
        horizon = server_s - self.window_s
        while env and env[0][0] < horizon:
            env.popleft()
        while env and env[-1][1] >= d:
            env.pop()
        env.append((server_s, d))
        if reason is not None:
            t = arrival_s  # re-based on this frame (server_s + d would round it by ~1e-11 s)
        else:
            t = server_s + env[0][1]
            last_t = self._last_t_s
            if last_t is not None and t < last_t:
                t = last_t
        if t > arrival_s:
            t = arrival_s
        self._last_server_s = server_s
        self._last_t_s = t
        self._stamped += 1
        self._fallback_reason = None
        return FrameTime(t, "exposure", reason is not None, reason)

    def _by_arrival(self, arrival_s: float, why: str) -> FrameTime:
        t = arrival_s  # every earlier output was <= its own arrival <= this one: still non-decreasing
        self._last_t_s = t
        self._fallbacks += 1
        self._fallback_reason = why
        return FrameTime(t, "arrival", False, why)


def _unusable(server_s: float | None) -> str | None:
    """Why a server stamp cannot be used, None if it can."""
    if server_s is None:
        return "the frame has no server exposure stamp (no clock frequency from the server, or a zero stamp)"
    if isinstance(server_s, bool) or not isinstance(server_s, (int, float)):
        return f"the server exposure stamp is not a number ({server_s!r})"
    if not math.isfinite(server_s):
        return f"the server exposure stamp is not finite ({server_s!r})"
    if server_s <= 0.0:
        return f"the server exposure stamp is {server_s!r} s (the server sends no mid-exposure time)"
    return None
