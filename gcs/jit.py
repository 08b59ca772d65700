"""The compiler switch for the product's kernels: the planner's and the ball predictor's (numba, no C compiler needed on the user's machine).

Every formula of the planner is written once, in plain Python on floats, and decorated with
:func:`kernel`. With numba on (the default) the kernels are compiled to machine code on first use
and cached on disk (``cache=True``: next to the sources, or the user's numba cache folder when the
sources are read-only, see :func:`kernel`), so a second process only loads them;
:func:`gcs.planning.warm_up` does that before arming, never the flight loop. With the standard
``NUMBA_DISABLE_JIT=1`` in the environment the decorator returns the Python function unchanged and
the same source runs interpreted (slow, but the same arithmetic: the test suite runs a subset that
way, see tests/test_planner_nojit.py).

Kernels use numba's default (Python) error model, so a division by zero raises in compiled code
just as it does interpreted; the formulas guard every division instead.
"""

from __future__ import annotations

import os
import sys
from typing import Any, Callable

import numba

JIT_ENABLED: bool = not numba.config.DISABLE_JIT
"""True when the kernels are compiled (False under NUMBA_DISABLE_JIT=1)."""

_ENTRIES: list[Any] = []


_UNCACHED: list[str] = []


def kernel(fn: Callable) -> Callable:
    """Compile ``fn`` in nopython mode with the on-disk cache (or leave it Python with the JIT off).

    numba caches next to the source when it can write there, else in the user's cache folder
    (``$XDG_CACHE_HOME/numba`` or ``~/.cache/numba``; ``NUMBA_CACHE_DIR`` overrides both): an install
    into a read-only site-packages still caches. With neither writable numba refuses ``cache=True``
    (RuntimeError at import); the kernel is then compiled uncached, said once on stderr.
    """
    try:
        return numba.njit(cache=True)(fn)
    except RuntimeError as exc:
        if "cannot cache" not in str(exc):
            raise
        if not _UNCACHED:
            print(f"gcs: warning: {exc}: the planner kernels are compiled on every start (tens of seconds); "
                  f"set NUMBA_CACHE_DIR to a writable folder", file=sys.stderr, flush=True)
        _UNCACHED.append(fn.__qualname__)
        return numba.njit(fn)


def cache_location() -> str:
    """Where numba keeps the compiled kernels, for messages: NUMBA_CACHE_DIR when set, else the
    ``__pycache__`` beside the kernels' sources when numba can write there, else the user's numba
    cache folder (numba's own rule, see :func:`kernel`; worked out from public attributes only)."""
    if _UNCACHED:
        return "no cache (no writable cache folder; set NUMBA_CACHE_DIR)"
    if not JIT_ENABLED:
        return "no cache (NUMBA_DISABLE_JIT: the kernels run interpreted)"
    if numba.config.CACHE_DIR:
        return str(numba.config.CACHE_DIR)
    dirs = sorted({os.path.dirname(os.path.abspath(k.py_func.__code__.co_filename)) for k in _ENTRIES})
    if not dirs:
        return "numba's cache"
    if all(os.access(d, os.W_OK) for d in dirs):
        common = os.path.commonpath(dirs)
        return os.path.join(dirs[0], "__pycache__") if len(dirs) == 1 else os.path.join(common, "*", "__pycache__")
    return "the user's numba cache folder ($XDG_CACHE_HOME/numba or ~/.cache/numba)"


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


def signature_counts() -> dict[str, int]:
    """How many compiled signatures each entry kernel has now (by qualified name; empty with the JIT off).
    A count that grows after the warm-up is a compilation in flight: an argument type the warm-up missed."""
    if not JIT_ENABLED:
        return {}
    return {f"{k.py_func.__module__}.{k.py_func.__qualname__}": len(k.signatures) for k in _ENTRIES}


def interpreted(k: Any) -> Callable:
    """The Python function behind a kernel (the same source, for numpy arrays and cold paths)."""
    return getattr(k, "py_func", k)
