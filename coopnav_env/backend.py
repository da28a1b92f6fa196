"""Which compute backend runs the hot loops: numba kernels or the numpy reference."""

from __future__ import annotations

import importlib.util
import os
import types
from collections.abc import Callable
from typing import Any

from coopnav_env.config import BACKENDS

NUMBA_AVAILABLE = importlib.util.find_spec("numba") is not None

# numba's threaded kernels run on libgomp, whose idle workers spin (~300k iterations) after each kernel
# for the next one. Between this package's kernels Python runs for milliseconds, so the spinning worker
# burns a core for nothing (half the process's CPU time at 64 envs) and, on a shared machine, takes it
# from the main thread. Passive workers sleep at once; results do not depend on it. libgomp reads the
# variable when it loads (numba loads it at the first threaded kernel); a value already set wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def resolve_backend(backend: str) -> str:
    """``"numba"`` or ``"numpy"`` for a requested backend (``"auto"``: numba when installed)."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid: {BACKENDS}")
    if backend == "auto":
        return "numba" if NUMBA_AVAILABLE else "numpy"
    if backend == "numba" and not NUMBA_AVAILABLE:
        raise ValueError("backend 'numba' requested but numba is not installed")
    return backend


def threaded_twin(fn: Callable[..., Any]) -> Callable[..., Any]:
    """A copy of ``fn`` under its own name, to compile with ``numba.njit(parallel=True)`` beside the serial ``fn``.

    numba's cache names a function's files by module, qualified name and first line, not by the
    compile options: a serial and a threaded build of one function share one cache file, and once
    the threaded build is cached the serial dispatcher loads it too (threads on every call, and
    under load a thread pool's spinning and waiting for a descheduled worker). The twin's own name
    gives it its own cache file.
    """
    twin = types.FunctionType(fn.__code__, fn.__globals__, f"{fn.__name__}_threaded", fn.__defaults__, fn.__closure__)
    twin.__qualname__ = f"{fn.__qualname__}_threaded"
    twin.__doc__ = fn.__doc__
    return twin
