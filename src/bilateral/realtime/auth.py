"""Authenticated packets between the two sites: a shared key, a per-run session, a tag on every packet.

Every packet of a run between two site processes carries a 16-byte tag (keyed
BLAKE2b, :mod:`hashlib`) computed with the run's **session key**; a packet whose
tag does not verify is dropped and counted (``unauthenticated``) before the site
reads a byte of it. The session key is derived from the sites' shared key (a key
file both sites read, ``--key-file``; ``bilateral teleop`` makes a fresh one per
invocation when none is given) and two fresh random nonces, one from each site,
exchanged in a handshake before the run:

1. each site sends ``HELLO(site, nonce, echo, settings)``, tagged with a key
   derived from the shared key, every :data:`HELLO_PERIOD_S` and in answer to each
   hello it receives, echoing the newest nonce it has heard from the other site;
2. a site is through when it holds a hello from the other site that echoes its own
   nonce: only the holder of the shared key could have sent it, after seeing this
   run's nonce, so a hello captured in an earlier run cannot complete it;
3. the session keys (one per direction) are ``BLAKE2b(shared key, nonce_master ‖
   nonce_slave ‖ direction)``. A packet captured in another run fails its tag in
   this one; a packet reflected back to its sender fails too (the other direction's
   key).

The hellos carry each site's settings (:func:`run_settings`: the scenario's digest,
the rate, the ticks planned, the controller, its placement, the joint counts, the
packet layout's version); a site that finds the other's different stops with one
line naming the first difference, and so does the other when it reads this one's.
A site keeps answering hellos during the run (the other may still wait for its
echo); they never reach the site's tick.

Within a run, the sites' own checks follow (:func:`~bilateral.realtime.packets.check_packet`,
:func:`~bilateral.realtime.tick.receive`: layout, identity, sequence window, age).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
import stat
import time
from pathlib import Path

KEY_BYTES = 32          #: the shared key's length
TAG_BYTES = 16          #: a packet's tag
NONCE_BYTES = 16        #: each site's nonce of a run
HELLO_MAGIC = b"BLTH"
HELLO_VERSION = 1
HELLO_PERIOD_S = 0.01   #: how often a site repeats its hello while it waits for the other's
_ROLE = {"master": 0, "slave": 1}
#: the drop count of packets that arrive before this site holds its session keys (the peer, through first, may
#: already send its run's packets; they cannot be checked yet)
EARLY = "before the handshake"


class AuthError(RuntimeError):
    """A key that cannot be used, or a peer whose settings are not this site's: one line, the run not started."""


# -- the shared key ------------------------------------------------------------------------------------------

def write_key(path) -> Path:
    """A new random shared key in ``path`` (hex, readable by its owner only); refuses to overwrite a file."""
    p = Path(path)
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise AuthError(f"key file {p} exists (a new key is never written over an old one)") from None
    except OSError as err:
        raise AuthError(f"cannot write the key file {p}: {err.strerror}") from None
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(KEY_BYTES) + "\n")
    return p


def ensure_key(path) -> Path:
    """``path``, with a new shared key written there first when it holds none yet (two site processes started by
    one script, each calling this for the same file, share the key)."""
    p = Path(path)
    try:
        return write_key(p)
    except AuthError:
        if p.exists():
            return p
        raise


