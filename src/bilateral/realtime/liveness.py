"""A site process's life, seen by the other site on the same host within a tick.

Packets tell a site that its peer is silent, not why: the watchdog
(``teleop.watchdog_s``, 5 ms) must wait long enough not to trip on a late
packet. When the peer's process is killed, the sockets say so only after the
kernel has torn down the dead process's memory (5-6 ms for a site, which maps
several hundred MB), and so do a pidfd and Zenoh's liveliness tokens.

On one host there is a faster witness. Each site holds, for as long as it runs,
a *robust, process-shared* POSIX mutex in shared memory
(``/dev/shm/bilateral-<key>-<site>``). When a process dies, the kernel first
walks the robust-futex list of each of its threads and marks the mutexes they
held as abandoned, before it releases the process's memory. The other site
tries the mutex once per tick (``pthread_mutex_trylock``, about a microsecond):
``EBUSY`` means alive, ``EOWNERDEAD`` means its owner died without letting go,
so the site enters its safe state in the tick that sees it ("peer died").

A site that ends normally (the run's end, SIGINT, an error it catches) sets an
"ended" flag first: its peer hears of that end through its packets, as across
hosts. Between hosts there is no shared memory: the watchdog is the only
witness there.

Linux with glibc (robust mutexes and ``/dev/shm``); elsewhere
:func:`available` says why not and the sites run without it.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import hashlib
import mmap
import os
import sys
from pathlib import Path

#: where the shared mutexes live (a tmpfs on Linux)
SHM_DIR = Path("/dev/shm")

#: bytes of the shared block: the mutex (40 on x86-64 and aarch64 glibc; room for more), then the flags
_MUTEX_BYTES = 64
_FLAGS_AT = _MUTEX_BYTES
_BLOCK = _MUTEX_BYTES + 8

PTHREAD_PROCESS_SHARED = 1
PTHREAD_MUTEX_ROBUST = 1


def _libc():
    if not sys.platform.startswith("linux"):
        return None, "robust process-shared mutexes are used on Linux only"
    if not SHM_DIR.is_dir():
        return None, f"{SHM_DIR} is missing"
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        p, i = ctypes.c_void_p, ctypes.c_int
        for name, args in (("pthread_mutexattr_init", [p]), ("pthread_mutexattr_setpshared", [p, i]),
                           ("pthread_mutexattr_setrobust", [p, i]), ("pthread_mutex_init", [p, p]),
                           ("pthread_mutex_trylock", [p]), ("pthread_mutex_consistent", [p]),
                           ("pthread_mutex_unlock", [p])):
            fn = getattr(libc, name)
            fn.argtypes, fn.restype = args, i
    except (OSError, AttributeError) as e:
        return None, f"the C library has no robust mutexes ({e})"
    return libc, ""


_LIBC, _WHY_NOT = _libc()


def available() -> str:
    """Empty when this host can run the witness; else why not."""
    return _WHY_NOT


def key_of(*parts: str) -> str:
    """A name both sites derive from the same settings (their addresses)."""
    return hashlib.sha256("\0".join(parts).encode()).hexdigest()[:16]


def _path(key: str, site: str) -> Path:
    return SHM_DIR / f"bilateral-{key}-{site}"


class _Block:
    """The shared block of one file, mapped."""

    def __init__(self, path: Path, create: bool):
        flags = os.O_RDWR | (os.O_CREAT | os.O_TRUNC if create else 0)
        fd = os.open(path, flags, 0o600)
        try:
            if create:
                os.ftruncate(fd, _BLOCK)
            self.ino = os.fstat(fd).st_ino
            self.map = mmap.mmap(fd, _BLOCK)
        finally:
            os.close(fd)
        self._anchor: ctypes.c_char | None = ctypes.c_char.from_buffer(self.map)   # (holds the mapping's address)
        self.addr = ctypes.addressof(self._anchor)
        self.flags = ctypes.c_int64.from_address(self.addr + _FLAGS_AT)

    def close(self) -> None:
        self._anchor = None
        try:
            self.map.close()
        except BufferError:              # a view still alive somewhere: the mapping goes with the process
            pass


class Alive:
    """This site's mutex, held until :meth:`close` (or, when it is killed, released by the kernel).

    Created under a temporary name and renamed once held, so the other site never sees it unheld.
    """

    def __init__(self, key: str, site: str):
        if _LIBC is None:
            raise OSError(_WHY_NOT)
        final = _path(key, site)
        tmp = final.with_name(f".{final.name}.{os.getpid()}")
        self._block = _Block(tmp, create=True)
        attr = ctypes.create_string_buffer(16)
        a = ctypes.addressof(attr)
        for call, arg in ((_LIBC.pthread_mutexattr_init, None), (_LIBC.pthread_mutexattr_setpshared,
                                                                   PTHREAD_PROCESS_SHARED),
                          (_LIBC.pthread_mutexattr_setrobust, PTHREAD_MUTEX_ROBUST)):
            rc = call(a) if arg is None else call(a, arg)
            if rc != 0:
                raise OSError(rc, f"{call.__name__}: {os.strerror(rc)}")
        rc = _LIBC.pthread_mutex_init(ctypes.c_void_p(self._block.addr), a)
        if rc == 0:
            rc = _LIBC.pthread_mutex_trylock(ctypes.c_void_p(self._block.addr))
        if rc != 0:
            raise OSError(rc, f"the site's mutex: {os.strerror(rc)}")
        os.replace(tmp, final)
        self.path = final
        self._held = True

    def close(self) -> None:
        """A normal end: the flag says so, then the mutex is let go and the file removed."""
        if not self._held:
            return
        self._held = False
        self._block.flags.value = 1
        _LIBC.pthread_mutex_unlock(ctypes.c_void_p(self._block.addr))
        try:
            self.path.unlink()
        except OSError:
            pass
        self._block.close()


class PeerWatch:
    """The other site's mutex, tried once per tick: :meth:`died` is True once it was held and its owner died.

    A file left by an earlier run whose process died is no death of this run's
    peer: a death counts only on a mutex this watch has seen held.
    """

    def __init__(self, key: str, peer: str):
        if _LIBC is None:
            raise OSError(_WHY_NOT)
        self.path = _path(key, peer)
        self._block: _Block | None = None
        self._seen_held = False
        self._died = False

    def _open(self) -> bool:
        try:
            ino = os.stat(self.path).st_ino
        except OSError:
            return False
        if self._block is not None and self._block.ino == ino:
            return True
        if self._block is not None:
            self._block.close()
        try:
            self._block = _Block(self.path, create=False)
        except (OSError, ValueError):
            self._block = None
            return False
        return True

    def died(self) -> bool:
        if self._died:
            return True
        if not self._seen_held and not self._open():      # (until seen held: the newest file of that name)
            return False
        assert self._block is not None
        addr = ctypes.c_void_p(self._block.addr)
        rc = _LIBC.pthread_mutex_trylock(addr)
        if rc == errno.EBUSY:
            self._seen_held = True
            return False
        ended = self._block.flags.value == 1
        if rc == errno.EOWNERDEAD:
            _LIBC.pthread_mutex_consistent(addr)
            _LIBC.pthread_mutex_unlock(addr)
            self._died = self._seen_held and not ended
            if self._died:                             # its file: the dead process cannot remove it
                try:
                    if os.stat(self.path).st_ino == self._block.ino:
                        self.path.unlink()
                except OSError:
                    pass
        elif rc == 0:                                  # not held: ended normally (or a stale file)
            _LIBC.pthread_mutex_unlock(addr)
        if self._seen_held and rc != errno.EBUSY and not self._died:
            self._seen_held = False                      # ended: a later run of the peer may start again
        return self._died

    def close(self) -> None:
        if self._block is not None:
            self._block.close()
            self._block = None


class WatchedTransport:
    """A transport whose ``peer_gone`` is also True once the peer site's process died on this host."""

    def __init__(self, inner, watch: PeerWatch):
        self.inner, self.watch = inner, watch

    @property
    def peer_gone(self):
        return bool(self.inner.peer_gone) or self.watch.died()

    def send(self, data: bytes) -> None:
        self.inner.send(data)

    def receive(self) -> list:
        return self.inner.receive()

    def close(self) -> None:
        self.watch.close()
        self.inner.close()

    def __getattr__(self, name):
        return getattr(self.inner, name)
