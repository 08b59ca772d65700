"""The compiler switch for the product's kernels: the planner's and the ball predictor's (numba, no C compiler needed on the user's machine).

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


def float_entry(k: Any, n_args: int) -> Callable:
    """The compiled code of entry kernel ``k`` for ``n_args`` float64 arguments, called without numba's
    type dispatch (compiled, or loaded from the cache, now).

    ``Dispatcher.compile`` returns the compiled function's own entry point: it skips the per-call
    type resolution (about a third of a scalar plan) and converts each argument like ``float()``,
    so an int argument can never compile another specialisation in flight. With the JIT off, the
    Python function itself.
    """
    if not JIT_ENABLED:
        return k
    fn = k.compile((numba.float64,) * n_args)
    if not callable(fn):  # pragma: no cover - a numba that no longer returns the entry point
        raise RuntimeError(f"numba {numba.__version__}: Dispatcher.compile returned {fn!r}, not a callable")
    return fn


class FloatEntries:
    """Entry kernels on float64 scalars by name, each compiled (:func:`float_entry`) at its first call.

    ``calls.name(*args)`` is the compiled code itself after the first call (the attribute is
    replaced), so a scalar call costs one attribute look-up more than the bare compiled function.
    """

    def __init__(self, **kernels: tuple[Any, int]) -> None:
        for name, (k, n_args) in kernels.items():
            setattr(self, name, self._first_call(name, k, n_args))

    def _first_call(self, name: str, k: Any, n_args: int) -> Callable:
        def first_call(*args: float) -> Any:
            fn = float_entry(k, n_args)
            setattr(self, name, fn)
            return fn(*args)
        return first_call


def entries() -> list[Any]:
    """Every entry kernel declared so far."""
    return list(_ENTRIES)


def interpreted(k: Any) -> Callable:
    """The Python function behind a kernel (the same source, for numpy arrays and cold paths)."""
    return getattr(k, "py_func", k)
