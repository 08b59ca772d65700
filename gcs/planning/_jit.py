"""The compiler switch for the planner's kernels (numba, no C compiler needed on the user's machine).

Every formula of the planner is written once, in plain Python on floats, and decorated with
:func:`kernel`. With numba on (the default) the kernels are compiled to machine code on first use
and cached on disk next to the sources (``cache=True``), so a second process only loads them;
:func:`gcs.planning.warm_up` does that before arming, never the flight loop. With the standard
``NUMBA_DISABLE_JIT=1`` in the environment the decorator returns the Python function unchanged and
the same source runs interpreted (slow, but the same arithmetic: the test suite runs a subset that
way, see tests/test_planner_nojit.py).

Kernels use numba's default (Python) error model, so a division by zero raises in compiled code
just as it does interpreted; the formulas guard every division instead.
"""

from __future__ import annotations

from typing import Any, Callable

import numba

JIT_ENABLED: bool = not numba.config.DISABLE_JIT
"""True when the kernels are compiled (False under NUMBA_DISABLE_JIT=1)."""

_ENTRIES: list[Any] = []


def kernel(fn: Callable) -> Callable:
    """Compile ``fn`` in nopython mode with the on-disk cache (or leave it Python with the JIT off)."""
    return numba.njit(cache=True)(fn)


def entry(fn: Callable) -> Callable:
    """A kernel called from Python (the kernels it calls are compiled into it): the warm-up checks
    that every entry has been compiled."""
    k = kernel(fn)
    _ENTRIES.append(k)
    return k


def entries() -> list[Any]:
    """Every entry kernel declared so far."""
    return list(_ENTRIES)


def interpreted(k: Any) -> Callable:
    """The Python function behind a kernel (the same source, for numpy arrays and cold paths)."""
    return getattr(k, "py_func", k)
