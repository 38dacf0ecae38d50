"""Files written whole, and exclusive locks across processes (POSIX ``fcntl``; no lock where it is missing).

Shared by the kernel cache, the results and the sweeps; imports nothing of the package.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_path(path):
    """A temporary path next to ``path`` to write to; renamed to ``path`` when the block ends without error
    (removed otherwise). The rename is atomic: readers see the old file or the new one, never a part. The
    temporary name keeps the suffix (a format may be read from it) and holds the process id (concurrent
    writers never clash)."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


class LockBusy(OSError):
    """Another process holds the lock; the message is what it wrote into the lock file (see :func:`file_lock`)."""


@contextmanager
def file_lock(path, *, wait: bool = True, holder: str | None = None):
    """Hold an exclusive lock on the file ``path`` (created if needed) for the block.

    ``wait=False`` raises :class:`LockBusy` at once when another process holds
    it, with the ``holder`` text that process wrote into the file. The lock file
    stays afterwards: removing it would let a process that opens a new one run
    beside one still waiting on the old.
    """
    with open(path, "a+") as fh:
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not a POSIX system: no lock
            yield
            return
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            fh.seek(0)
            raise LockBusy(fh.read().strip()) from None
        try:
            if holder is not None:
                fh.seek(0)
                fh.truncate()
                fh.write(holder)
                fh.flush()
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
