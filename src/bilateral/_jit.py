"""Optional compilation support: one source of truth for the per-tick equations.

The equation functions of the robots, controllers, signals and contact model are
plain Python/numpy functions decorated with :func:`jitable`. Called from Python
they run as written (the *reference path*). When numba is installed, the
compiled kernels of :mod:`bilateral.fast` call the very same functions, which
numba then compiles (the *fast path*): there is no second copy of any equation.

Without numba, :func:`jitable` is the identity and only the reference path exists.
"""

from __future__ import annotations

import os
from pathlib import Path


def _cache_dir() -> str:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return str(Path(base) / "bilateral" / "numba")


# Compile caches live in a user cache directory, never inside the installed package.
os.environ.setdefault("NUMBA_CACHE_DIR", _cache_dir())

try:  # pragma: no cover - exercised when numba is installed
    from numba.extending import overload, register_jitable  # noqa: F401  (overload: used by linalg, dispatch)

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    HAVE_NUMBA = False


def jitable(func):
    """Mark an equation function as callable from compiled kernels (no-op without numba)."""
    return register_jitable(func) if HAVE_NUMBA else func


def cache_root() -> str:
    """The package's user cache directory (compiled and generated code)."""
    return str(Path(_cache_dir()).parent)