def read_key(path) -> bytes:
    """The shared key in ``path``: at least :data:`KEY_BYTES` bytes as hex, the file not readable by others."""
    p = Path(path)
    try:
        mode = p.stat().st_mode
        text = p.read_text().strip()
    except OSError as err:
        raise AuthError(f"cannot read the key file {p}: {err.strerror}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise AuthError(f"key file {p} is open to other users (mode {stat.S_IMODE(mode):o}; chmod 600 {p})")
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise AuthError(f"key file {p} does not hold a key in hex (make one: bilateral teleop-key FILE)") from None
    if len(key) < KEY_BYTES:
        raise AuthError(f"key file {p} holds {len(key)} bytes; a key has at least {KEY_BYTES}")
    return key


def _derive(key: bytes, label: bytes, data: bytes = b"") -> bytes:
    return hashlib.blake2b(label + data, key=key[:64], digest_size=32, person=b"bilateral-key").digest()


def _tag(key: bytes, data: bytes) -> bytes:
    return hashlib.blake2b(data, key=key, digest_size=TAG_BYTES).digest()


# -- what the sites must agree on ----------------------------------------------------------------------------

def run_settings(scenario, *, controller: str, placement: str, ticks: int, transport: str) -> dict:
    """What both sites of a run must share: the scenario (its data but the sites' own ``[teleop]`` table, as a
    digest), the rate, the ticks planned, the controller, its placement, both robots' joint counts and task
    dimensions, the packet layout's version and the transport."""
    from bilateral.realtime.packets import VERSION
    data = {k: v for k, v in scenario.data.items() if k != "teleop"}
    digest = hashlib.sha256(json.dumps(data, sort_keys=True, default=repr).encode()).hexdigest()[:16]
    s = scenario.system
    return {"scenario": f"{scenario.name} ({digest})", "rate_hz": float(scenario.options.rate_hz),
            "ticks": int(ticks), "controller": controller, "placement": placement,
            "joints": [int(s.master.n), int(s.slave.n)], "task_dims": int(s.master.r),
            "packet_version": int(VERSION), "transport": transport}


def first_difference(mine: dict, theirs: dict, me: str, them: str) -> str:
    """One line naming the first setting in which two sites differ (empty: none)."""
    for k in sorted(set(mine) | set(theirs)):
        if mine.get(k) != theirs.get(k):
            return f"the sites' settings differ: {k} {mine.get(k)!r} at the {me}, {theirs.get(k)!r} at the {them}"
    return ""


# -- the sealed transport ------------------------------------------------------------------------------------

class SealedTransport:
    """A transport whose packets carry the run's tag (module docstring): :meth:`handshake` first, then
    ``send``/``receive`` as the inner transport's, with every packet that fails its tag dropped and counted in
    :attr:`dropped`."""

    def __init__(self, inner, key: bytes, site: str, settings: dict, clock=time.monotonic):
        if site not in _ROLE:
            raise ValueError(f"site must be master or slave (got {site!r})")
        self.inner, self.site, self.peer = inner, site, "slave" if site == "master" else "master"
        self.settings = settings
        self._hello_key = _derive(key, b"hello")
        self._key = key
        self.nonce = secrets.token_bytes(NONCE_BYTES)
        self._heard = bytes(NONCE_BYTES)       # the newest nonce heard from the peer (zeros: none)
        self._peer_nonce = None                # the peer's nonce of this run, once through
        self._send_key = self._recv_key = None
        self.dropped = {"unauthenticated": 0, EARLY: 0}
        self.hellos = {"sent": 0, "received": 0}
        self.clock = clock
        self.mismatch = ""

    @property
    def peer_gone(self):
        return getattr(self.inner, "peer_gone", None)

    @property
    def run_id(self) -> str:
        """The run's identity, the same at both sites once sealed (a digest of both nonces; "" before): the merge
        refuses two site logs of different runs by it."""
        if self._peer_nonce is None:
            return ""
        m, s = (self.nonce, self._peer_nonce) if self.site == "master" else (self._peer_nonce, self.nonce)
        return hashlib.blake2b(b"bilateral run" + m + s, digest_size=8).hexdigest()

    @property
    def sealed(self) -> bool:
        """Has the handshake agreed the run's session keys?"""
        return self._send_key is not None

    # the hello: magic, version, role, through (1: this site holds its session keys), nonce, echo, settings
    # (JSON), tag
    def _hello(self) -> bytes:
        body = (HELLO_MAGIC + bytes([HELLO_VERSION, _ROLE[self.site], int(self.sealed)]) + self.nonce + self._heard
                + json.dumps(self.settings, sort_keys=True).encode())
        return body + _tag(self._hello_key, body)

    def _send_hello(self) -> None:
        self.inner.send(self._hello())
        self.hellos["sent"] += 1

    def _read_hello(self, data: bytes):
        """``(through, nonce, echo, settings)`` of a genuine hello from the peer, else None (counted as
        unauthenticated)."""
        head = len(HELLO_MAGIC) + 3 + 2 * NONCE_BYTES
        if len(data) < head + TAG_BYTES or data[4] != HELLO_VERSION or data[5] != _ROLE[self.peer]:
            return None
        body, tag = data[:-TAG_BYTES], data[-TAG_BYTES:]
        if not hmac.compare_digest(tag, _tag(self._hello_key, body)):
            return None
        try:
            settings = json.loads(body[head:].decode())
        except (UnicodeDecodeError, ValueError):
            return None
        return body[6] == 1, body[7:7 + NONCE_BYTES], body[7 + NONCE_BYTES:head], settings

    def _on_hello(self, data: bytes) -> None:
        got = self._read_hello(data)
        if got is None:
            self.dropped["unauthenticated"] += 1
            return
        through, nonce, echo, theirs = got
        self.hellos["received"] += 1
        if not self.mismatch:
            self.mismatch = first_difference(self.settings, theirs, self.site, self.peer)
        if self.sealed:                          # through already: the peer may still wait for its echo
            if nonce == self._peer_nonce and not through:
                self._send_hello()
            return
        answer = nonce != self._heard
        self._heard = nonce
        if echo == self.nonce and not self.mismatch:
            self._seal(nonce)
        if answer or self.sealed:
            self._send_hello()

    def _seal(self, peer_nonce: bytes) -> None:
        self._peer_nonce = peer_nonce
        self._heard = peer_nonce
        m, s = (self.nonce, peer_nonce) if self.site == "master" else (peer_nonce, self.nonce)
        to_slave, to_master = _derive(self._key, b"to slave", m + s), _derive(self._key, b"to master", m + s)
        self._send_key, self._recv_key = (to_slave, to_master) if self.site == "master" else (to_master, to_slave)

    def handshake(self, timeout_s: float, stop=lambda: False) -> None:
        """Exchange hellos until this site holds the peer's echo of its nonce (the session keys agreed); raises
        :class:`AuthError` when the peer's settings differ or nothing genuine was heard within ``timeout_s``;
        returns early (unsealed) when ``stop()`` turns true."""
        t_end = self.clock() + timeout_s
        next_hello = 0.0
        while not self.sealed:
            now = self.clock()
            if stop():
                return
            if self.mismatch:
                for _ in range(3):               # the peer learns of it from these, and stops too
                    self._send_hello()
                raise AuthError(self.mismatch)
            if now > t_end:
                failed = self.dropped["unauthenticated"] + self.dropped[EARLY]
                raise AuthError(f"no authenticated peer within {timeout_s:g} s (the {self.peer} site not started, "
                                f"unreachable, or holding another key: {failed} packets failed their tag)")
            if now >= next_hello:
                self._send_hello()
                next_hello = now + HELLO_PERIOD_S
            for j, data in enumerate(self.inner.receive()):
                if data[:4] == HELLO_MAGIC:
                    self._hello_from(data, j)
                else:
                    self.dropped[EARLY] += 1
            time.sleep(5e-4)

    def _hello_from(self, data: bytes, j: int) -> None:
        """A hello, the j-th datagram of the inner transport's last receive: the one that seals the session pins
        the peer's address where the transport can (:meth:`UdpTransport.pin`)."""
        was = self.sealed
        self._on_hello(data)
        if self.sealed and not was and hasattr(self.inner, "pin"):
            self.inner.pin(self.inner.sources[j])

    # -- the run's packets -------------------------------------------------------------------------------
    def send(self, data: bytes) -> None:
        if self._send_key is not None:           # (nothing of the run's goes out before the handshake)
            self.inner.send(data + _tag(self._send_key, data))

    def receive(self) -> list:
        out = []
        key = self._recv_key
        for j, data in enumerate(self.inner.receive()):
            if key is None:
                if data[:4] == HELLO_MAGIC:
                    self._hello_from(data, j)
                else:                            # (the peer, through first, may already send its run's packets)
                    self.dropped[EARLY] += 1
                continue
            if data[:4] == HELLO_MAGIC:
                self._on_hello(data)
                continue
            body = data[:-TAG_BYTES]
            if len(data) > TAG_BYTES and hmac.compare_digest(data[-TAG_BYTES:], _tag(key, body)):
                out.append(body)
            else:
                self.dropped["unauthenticated"] += 1
        return out

    def close(self) -> None:
        self.inner.close()
