"""Which compute backend runs the hot loops: numba kernels or the numpy reference."""

from __future__ import annotations

import importlib.util

from coopnav_env.config import BACKENDS

NUMBA_AVAILABLE = importlib.util.find_spec("numba") is not None


def resolve_backend(backend: str) -> str:
    """``"numba"`` or ``"numpy"`` for a requested backend (``"auto"``: numba when installed)."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid: {BACKENDS}")
    if backend == "auto":
        return "numba" if NUMBA_AVAILABLE else "numpy"
    if backend == "numba" and not NUMBA_AVAILABLE:
        raise ValueError("backend 'numba' requested but numba is not installed")
    return backend
