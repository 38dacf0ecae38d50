"""The kernel cache: one documented place, bounded, safe for several processes.

Layout under :func:`root` (``$BILATERAL_CACHE_DIR``, else
``$XDG_CACHE_HOME/bilateral``, else ``~/.cache/bilateral``):

``kernels/<hash>.so``
    compiled kernel libraries, named by the hash of their C code (the code,
    not the package's files, is the key: an edit that leaves the code as it
    was recompiles nothing);
``index/<hash>``
    which library a structure's kernels are (structure and equation sources →
    library), so that a warm run need not trace again;
``loop/``
    the compiled simulation loop (numba), once per version of the loop's code.

The kernel libraries are bounded: past :func:`max_bytes`
(``$BILATERAL_CACHE_MAX_MB``, default :data:`DEFAULT_MAX_MB` MB) the least
recently used are deleted. A library is compiled under a file lock, so that
processes that start cold at once (sweep workers) compile it once.
``bilateral cache info`` and ``bilateral cache clear`` show and empty it.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import shutil
from pathlib import Path

from bilateral._files import atomic_path, file_lock

#: default bound of the kernel libraries, MB
DEFAULT_MAX_MB = 512

#: subpackages and modules whose source the traced kernels depend on (the index's key includes their hash)
EQUATION_SOURCES = ("models", "control", "sim/loop.py", "sim/trace.py", "sim/kernels.py")


def root() -> Path:
    """The cache directory."""
    explicit = os.environ.get("BILATERAL_CACHE_DIR")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "bilateral"


def max_bytes() -> int:
    """The bound of the kernel libraries in bytes (``$BILATERAL_CACHE_MAX_MB``)."""
    raw = os.environ.get("BILATERAL_CACHE_MAX_MB")
    try:
        mb = float(raw) if raw else DEFAULT_MAX_MB
    except ValueError:
        mb = DEFAULT_MAX_MB
    if not math.isfinite(mb):                   # (nan, inf: no bound a cache can keep)
        mb = DEFAULT_MAX_MB
    return int(max(mb, 1.0) * 1e6)


def _dir(name: str) -> Path:
    d = root() / name
    d.mkdir(parents=True, exist_ok=True)
    return d


def kernel_path(digest: str) -> Path:
    return _dir("kernels") / f"{digest}.so"


def loop_dir() -> Path:
    return _dir("loop")


def touch(path: Path) -> None:
    """Mark ``path`` as used now (the eviction order)."""
    with contextlib.suppress(OSError):
        os.utime(path)


@contextlib.contextmanager
def lock(digest: str):
    """An exclusive lock named ``digest`` across processes (``fcntl``; none where it is missing)."""
    with file_lock(_dir("kernels") / f".{digest}.lock"):
        yield


def index_get(key: str) -> str | None:
    p = _dir("index") / key
    try:
        return p.read_text().strip() or None
    except OSError:
        return None


def index_put(key: str, value: str) -> None:
    with atomic_path(_dir("index") / key) as tmp:
        tmp.write_text(value)


_EQ_HASH = None


def equations_hash() -> str:
    """Hash of the source files the kernels are traced from (:data:`EQUATION_SOURCES`)."""
    global _EQ_HASH
    if _EQ_HASH is None:
        pkg = Path(__file__).resolve().parent.parent
        h = hashlib.sha256()
        for name in EQUATION_SOURCES:
            p = pkg / name
            files = sorted(p.rglob("*.py")) if p.is_dir() else [p]
            for f in files:
                h.update(f.relative_to(pkg).as_posix().encode())
                h.update(f.read_bytes())
        _EQ_HASH = h.hexdigest()
    return _EQ_HASH


def libraries() -> list[Path]:
    d = root() / "kernels"
    return sorted(d.glob("*.so")) if d.is_dir() else []


def evict(limit: int | None = None) -> list[Path]:
    """Delete the least recently used kernel libraries until their total is at most ``limit`` bytes."""
    limit = max_bytes() if limit is None else limit
    libs = []
    for p in libraries():
        with contextlib.suppress(OSError):
            st = p.stat()
            libs.append((st.st_mtime, st.st_size, p))
    total = sum(s for _, s, _ in libs)
    removed = []
    for _, size, p in sorted(libs):
        if total <= limit:
            break
        with contextlib.suppress(OSError):
            p.unlink()
            removed.append(p)
            total -= size
    return removed


def info() -> dict:
    """What the cache holds: its place, the libraries and their size, the bound, the loop cache."""
    libs = libraries()
    loop = root() / "loop"
    loop_files = list(loop.rglob("*")) if loop.is_dir() else []
    return {"path": str(root()), "kernel_libraries": len(libs),
            "kernel_bytes": sum(p.stat().st_size for p in libs), "max_bytes": max_bytes(),
            "loop_files": sum(1 for p in loop_files if p.is_file()),
            "loop_bytes": sum(p.stat().st_size for p in loop_files if p.is_file())}


def clear() -> int:
    """Delete everything in the cache; returns the number of files removed."""
    r = root()
    if not r.is_dir():
        return 0
    count = sum(1 for p in r.rglob("*") if p.is_file())
    shutil.rmtree(r, ignore_errors=True)
    return count
