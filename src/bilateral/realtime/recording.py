"""Each site's log, written as it runs (and read back for the merge into the standard trajectory format).

A site log is one JSON header line (the site, its columns, the run's sizes and
settings) followed by rows of float64, one per tick, appended to the file and
flushed at least every ``flush_s`` seconds: a crash loses at most that much, and
a partly written last row is ignored on reading. Events (mode changes with their
time and cause) go to the header's companion file ``<site>.events.jsonl``, one
line each, flushed at once.

:func:`bilateral.realtime.merge.merge_logs` turns the two logs of a run into a
:class:`~bilateral.sim.result.Result` with the signals of
:func:`~bilateral.sim.engine.signal_layout`, so that metrics, figures and
claims work on a real-time run unchanged.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np


class SiteLog:
    """Appends rows of fixed columns (``[(name, size), …]``) to ``path``; flushes every ``flush_s`` seconds."""

    def __init__(self, path: Path, header: dict, columns: list, flush_s: float = 1.0):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = [(str(a), int(b)) for a, b in columns]
        self.width = sum(b for _, b in self.columns)
        self.flush_s = float(flush_s)
        self._f = open(self.path, "wb")
        head = dict(header, columns=self.columns, width=self.width)
        self._f.write((json.dumps(head, default=str) + "\n").encode())
        self._f.flush()
        self._events = open(self.path.with_suffix(".events.jsonl"), "w")
        self._last = time.monotonic()
        self.rows_written = 0

    def row(self, values: np.ndarray) -> None:
        """Append one row, or several (a flat block of whole rows): into the file's buffer at once (the OS write
        comes every few kB, a flush every ``flush_s``: no tick pays for a second's rows at once)."""
        self._f.write(np.ascontiguousarray(values, dtype="<f8").tobytes())
        self.rows_written += values.size // self.width
        now = time.monotonic()
        if now - self._last >= self.flush_s:
            self._f.flush()
            self._last = now

    def event(self, **fields) -> None:
        self._events.write(json.dumps(fields) + "\n")
        self._events.flush()

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self.flush()
            os.fsync(self._f.fileno())
            self._f.close()
            self._events.close()


def read_log(path) -> tuple:
    """``(header, columns)`` of a site log: columns a dict name → array (rows, size); a partial last row is dropped."""
    path = Path(path)
    with open(path, "rb") as f:      # (the rows: whole float64 values of whole rows only)
        header = json.loads(f.readline())
        raw = f.read()
    data = np.frombuffer(raw[:len(raw) // 8 * 8], dtype="<f8")
    w = header["width"]
    data = data[:data.size // w * w].reshape(-1, w)
    cols, o = {}, 0
    for name, size in header["columns"]:
        cols[name] = data[:, o:o + size]
        o += size
    return header, cols


class LogFollower:
    """The rows of a site log as they are written (a viewer beside a running site): :meth:`new_rows` gives the
    whole rows appended since its last call, the header once the file has one."""

    def __init__(self, path):
        self.path, self.header, self._fh, self._rest = Path(path), None, None, b""

    def new_rows(self) -> dict | None:
        """``{name: (rows, size)}`` of the rows appended since the last call (None before the header is there)."""
        if self._fh is None:
            try:
                fh = open(self.path, "rb")
            except OSError:
                return None
            line = fh.readline()
            if not line.endswith(b"\n"):
                fh.close()
                return None
            self._fh, self.header = fh, json.loads(line)
        raw = self._rest + self._fh.read()
        width = 8 * self.header["width"]
        whole = len(raw) // width * width
        self._rest = raw[whole:]
        data = np.frombuffer(raw[:whole], dtype="<f8").reshape(-1, self.header["width"])
        cols, o = {}, 0
        for name, size in self.header["columns"]:
            cols[name] = data[:, o:o + size]
            o += size
        return cols

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()


def _event_lines(path) -> list:
    p = Path(path).with_suffix(".events.jsonl")
    if not p.exists():
        return []
    out = []
    for line in p.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:       # a line cut by a crash
            break
    return out


def read_events(path) -> list:
    """The mode changes of a site log (``<site>.events.jsonl`` beside it)."""
    return [e for e in _event_lines(path) if "session" not in e]


def read_session(path) -> str:
    """The run's identity in a site log's events (both sites write it once their packets are sealed; "" if not)."""
    return next((str(e["session"]) for e in _event_lines(path) if "session" in e), "")
